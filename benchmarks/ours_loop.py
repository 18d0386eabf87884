"""This project's closed loop on a LIBERO task, timed the way benchmarks/libero_side_by_side.py
reports it: control steps per second of wall time and per CPU-second.

One program per (worlds, render) pair: a tiny ARVLAT (freshly initialised: every world runs the
whole fixed-length scan whatever the weights) acting through `arvla_jax.agents.policy_agent`,
one `envs.rollout.rollout` of `n_steps` control steps, vmapped over the worlds, MuJoCo C physics.
The worlds start from the task's stored initial states after `reset_to` (not timed).
"""

from __future__ import annotations

import os
import pathlib
import platform
import subprocess
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax.agents import policy_agent
from arvla_jax.presets import policy_config
from envs.libero.env import EnvConfig, LiberoEnv
from envs.rollout import rollout


def neutral_stats() -> norm_lib.ActionStats:
    """Action statistics that leave the policy's [-1, 1] outputs as they are."""
    return norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                passthrough=np.zeros(7, bool))


def reset_states(env: LiberoEnv, n_worlds: int):
    """`n_worlds` worlds reset to the task's stored initial states 0, 1, ... (wrapping around)."""
    idx = jnp.arange(n_worlds) % env.init_qpos.shape[0]
    return jax.block_until_ready(jax.jit(jax.vmap(env.reset_to))(idx))


def loop_program(env: LiberoEnv, policy_cfg, n_steps: int):
    """`run(params, states [B]) -> (qpos [B, nq], success [B])` after `n_steps` policy steps."""
    stats = neutral_stats()
    lang = jnp.zeros(policy_cfg.lang_dim)

    def run(params, states):
        agent = policy_agent(params, policy_cfg, stats, lang)

        def world(state):
            traj = rollout(env, agent, state, n_steps)
            return traj.final.pipeline_state.qpos, traj.success

        return jax.vmap(world)(states)

    return run


def time_program(fn, *args, repeats: int) -> dict:
    """Compile (timed alone), one burn-in call, then the best of `repeats` calls (wall and CPU)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    best = (float("inf"), float("inf"))
    for _ in range(repeats):
        t0, cpu0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        best = min(best, (wall, cpu))
    return {"compile_s": compile_s, "wall_s": best[0], "cpu_s": best[1]}


def measure_one(task: str, n_steps: int, n_worlds: int, image_size: int, render: bool, repeats: int) -> dict:
    env = LiberoEnv(EnvConfig(task=task, backend="c", render=render, image_size=image_size))
    cfg = policy_config("tiny", image_size)
    if not render:  # a policy needs images: feed it black frames of the right size
        env = _BlackCameras(env, image_size)
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    states = reset_states(env, n_worlds)
    t = time_program(loop_program(env, cfg, n_steps), params, states, repeats=repeats)
    steps = n_worlds * n_steps
    row = {"side": "ours", "cameras": render, "n_worlds": n_worlds, "image_size": image_size, "steps": n_steps,
           "policy": "tiny ARVLAT", "policy_params": policy_lib.param_count(params), "backend": "c", **t,
           "env_steps_per_s": steps / t["wall_s"], "env_steps_per_cpu_s": steps / t["cpu_s"],
           "cores_busy": t["cpu_s"] / t["wall_s"]}
    print(f"ours, cameras {'on' if render else 'off'}, {n_worlds} worlds: {row['env_steps_per_s']:.1f} env steps/s, "
          f"{row['env_steps_per_cpu_s']:.1f} per CPU-second, compile {t['compile_s']:.1f} s", flush=True)
    return row


class _BlackCameras:
    """The env with render off, its observation given constant black camera images (so the same
    policy runs; what is left is physics, controller, predicates and the policy)."""

    def __init__(self, env: LiberoEnv, image_size: int):
        self._env, self._size = env, image_size

    def __getattr__(self, name):
        return getattr(self._env, name)

    def _with_images(self, state):
        black = jnp.zeros((self._size, self._size, 3), jnp.uint8)
        return state.replace(obs={**state.obs, "agentview_rgb": black, "eye_in_hand_rgb": black})

    def reset_to(self, *args, **kw):
        return self._with_images(self._env.reset_to(*args, **kw))

    def step(self, state, action):
        return self._with_images(self._env.step(state, action))


def machine_info() -> dict:
    """CPU model, core count, host."""
    model = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
                 platform.processor()) if os.path.exists("/proc/cpuinfo") else platform.processor()
    return {"cpu": model, "cores": os.cpu_count(), "machine": platform.machine(), "host": platform.node(),
            "python": platform.python_version()}


def versions() -> dict:
    """Library versions and the project's commit (`ARVLA_SOURCE_COMMIT` when the code runs from an
    exported snapshot of a commit, as benchmarks/snapshot_run.sh does; else git's HEAD here)."""
    commit = os.environ.get("ARVLA_SOURCE_COMMIT")
    if not commit:
        try:
            commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                    check=False, cwd=pathlib.Path(__file__).parent).stdout.strip() or None
        except OSError:
            commit = None
    return {"jax": jax.__version__, "mujoco": mujoco.__version__, "device": str(jax.devices()[0]),
            "commit": commit}


def measure(task: str, n_steps: int, worlds: tuple[int, ...], image_size: int, repeats: int) -> dict:
    """{rows: one per (render, worlds), versions}."""
    rows = [measure_one(task, n_steps, w, image_size, render, repeats) for render in (True, False) for w in worlds]
    return {"rows": rows, "versions": versions()}
