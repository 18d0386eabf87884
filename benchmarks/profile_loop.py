"""Where the time of one closed-loop control step goes (LIBERO task, ARVLAT, MuJoCo C or MJX).

  python benchmarks/profile_loop.py --sizes 64,128 --worlds 1,16 --out benchmarks/results/profile_loop_cpu.json
  python benchmarks/profile_loop.py --backend mjx --policy default --sizes 128 --worlds 500 --out ...  (a GPU)

Every stage of `envs.rollout.rollout`'s step is compiled as its own program, vmapped over the
worlds, and timed on the same batch of states (the task's stored initial states after reset):

  physics          `envs.physics.step`: with C, the backend's callback (substeps, `c_derived`,
                   copies); with MJX, `mjx.step` per substep and `mjx_derived`
  derived          the same with 0 substeps: only the derived quantities (`c_derived` / `mjx_derived`)
  callback_noop    (C only) a `jax.pure_callback` with the physics step's operands and result shapes
                   that returns preallocated arrays: the host<->device transfer and dispatch alone
  controller       `action_to_ctrl` (damped-least-squares IK on the TCP Jacobian)
  observation      proprio and the goal predicate
  render           both cameras, `envs.render` (pure JAX ray casting)
  policy           the ARVLAT (`--policy`: the presets' tiny or default size) as the agent runs it:
                   the new frame of both cameras encoded, then the K-frame window of encoded frames
                   through the rest of the network

and, with C, outside JAX, the backend's host work called directly with NumPy arrays:

  host_substeps    `mujoco.rollout` of the substeps over all worlds
  host_derived     mj_forward + Jacobian + contact matrix per world (`_CStepper` with 0 substeps)
  host_step        the whole host side of one physics call (both of the above, with the copies)

`transfer = physics - host_step` is the callback's cost beyond its host work. The whole loop
(`loop`, one rollout of `--loop-steps` steps, divided per step) is timed beside the sum of the
stages. Each figure: compile alone, one burn-in call, then `--repeats` calls (min and median).
The C backend's internals (`physics._c`, `phys_lib._c_call`) are used on purpose: the profile
times them one by one.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import ours_loop  # noqa: E402  (benchmarks/ is not a package)
from arvla_jax import policy as policy_lib  # noqa: E402
from arvla_jax.agents import libero_frame, policy_chunk  # noqa: E402
from arvla_jax.policy_inputs import EncodedFrames  # noqa: E402
from arvla_jax.presets import policy_config  # noqa: E402
from envs import physics as phys_lib  # noqa: E402
from envs.libero.controller import action_to_ctrl  # noqa: E402
from envs.libero.env import EnvConfig, LiberoEnv  # noqa: E402

STAGES = ("physics", "derived", "callback_noop", "controller", "observation", "render", "policy")
HOST_STAGES = ("host_substeps", "host_derived", "host_step")
C_ONLY = ("callback_noop",) + HOST_STAGES   # the C backend's callback and host work
POLICIES = ("tiny", "default")


def stage_names(backend: str) -> tuple[str, ...]:
    """The stages timed with `backend`, in the order they are printed."""
    return tuple(s for s in STAGES + HOST_STAGES if backend == "c" or s not in C_ONLY)


class ArgError(ValueError):
    """A bad command-line value: raised before anything slow starts."""


def _int_list(text: str, flag: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ArgError(f"{flag} must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise ArgError(f"{flag} must be positive, got {text!r}")
    return values


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="libero_spatial/0")
    ap.add_argument("--sizes", default="64,128", help="comma-separated square image sizes")
    ap.add_argument("--worlds", default="1,16", help="comma-separated world counts")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per stage")
    ap.add_argument("--loop-steps", type=int, default=20, help="control steps of the whole-loop rollout")
    ap.add_argument("--backend", default="c", help=f"physics backend, one of {phys_lib.BACKENDS}")
    ap.add_argument("--policy", default="tiny", help=f"ARVLAT size, one of {POLICIES}")
    ap.add_argument("--out", required=True, help="JSON file to write")
    args = ap.parse_args(argv)
    args.sizes = _int_list(args.sizes, "--sizes")
    args.worlds = _int_list(args.worlds, "--worlds")
    if min(args.sizes) < 8:
        raise ArgError(f"--sizes must be >= 8, got {args.sizes}")
    if args.repeats < 1 or args.loop_steps < 1:
        raise ArgError(f"--repeats and --loop-steps must be >= 1, got {args.repeats}, {args.loop_steps}")
    if args.backend not in phys_lib.BACKENDS:
        raise ArgError(f"--backend must be one of {phys_lib.BACKENDS}, got {args.backend!r}")
    if args.policy not in POLICIES:
        raise ArgError(f"--policy must be one of {POLICIES}, got {args.policy!r}")
    if pathlib.Path(args.out).is_dir():
        raise ArgError(f"--out {args.out} is a directory; name a JSON file")
    return args


def _stats(times_s: list[float], cpu_s: list[float]) -> dict:
    """Wall min and median, and the process's CPU time (all threads) of the call with the least."""
    return {"min_ms": 1e3 * min(times_s), "median_ms": 1e3 * statistics.median(times_s),
            "cpu_min_ms": 1e3 * min(cpu_s)}


