"""Demonstrations: the scripted expert rolled out in one batched, jitted sweep, saved as LIBERO HDF5.

`collect_demos` fills one file with the demos of one task; `arvla_jax.experiments.suite_collect`
collects whole suites into a directory, one file per task, with the same collect function.
`jit_collect` compiles that function for one device or with its worlds split over a mesh's
`data` axis (`arvla_jax.sharding.shard_worlds`: padded to a multiple of the device count, the
padding cut off before any world is booked), which writes the same demos as one device.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from arvla_jax import sharding
from arvla_jax.data import Episode, read_demos, remove_stale_writes, write_demos
from envs.errors import ArvlaError
from envs.libero.experts import expert_agent, task_expert
from envs.perturb import render_params_for
from envs.rollout import rollout, unit_clip, with_motion_noise


def _record_demo(state, action, aux, next_state) -> dict:
    """A demo step: the observation the expert acted on, its clean action (the label), whether
    the goal held after the step, and the simulator qpos (for re-rendering, e.g. keypoints)."""
    return {**state.obs, "actions": aux["label"], "success": next_state.info["success"], "sim_qpos": state.pipeline_state.qpos}


def make_collect_fn(env, max_steps: int, noise_std: float = 0.0):
    """`collect(init_indices [B], key, render_params=None, task_ids=None) -> trajectory dict of
    [B, T, ...]` (jit it at the call site). `key` is one PRNG key, split over the worlds, or one
    raw key per world [B, 2] (so a world's noise need not depend on its batch). `render_params`
    (batched `[B, ...]`, e.g. `envs.perturb.render_params_for`) renders each world with its own
    look; the expert never looks, so only the images change. `task_ids` [B] picks each world's
    task of a multi-task env (default: the first task).

    Every world runs the full `max_steps`; `first_success` [B] says where each demo ends, and
    `healthy` [B] (`envs.rollout.Trajectory.healthy`) whether its world stayed healthy: an
    unhealthy world is never kept as a demonstration, whatever its success flag.
    With `noise_std > 0` the executed motion (not the gripper) is perturbed by Gaussian noise
    while the recorded label stays the expert's clean action for the visited state (DART-style
    noise injection): the demonstrations then show how to recover from small deviations, which a
    behaviour-cloned policy needs once its own errors compound in closed loop.
    """
    expert_cfg, plans = task_expert(env)
    motion = jnp.array([1, 1, 1, 1, 1, 1, 0], jnp.float32)

    def one_world(init_index, key, render_params, task_id):
        state = env.reset_to(init_index, render_params, task_index=task_id)
        agent = with_motion_noise(expert_agent(expert_cfg, jax.tree.map(lambda x: x[task_id], plans)),
                                  noise_std, motion)
        traj = rollout(env, agent, state, max_steps, key=key, sanitize=unit_clip, record=_record_demo)
        return {**traj.steps, "first_success": traj.first_success, "healthy": traj.healthy}

    def collect(init_indices, key, render_params=None, task_ids=None):
        keys = key if jnp.ndim(key) == 2 else jax.random.split(key, init_indices.shape[0])
        if task_ids is None:
            task_ids = jnp.zeros(init_indices.shape[0], jnp.int32)
        if render_params is None:
            return jax.vmap(lambda i, k, t: one_world(i, k, None, t))(init_indices, keys, task_ids)
        return jax.vmap(one_world)(init_indices, keys, render_params, task_ids)

    return collect


def jit_collect(collect, mesh=None):
    """`collect` (as `make_collect_fn` returns) under `jax.jit`; with `mesh`, its worlds split over
    the mesh's `data` axis and the trajectory returned replicated (every process reads all of it).
    Under a mesh every argument is per world: call it with one raw key per world [B, 2] and
    `task_ids` [B], through `place_worlds`."""
    if mesh is None:
        return jax.jit(collect)
    return jax.jit(sharding.shard_worlds(collect, mesh, ()), out_shardings=sharding.replicated(mesh))


def place_worlds(mesh, args: tuple) -> tuple:
    """The arguments of a `jit_collect` function as the mesh's replicated global arrays (unchanged
    without a mesh)."""
    return args if mesh is None else sharding.put_replicated(mesh, args)


def trajectories_to_episodes(traj: dict, *, keep_failures: bool = False) -> list[Episode]:
    """Host-side: cut each healthy world's trajectory at its first success (LIBERO demos end
    there); unhealthy worlds are dropped (`unhealthy_worlds` counts them)."""
    traj = jax.device_get(traj)
    episodes = [_world_episode(traj, b, keep_failures) for b in range(traj["actions"].shape[0])]
    return [e for e in episodes if e is not None]


def unhealthy_worlds(traj: dict, n_worlds: int | None = None) -> int:
    """How many of the first `n_worlds` (default all) worlds of a trajectory went unhealthy."""
    return int(np.sum(~np.asarray(jax.device_get(traj["healthy"]), bool)[:n_worlds]))


def _world_episode(traj: dict, b: int, keep_failures: bool = False) -> Episode | None:
    """World `b` of a host-side trajectory as an Episode cut at its first success (None if its
    world went unhealthy, or if it never succeeded unless `keep_failures`)."""
    if not bool(traj["healthy"][b]):
        return None
    t_succ = int(traj["first_success"][b])
    if t_succ < 0 and not keep_failures:
        return None
    length = t_succ + 1 if t_succ >= 0 else traj["actions"].shape[1]
    rewards = np.zeros(length, np.float32)
    dones = np.zeros(length, np.uint8)
    if t_succ >= 0:
        rewards[-1], dones[-1] = 1.0, 1
    return Episode(
        actions=np.asarray(traj["actions"][b, :length], np.float32),
        agentview_rgb=np.asarray(traj["agentview_rgb"][b, :length], np.uint8),
        eye_in_hand_rgb=np.asarray(traj["eye_in_hand_rgb"][b, :length], np.uint8),
        ee_pos=np.asarray(traj["ee_pos"][b, :length], np.float32),
        ee_ori=np.asarray(traj["ee_ori"][b, :length], np.float32),
        gripper_states=np.asarray(traj["gripper_states"][b, :length], np.float32),
        joint_states=np.asarray(traj["joint_states"][b, :length], np.float32),
        rewards=rewards, dones=dones, success=t_succ >= 0, sim_qpos=None if "sim_qpos" not in traj else
        np.asarray(traj["sim_qpos"][b, :length], np.float32))


def _collect_batch(env, collect, mesh, batch_key, attempts: int, batch_size: int, seed: int, perturbation: str,
                   perturbation_seed: int) -> dict:
    """The host-side trajectory of `collect_demos`'s batch that starts at attempt `attempts`: initial
    states (seed + attempt) mod 50, one key per world split from `batch_key`."""
    idx = (seed + attempts + np.arange(batch_size)) % int(env.init_qpos.shape[0])
    render_params = None
    if perturbation != "none":
        draws = render_params_for(env, perturbation, attempts + batch_size, perturbation_seed)
        render_params = jax.tree.map(lambda x: x[attempts:], draws)
    args = (jnp.asarray(idx, jnp.int32), jax.random.split(batch_key, batch_size), render_params,
            jnp.zeros(batch_size, jnp.int32))
    return jax.device_get(collect(*place_worlds(mesh, args)))


def partial_path(out_path: str | os.PathLike) -> Path:
    """Where `collect_demos` keeps the demos of an unfinished call (not `*.hdf5`: no demo set
    picks it up)."""
    return Path(f"{out_path}.partial")


def _resume_partial(path: Path, settings: dict) -> tuple[list[Episode], int, int, int]:
    """(demos, attempts, expert successes, unhealthy worlds) an interrupted `collect_demos` left in
    `path`, or ([], 0, 0, 0) when there is none or it was collected with other `settings` (then it
    starts over)."""
    if not path.exists():
        return [], 0, 0, 0
    try:
        saved = read_demos(path)
    except ArvlaError as err:
        print(f"{path} is not readable ({err}); collecting from the start", flush=True)
        return [], 0, 0, 0
    other = {k: saved.env_args.get(k) for k in settings if saved.env_args.get(k) != settings[k]}
    if other:
        print(f"{path} was collected with {other}, not {({k: settings[k] for k in other})}; collecting from the "
              f"start", flush=True)
        return [], 0, 0, 0
    print(f"resuming from {path}: {len(saved.episodes)} demos in {saved.env_args['attempts']} attempts", flush=True)
    return (saved.episodes, int(saved.env_args["attempts"]), int(saved.env_args["successes"]),
            int(saved.env_args.get("unhealthy", 0)))


def collect_demos(env, out_path: str, n_demos: int, *, max_steps: int | None = None, batch_size: int = 50,
                  seed: int = 0, noise_std: float = 0.05, progress: bool = True, perturbation: str = "none",
                  perturbation_seed: int = 0, mesh=None) -> dict:
    """Collects `n_demos` successful expert demonstrations from the task's fixed initial states.

    `perturbation` (a render perturbation of `envs.perturb`) records the demos under shifted looks,
    one draw per attempted episode from `perturbation_seed` (adaptation data for a shifted domain).

    Worlds are launched in batches over initial-state indices (cycling the table of 50); failed
    expert episodes are dropped and counted, and so are unhealthy ones (`envs.rollout`'s world
    health), successful or not: attempts, never demos. Returns a summary (success rate, "unhealthy").
    `mesh`: each batch's worlds split over its devices (`jit_collect`), the same demos as one
    device; in a multi-process run process 0 alone writes.

    The file is written once, atomically, when every demo is in. Until then the demos of the
    batches run so far are kept beside it (`partial_path`, rewritten after each batch that adds
    some): an interrupted call is resumed by the next one with the same settings, which replays the
    same keys and initial states from the next batch on (the demos are those of an uninterrupted
    call), and temporary files of a killed write are removed.
    """
    if n_demos < 1:
        raise ArvlaError(f"n_demos must be >= 1, got {n_demos}")
    if not env.cfg.render:
        raise ArvlaError("demonstrations need camera images: build the env with render=True")
    max_steps = max_steps or env.task.max_steps
    env_args = {"task": env.task.name, "backend": env.cfg.backend, "image_size": env.cfg.image_size,
                "expert_noise_std": noise_std, "perturbation": perturbation,
                "perturbation_seed": perturbation_seed,
                "timestep": env.cfg.timestep, "control_hz": env.cfg.control_hz}
    partial = partial_path(out_path)
    for stale in remove_stale_writes(out_path) + remove_stale_writes(partial):
        print(f"removed {stale}, left by an interrupted write", flush=True)
    settings = {**env_args, "seed": seed, "batch_size": batch_size, "max_steps": max_steps}
    episodes, attempts, successes, unhealthy = _resume_partial(partial, settings)
    collect = jit_collect(make_collect_fn(env, max_steps, noise_std), mesh)
    key = jax.random.PRNGKey(seed)
    for _ in range(attempts // batch_size):  # the keys the interrupted call used
        key, _ = jax.random.split(key)
    t0 = time.perf_counter()
    bar = tqdm(total=n_demos, initial=min(len(episodes), n_demos), desc="collect", unit="demo",
               disable=not progress, mininterval=2.0)
    while len(episodes) < n_demos:
        if attempts >= 4 * n_demos + batch_size:
            raise ArvlaError(f"the expert succeeded in only {successes} of {attempts} episodes; "
                             f"cannot collect {n_demos} demonstrations")
        key, batch_key = jax.random.split(key)
        traj = _collect_batch(env, collect, mesh, batch_key, attempts, batch_size, seed, perturbation,
                              perturbation_seed)
        batch = trajectories_to_episodes(traj)
        attempts += batch_size
        successes += len(batch)
        unhealthy += unhealthy_worlds(traj)
        take = batch[: n_demos - len(episodes)]
        episodes.extend(take)
        bar.update(len(take))
        if take and len(episodes) < n_demos and sharding.is_writer():
            write_demos(partial, episodes, instruction=env.task.instruction, problem_name=env.task.name,
                        env_args={**settings, "attempts": attempts, "successes": successes,
                                  "unhealthy": unhealthy})
    bar.close()
    wall = time.perf_counter() - t0
    episodes = episodes[:n_demos]
    if sharding.is_writer():
        os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
        write_demos(out_path, episodes, instruction=env.task.instruction, env_args=env_args,
                    problem_name=env.task.name)
        partial.unlink(missing_ok=True)
    lengths = [len(e.actions) for e in episodes]
    if unhealthy:
        print(f"{unhealthy} of {attempts} expert episodes went unhealthy (non-finite action or broken physics), "
              "none kept as a demo", flush=True)
    return {"path": out_path, "n_demos": len(episodes), "expert_attempts": attempts,
            "expert_successes": successes, "expert_success_rate": successes / attempts, "unhealthy": unhealthy,
            "mean_length": float(np.mean(lengths)), "noise_std": noise_std, "wall_s": wall}
