#!/usr/bin/env bash
# SpinVLA on one GPU machine, as run through the device tool from the repo root:
#   ROWS=full,no_reg bash benchmarks/gpu_spin.sh ablation   # Table 2 rows (time-boxed by ABL_S)
#   bash benchmarks/gpu_spin.sh adapt                        # plain vs spectral LoRA (time-boxed by ADAPT_S)
#   bash benchmarks/gpu_spin.sh table1                       # Table 1: task 0 of each suite, full vs no regularization,
#                                                            # in distribution and under every shift (time-boxed by T1_S per task)
#   bash benchmarks/gpu_spin.sh bench                        # DTW / bank / train-step figures
# Policies follow the recipe of the CPU tables: 8-action chunks with temporal ensembling (RECIPE).
# Several calls may each run some rows: every (row, seed) evaluation is its own JSON under
# $OUT/ablation/; copied into one directory, `arvla ablation --report --run-dir DIR` tables them together.
set -uo pipefail
source benchmarks/gpu_env.sh   # the wheels, and the instruction encoder the machine can run ($ENCODER)
export PYTHONUNBUFFERED=1 ARVLA_JAX_CACHE=/tmp/xla_cache MUJOCO_GL=disable
export OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/device.txt"
RUN=/tmp/run_spin
A="--preset tiny --backend c --run-dir $RUN --encoder $ENCODER ${EXTRA:-}"
RECIPE=${RECIPE:---action-horizon 8 --chunk-exec ensemble}
SHIFTS=none,color,light,camera,distractor,paraphrase
save() {  # every small result file of the run, keeping its layout
    (cd "$RUN" 2>/dev/null && find . -name "*.json" -o -name "*.md" -o -name "train_log.jsonl" | \
        tar -cf - -T - ) | (mkdir -p "$OUT/ablation" && cd "$OUT/ablation" && tar -xf -)
}
ablation() {
    timeout ${ABL_S:-480} python3 -m arvla_jax.cli ablation $A --rows ${ROWS:-full,no_infonce,no_consist,no_temporal,no_reg} \
        --seeds ${SEEDS:-0,1,2} --steps ${STEPS:-2500} $RECIPE --conditions $SHIFTS 2>&1 | grep -v "it/s\]$" \
        | tee "$OUT/ablation.log"
    save
}
table1() {  # one run directory per task: `arvla ablation --report` over $OUT/ablation/table1 gives Table 1's layout
    for task in ${TASKS:-libero_spatial/0 libero_object/0 libero_goal/0 libero_10/0}; do
        timeout ${T1_S:-480} python3 -m arvla_jax.cli ablation --preset tiny --backend c --encoder $ENCODER --task "$task" \
            --run-dir "$RUN/table1/${task//\//_}" --rows ${ROWS:-full,no_reg} --seeds ${SEEDS:-0,1,2} \
            --steps ${STEPS:-2500} $RECIPE --conditions $SHIFTS 2>&1 | grep -v "it/s\]$" | tee -a "$OUT/table1.log"
    done
    save
}
adapt() {
    timeout ${ADAPT_S:-300} python3 -m arvla_jax.cli ablation $A --rows no_reg --seeds 0 --steps ${STEPS:-2500} \
        $RECIPE --conditions none 2>&1 | tail -5 | tee "$OUT/adapt.log"
    timeout ${ADAPT_S:-300} python3 -m arvla_jax.cli adapt $A --condition ${COND:-color} --n-target-demos 10 \
        --seeds ${SEEDS:-0,1,2} 2>&1 | tee -a "$OUT/adapt.log"
    save
}
bench() {  # each part time-boxed by BENCH_S
    timeout ${BENCH_S:-150} python3 benchmarks/bench_dtw.py --n 100 --t 300 --d 7 --radius 10 --out "$OUT/bench.jsonl" 2>&1 | tail -8
    timeout ${BENCH_S:-150} python3 -m arvla_jax.cli bench --what train,spin_train --policy tiny --image-size 64 --out "$OUT/bench.jsonl" | tail -4
    timeout ${BENCH_S:-150} python3 -m arvla_jax.cli bench --what train,spin_train --policy default --image-size 128 --out "$OUT/bench.jsonl" | tail -4
}
for what in "$@"; do $what; done
