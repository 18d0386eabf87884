"""LIBERO tasks on the Franka as an `envs.env.RobotEnv`: one unbatched world, `reset_to` / `step`.

The env holds one compiled scene of a suite (envs.libero.suites) and one or more of its tasks: the
usual case is one task (`EnvConfig.task`); `EnvConfig.tasks` puts several tasks of the same
scene in one env, and each world then carries its task index in `state.info["task_index"]`,
which picks its initial states and its goal row (a traced `envs.libero.tasks.goal_table.GoalTable`).

Batching, episode limits and auto-reset come from brax's own wrappers (`VmapWrapper`,
`EpisodeWrapper`, `AutoResetWrapper`); `make_env(..., batched=True)` applies them (`envs.env.wrap`).

Action (`action_spec`): LIBERO's 7-D delta end effector in [-1, 1] (envs.libero.controller).
Observation (envs.env's layout, images rendered in pure JAX each step):
  agentview_rgb, eye_in_hand_rgb  uint8 [S, S, 3] (cameras "agentview", "eye_in_hand")
  ee_pos [3], ee_ori [4] (x, y, z, w as robosuite's robot0_eef_quat), gripper_states [2] (finger
  joints), joint_states [7], proprio [8] = ee_pos + ee_ori + gripper width
  state [S]       float32, with `EnvConfig.state_obs` only: `envs.env.flat_state` of the 9 joints
                  (joint1..7, finger_joint1, finger_joint2: positions, then velocities), the TCP
                  pose, and the pose of every movable object (free joint) in `scene.object_names`
                  order (`state_bodies`): the flat vector brax's trainers read
`state.metrics` keeps the keys that brax's wrappers add; `step` sets only its own.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from envs.env import (ActionSpec, RobotEnv, flat_state, flat_state_size, observation_sizes, proprio_from_obs,
                      wrap)
from envs.errors import ArvlaError
from envs import physics as phys_lib
from envs.batching import batched_like
from envs import render as render_lib
from envs.libero.controller import ArmIndex, ControllerConfig, action_to_ctrl, noop_action
from envs.geometry import mat_to_quat, wxyz_to_xyzw
from envs.libero.predicates import resolve_goal
from envs.libero.suites import build_suite_scene, get_scene
from envs.libero.tasks import get_task
from envs.libero.tasks import goal_table as goal_lib
from envs.libero.tasks.base import load_init_states
from envs.rollout import JointSpeedBound

PANDA_DQ_MAX_RAD_S = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)  # franka_ros joint_limits.yaml (facts B.3)
# A world whose arm joint moves faster than this is broken (envs.rollout.physics_healthy): the
# controller keeps each period's target step within dq_max, and the scripted experts and random
# +-1 actions stay under 0.4 dq_max (MuJoCo C, libero_spatial); zeroed controls reach ~8 dq_max.
HEALTH_DQ_FACTOR = 2.0
SETTLE_STEPS = 10  # LIBERO/OpenVLA num_steps_wait: no-op steps before the policy acts
ACTION_SPEC = ActionSpec(7, (-1.0,) * 7, (1.0,) * 7,
                         "delta end effector per step: dx dy dz (1 = 5 cm), axis-angle (1 = 0.5 rad), gripper "
                         "(-1 open, +1 closed)")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    task: str = "libero_spatial/0"  # registry name, see envs.libero.tasks.TASKS
    backend: str = "c"  # "c" (MuJoCo C via callback, CPU) or "mjx" (accelerators)
    image_size: int = 128  # square camera images
    render: bool = True  # render cameras into observations
    timestep: float = 0.005  # physics step (s)
    control_hz: float = 20.0  # policy rate (LIBERO: 20 Hz)
    n_threads: int | None = None  # C backend thread pool size (default: all cores, at most 16)
    tasks: tuple[str, ...] | None = None  # several tasks of ONE scene in one env (overrides `task`)
    state_obs: bool = False  # add the flat `state` vector (module docstring) to the observation


class LiberoEnv(RobotEnv):
    """Tasks of one suite scene; every world shares the compiled scene, an episode picks a task
    and one of its initial states."""

    def __init__(self, cfg: EnvConfig = EnvConfig()):
        self.cfg = cfg
        self.tasks = tuple(get_task(name) for name in (cfg.tasks or (cfg.task,)))
        if not self.tasks:
            raise ArvlaError("EnvConfig.tasks is empty: name at least one task")
        self.task = self.tasks[0]
        scenes = {t.scene for t in self.tasks}
        if len(scenes) != 1:
            raise ArvlaError(f"the tasks of one env must share a scene; got scenes {sorted(scenes)} for "
                             f"{[t.name for t in self.tasks]}")
        self.scene_spec = get_scene(self.task.scene)
        mj_model, info = build_suite_scene(self.task.suite, self.task.scene, timestep=cfg.timestep)
        self.body = {name: b for name, b in zip(info.object_names, info.object_body)}
        self.mj_model, self.scene = mj_model, info
        n_sub = int(round(1.0 / (cfg.control_hz * cfg.timestep)))
        if abs(n_sub * cfg.timestep * cfg.control_hz - 1.0) > 1e-6:
            raise ArvlaError(f"timestep {cfg.timestep} does not divide the control period 1/{cfg.control_hz} s")
        self.physics = phys_lib.make_physics(mj_model, backend=cfg.backend, n_substeps=n_sub,
                                             tcp_site=info.tcp_site, n_threads=cfg.n_threads)
        jr = mj_model.jnt_range
        arm_joints = [int(np.where(mj_model.jnt_qposadr == a)[0][0]) for a in info.arm_qpos_adr]
        self.arm = ArmIndex(
            arm_qpos_adr=tuple(info.arm_qpos_adr), arm_dof_adr=tuple(info.arm_dof_adr),
            arm_actuators=tuple(info.arm_actuators), gripper_actuator=info.gripper_actuator,
            nu=mj_model.nu, q_min=tuple(float(jr[j, 0]) for j in arm_joints),
            q_max=tuple(float(jr[j, 1]) for j in arm_joints), home_qpos=tuple(info.home_qpos),
            max_step_rad=tuple(v / cfg.control_hz for v in PANDA_DQ_MAX_RAD_S))
        self.joint_speed_bound = JointSpeedBound(
            tuple(info.arm_qpos_adr), tuple(info.arm_dof_adr), tuple(HEALTH_DQ_FACTOR * v for v in PANDA_DQ_MAX_RAD_S),
            f"{HEALTH_DQ_FACTOR} x franka_ros joint_limits.yaml dq_max (facts B.3)")
        self.controller = ControllerConfig()
        finger_joints = [int(np.where(mj_model.jnt_qposadr == a)[0][0]) for a in info.finger_qpos_adr]
        self.state_qpos_adr = (*info.arm_qpos_adr, *info.finger_qpos_adr)  # the flat state's joints
        self.state_dof_adr = (*info.arm_dof_adr, *(int(mj_model.jnt_dofadr[j]) for j in finger_joints))
        self.state_bodies = tuple(b for b, adr in zip(info.object_body, info.object_qpos_adr) if adr >= 0)
        self.goals = tuple(resolve_goal(mj_model, t.goal) for t in self.tasks)
        self.goal = self.goals[0]  # static-id form (envs.libero.predicates.goal_holds) of the first task
        self.goal_table = jax.tree.map(jnp.asarray, goal_lib.stack([goal_lib.build(mj_model, g)
                                                                     for g in self.goals]))  # [T, G, ...]
        table = np.stack([load_init_states(t, mj_model) for t in self.tasks])  # [T, N, nq]
        self.task_init_qpos = jnp.asarray(table, jnp.float32)
        self.init_qpos = self.task_init_qpos[0]  # [N, nq] of the first task
        self.render_spec = (render_lib.make_render_spec(mj_model, info.cameras, cfg.image_size, cfg.image_size)
                            if cfg.render else None)
        self.render_params = render_lib.default_params(self.render_spec) if cfg.render else None

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    # --------------------------------------------------------------------------- brax contract
    @property
    def observation_size(self):
        s = self.cfg.image_size
        state = flat_state_size(len(self.state_qpos_adr), len(self.state_bodies)) if self.cfg.state_obs else 0
        return observation_sizes(self.cameras, (s, s), proprio=8, joints=7, state=state)

    @property
    def action_spec(self) -> ActionSpec:
        return ACTION_SPEC

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.scene.cameras) if self.cfg.render else ()

    def reset(self, rng: jax.Array) -> State:
        """Random task and stored initial state, then LIBERO's settle steps."""
        rng_task, rng_index = jax.random.split(rng)
        task_index = jax.random.randint(rng_task, (), 0, self.n_tasks)
        index = jax.random.randint(rng_index, (), 0, self.task_init_qpos.shape[1])
        return self.reset_to(index, task_index=task_index)

    def reset_to(self, init_index: jax.Array, render_params=None, task_index: jax.Array | int = 0,
                 qpos: jax.Array | None = None) -> State:
        """Initial state number `init_index` of task `task_index`'s fixed table, settled. `qpos`
        [nq], when given, replaces the stored state (e.g. `envs.perturb.init_qpos_for`'s clutter)."""
        task_index = jnp.asarray(task_index, jnp.int32)
        if qpos is None:
            qpos = self.task_init_qpos[task_index, init_index]
        # Hold the stored posture exactly, gripper open.
        ctrl0 = jnp.zeros(self.mj_model.nu, jnp.float32)
        ctrl0 = ctrl0.at[jnp.asarray(self.arm.arm_actuators)].set(qpos[jnp.asarray(self.arm.arm_qpos_adr)])
        ctrl0 = ctrl0.at[self.arm.gripper_actuator].set(self.controller.gripper_open_m)
        phys = phys_lib.initial_state(self.physics, qpos, ctrl0)

        def settle(p, _):
            return self._physics_step(p, noop_action()), None

        phys, _ = jax.lax.scan(settle, batched_like(phys, qpos), None, length=SETTLE_STEPS)
        params = self.render_params if render_params is None else render_params
        success = self.goal_holds(phys, task_index)
        info = {"success": success, "init_index": jnp.asarray(init_index, jnp.int32), "task_index": task_index,
                "render_params": params, **self.render_static(phys, params)}
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=phys, obs=self._obs(phys, params, info.get("render_static")), reward=zero,
                     done=zero, metrics={"success": success.astype(jnp.float32)}, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        phys = self._physics_step(state.pipeline_state, action)
        success = self.goal_holds(phys, state.info["task_index"])
        info = dict(state.info, success=success)
        reward = success.astype(jnp.float32)  # LIBERO's sparse reward
        return state.replace(pipeline_state=phys, obs=self._obs(phys, info["render_params"], info.get("render_static")),
                             reward=reward,
                             done=reward, metrics={**state.metrics, "success": reward}, info=info)

    def hold_action(self, state: State) -> jax.Array:
        """The hold-still action [7]: no motion, the gripper command of the last control unchanged
        (what envs.rollout sends in place of a non-finite action)."""
        c = self.controller
        opening = state.pipeline_state.ctrl[self.arm.gripper_actuator]
        grip = 2.0 * (opening - c.gripper_open_m) / (c.gripper_closed_m - c.gripper_open_m) - 1.0
        return jnp.zeros(7, jnp.float32).at[6].set(grip)

    def goal_holds(self, phys: phys_lib.PhysState, task_index: jax.Array) -> jax.Array:
        """bool []: the goal of task `task_index` (traced) holds in `phys`."""
        row = jax.tree.map(lambda x: x[task_index], self.goal_table)
        return goal_lib.holds(phys, row)

    # ------------------------------------------------------------------------------- internals
    def _physics_step(self, phys: phys_lib.PhysState, action: jax.Array) -> phys_lib.PhysState:
        ctrl = action_to_ctrl(self.controller, self.arm, phys, action)
        return phys_lib.step(self.physics, phys, ctrl)

    def proprio_parts(self, phys: phys_lib.PhysState) -> dict:
        site = self.scene.tcp_site
        ee_pos = phys.site_xpos[site]
        ee_ori = wxyz_to_xyzw(mat_to_quat(phys.site_xmat[site]))
        fingers = phys.qpos[jnp.asarray(self.scene.finger_qpos_adr)]
        joints = phys.qpos[jnp.asarray(self.scene.arm_qpos_adr)]
        return {"ee_pos": ee_pos, "ee_ori": ee_ori, "gripper_states": fingers, "joint_states": joints,
                "proprio": proprio_from_obs(ee_pos, ee_ori, fingers)}

    def _obs(self, phys: phys_lib.PhysState, render_params, static=None) -> dict:
        obs = {**self.proprio_parts(phys), **self.camera_images(phys, render_params, static)}
        if self.cfg.state_obs:
            bodies = jnp.asarray(self.state_bodies)
            obs["state"] = flat_state(phys.qpos[jnp.asarray(self.state_qpos_adr)],
                                      phys.qvel[jnp.asarray(self.state_dof_adr)], obs["ee_pos"], obs["ee_ori"],
                                      phys.xpos[bodies], phys.xquat[bodies])
        return obs


def make_env(cfg: EnvConfig = EnvConfig(), *, batched: bool = False, episode_length: int | None = None,
             auto_reset: bool = False) -> Env:
    """The env, optionally wrapped with brax's VmapWrapper / EpisodeWrapper / AutoResetWrapper."""
    return wrap(LiberoEnv(cfg), batched=batched, episode_length=episode_length, auto_reset=auto_reset)
