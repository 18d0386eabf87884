"""SO-101 HeteroMotion demonstrations: the scripted expert in one batched, jitted sweep, saved as LIBERO HDF5.

One file per task (`<out>/<task>.hdf5`, `arvla_jax.data` layout). What each Episode field holds
for the SO-101, which has no wrist-mounted "eye in hand" view in the paper's setup:

  actions          float32 [T, 6]  the expert's absolute joint targets (rad), motor order
                                   (LeRobot's `action`, in radians)
  joint_states     float32 [T, 6]  the env's `joint_states` (rad; LeRobot's `observation.state`),
                                   named by env_args["joint_names"] (LeRobot's "<motor>.pos",
                                   envs.so101.env.STATE_NAMES)
  agentview_rgb    uint8 [T, H, W, 3]  the TOP camera (`top_rgb`; LeRobot's `observation.images.top`)
  eye_in_hand_rgb  uint8 [T, H, W, 3]  the SIDE camera (`side_rgb`; LeRobot's `observation.images.side`)
  ee_pos           float32 [T, 3]  TCP site ("gripperframe") position, world frame (m)
  ee_ori           float32 [T, 4]  TCP orientation, quaternion (x, y, z, w)
  gripper_states   float32 [T, 2]  (gripper joint position, gripper servo target), rad

With `render=False` the cameras are not rendered and both image slots hold blank 1 x 1 frames
(env_args["rendered"] is False): enough for joint-variance analysis, useless for training.

Episodes start from the task's fixed initial states (envs.so101.tasks.init_states), one
world per state, and are cut at the first step whose successor state satisfies the task's goal.
A first pass runs the expert clean; when it fails on some states and more demos are wanted,
further passes over the table execute the expert's actions with Gaussian joint noise
(`noise_std_rad`, the recorded label stays the expert's clean target for the visited state), so
repeated initial states give distinct demonstrations.
"""

from __future__ import annotations

import os
import time

import h5py
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from arvla_jax.data import Episode, write_demos
from envs.env import camera_key
from envs.errors import ArvlaError
from envs.rollout import rollout, with_motion_noise
from envs.so101 import tasks as hm
from envs.so101.env import STATE_NAMES, So101Env, So101EnvConfig
from envs.so101.experts import ExpertConfig, expert_agent, plan_for

TASK_SETS = {"all": tuple(hm.HETERO_TASKS), "table2": hm.TABLE2_TASKS, "downstream": hm.DOWNSTREAM_TASKS}
CAMERA_SLOTS = (("top", "agentview_rgb"), ("side", "eye_in_hand_rgb"))  # SO-101 camera -> Episode slot


def resolve_tasks(spec: str) -> tuple[str, ...]:
    """'all' | 'table2' | 'downstream' | comma list of task names -> task names (validated)."""
    if spec in TASK_SETS:
        return TASK_SETS[spec]
    names = tuple(n.strip() for n in spec.split(",") if n.strip())
    if not names:
        raise ArvlaError(f"no tasks in {spec!r}; give {', '.join(TASK_SETS)} or a comma list of task names")
    for n in names:
        hm.get_task(n)
    return names


def make_env(task: str, *, render: bool = True, width: int = 128, height: int = 96, backend: str = "c"):
    """So101Env in "joint" mode with the top and side cameras; backend "c" (CPU) or "mjx" (GPU)."""
    return So101Env(So101EnvConfig(task=task, backend=backend, action_mode="joint", cameras=("top", "side"),
                                   image_width=width, image_height=height, render=render))


