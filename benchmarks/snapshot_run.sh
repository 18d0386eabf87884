#!/usr/bin/env bash
# Runs a benchmark script of this checkout on the library (envs/, arvla_jax/) of an exported snapshot
# of a commit (default HEAD), so edits in progress
# in the working tree do not change what is measured:
#   benchmarks/snapshot_run.sh [--commit REV] benchmarks/profile_loop.py --out ...
# The snapshot is /tmp/arvla_snapshot_<commit>; --out paths are taken relative to this checkout.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
rev=HEAD
if [[ "${1:-}" == "--commit" ]]; then rev="$2"; shift 2; fi
commit="$(git -C "$root" rev-parse --short "$rev")"
snap="/tmp/arvla_snapshot_${commit}"
if [[ ! -d "$snap" ]]; then
  mkdir -p "$snap"
  git -C "$root" archive "$commit" | tar -x -C "$snap"
fi
script="$1"; shift
export ARVLA_SOURCE_COMMIT="$commit" PYTHONPATH="$snap${PYTHONPATH:+:$PYTHONPATH}"
cd "$root"
exec "$root/.venv/bin/python" "$root/$script" "$@"
