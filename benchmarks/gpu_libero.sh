#!/usr/bin/env bash
# LIBERO suites on the GPU machine, as run through the device tool from the repo root:
#   bash benchmarks/gpu_libero.sh expert            # expert table, 40 tasks x 50 states, MJX, cameras on,
#                                                   # and the four-suite wall time (compile + run) as JSON
#   bash benchmarks/gpu_libero.sh expert_norender   # the same without rendering (physics + expert only)
#   bash benchmarks/gpu_libero.sh policy_time       # four-suite protocol with a default-size ARVLAT:
#                                                   # compile + run, rendering on (bench suite_eval)
#   bash benchmarks/gpu_libero.sh policy_time_twice # the same, cold and then again in the same call (outputs in
#                                                   # $OUT/cold and $OUT/warm): the second run reads what the first
#                                                   # left in XLA's cache and the program store
#   bash benchmarks/gpu_libero.sh store             # one scene program prepared cold / cached, without and
#                                                   # with the program store (benchmarks/bench_program_store.py)
#   bash benchmarks/gpu_libero.sh profile           # where one closed-loop control step's time goes: MJX, default
#                                                   # ARVLAT, 128x128, 500 worlds (benchmarks/profile_loop.py)
#   bash benchmarks/gpu_libero.sh baseline          # per suite: collect 50 demos/task, train, evaluate
#                                                   # in distribution and under each perturbation
#   bash benchmarks/gpu_libero.sh dagger            # per suite: DAgger from scratch (the expert labels every
#                                                   # visited state), one multi-task policy, evaluated in
#                                                   # distribution and under each perturbation
#   bash benchmarks/gpu_libero.sh gated             # per suite: BC on 50 demos/task inside arvla dagger, then
#                                                   # gated rounds (--takeover 1: the expert drives where the
#                                                   # policy strays), 8-action chunks, evaluated as above
#   bash benchmarks/gpu_libero.sh arvlat            # ARVLAT paper Tables 3-7 at a real size: 100 demos of
#                                                   # libero_spatial/0 at 128x128, every configuration x 3 seeds
#                                                   # (arvla arvlat-report; each finished cell is kept)
#   bash benchmarks/gpu_libero.sh nrec              # closed loop, N_rec = 1 vs 2: per suite, BC with noise and 8-action
#                                                   # chunks (benchmarks/recipe_table.py), 3 seeds each, 50 episodes/task
# Outputs land under $OUT (JSON, tables, logs). The wheels come along in .whl/ (see DEVICE.md).
# The same steps run on a CPU machine with the project's venv: PY=.venv/bin/python SKIP_WHEELS=1
# BACKEND=c PRESET=tiny (then the outputs are CPU figures).
set -uo pipefail
export PY=${PY:-python3}
source benchmarks/gpu_env.sh
export SUITES EPISODES
export PY=${PY:-python3} BACKEND=${BACKEND:-mjx} PRESET=${PRESET:-default} DATA=${DATA:-/tmp/data} RUNS=${RUNS:-/tmp/runs}
export PYTHONUNBUFFERED=1 ARVLA_JAX_CACHE=/tmp/xla_cache MUJOCO_GL=disable
export OUT=${OUT:-/tmp/out}
SUITES=${SUITES:-libero_spatial,libero_object,libero_goal,libero_10}
EPISODES=${EPISODES:-50}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null | tee "$OUT/device.txt"
arvla() { $PY -m arvla_jax.cli "$@" --encoder "$ENCODER"; }
expert() {
    arvla expert --suite "$SUITES" --backend "$BACKEND" --render --episodes "$EPISODES" --run-dir "$OUT/expert_mjx" 2>&1 \
      | tee "$OUT/expert_mjx.log"
}
expert_norender() {
    arvla expert --suite "$SUITES" --backend "$BACKEND" --episodes "$EPISODES" --run-dir "$OUT/expert_mjx_norender" 2>&1 \
      | tee "$OUT/expert_mjx_norender.log"
}
policy_time() {
    # The program store keys its programs on the package's sources: two calls meant to share stored
    # programs must print the same fingerprint here (2026-12-25 they did not: a commit landed between).
    $PY -c "from arvla_jax.program_store import source_fingerprint as f; print('source fingerprint', f()[:16])" \
      | tee "$OUT/sources.txt"
    $PY -m arvla_jax.cli bench --what suite_eval --suites "$SUITES" --backends "$BACKEND" --policy "${POLICY:-default}" \
      --episodes "$EPISODES" --batch-worlds "${BATCH:-500}" --out "$OUT/suite_eval.jsonl" 2>&1 | tee "$OUT/policy_time.log"
}
policy_time_twice() {
    # One call, so that nothing can change the checkout or hand the machine back between the runs.
    # The whole step keeps POLICY_S (540 s): on an H100 the cold run took 354 s, XLA's cache alone 198 s.
    local base=$OUT
    mkdir -p "$base/cold" "$base/warm"
    OUT=$base/cold policy_time || return 1
    OUT=$base/warm policy_time
}
baseline() {
    for suite in ${SUITES//,/ }; do
        data=$DATA/$suite run=$RUNS/$suite log="$OUT/baseline_$suite.log"
        arvla collect --suite "$suite" --backend "$BACKEND" --preset "$PRESET" --out "$data" \
          --batch-worlds "${COLLECT_BATCH:-250}" ${NDEMOS:+--n-demos $NDEMOS} 2>&1 | grep -v "demo/s" | tee -a "$log" || return 1
        arvla train --demos "$data" --preset "$PRESET" --run-dir "$run" ${STEPS:+--steps $STEPS} 2>&1 \
          | grep -v "it/s" | tee -a "$log" || return 1
        arvla eval --suite "$suite" --backend "$BACKEND" --preset "$PRESET" --run-dir "$run" --episodes "$EPISODES" \
          --perturb none,light,color,camera,distractor,paraphrase --batch-worlds "${BATCH:-500}" 2>&1 | tee -a "$log"
        mkdir -p "$OUT/baseline/$suite" && cp "$data"/manifest.json "$run"/eval_*.json "$run"/train_log.jsonl \
          "$OUT/baseline/$suite/" 2>/dev/null
    done
}
dagger() {
    for suite in ${SUITES//,/ }; do
        run=$RUNS/dagger_$suite log="$OUT/dagger_$suite.log"
        arvla dagger --suite "$suite" --backend "$BACKEND" --preset "$PRESET" --run-dir "$run" \
          --rounds "${ROUNDS:-10}" --worlds "${WORLDS:-500}" --round-steps "${ROUND_STEPS:-1000}" \
          --buffer-rounds "${BUFFER_ROUNDS:-6}" 2>&1 | grep -v "step/s" | tee -a "$log" || return 1
        arvla eval --suite "$suite" --backend "$BACKEND" --preset "$PRESET" --run-dir "$run" --episodes "$EPISODES" \
          --perturb none,light,color,camera,distractor,paraphrase --batch-worlds "${BATCH:-500}" 2>&1 | tee -a "$log"
        mkdir -p "$OUT/dagger/$suite" && cp "$run"/dagger_log.jsonl "$run"/eval_*.json "$run"/train_log.jsonl \
          "$OUT/dagger/$suite/" 2>/dev/null
    done
}
collect_once() {  # $1 suite, $2 data dir, $3 log: the suite's demos, unless a manifest says they are there
    [ -f "$2/manifest.json" ] && return 0
    arvla collect --suite "$1" --backend "$BACKEND" --preset "$PRESET" --out "$2" \
      --batch-worlds "${COLLECT_BATCH:-250}" ${NDEMOS:+--n-demos $NDEMOS} 2>&1 | grep -v "demo/s" | tee -a "$3"
}
gated() {
    for suite in ${SUITES//,/ }; do
        data=$DATA/$suite run=$RUNS/gated_$suite log="$OUT/gated_$suite.log"
        collect_once "$suite" "$data" "$log" || return 1
        arvla dagger --suite "$suite" --backend "$BACKEND" --preset "$PRESET" --run-dir "$run" --demos "$data" \
          --init-steps "${STEPS:-10000}" --beta0 0 --takeover "${TAKEOVER:-1}" --takeover-steps 10 \
          --rounds "${ROUNDS:-6}" --worlds "${WORLDS:-500}" --round-steps "${ROUND_STEPS:-1000}" \
          --buffer-rounds "${ROUNDS:-6}" --action-horizon 8 --chunk-exec ensemble 2>&1 | grep -v "step/s" \
          | tee -a "$log" || return 1
        arvla eval --suite "$suite" --backend "$BACKEND" --preset "$PRESET" --run-dir "$run" --episodes "$EPISODES" \
          --perturb none,light,color,camera,distractor,paraphrase --batch-worlds "${BATCH:-500}" 2>&1 | tee -a "$log"
        mkdir -p "$OUT/gated/$suite" && cp "$run"/dagger_log.jsonl "$run"/eval_*.json "$run"/train_log.jsonl \
          "$OUT/gated/$suite/" 2>/dev/null
    done
}
arvlat() {
    data=$DATA/arvlat_demos.hdf5 log="$OUT/arvlat.log"
    [ -f "$data" ] || arvla collect --task "${TASK:-libero_spatial/0}" --backend "$BACKEND" --preset "$PRESET" \
      --n-demos "${NDEMOS:-100}" --image-size 128 --out "$data" 2>&1 | grep -v "demo/s" | tee -a "$log" || return 1
    arvla arvlat-report --demos "$data" --run-dir "$RUNS/arvlat_report" --preset "${REPORT_PRESET:-$PRESET}" \
      --seeds "${SEEDS:-0,1,2}" --steps "${STEPS:-2000}" --batch-size "${BATCH_SIZE:-64}" 2>&1 | grep -v "it/s" \
      | tee -a "$log"
}
nrec() {
    for suite in ${SUITES//,/ }; do
        for n in 1 2; do
            $PY benchmarks/recipe_table.py --suite "$suite" --recipes bc_noise --chunks chunk8 --seeds "${SEEDS:-0,1,2}" \
              --n-rec "$n" --preset "$PRESET" --backend "$BACKEND" --encoder "$ENCODER" --train-steps "${STEPS:-10000}" \
              --episodes "$EPISODES" --runs "$RUNS/nrec$n" --out "$OUT/nrec/recipes_nrec$n.jsonl" 2>&1 \
              | tee -a "$OUT/nrec.log" || return 1
        done
    done
}
store() {  # the store's saving on this card: libero_spatial's program at the protocol's size (500 worlds)
    $PY benchmarks/bench_program_store.py --suite libero_spatial --policy "${POLICY:-default}" --image-size 128 \
      --episodes "$EPISODES" --cache /tmp/store_bench_cache --out "$OUT/program_store.json" 2>&1 | tee "$OUT/program_store.log"
}
profile() {  # issue 16's closed-loop profile on this card, at the protocol's batch; each row is kept as it ends
    $PY benchmarks/profile_loop.py --backend "$BACKEND" --policy "${POLICY:-default}" --sizes 128 \
      --worlds "${PROFILE_WORLDS:-500}" --repeats 10 --loop-steps 20 --out "$OUT/profile_loop_gpu.json" 2>&1 \
      | tee "$OUT/profile_loop.log"
}
keep_arvlat() {  # the report's finished cells and tables, also after a timeout
    mkdir -p "$OUT/arvlat_report" && cp -r "$RUNS/arvlat_report"/*.json "$RUNS/arvlat_report"/*.md \
      "$RUNS/arvlat_report/results" "$RUNS/arvlat_report/dataset/meta.json" "$OUT/arvlat_report/" 2>/dev/null; true
}
for step in "$@"; do
    case "$step" in
      expert) timeout "${EXPERT_S:-540}" bash -o pipefail -c "$(declare -f arvla expert); expert" ;;
      expert_norender) timeout "${EXPERT_S:-540}" bash -o pipefail -c "$(declare -f arvla expert_norender); expert_norender" ;;
      policy_time) timeout "${POLICY_S:-540}" bash -o pipefail -c "$(declare -f policy_time); policy_time" ;;
      policy_time_twice) timeout "${POLICY_S:-540}" bash -o pipefail -c "$(declare -f policy_time policy_time_twice); policy_time_twice" ;;
      store) timeout "${STORE_S:-540}" bash -o pipefail -c "$(declare -f store); store" ;;
      profile) timeout "${PROFILE_S:-540}" bash -o pipefail -c "$(declare -f profile); profile" ;;
      baseline) timeout "${BASELINE_S:-540}" bash -o pipefail -c "$(declare -f arvla baseline); baseline" ;;
      dagger) timeout "${DAGGER_S:-540}" bash -o pipefail -c "$(declare -f arvla dagger); dagger" ;;
      gated) timeout "${GATED_S:-540}" bash -o pipefail -c "$(declare -f arvla collect_once gated); gated" ;;
      nrec) mkdir -p "$OUT/nrec"; timeout "${NREC_S:-540}" bash -o pipefail -c "$(declare -f nrec); nrec" ;;
      arvlat) timeout "${ARVLAT_S:-540}" bash -o pipefail -c "$(declare -f arvla arvlat); arvlat"; keep_arvlat ;;
      *) echo "unknown step $step (expert, expert_norender, policy_time, policy_time_twice, store, profile, baseline, dagger, gated, arvlat, nrec)"; exit 2 ;;
    esac
done