def _timed_calls(call, repeats: int) -> dict:
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        call()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return _stats(times, cpu)


def time_jitted(fn, *args, repeats: int) -> dict:
    """Compile `jit(fn)` alone, one burn-in call, then `repeats` timed calls."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    return {"compile_s": compile_s, **_timed_calls(lambda: jax.block_until_ready(compiled(*args)), repeats)}


def time_host(fn, repeats: int) -> dict:
    fn()
    return _timed_calls(fn, repeats)


def _noop_callback(physics, phys, ctrl):
    """A pure_callback shaped like the physics step's, whose host side only returns stored arrays."""
    shapes = phys_lib._c_result_shapes(physics.mj_model)
    result_shape = {k: jax.ShapeDtypeStruct(s, dt) for k, (s, dt) in shapes.items()}
    cache = {}

    def host(time_, qpos, qvel, ctrl_):
        batch = np.shape(qpos)[:-1]
        if batch not in cache:
            cache[batch] = {k: np.zeros(batch + s, dt) for k, (s, dt) in shapes.items()}
        return cache[batch]

    out = jax.pure_callback(host, result_shape, phys.time, phys.qpos, phys.qvel, ctrl, vmap_method="broadcast_all")
    return out["qpos"]


def stage_functions(env: LiberoEnv, cfg) -> dict:
    """{stage: fn(params, states, ctrl, action, window) -> array}, each vmapped over the worlds."""
    physics, stats, lang = env.physics, ours_loop.neutral_stats(), jnp.zeros(cfg.lang_dim)

    def derived(p, c):  # the whole state comes back, so that no derived quantity is left out
        return phys_lib._forward(physics, p.time, p.qpos, p.qvel, c)

    def observation(s):
        return env.proprio_parts(s.pipeline_state)["proprio"], env.goal_holds(s.pipeline_state, 0)

    def policy(params, s, w):  # the agent's step (arvla_jax/agents.py): encode the new frame, act on the window
        new = policy_lib.encode_images(params, cfg, libero_frame(s.obs)[0][None, None])[0, 0]  # [C*Dv]
        features = jnp.concatenate([w[0][1:], new[None]], 0)
        return policy_chunk(params, cfg, stats, EncodedFrames(features), w[1], lang)

    per_world = {
        "physics": lambda params, s, c, a, w: phys_lib.step(physics, s.pipeline_state, c),
        "derived": lambda params, s, c, a, w: derived(s.pipeline_state, c),
        "callback_noop": lambda params, s, c, a, w: _noop_callback(physics, s.pipeline_state, c),
        "controller": lambda params, s, c, a, w: action_to_ctrl(env.controller, env.arm, s.pipeline_state, a),
        "observation": lambda params, s, c, a, w: observation(s),
        "render": lambda params, s, c, a, w: env.camera_images(
            s.pipeline_state, s.info["render_params"], s.info.get("render_static")),
        "policy": lambda params, s, c, a, w: policy(params, s, w),
    }
    names = stage_names(physics.backend)
    return {name: jax.vmap(fn, in_axes=(None, 0, 0, 0, 0)) for name, fn in per_world.items() if name in names}


def host_functions(env: LiberoEnv, states, ctrl) -> dict:
    """{stage: fn()} calling the C backend's host side on NumPy copies of the states."""
    p = states.pipeline_state
    time_, qpos, qvel = (np.asarray(x, np.float64) for x in (p.time, p.qpos, p.qvel))
    ctrl = np.asarray(ctrl, np.float64)
    stepper, n_sub = env.physics._c, env.physics.n_substeps
    return {"host_substeps": lambda: stepper._advance(time_, qpos, qvel, ctrl),
            "host_derived": lambda: stepper(time_, qpos, qvel, ctrl, 0),
            "host_step": lambda: stepper(time_, qpos, qvel, ctrl, n_sub)}