def make_collect_fn(env, n_steps: int):
    """`collect(init_indices [B], keys [B, 2], noise_std_rad []) -> dict of [B, T, ...]` (jit at the call site).

    Every world runs `n_steps` (`envs.rollout.rollout`, never frozen) with the expert's action plus
    `noise_std_rad` x N(0, 1) on the five arm joints (step keys `split(key, n_steps)`);
    `first_success` [B] (-1: never) says where each demo ends: record t is the observation and
    clean label before step t, so a demo is records 0..first_success. `healthy` [B]
    (`envs.rollout.Trajectory.healthy`): an unhealthy world is never a demo, successful or not.
    """
    plan = plan_for(env.task.name)
    cfg = ExpertConfig(control_hz=env.cfg.control_hz)
    motion = jnp.array([1, 1, 1, 1, 1, 0], jnp.float32)  # noise on the arm, never on the jaws
    cameras = [(camera_key(cam), slot) for cam, slot in CAMERA_SLOTS if cam in env.cameras]

    def record(state, action, aux, next_state):
        obs = state.obs
        out = {"actions": aux["label"], **{k: obs[k] for k in ("joint_states", "ee_pos", "ee_ori", "gripper_states")}}
        return out | {slot: obs[key] for key, slot in cameras}

    def one_world(init_index, key, noise_std_rad):
        agent = with_motion_noise(expert_agent(cfg, plan, env.scene), noise_std_rad, motion)
        traj = rollout(env, agent, env.reset_to(init_index), n_steps, key=key, record=record)
        return {**traj.steps, "first_success": traj.first_success, "healthy": traj.healthy}

    def collect(init_indices, keys, noise_std_rad):
        return jax.vmap(one_world, in_axes=(0, 0, None))(init_indices, keys, noise_std_rad)

    return collect


def trajectories_to_episodes(traj: dict, valid: int) -> list[Episode]:
    """Host side: the first `valid` worlds' successful trajectories, cut at their first success;
    worlds that went unhealthy are dropped (`unhealthy_worlds` counts them)."""
    traj = jax.device_get(traj)
    episodes = []
    for b in range(valid):
        t_succ = int(traj["first_success"][b])
        if t_succ < 0 or not bool(traj["healthy"][b]):
            continue
        n = t_succ + 1
        rewards, dones = np.zeros(n, np.float32), np.zeros(n, np.uint8)
        rewards[-1], dones[-1] = 1.0, 1
        images = {slot: (np.asarray(traj[slot][b, :n], np.uint8) if slot in traj
                         else np.zeros((n, 1, 1, 3), np.uint8)) for _, slot in CAMERA_SLOTS}
        episodes.append(Episode(
            actions=np.asarray(traj["actions"][b, :n], np.float32),
            agentview_rgb=images["agentview_rgb"], eye_in_hand_rgb=images["eye_in_hand_rgb"],
            ee_pos=np.asarray(traj["ee_pos"][b, :n], np.float32),
            ee_ori=np.asarray(traj["ee_ori"][b, :n], np.float32),
            gripper_states=np.asarray(traj["gripper_states"][b, :n], np.float32),
            joint_states=np.asarray(traj["joint_states"][b, :n], np.float32),
            rewards=rewards, dones=dones, success=True))
    return episodes


def unhealthy_worlds(traj: dict, valid: int) -> int:
    """How many of the first `valid` worlds went unhealthy."""
    return int(np.sum(~np.asarray(jax.device_get(traj["healthy"]), bool)[:valid]))


def demo_count(path: str) -> int:
    """Demos in an existing file (0 when missing or unreadable)."""
    if not os.path.exists(path):
        return 0
    try:
        with h5py.File(path, "r") as f:
            return sum(1 for k in f["data"].keys() if k.startswith("demo_"))
    except (OSError, KeyError):
        return 0


