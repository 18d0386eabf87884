#!/usr/bin/env bash
# CPU figures on this machine (MuJoCo C backend; MJX on XLA:CPU is not a usable simulator here,
# see DEVICE.md), appended as JSON lines to benchmarks/results_cpu.jsonl.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
out=benchmarks/results_cpu.jsonl
$PY -m arvla_jax.cli bench --what physics --backends c --worlds 16,64 --out $out
$PY -m arvla_jax.cli bench --what render --worlds 16,64 --image-size 64 --out $out
$PY -m arvla_jax.cli bench --what rollout --backends c --worlds 16 --image-size 64 --out $out
$PY -m arvla_jax.cli bench --what train --image-size 64 --out $out
