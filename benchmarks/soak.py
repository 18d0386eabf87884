"""Soak: random actions in every scene through the one rollout; the physics must stay finite and healthy.

Every compiled scene model runs here: the nine LIBERO scene models (`envs.libero.scenes.SCENES`;
a world draws one of the scene's tasks and one of its 50 stored initial states, so the 40 tasks'
initial states are all covered) and the SO-101 scene. Per scene ONE program is compiled
(`.lower().compile()`, timed on its own): `envs.rollout.rollout` vmapped over `--worlds` worlds
for `--steps-per-call` control steps, each world reset to a random initial state first. The host
calls it (a Python loop over calls, each an episode per world) until `--world-steps-per-scene`
world-steps (control steps summed over worlds; the reset's settle steps are not counted) are
done or `--time-budget-s` is spent.

Actions are drawn inside the scan from each step's key: uniform in the env's action space, and
with probability `--bad-action-rate` per step one entry replaced by a bad value. In the first
`--nonfinite-fraction` of the worlds the bad value is NaN, +inf or -inf; in the others it is
+-1e30 (finite: the env must clip it). So the rollout's health path is exercised: a world given a
non-finite action is held still and marked unhealthy (expected), while a world given only finite
actions must stay healthy (`unhealthy_finite_only`, target 0). Every step's state after the step
is checked for NaN/inf in qpos, qvel and ctrl, and the final state again on the host
(`nonfinite_physics_states`, target 0, whatever the actions).

One JSON line per (scene, backend) in `--out`, rewritten atomically after each scene, so an
interruption loses only the scene that was running. `"complete": false` when the time budget
stopped a scene before its world-step target.

    python benchmarks/soak.py --backends c --worlds 64 --time-budget-s 90 --out benchmarks/results/soak_cpu.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import zlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from tqdm import tqdm

from envs.env import ActionSpec
from envs.errors import ArvlaError, lookup
from envs.fileio import atomic_write
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.suites import SUITES, suite_tasks
from envs.rollout import Agent, rollout, unit_clip
from envs.so101.env import So101Env, So101EnvConfig

HUGE = 1e30  # the finite bad value
BACKENDS = ("c", "mjx")
SO101_SCENE = "so101"
# scene name -> its suite ("so101": the one SO-101 scene)
SCENE_SUITES = {**{sc.name: suite.name for suite in SUITES.values() for sc in suite.scenes}, SO101_SCENE: "so101"}


def scene_env(scene: str, backend: str, so101_task: str):
    """(env without cameras, sanitize) of one scene: a LIBERO scene with all its tasks, or the SO-101
    scene with `so101_task` in joint mode (its action space is the servos' ctrlranges)."""
    suite = lookup(SCENE_SUITES, scene, "scene")
    if scene == SO101_SCENE:
        cfg = So101EnvConfig(task=so101_task, backend=backend, action_mode="joint", render=False)
        return So101Env(cfg), jnp.nan_to_num
    tasks = tuple(t.name for t in suite_tasks(suite, scene))
    return LiberoEnv(EnvConfig(tasks=tasks, backend=backend, render=False)), unit_clip


def random_agent(spec: ActionSpec, bad_rate: float, nonfinite: jax.Array) -> Agent:
    """Uniform actions in `spec` (an unbounded side: [-1, 1]); per step, with probability
    `bad_rate`, one random entry becomes NaN/+inf/-inf (`nonfinite`, bool []) or +-HUGE.
    aux["bad"]: bool [], this step's action carries a bad entry."""
    low = np.asarray(spec.low, np.float32)
    high = np.asarray(spec.high, np.float32)
    low, high = np.where(np.isfinite(low), low, -1.0), np.where(np.isfinite(high), high, 1.0)

    def act(carry, state, key):
        k_uniform, k_bad, k_entry, k_kind = jax.random.split(key, 4)
        action = jax.random.uniform(k_uniform, (spec.size,), jnp.float32, low, high)  # [A]
        bad = jax.random.uniform(k_bad) < bad_rate
        kind = jax.random.randint(k_kind, (), 0, 3)
        value = jnp.where(nonfinite, jnp.array([jnp.nan, jnp.inf, -jnp.inf])[kind],
                          jnp.where(kind == 0, -HUGE, HUGE))
        entry = jax.random.randint(k_entry, (), 0, spec.size)
        action = jnp.where(bad & (jnp.arange(spec.size) == entry), value, action)
        return action, carry, {"bad": bad}

    return Agent(lambda state: (), act)


def _finite(phys) -> jax.Array:
    return jnp.all(jnp.isfinite(phys.qpos)) & jnp.all(jnp.isfinite(phys.qvel)) & jnp.all(jnp.isfinite(phys.ctrl))


def _record(state, action, aux, next_state) -> dict:
    return {"bad": aux["bad"], "finite": _finite(next_state.pipeline_state)}


def make_soak_fn(env, sanitize, n_worlds: int, n_steps: int, bad_rate: float, n_nonfinite: int):
    """`soak(key) -> dict of [B, ...]` (jit it at the call site): every world reset to a random
    task and initial state of `env`, then `n_steps` random-action steps; worlds 0..n_nonfinite-1
    get non-finite bad entries, the others huge finite ones."""
    n_tasks = getattr(env, "n_tasks", 1)
    n_init = int(env.init_qpos.shape[0])

    def world(b, key):
        k_task, k_init, k_run = jax.random.split(key, 3)
        init_index = jax.random.randint(k_init, (), 0, n_init)
        if n_tasks > 1:
            state = env.reset_to(init_index, task_index=jax.random.randint(k_task, (), 0, n_tasks))
        else:
            state = env.reset_to(init_index)
        agent = random_agent(env.action_spec, bad_rate, b < n_nonfinite)
        traj = rollout(env, agent, state, n_steps, key=k_run, sanitize=sanitize, record=_record)
        final = traj.final.pipeline_state
        return {"nan_action": traj.nan_action, "healthy": traj.healthy, "unhealthy_step": traj.unhealthy_step,
                "bad_actions": jnp.sum(traj.steps["bad"]), "nonfinite_states": jnp.sum(~traj.steps["finite"]),
                "qpos": final.qpos, "qvel": final.qvel, "ctrl": final.ctrl}

    def soak(key):
        return jax.vmap(world)(jnp.arange(n_worlds), jax.random.split(key, n_worlds))

    return soak


def device_name(backend: str) -> str:
    d = jax.devices()[0]
    host = f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    if backend == "c":  # MuJoCo C steps on the host whatever JAX's device
        return host if d.platform == "cpu" else f"{host}, jax on {d.platform} {d.device_kind}"
    return host if d.platform == "cpu" else f"{d.platform} {d.device_kind}"


class _Tally:
    """Host-side sums over the calls of one scene."""

    def __init__(self, n_nonfinite: int):
        self.n_nonfinite = n_nonfinite
        self.counts = dict.fromkeys(("episodes", "episodes_nonfinite_action", "unhealthy_nonfinite_action",
                                     "unhealthy_finite_only", "bad_actions_nonfinite", "bad_actions_huge",
                                     "nonfinite_physics_states", "nonfinite_final_states"), 0)
        self.examples: list[dict] = []  # first unhealthy finite-only worlds: (call, world, step)

    def add(self, call: int, out: dict) -> None:
        c = self.counts
        nan, healthy = np.asarray(out["nan_action"]), np.asarray(out["healthy"])
        bad = np.asarray(out["bad_actions"], np.int64)
        final_ok = np.all(np.isfinite(out["qpos"]), 1) & np.all(np.isfinite(out["qvel"]), 1) & np.all(
            np.isfinite(out["ctrl"]), 1)
        c["episodes"] += int(nan.size)
        c["episodes_nonfinite_action"] += int(nan.sum())
        c["unhealthy_nonfinite_action"] += int((~healthy & nan).sum())
        c["unhealthy_finite_only"] += int((~healthy & ~nan).sum())
        c["bad_actions_nonfinite"] += int(bad[:self.n_nonfinite].sum())
        c["bad_actions_huge"] += int(bad[self.n_nonfinite:].sum())
        c["nonfinite_physics_states"] += int(np.asarray(out["nonfinite_states"], np.int64).sum())
        c["nonfinite_final_states"] += int((~final_ok).sum())
        for b in np.flatnonzero(~healthy & ~nan)[: max(0, 5 - len(self.examples))]:
            self.examples.append({"call": call, "world": int(b), "step": int(out["unhealthy_step"][b])})


def soak_scene(scene: str, backend: str, args) -> dict:
    """Runs one scene (module docstring) and returns its JSON row."""
    env, sanitize = scene_env(scene, backend, args.so101_task)
    n_nonfinite = int(round(args.nonfinite_fraction * args.worlds))
    soak = jax.jit(make_soak_fn(env, sanitize, args.worlds, args.steps_per_call, args.bad_action_rate, n_nonfinite))
    root = jax.random.fold_in(jax.random.PRNGKey(args.seed), zlib.crc32(scene.encode()))
    t0 = time.perf_counter()
    compiled = soak.lower(root).compile()
    compile_s = time.perf_counter() - t0
    per_call = args.worlds * args.steps_per_call
    n_calls = math.ceil(args.world_steps_per_scene / per_call)
    tally = _Tally(n_nonfinite)
    bar = tqdm(total=n_calls * per_call, desc=f"soak {scene} ({backend})", unit="world-step", unit_scale=True,
               disable=not args.progress, mininterval=2.0)
    calls, last_s, t_start = 0, 0.0, time.perf_counter()
    while calls < n_calls:  # host loop over calls; each call is one episode per world
        spent = time.perf_counter() - t_start
        if calls and args.time_budget_s is not None and spent + last_s > args.time_budget_s:
            break  # the next call, as long as the last one, would end past the budget
        t_call = time.perf_counter()
        out = jax.device_get(jax.block_until_ready(compiled(jax.random.fold_in(root, calls))))
        last_s = time.perf_counter() - t_call
        tally.add(calls, out)
        calls += 1
        bar.update(per_call)
    wall_s = time.perf_counter() - t_start
    bar.close()
    world_steps = calls * per_call
    tasks = [t.name for t in env.tasks] if hasattr(env, "tasks") else [env.task.name]
    return {"bench": "soak", "scene": scene, "tasks": tasks, "backend": backend, "device": device_name(backend),
            "jax": jax.__version__, "mujoco": mujoco.__version__,
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "n_worlds": args.worlds, "steps_per_call": args.steps_per_call, "substeps": env.physics.n_substeps,
            "calls": calls, "world_steps": world_steps, "target_world_steps": args.world_steps_per_scene,
            "complete": world_steps >= args.world_steps_per_scene, "time_budget_s": args.time_budget_s,
            "compile_s": compile_s, "wall_s": wall_s, "world_steps_per_s": world_steps / wall_s,
            "physics_steps_per_s": world_steps * env.physics.n_substeps / wall_s,
            "bad_action_rate": args.bad_action_rate, "nonfinite_worlds_per_call": n_nonfinite, **tally.counts,
            "unhealthy_finite_only_examples": tally.examples}


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value
    return parse


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _names(valid):
    def parse(text: str) -> tuple[str, ...]:
        names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
        unknown = [n for n in names if n not in valid]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"unknown {', '.join(map(repr, unknown)) or 'empty list'}; valid: "
                                             f"{', '.join(valid)}")
        return names
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=_names(tuple(SCENE_SUITES)), default=tuple(SCENE_SUITES),
                   help="comma list of scenes (default: all seven)")
    p.add_argument("--backends", type=_names(BACKENDS), default=("c",), help="comma list of c, mjx (default: c)")
    p.add_argument("--world-steps-per-scene", type=_positive(int), default=10_000_000,
                   help="target control steps summed over worlds, per scene and backend (default 10^7)")
    p.add_argument("--worlds", type=_positive(int), default=64, help="worlds per call (vmapped)")
    p.add_argument("--steps-per-call", type=_positive(int), default=200, help="control steps per call (one episode)")
    p.add_argument("--time-budget-s", type=_positive(float), default=None,
                   help="per scene: start no call expected (from the last call's time) to end past this many "
                        "seconds (compile not counted)")
    p.add_argument("--bad-action-rate", type=_fraction, default=0.002,
                   help="probability per step that one action entry is NaN/inf (or +-1e30, see --nonfinite-fraction)")
    p.add_argument("--nonfinite-fraction", type=_fraction, default=0.5,
                   help="fraction of worlds whose bad entries are NaN/inf; the others get +-1e30")
    p.add_argument("--so101-task", default="pick_place_cup",
                   help="the SO-101 scene's task (which objects, which initial states)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None,
                   help="JSONL, one line per scene (default benchmarks/results/soak_<jax platform>.jsonl)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    return p


def write_rows(path: str, rows: list[dict]) -> None:
    """The rows as JSON lines at `path`, atomically."""
    with atomic_write(path) as tmp:
        with open(tmp, "w") as f:
            f.writelines(json.dumps(row) + "\n" for row in rows)


def main(argv: list[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    out = args.out or os.path.join("benchmarks", "results", f"soak_{jax.devices()[0].platform}.jsonl")
    rows = []
    for backend in args.backends:  # host loop: one compiled program per (scene, backend)
        for scene in args.scenes:
            try:
                row = soak_scene(scene, backend, args)
            except ArvlaError as err:
                sys.exit(f"soak: {err}")
            rows.append(row)
            write_rows(out, rows)
            print(json.dumps({k: v for k, v in row.items() if k != "tasks"}), flush=True)
    return rows


if __name__ == "__main__":
    main()
