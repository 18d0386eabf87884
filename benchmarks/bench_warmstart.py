"""What the physics step's cold solver start costs: MuJoCo C with and without the warm start.

`envs.physics.step` starts every control period from a zero constraint-solver warm start
(`qacc_warmstart`) on both backends. This script measures what carrying it would buy. It records
the expert's controls on a LIBERO task through the env (C backend), then replays them in plain
MuJoCo C twice from the same initial states: once zeroing `qacc_warmstart` at the start of every
control period (what the backends do), once stepping straight through (warm start carried).
It reports solver iterations per physics step, host time per physics step, and how far the two
trajectories drift apart. One JSON line to `--out`.

    python benchmarks/bench_warmstart.py --task libero_spatial/0 --worlds 8 --steps 150
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.experts import expert_agent, task_expert
from envs.rollout import rollout, unit_clip


def record_expert_controls(env: LiberoEnv, n_worlds: int, n_steps: int):
    """(qpos0 [B, nq], qvel0 [B, nv], ctrl [B, T, nu]): settled initial states and the expert's controls."""
    cfg, plans = task_expert(env)

    def world(init_index):
        s0 = env.reset_to(init_index)
        agent = expert_agent(cfg, jax.tree.map(lambda x: x[0], plans))
        traj = rollout(env, agent, s0, n_steps, sanitize=unit_clip,
                       record=lambda s, a, aux, s1: {"ctrl": s1.pipeline_state.ctrl})
        return s0.pipeline_state.qpos, s0.pipeline_state.qvel, traj.steps["ctrl"]

    out = jax.jit(jax.vmap(world))(jnp.arange(n_worlds) % env.init_qpos.shape[0])
    return [np.asarray(x, np.float64) for x in out]


def replay(m: mujoco.MjModel, qpos0, qvel0, ctrl, n_substeps: int, warm: bool):
    """Steps one world through `ctrl` [T, nu]; returns (qpos [T, nq], solver iterations, seconds)."""
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos0, qvel0
    mujoco.mj_forward(m, d)
    qpos, iters, t0 = [], 0, time.perf_counter()
    for ctrl_t in ctrl:
        d.ctrl[:] = ctrl_t
        if not warm:
            d.qacc_warmstart[:] = 0.0
        for _ in range(n_substeps):
            mujoco.mj_step(m, d)
            iters += int(d.solver_niter[: max(1, d.nisland)].sum())
        qpos.append(d.qpos.copy())
    return np.stack(qpos), iters, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="libero_spatial/0")
    parser.add_argument("--worlds", type=int, default=8)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--out", default="benchmarks/results_cpu.jsonl")
    args = parser.parse_args()
    env = LiberoEnv(EnvConfig(task=args.task, backend="c", render=False))
    qpos0, qvel0, ctrl = record_expert_controls(env, args.worlds, args.steps)
    m, n_sub = env.mj_model, env.physics.n_substeps
    rows = {}
    n_phys = args.worlds * args.steps * n_sub
    for repeat in range(3):  # interleaved, best of three: the host is shared
        for warm in (False, True):
            runs = [replay(m, qpos0[i], qvel0[i], ctrl[i], n_sub, warm) for i in range(args.worlds)]
            us = 1e6 * sum(r[2] for r in runs) / n_phys
            rows[warm] = {"qpos": np.stack([r[0] for r in runs]), "iters": sum(r[1] for r in runs) / n_phys,
                          "us": min(us, rows.get(warm, {}).get("us", us))}
    drift = np.abs(rows[True]["qpos"] - rows[False]["qpos"])
    arm = list(env.scene.arm_qpos_adr)
    row = {"bench": "warmstart", "device": f"cpu ({os.cpu_count()} cores, {platform.machine()})",
           "mujoco": mujoco.__version__, "task": args.task, "n_worlds": args.worlds, "n_steps": args.steps,
           "substeps": n_sub, "solver": int(m.opt.solver), "iterations": int(m.opt.iterations),
           "cold_solver_iters_per_step": rows[False]["iters"], "warm_solver_iters_per_step": rows[True]["iters"],
           "cold_us_per_step": rows[False]["us"], "warm_us_per_step": rows[True]["us"],
           "max_arm_drift_rad": float(drift[..., arm].max()), "max_qpos_drift": float(drift.max())}
    print(json.dumps(row))
    with open(args.out, "a") as f:
        f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
