"""Throughput benchmarks: physics, rendering, closed-loop rollout with the policy, training.

Each figure is one JSON line (device, backend, batch size, compile seconds, the rate). Compile is
timed on its own with `.lower().compile()`, one burn-in call follows, and every timed region ends
with `block_until_ready`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import augment, spin_train
from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax.presets import policy_config
from arvla_jax.data import WindowedDataset
from arvla_jax.evaluate import make_policy_rollout
from arvla_jax.suite_eval import default_compile_workers, evaluate_suites
from arvla_jax.experiments.reports import suite_timing
from arvla_jax.language import get_encoder
from arvla_jax.regularizers import SpinVLAConfig
from arvla_jax.train import TrainConfig, make_optimizer, make_train_step
from envs import render as render_lib
from envs.libero.env import EnvConfig, LiberoEnv
from envs.rollout import constant_agent, rollout


def device_name() -> str:
    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    return f"{d.platform} {d.device_kind}"


def program_memory(compiled) -> dict | None:
    """XLA's buffer assignment of one compiled program, in bytes: its arguments, outputs and
    temporaries, and the peak they add up to (arguments + outputs + temporaries - the buffers the
    outputs alias); None where the backend gives no analysis."""
    m = compiled.memory_analysis()
    if m is None:
        return None
    out = {"arguments": m.argument_size_in_bytes, "outputs": m.output_size_in_bytes, "temp": m.temp_size_in_bytes,
           "alias": m.alias_size_in_bytes}
    out = {k: int(v) for k, v in out.items()}
    return {**out, "peak": out["arguments"] + out["outputs"] + out["temp"] - out["alias"]}


def _timeit(fn, *args, repeats: int = 3):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # burn-in
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best


def _batched_reset(env, n_worlds: int):
    idx = jnp.arange(n_worlds) % env.init_qpos.shape[0]
    return jax.jit(jax.vmap(env.reset_to))(idx)


def _physics_program(env, n_worlds: int, n_steps: int):
    """(fn, args): `fn(states) -> qpos [B, nq]` after `n_steps` of a constant action in every world
    (the physics alone: a constant agent, no clipping), and the batched reset states it starts from."""
    states = _batched_reset(env, n_worlds)
    action = jnp.zeros(7).at[0].set(0.3).at[6].set(-1.0)

    def world(state):
        return rollout(env, constant_agent(action), state, n_steps, sanitize=lambda a: a).final.pipeline_state.qpos

    return jax.vmap(world), (states,)


def bench_physics(task: str, backend: str, n_worlds: int, n_steps: int = 20) -> dict:
    env = LiberoEnv(EnvConfig(task=task, backend=backend, render=False))
    run, args = _physics_program(env, n_worlds, n_steps)
    compile_s, wall = _timeit(run, *args)
    n_sub = env.physics.n_substeps
    return {"bench": "physics", "backend": backend, "n_worlds": n_worlds, "compile_s": compile_s,
            "physics_steps_per_s": n_worlds * n_steps * n_sub / wall,
            "control_steps_per_s": n_worlds * n_steps / wall, "substeps": n_sub}


def bench_render(task: str, n_worlds: int, image_size: int) -> dict:

    env = LiberoEnv(EnvConfig(task=task, backend="c", render=True, image_size=image_size))
    states = _batched_reset(env, n_worlds)
    phys = states.pipeline_state
    spec, params = env.render_spec, env.render_params

    static = states.info.get("render_static")  # drawn at reset, once per episode, as the env does

    def run(p, st):
        return jax.vmap(lambda gp, gm, cp, cm, s: render_lib.render(spec, gp, gm, cp, cm, params, s).rgb,
                        in_axes=(0, 0, 0, 0, None if st is None else 0))(
            p.geom_xpos, p.geom_xmat, p.cam_xpos, p.cam_xmat, st)

    compile_s, wall = _timeit(run, phys, static)
    n_cams = len(spec.camera_ids) if hasattr(spec, "camera_ids") else 2
    return {"bench": "render", "n_worlds": n_worlds, "image_size": image_size, "cameras": n_cams,
            "compile_s": compile_s, "frames_per_s": n_worlds * n_cams / wall}


def bench_rollout(task: str, backend: str, n_worlds: int, image_size: int, policy: str, n_steps: int = 20) -> dict:

    cfg = policy_config(policy, image_size)
    env = LiberoEnv(EnvConfig(task=task, backend=backend, render=True, image_size=image_size))
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32), passthrough=np.zeros(7, bool))
    lang = jnp.zeros(cfg.lang_dim)
    rollout = make_policy_rollout(env, cfg, n_steps)
    idx = jnp.arange(n_worlds) % env.init_qpos.shape[0]
    compile_s, wall = _timeit(lambda p, i: rollout(p, stats, lang, i)["success"], params, idx)
    # The rollout includes the reset (10 settle steps) as well as n_steps policy steps.
    env_steps = n_worlds * (n_steps + 10)
    return {"bench": "rollout", "backend": backend, "n_worlds": n_worlds, "image_size": image_size,
            "policy": policy, "compile_s": compile_s, "env_steps_per_s": env_steps / wall,
            "policy_steps_per_s": n_worlds * n_steps / wall,
            "episodes_per_min_220_steps": 60 * n_worlds / (wall * 230 / (n_steps + 10))}


_PHASE_NAMES = {"jaxpr_trace": "trace", "jaxpr_to_mlir_module": "to_mlir", "backend_compile": "backend_compile"}


@contextlib.contextmanager
def compile_phases():
    """Seconds JAX spends per compile phase inside the block, summed by its monitoring events:
    yields a dict that fills with {"trace", "to_mlir", "backend_compile", ...} (the event names'
    last part, "_duration" dropped), so the time left after tracing and lowering is XLA's, the
    part the persistent cache can save."""
    phases = {}

    def listen(event: str, seconds: float, **_):
        if event.startswith("/jax/"):
            name = event.rsplit("/", 1)[-1].removesuffix("_duration")
            name = _PHASE_NAMES.get(name, name)
            phases[name] = phases.get(name, 0.0) + float(seconds)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield phases
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def bench_suite_eval(suites: tuple[str, ...], backend: str, image_size: int, policy: str, n_episodes: int = 50,
                     batch_worlds: int | None = None, params=None, stats=None, encoder=None) -> dict:
    """Wall time of LIBERO's full protocol over `suites` (50 episodes per task, the suites' step
    budgets, both cameras rendered every step) for an ARVLAT policy: compile and run, per suite
    and in all. Without `params` the policy is freshly initialised: every world runs the whole
    fixed-length scan whatever the weights, so the time is that of a trained policy of the size."""

    cfg = policy_config(policy, image_size)
    if params is None:
        params = policy_lib.init(jax.random.PRNGKey(0), cfg)
        stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                     passthrough=np.zeros(7, bool))
    encoder = encoder or get_encoder("hash")
    t0 = time.perf_counter()

    def scene_done(rows, videos):
        r = rows[0]
        how = {True: " (stored program loaded)", False: " (traced and stored)"}.get(r.get("scene_program_loaded"), "")
        print(f"    scene {r['scene']} ({r['task'].split('/')[0]}): compiled in {r['scene_compile_s']:.1f} s{how}, "
              f"ran {r['wall_s']:.1f} s, done {time.perf_counter() - t0:.1f} s after the start", flush=True)

    with compile_phases() as phases:
        outs = evaluate_suites(suites, n_episodes=n_episodes, backend=backend, image_size=image_size, policy_cfg=cfg,
                               params=params, stats=stats, encoder=encoder, batch_worlds=batch_worlds,
                               on_scene=scene_done)
    per_suite = {}
    for suite, out in outs.items():
        s = out["suite"]
        per_suite[suite] = {k: s[k] for k in ("compile_s", "compile_wait_s", "span_s", "episodes", "compiled_programs")}
        per_suite[suite]["run_s"] = s["wall_s"]
        print(f"  {suite}: run {s['wall_s']:.1f} s, {s['episodes']} episodes, {s['compiled_programs']} program(s) "
              f"compiled in {s['compile_s']:.1f} s (the runs waited {s['compile_wait_s']:.1f} s), done "
              f"{s['span_s']:.1f} s after the start", flush=True)
    timing = suite_timing([out["suite"] for out in outs.values()])
    print(f"  compile phases, all threads: {', '.join(f'{k} {v:.1f} s' for k, v in phases.items())}", flush=True)
    return {"bench": "suite_eval", "backend": backend, "image_size": image_size, "policy": policy,
            "suites": list(suites), "episodes": timing["episodes"], "compile_s": timing["compile_s"],
            "compile_wait_s": timing["compile_wait_s"], "run_s": timing["run_s"], "total_s": timing["total_s"],
            "episodes_per_min_run": timing["episodes_per_min_run"], "render": True, "batch_worlds": batch_worlds,
            "compile_workers": default_compile_workers(), "compile_phases_s": phases, "per_suite": per_suite}


def bench_train(policy: str, batch_size: int, image_size: int, n_steps: int = 10) -> dict:

    cfg = policy_config(policy, image_size)
    n_frames = 2000
    rng = np.random.default_rng(0)
    ds = WindowedDataset(
        images=jnp.asarray(rng.integers(0, 255, (n_frames, 2, image_size, image_size, 3), np.uint8)),
        proprio=jnp.asarray(rng.normal(size=(n_frames, 8)).astype(np.float32)),
        actions=jnp.asarray(rng.uniform(-1, 1, (n_frames, 7)).astype(np.float32)),
        window_idx=jnp.asarray(np.clip(np.arange(n_frames)[:, None] + np.arange(-cfg.n_frames + 1, 1), 0, None), jnp.int32),
        task_id=jnp.zeros(n_frames, jnp.int32))
    tcfg = TrainConfig(batch_size=batch_size)
    opt = make_optimizer(tcfg)
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    opt_state = opt.init(params)
    step = jax.jit(make_train_step(cfg, opt, batch_size))
    lang = jnp.zeros((1, cfg.lang_dim))
    key = jax.random.PRNGKey(1)
    # The same host loop over one jitted step as train.train (XLA:CPU runs conv gradients far
    # slower inside lax.scan, so the training loop does not scan over steps).
    t0 = time.perf_counter()
    compiled = step.lower(params, opt_state, ds, lang, key).compile()
    compile_s = time.perf_counter() - t0
    params, opt_state, m = compiled(params, opt_state, ds, lang, key)  # burn-in
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    for i in range(n_steps):
        params, opt_state, m = compiled(params, opt_state, ds, lang, jax.random.fold_in(key, i))
    jax.block_until_ready(m)
    wall = time.perf_counter() - t0
    return {"bench": "train", "policy": policy, "batch_size": batch_size, "image_size": image_size,
            "params": policy_lib.param_count(params), "compile_s": compile_s,
            "samples_per_s": batch_size * n_steps / wall, "steps_per_s": n_steps / wall}


def bench_spin_train(policy: str, batch_size: int, image_size: int, n_steps: int = 10) -> dict:
    """The SpinVLA step (BC + InfoNCE + consistency + temporal, augmentations) on the same data as
    `bench_train`: what the regularizers cost per step."""

    cfg = policy_config(policy, image_size)
    spin = spin_train.SpinTrainConfig() if policy == "default" else dataclasses.replace(
        spin_train.SpinTrainConfig(), reg=SpinVLAConfig.tiny())
    n_eps, ep_len = 25, 80
    n_frames = n_eps * ep_len
    rng = np.random.default_rng(0)
    t = np.arange(n_frames) % ep_len
    ds = WindowedDataset(
        images=jnp.asarray(rng.integers(0, 255, (n_frames, 2, image_size, image_size, 3), np.uint8)),
        proprio=jnp.asarray(rng.normal(size=(n_frames, 8)).astype(np.float32)),
        actions=jnp.asarray(rng.uniform(-1, 1, (n_frames, 7)).astype(np.float32)),
        window_idx=jnp.asarray(np.arange(n_frames)[:, None] - np.minimum(t[:, None], np.arange(cfg.n_frames - 1, -1, -1)),
                               jnp.int32),
        task_id=jnp.zeros(n_frames, jnp.int32))
    demo_actions = [np.cumsum(rng.normal(size=(ep_len, 7)), 0).astype(np.float32) * 0.05 for _ in range(n_eps)]
    t0 = time.perf_counter()
    texts, table, counts = augment.paraphrase_table(["pick up the black bowl between the plate and the ramekin "
                                                     "and place it on the plate"])
    reg, bank = spin_train.prepare(demo_actions, table, counts, spin)
    bank_s = time.perf_counter() - t0
    text_emb = jnp.zeros((len(texts), cfg.lang_dim))
    opt = make_optimizer(TrainConfig(batch_size=batch_size))
    params = spin_train.init_params(jax.random.PRNGKey(0), cfg, spin)
    opt_state = opt.init(params)
    step = jax.jit(spin_train.make_spin_train_step(cfg, spin, opt, batch_size))
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    compiled = step.lower(params, opt_state, ds, text_emb, reg, key).compile()
    compile_s = time.perf_counter() - t0
    params, opt_state, m = compiled(params, opt_state, ds, text_emb, reg, key)  # burn-in
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    for i in range(n_steps):
        params, opt_state, m = compiled(params, opt_state, ds, text_emb, reg, jax.random.fold_in(key, i))
    jax.block_until_ready(m)
    wall = time.perf_counter() - t0
    return {"bench": "spin_train", "policy": policy, "batch_size": batch_size, "image_size": image_size,
            "traj_batch": spin.traj_batch, "traj_len": spin.traj_len, "bank_build_s": bank_s,
            "compile_s": compile_s, "samples_per_s": batch_size * n_steps / wall, "steps_per_s": n_steps / wall}


def main(args) -> list[dict]:
    what = args.what.split(",")
    worlds = [int(w) for w in args.worlds.split(",")]
    backends = args.backends.split(",")
    rows = []
    dev = device_name()

    def emit(row, task=None):  # task: the scene's task, for the per-task benches
        row = {"device": dev, "jax": jax.__version__, **({"task": task} if task else {}), **row}
        print(json.dumps(row), flush=True)
        rows.append(row)
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")

    for n in worlds:
        for b in backends:
            if "physics" in what:
                emit(bench_physics(args.task, b, n), args.task)
            if "rollout" in what:
                emit(bench_rollout(args.task, b, n, args.image_size, getattr(args, "policy", "tiny")), args.task)
        if "render" in what:
            emit(bench_render(args.task, n, args.image_size), args.task)
    if "suite_eval" in what:
        suites = tuple(x for x in getattr(args, "suites", "libero_spatial,libero_object,libero_goal,libero_10"
                                          ).split(",") if x)
        for b in backends:
            emit(bench_suite_eval(suites, b, args.image_size, getattr(args, "policy", "tiny"),
                                  n_episodes=getattr(args, "episodes", 50) or 50,
                                  batch_worlds=getattr(args, "batch_worlds", None)))
    if "train" in what:
        for bs in (32, 128):
            emit(bench_train(getattr(args, "policy", "tiny"), bs, args.image_size))
    if "spin_train" in what:
        for bs in (32, 128):
            emit(bench_spin_train(getattr(args, "policy", "tiny"), bs, args.image_size))
    return rows
