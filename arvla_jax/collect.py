"""Demonstrations: the scripted expert rolled out in one batched, jitted sweep, saved as LIBERO HDF5."""

from __future__ import annotations

import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax.data import Episode, write_demos
from arvla_jax.errors import ArvlaError
from envs.experts import expert_init, expert_step, task_expert


def make_collect_fn(env, max_steps: int, noise_std: float = 0.0):
    """`collect(init_indices [B], key, render_params=None, task_ids=None) -> trajectory dict of
    [B, T, ...]` (jit it at the call site). `render_params` (batched `[B, ...]`, e.g.
    `envs.perturb.render_params_for`) renders each world with its own look; the expert never
    looks, so only the images change. `task_ids` [B] picks each world's task of a multi-task env
    (default: the first task).

    Every world runs the full `max_steps`; `first_success` [B] says where each demo ends.
    With `noise_std > 0` the executed motion (not the gripper) is perturbed by Gaussian noise
    while the recorded label stays the expert's clean action for the visited state (DART-style
    noise injection): the demonstrations then show how to recover from small deviations, which a
    behaviour-cloned policy needs once its own errors compound in closed loop.
    """
    expert_cfg, plans = task_expert(env)
    motion = jnp.array([1, 1, 1, 1, 1, 1, 0], jnp.float32)

    def one_world(init_index, key, render_params, task_id):
        state = env.reset_to(init_index, render_params, task_index=task_id)
        plan = jax.tree.map(lambda x: x[task_id], plans)

        def body(carry, step_key):
            state, est, first_success, t = carry
            action, est = expert_step(expert_cfg, plan, state.pipeline_state, est)
            record = {k: v for k, v in state.obs.items()}
            record["actions"] = action
            noise = noise_std * motion * jax.random.normal(step_key, (7,))
            state = env.step(state, jnp.clip(action + noise, -1.0, 1.0))
            success = state.info["success"]
            first_success = jnp.where((first_success < 0) & success, t, first_success)
            record["success"] = success
            return (state, est, first_success, t + 1), record

        carry0 = (state, expert_init(), jnp.int32(-1), jnp.int32(0))
        (state, _, first_success, _), traj = jax.lax.scan(body, carry0, jax.random.split(key, max_steps))
        traj["first_success"] = first_success
        return traj

    def collect(init_indices, key, render_params=None, task_ids=None):
        keys = jax.random.split(key, init_indices.shape[0])
        if task_ids is None:
            task_ids = jnp.zeros(init_indices.shape[0], jnp.int32)
        if render_params is None:
            return jax.vmap(lambda i, k, t: one_world(i, k, None, t))(init_indices, keys, task_ids)
        return jax.vmap(one_world)(init_indices, keys, render_params, task_ids)

    return collect


def trajectories_to_episodes(traj: dict, *, keep_failures: bool = False) -> list[Episode]:
    """Host-side: cut each world's trajectory at its first success (LIBERO demos end there)."""
    traj = jax.device_get(traj)
    episodes = []
    for b in range(traj["actions"].shape[0]):
        t_succ = int(traj["first_success"][b])
        if t_succ < 0 and not keep_failures:
            continue
        length = t_succ + 1 if t_succ >= 0 else traj["actions"].shape[1]
        rewards = np.zeros(length, np.float32)
        dones = np.zeros(length, np.uint8)
        if t_succ >= 0:
            rewards[-1], dones[-1] = 1.0, 1
        episodes.append(Episode(
            actions=np.asarray(traj["actions"][b, :length], np.float32),
            agentview_rgb=np.asarray(traj["agentview_rgb"][b, :length], np.uint8),
            eye_in_hand_rgb=np.asarray(traj["eye_in_hand_rgb"][b, :length], np.uint8),
            ee_pos=np.asarray(traj["ee_pos"][b, :length], np.float32),
            ee_ori=np.asarray(traj["ee_ori"][b, :length], np.float32),
            gripper_states=np.asarray(traj["gripper_states"][b, :length], np.float32),
            joint_states=np.asarray(traj["joint_states"][b, :length], np.float32),
            rewards=rewards, dones=dones, success=t_succ >= 0))
    return episodes


def collect_demos(env, out_path: str, n_demos: int, *, max_steps: int | None = None, batch_size: int = 50,
                  seed: int = 0, noise_std: float = 0.05, progress: bool = True, perturbation: str = "none",
                  perturbation_seed: int = 0) -> dict:
    """Collects `n_demos` successful expert demonstrations from the task's fixed initial states.

    `perturbation` (a render perturbation of `envs.perturb`) records the demos under shifted looks,
    one draw per attempted episode from `perturbation_seed` (adaptation data for a shifted domain).

    Worlds are launched in batches over initial-state indices (cycling the table of 50); failed
    expert episodes are dropped and counted. Returns a summary (expert success rate etc.).
    """
    from tqdm import tqdm

    if n_demos < 1:
        raise ArvlaError(f"n_demos must be >= 1, got {n_demos}")
    if not env.cfg.render:
        raise ArvlaError("demonstrations need camera images: build the env with render=True")
    max_steps = max_steps or env.task.max_steps
    collect = jax.jit(make_collect_fn(env, max_steps, noise_std))
    key = jax.random.PRNGKey(seed)
    n_init = int(env.init_qpos.shape[0])
    episodes: list[Episode] = []
    attempts = successes = 0
    t0 = time.perf_counter()
    next_index = seed % n_init
    bar = tqdm(total=n_demos, desc="collect", unit="demo", disable=not progress, mininterval=2.0)
    while len(episodes) < n_demos:
        if attempts >= 4 * n_demos + batch_size:
            raise ArvlaError(f"the expert succeeded in only {successes} of {attempts} episodes; "
                             f"cannot collect {n_demos} demonstrations")
        idx = (next_index + np.arange(batch_size)) % n_init
        next_index = int(idx[-1] + 1) % n_init
        key, batch_key = jax.random.split(key)
        render_params = None
        if perturbation != "none":
            from envs.perturb import render_params_for

            draws = render_params_for(env, perturbation, attempts + batch_size, perturbation_seed)
            render_params = jax.tree.map(lambda x: x[attempts:], draws)
        traj = collect(jnp.asarray(idx, jnp.int32), batch_key, render_params)
        batch = trajectories_to_episodes(traj)
        attempts += batch_size
        successes += len(batch)
        take = batch[: n_demos - len(episodes)]
        episodes.extend(take)
        bar.update(len(take))
    bar.close()
    wall = time.perf_counter() - t0
    env_args = {"task": env.task.name, "backend": env.cfg.backend, "image_size": env.cfg.image_size,
                "expert_noise_std": noise_std, "perturbation": perturbation,
                "perturbation_seed": perturbation_seed,
                "timestep": env.cfg.timestep, "control_hz": env.cfg.control_hz}
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    write_demos(out_path, episodes, instruction=env.task.instruction, env_args=env_args,
                problem_name=env.task.name)
    lengths = [len(e.actions) for e in episodes]
    return {"path": out_path, "n_demos": len(episodes), "expert_attempts": attempts,
            "expert_successes": successes, "expert_success_rate": successes / attempts,
            "mean_length": float(np.mean(lengths)), "noise_std": noise_std, "wall_s": wall}
