#!/usr/bin/env bash
# HeteroMotion's Table 1 (downstream score against the pretraining fraction) on one GPU machine, as
# run through the device tool from the repo root:
#   bash benchmarks/gpu_heteromotion.sh collect   # SO-101 demos of the 15 pretraining and 3 downstream tasks
#   bash benchmarks/gpu_heteromotion.sh table1    # pretrain-scale at every fraction, one seed per output dir
# Time-boxed by COLLECT_S / TABLE_S. Every finished (fraction, task) cell is its own JSON under
# $OUT/pretrain_scale_seed<k>/eval/, and a later call skips the cells already there when DEMOS and
# the run directories are kept (a warm machine), so several calls finish a table; `arvla
# pretrain-scale` prints the table of what exists at the end of each call.
set -uo pipefail
source benchmarks/gpu_env.sh
export PYTHONUNBUFFERED=1 ARVLA_JAX_CACHE=/tmp/xla_cache MUJOCO_GL=disable
export OUT=${OUT:-/tmp/out}
DEMOS=${DEMOS:-/tmp/so101_demos}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null | tee "$OUT/device.txt"
collect() {
    timeout "${COLLECT_S:-480}" python3 -m arvla_jax.cli so101-collect --tasks all --n-demos "${NDEMOS:-50}" \
        --out "$DEMOS" --batch "${COLLECT_BATCH:-256}" 2>&1 | grep -v "demo/s" | tee -a "$OUT/collect.log"
}
table1() {
    for seed in ${SEEDS:-0 1 2}; do
        run="/tmp/pretrain_scale_seed$seed"
        timeout "${TABLE_S:-540}" python3 -m arvla_jax.cli pretrain-scale --demos "$DEMOS" --out "$run" \
            --preset "${PRESET:-default}" --fractions "${FRACTIONS:-0,0.1,0.25,0.5,1}" --backend mjx \
            --episodes "${EPISODES:-50}" --seed "$seed" 2>&1 | grep -v "it/s" | tee -a "$OUT/table1.log"
        mkdir -p "$OUT/pretrain_scale_seed$seed" && cp -r "$run"/*.json "$run"/*.md "$run"/eval \
            "$OUT/pretrain_scale_seed$seed/" 2>/dev/null
    done
}
for step in "$@"; do
    case "$step" in
      collect) collect ;;
      table1) table1 ;;
      *) echo "unknown step $step (collect, table1)"; exit 2 ;;
    esac
done