def collect_task(task: str, out_path: str, n_demos: int = 50, *, render: bool = True, width: int = 128,
                 height: int = 96, batch_size: int = 25, noise_std_rad: float = 0.02, max_passes: int = 4,
                 seed: int = 0, progress: bool = True) -> dict:
    """Collect `n_demos` successful expert demos of `task` into `out_path` (atomic). Returns a summary.

    Worlds run in batches of `batch_size` initial states (one compiled program, the last batch
    padded). Pass 0 over the initial-state table is clean, later passes noisy (module docstring).
    An episode whose world went unhealthy (`envs.rollout`'s world health) is never written, even
    if it succeeded; the summary counts them ("unhealthy").
    """
    if n_demos < 1:
        raise ArvlaError(f"n_demos must be >= 1, got {n_demos}")
    env = make_env(task, render=render, width=width, height=height)
    n_init = int(env.init_qpos.shape[0])
    n_steps = env.task.max_steps
    collect = jax.jit(make_collect_fn(env, n_steps))
    key = jax.random.PRNGKey(seed)
    episodes: list[Episode] = []
    attempts = unhealthy = 0
    t0 = time.perf_counter()
    bar = tqdm(total=n_demos, desc=task, unit="demo", disable=not progress, mininterval=2.0)
    for pass_i in range(max_passes):
        noise = 0.0 if pass_i == 0 else noise_std_rad
        for start in range(0, n_init, batch_size):
            if len(episodes) >= n_demos:
                break
            idx = np.arange(start, start + batch_size) % n_init
            valid = min(batch_size, n_init - start)
            key, batch_key = jax.random.split(key)
            traj = collect(jnp.asarray(idx, jnp.int32), jax.random.split(batch_key, batch_size),
                           jnp.float32(noise))
            batch = trajectories_to_episodes(traj, valid)[: n_demos - len(episodes)]
            attempts += valid
            unhealthy += unhealthy_worlds(traj, valid)
            episodes.extend(batch)
            bar.update(len(batch))
        if len(episodes) >= n_demos:
            break
    bar.close()
    wall = time.perf_counter() - t0
    if unhealthy:
        print(f"{task}: {unhealthy} of {attempts} expert episodes went unhealthy (non-finite action or broken "
              "physics), none kept as a demo", flush=True)
    if not episodes:
        raise ArvlaError(f"the expert of {task!r} succeeded in none of {attempts} episodes")
    env_args = {"robot": "so101", "task": task, "instruction": env.task.language,
                "category": env.task.category, "joint_names": list(STATE_NAMES),
                "action_space": "absolute joint targets (rad), motor order",
                "cameras": {slot: cam for cam, slot in CAMERA_SLOTS}, "rendered": bool(render),
                "image_size": [width, height] if render else [1, 1],
                "gripper_states": "(gripper joint position, gripper servo target) rad",
                "backend": env.cfg.backend, "timestep": env.cfg.timestep, "control_hz": env.cfg.control_hz,
                "expert_noise_std_rad": noise_std_rad, "seed": seed}
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    write_demos(out_path, episodes, instruction=env.task.language, env_args=env_args, problem_name=task,
                domain_name="heteromotion_so101")
    lengths = [e.num_steps for e in episodes]
    return {"task": task, "path": out_path, "n_demos": len(episodes), "requested": n_demos,
            "expert_attempts": attempts, "unhealthy": unhealthy, "mean_length": float(np.mean(lengths)),
            "rendered": bool(render),
            "wall_s": wall, "device": str(jax.devices()[0].device_kind)}


def collect_tasks(tasks, out_dir: str, n_demos: int = 50, *, progress: bool = True, **kw) -> list[dict]:
    """Host-side loop over tasks; a task whose file already holds `n_demos` demos is skipped."""
    rows = []
    for task in tasks:
        path = os.path.join(out_dir, f"{task}.hdf5")
        have = demo_count(path)
        if have >= n_demos:
            rows.append({"task": task, "path": path, "n_demos": have, "skipped": True})
            if progress:
                print(f"{task}: {have} demos already in {path}, skipped", flush=True)
            continue
        row = collect_task(task, path, n_demos, progress=progress, **kw)
        rows.append(row)
        if progress:
            print(f"{task}: {row['n_demos']} demos (mean {row['mean_length']:.0f} steps) in {row['wall_s']:.1f} s "
                  f"-> {path}", flush=True)
    return rows