def profile_one(task: str, image_size: int, n_worlds: int, repeats: int, loop_steps: int,
                backend: str = "c", policy: str = "tiny") -> dict:
    env = LiberoEnv(EnvConfig(task=task, backend=backend, render=True, image_size=image_size))
    cfg = policy_config(policy, image_size)
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    states = ours_loop.reset_states(env, n_worlds)
    action = jnp.tile(jnp.asarray([0.3, 0.0, -0.2, 0.0, 0.0, 0.1, -1.0], jnp.float32), (n_worlds, 1))
    ctrl = jax.jit(jax.vmap(lambda s, a: action_to_ctrl(env.controller, env.arm, s.pipeline_state, a)))(states, action)
    frames = jnp.stack([states.obs["agentview_rgb"], states.obs["eye_in_hand_rgb"]], 1)  # [B, 2, S, S, 3]
    features = policy_lib.encode_images(params, cfg, frames[:, None])  # [B, 1, 2 Dv]
    window = (jnp.repeat(features, cfg.n_frames, 1),
              jnp.repeat(states.obs["proprio"][:, None], cfg.n_frames, 1))  # [B, K, 2 Dv], [B, K, 8]
    row = {"image_size": image_size, "n_worlds": n_worlds, "substeps": env.physics.n_substeps,
           "n_threads": env.physics._c.n_threads if backend == "c" else None, "stages": {}}
    for name, fn in stage_functions(env, cfg).items():
        row["stages"][name] = time_jitted(fn, params, states, ctrl, action, window, repeats=repeats)
        print(f"  {name}: {row['stages'][name]['min_ms']:.3f} ms (compiled in {row['stages'][name]['compile_s']:.1f} s)",
              flush=True)
    if backend == "c":
        for name, fn in host_functions(env, states, ctrl).items():
            row["stages"][name] = time_host(fn, repeats)
    loop = time_jitted(ours_loop.loop_program(env, cfg, loop_steps), params, states, repeats=max(2, repeats // 10))
    row["loop"] = {"compile_s": loop["compile_s"], "steps": loop_steps,
                   "min_ms_per_step": loop["min_ms"] / loop_steps, "median_ms_per_step": loop["median_ms"] / loop_steps,
                   "cpu_min_ms_per_step": loop["cpu_min_ms"] / loop_steps,
                   "env_steps_per_s": n_worlds * loop_steps / (loop["min_ms"] / 1e3)}
    s = row["stages"]
    row["transfer_min_ms"] = s["physics"]["min_ms"] - s["host_step"]["min_ms"] if backend == "c" else None
    loop_stages = ("physics", "controller", "observation", "render", "policy")
    row["sum_of_stages_min_ms"] = sum(s[k]["min_ms"] for k in loop_stages)
    row["sum_of_stages_cpu_min_ms"] = sum(s[k]["cpu_min_ms"] for k in loop_stages)
    return row


def print_row(row: dict) -> None:
    s, loop = row["stages"], row["loop"]
    print(f"\n{row['image_size']}x{row['image_size']}, {row['n_worlds']} worlds: loop {loop['min_ms_per_step']:.2f} ms "
          f"per control step ({loop['env_steps_per_s']:.0f} env steps/s), sum of stages "
          f"{row['sum_of_stages_min_ms']:.2f} ms; CPU time per step {loop['cpu_min_ms_per_step']:.2f} ms, of the "
          f"stages {row['sum_of_stages_cpu_min_ms']:.2f} ms")
    for name in (n for n in STAGES + HOST_STAGES if n in s):
        share = 100 * s[name]["min_ms"] / loop["min_ms_per_step"]
        print(f"  {name:14s} {s[name]['min_ms']:8.3f} ms (median {s[name]['median_ms']:8.3f}, CPU "
              f"{s[name]['cpu_min_ms']:8.3f})  {share:5.1f} % of the loop")
    if row["transfer_min_ms"] is not None:
        print(f"  transfer       {row['transfer_min_ms']:8.3f} ms (physics - host_step)", flush=True)


def main(argv=None) -> dict:
    args = parse_args(argv)
    result = {"bench": "profile_loop", "task": args.task, "policy": f"{args.policy} ARVLAT", "backend": args.backend,
              "machine": ours_loop.machine_info(), "versions": ours_loop.versions(),
              "load_average_before": list(os.getloadavg()), "rows": [], "complete": False}
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for size in args.sizes:
        for n_worlds in args.worlds:
            result["rows"].append(profile_one(args.task, size, n_worlds, args.repeats, args.loop_steps,
                                              args.backend, args.policy))
            print_row(result["rows"][-1])
            # written after every row, so a run stopped early keeps what it measured
            result["complete"] = len(result["rows"]) == len(args.sizes) * len(args.worlds)
            result["load_average_after"] = list(os.getloadavg())
            out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    try:
        main()
    except ArgError as err:
        sys.exit(f"error: {err}")
