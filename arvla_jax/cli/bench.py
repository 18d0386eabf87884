"""`arvla bench`: throughput benchmarks (`arvla_jax.experiments.bench`), one JSON line per figure."""

from __future__ import annotations

from arvla_jax.experiments import bench


def cmd_bench(args) -> list[dict]:
    return bench.main(args)
