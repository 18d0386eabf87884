#!/usr/bin/env bash
# One GPU-machine session, as run through the device tool from the repo root:
#   bash benchmarks/gpu_session.sh pipeline   # default preset: expert, 50 demos, >=10k steps, eval
#   bash benchmarks/gpu_session.sh bench      # throughput figures, JSON lines
#   bash benchmarks/gpu_session.sh scale      # MJX physics at 4,096 and 16,384 worlds, closed loop at 4,096
#   bash benchmarks/gpu_session.sh scenes     # MJX beside MuJoCo C on two LIBERO scenes (SCENE_TASKS: others)
# The machine has jax+CUDA but no mujoco/mjx/brax: the wheels come along in .whl/ (see DEVICE.md).
set -uo pipefail
source benchmarks/gpu_env.sh
export PYTHONUNBUFFERED=1 ARVLA_JAX_CACHE=/tmp/xla_cache MUJOCO_GL=disable
export OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/device.txt"
pipeline() {
    run=/tmp/run_gpu
    python3 -m arvla_jax.cli demo --preset default --encoder "$ENCODER" --run-dir "$run" ${EXTRA:-} 2>&1 | tee "$OUT/pipeline.log"
    cp "$run"/demo_summary.json "$run"/eval_*.json "$run"/eval_*.mp4 "$run"/train_log.jsonl "$OUT"/ 2>/dev/null
}
bench() {
    b="python3 -m arvla_jax.cli bench --out $OUT/bench.jsonl"
    $b --what physics --backends c --worlds 64,1024
    $b --what render --worlds 1024,4096
    $b --what train --policy default
    $b --what physics --backends mjx --worlds 1024,4096,8192
    $b --what rollout --backends mjx --worlds 1024
    timeout ${SOAK_S:-420} python3 benchmarks/soak.py --backends mjx --worlds 1024 --time-budget-s 30 --no-progress --out "$OUT/soak_mjx.jsonl"
}
scale() {  # issue 16's sizes above 1,024 worlds, each size in its own time box (each compiles anew)
    b="python3 -m arvla_jax.cli bench --out $OUT/bench_scale.jsonl"
    timeout ${SCALE_S:-200} $b --what physics --backends mjx --worlds 4096
    timeout ${SCALE_S:-200} $b --what physics --backends mjx --worlds 16384
    timeout ${SCALE_S:-170} $b --what rollout --backends mjx --worlds 4096
}
scenes() {  # issue 16: MJX at SCENE_WORLDS beside MuJoCo C on the host's cores, per suite scene
    # 2026-12-25 on an H100 no MJX row ended inside a 120 s box (compile + timing): two scenes a call,
    # 200 s each (SCENE_TASKS names others).
    b="python3 -m arvla_jax.cli bench --out $OUT/bench_scenes.jsonl --what physics"
    for task in ${SCENE_TASKS:-libero_spatial/0 libero_goal/0}; do
        timeout ${SCENE_S:-200} $b --task "$task" --backends mjx --worlds ${SCENE_WORLDS:-4096}
        timeout ${SCENE_C_S:-60} $b --task "$task" --backends c --worlds 1024
    done
}
case "${1:-pipeline}" in
  all) export -f pipeline bench; timeout ${PIPELINE_S:-330} bash -c pipeline; timeout ${BENCH_S:-240} bash -c bench ;;
  pipeline) pipeline ;;
  bench) bench ;;
  scale) scale ;;
  scenes) scenes ;;
esac
