"""One HeteroMotion task on the SO-101 as an `envs.env.RobotEnv`: one unbatched world, `reset_to` / `step`.

Actions follow LeRobot's SO-101 follower: absolute goal positions for the six motors in motor-ID
order (`shoulder_pan` ... `gripper`), sent to the position servos and held for one control period.
`action_mode` picks the units:
  "joint"             radians
  "joint_normalized"  LeRobot's normalised units (arm -100..100, gripper 0..100; envs.so101.robot)
  "ee_delta"          (dx, dy, dz [m, arm base frame = world axes], dpitch, droll [rad], gripper
                      [rad, absolute]): one envs.so101.ik_step from the measured arm joints
Targets are clipped to the servos' ctrlranges. `action_spec` states the mode's space.

Observation (envs.env's layout, the same keys as LIBERO's):
  <camera>_rgb    uint8 [H, W, 3] per rendered camera (`top_rgb`, `side_rgb`, `wrist_cam_rgb`;
                  default top and side, 128 x 96)
  proprio         float32 [6] joint positions in the action's units (rad or normalised): LeRobot's
                  `observation.state`, whose names are `STATE_NAMES` ("<motor>.pos")
  joint_states    float32 [6] joint positions (rad), motor order
  ee_pos [3], ee_ori [4] (x, y, z, w)   the TCP site ("gripperframe"), world frame
  gripper_states  float32 [2] (jaw joint position, jaw servo target), rad
  state [S]       float32, with `So101EnvConfig.state_obs` only: `envs.env.flat_state` of the 6
                  motors' joints (motor order: positions, then velocities, rad), the TCP pose, then
                  the pose of every free-jointed object of the scene (`scene.object_names`, parked
                  ones included) and last the human hand's body (`state_bodies`): the flat vector
                  brax's trainers read
LeRobot's key names (`observation.state`, `observation.images.<camera>`) belong to the data
written for LeRobot users, not to the env. The task's instruction is `env.instruction` (a
string, not part of the pytree).

The human hand of the human-interaction tasks follows its scripted path (envs.so101.tasks.
hand_target) through its own actuators; the policy never controls it. Episodes start from the
task's initial-state table (`reset_to(init_index)`; one task per env, so `task_index` is 0);
brax's wrappers add limits and batching. `info` carries the init index, the task index, the goal
vector, `success` and, for every task, `score` (the paper's partial credit for the downstream
tasks, success 0/1 otherwise; a running maximum).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from envs.env import ActionSpec, RobotEnv, flat_state, flat_state_size, observation_sizes, wrap
from envs.errors import ArvlaError
from envs.geometry import mat_to_quat, wxyz_to_xyzw
from envs import physics as phys_lib
from envs import render as render_lib
from envs.rollout import JointSpeedBound
from envs.so101 import robot as so101
from envs.so101.scene import DEFAULT_RENDER_SIZE, build_so101_scene
from envs.so101 import tasks as hm

ACTION_MODES = ("joint", "joint_normalized", "ee_delta")
STATE_NAMES = tuple(f"{name}.pos" for name in so101.JOINT_NAMES)
# A world whose joint moves faster than this is broken (envs.rollout.physics_healthy): the STS3215's
# no-load speed, ~0.16 s / 60 deg at 12 V (facts A.6, secondary source), is 6.5 rad/s; servo targets
# jumping across the whole ctrlrange reach 6.4 rad/s in this model (MuJoCo C).
STS3215_NO_LOAD_RAD_S = 6.5
HEALTH_DQ_FACTOR = 2.0


@dataclasses.dataclass(frozen=True)
class So101EnvConfig:
    task: str = "pick_place_cup"  # a name in envs.so101.tasks.HETERO_TASKS
    backend: str = "c"  # "c" (MuJoCo C via callback, CPU) or "mjx" (accelerators)
    action_mode: str = "joint"  # one of ACTION_MODES
    cameras: tuple[str, ...] = ("top", "side")  # rendered; add "wrist_cam" for the wrist view
    image_width: int = DEFAULT_RENDER_SIZE[0]  # the paper's 4:3 (640 x 480), smaller
    image_height: int = DEFAULT_RENDER_SIZE[1]
    render: bool = True  # render cameras into observations
    timestep: float = 1.0 / 300.0  # physics step (s): ten per control period
    control_hz: float = 30.0  # LeRobot's recording rate
    n_threads: int | None = None  # C backend thread pool size (default: all cores, at most 16)
    state_obs: bool = False  # add the flat `state` vector (module docstring) to the observation


class So101Env(RobotEnv):
    """One HeteroMotion task; every world shares the compiled scene, an episode picks an initial state."""

    def __init__(self, cfg: So101EnvConfig = So101EnvConfig()):
        if cfg.action_mode not in ACTION_MODES:
            raise ArvlaError(f"unknown action_mode {cfg.action_mode!r}; valid action_modes: {', '.join(ACTION_MODES)}")
        self.cfg = cfg
        self.task = hm.get_task(cfg.task)
        self.mj_model, self.scene = build_so101_scene(timestep=cfg.timestep)
        n_sub = int(round(1.0 / (cfg.control_hz * cfg.timestep)))
        if n_sub < 1 or abs(n_sub * cfg.timestep * cfg.control_hz - 1.0) > 1e-6:
            raise ArvlaError(f"timestep {cfg.timestep} does not divide the control period 1/{cfg.control_hz} s")
        self.physics = phys_lib.make_physics(self.mj_model, backend=cfg.backend, n_substeps=n_sub,
                                             tcp_site=self.scene.tcp_site, n_threads=cfg.n_threads)
        states = hm.init_states(self.task.name)
        self.init_qpos = jnp.asarray(states.qpos, jnp.float32)
        self.init_goal = jnp.asarray(states.goal, jnp.float32)
        self.ik = so101.IKConfig()
        self.state_bodies = (*self.scene.object_body, self.scene.hand_body)  # the flat state's bodies
        ctrl_range = self.mj_model.actuator_ctrlrange[list(self.scene.robot_actuators)]  # [6, 2] rad
        self._ctrl_range = tuple(tuple(float(x) for x in ctrl_range[:, i]) for i in (0, 1))
        self._ctrl_lo = jnp.asarray(ctrl_range[:, 0], jnp.float32)
        self._ctrl_hi = jnp.asarray(ctrl_range[:, 1], jnp.float32)
        self.joint_speed_bound = JointSpeedBound(
            tuple(self.scene.robot_qpos_adr), tuple(self.scene.robot_dof_adr),
            (HEALTH_DQ_FACTOR * STS3215_NO_LOAD_RAD_S,) * 6,
            f"{HEALTH_DQ_FACTOR} x the STS3215's no-load speed {STS3215_NO_LOAD_RAD_S} rad/s (facts A.6)")
        if cfg.render:
            self.render_spec = render_lib.make_render_spec(self.mj_model, cfg.cameras, cfg.image_height,
                                                           cfg.image_width)
            self.render_params = render_lib.default_params(self.render_spec)
        else:
            self.render_spec = self.render_params = None

    # --------------------------------------------------------------------------- brax contract
    @property
    def instruction(self) -> str:
        return self.task.language

    @property
    def observation_size(self):
        state = flat_state_size(6, len(self.state_bodies)) if self.cfg.state_obs else 0
        return observation_sizes(self.cameras, (self.cfg.image_height, self.cfg.image_width), proprio=6, joints=6,
                                 state=state)

    @property
    def action_spec(self) -> ActionSpec:
        lo, hi = self._ctrl_range
        if self.cfg.action_mode == "joint":
            return ActionSpec(6, lo, hi, "absolute joint targets (rad), motor order; clipped to the servos' ctrlranges")
        if self.cfg.action_mode == "joint_normalized":
            norm = so101.NORM_RANGES
            return ActionSpec(6, tuple(float(x) for x in norm[:, 0]), tuple(float(x) for x in norm[:, 1]),
                              "absolute joint targets in LeRobot's normalised units (arm -100..100, gripper 0..100)")
        inf = float("inf")
        return ActionSpec(6, (-inf,) * 5 + lo[5:], (inf,) * 5 + hi[5:],
                          "dx dy dz (m, arm base frame), dpitch droll (rad) of the TCP, absolute gripper target (rad)")

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.cfg.cameras) if self.cfg.render else ()

    def reset(self, rng: jax.Array) -> State:
        """A random initial state of the task's table."""
        return self.reset_to(jax.random.randint(rng, (), 0, self.init_qpos.shape[0]))

    def reset_to(self, init_index: jax.Array, render_params=None, task_index: jax.Array | int = 0,
                 qpos: jax.Array | None = None) -> State:
        """Initial state number `init_index` of the task's table (already settled). The env holds one
        task: `task_index` must be 0. `qpos` [nq], when given, replaces the stored state; the goal
        vector is still row `init_index` of the table."""
        if isinstance(task_index, (int, np.integer)) and task_index != 0:
            raise ArvlaError(f"So101Env holds one task ({self.task.name!r}): task_index must be 0, got {task_index}")
        if qpos is None:
            qpos = self.init_qpos[init_index]
        goal = self.init_goal[init_index]
        robot = qpos[jnp.asarray(self.scene.robot_qpos_adr)]
        phys = phys_lib.initial_state(self.physics, qpos, self._ctrl(robot, goal, jnp.zeros((), jnp.float32)))
        params = self.render_params if render_params is None else render_params
        success = self.task.success(self.scene, phys, goal)
        score = hm.score_update(self.task, self.scene, phys, goal, jnp.zeros((), jnp.float32))
        info = {"success": success, "score": score, "init_index": jnp.asarray(init_index, jnp.int32),
                "task_index": jnp.asarray(task_index, jnp.int32), "goal": goal, "render_params": params,
                **self.render_static(phys, params)}
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=phys, obs=self._obs(phys, params, info.get("render_static")), reward=zero,
                     done=zero, metrics={"success": success.astype(jnp.float32), "score": score}, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        phys = self.physics_step(state.pipeline_state, action, state.info["goal"])
        goal = state.info["goal"]
        success = self.task.success(self.scene, phys, goal)
        score = hm.score_update(self.task, self.scene, phys, goal, state.info["score"])
        info = dict(state.info, success=success, score=score)
        reward = success.astype(jnp.float32)
        return state.replace(pipeline_state=phys, obs=self._obs(phys, info["render_params"], info.get("render_static")),
                             reward=reward,
                             done=reward, metrics={**state.metrics, "success": reward, "score": score}, info=info)

    def hold_action(self, state: State) -> jax.Array:
        """The hold-still action [6] in the configured mode: the servos' current targets (in
        "ee_delta", no motion and the jaw's target); what envs.rollout sends in place of a
        non-finite action."""
        target = state.pipeline_state.ctrl[jnp.asarray(self.scene.robot_actuators)]
        if self.cfg.action_mode == "joint":
            return target
        if self.cfg.action_mode == "joint_normalized":
            return so101.rad_to_normalized(target)
        return jnp.concatenate([jnp.zeros(5, jnp.float32), target[5:]])

    # ------------------------------------------------------------------------------- internals
    def robot_targets(self, phys: phys_lib.PhysState, action: jax.Array) -> jax.Array:
        """The six servo targets (rad) [6] for `action` [6] in the configured mode."""
        action = jnp.asarray(action, jnp.float32)
        if action.shape != (6,):
            raise ArvlaError(f"action must have shape [6] (motor order {', '.join(so101.JOINT_NAMES)}); "
                             f"got {tuple(action.shape)}")
        if self.cfg.action_mode == "joint":
            target = action
        elif self.cfg.action_mode == "joint_normalized":
            target = so101.normalized_to_rad(action)
        else:
            q_arm = phys.qpos[jnp.asarray(self.scene.robot_qpos_adr[:5])]
            arm = so101.ik_step(self.ik, q_arm, action[:3], action[3], action[4])
            target = jnp.concatenate([arm, action[5:]])
        return jnp.clip(target, self._ctrl_lo, self._ctrl_hi)

    def _ctrl(self, robot_targets: jax.Array, goal: jax.Array, time_s: jax.Array) -> jax.Array:
        ctrl = jnp.zeros(self.mj_model.nu, jnp.float32)
        ctrl = ctrl.at[jnp.asarray(self.scene.robot_actuators)].set(robot_targets)
        return ctrl.at[jnp.asarray(self.scene.hand_actuators)].set(hm.hand_ctrl(self.scene, goal, time_s))

    def physics_step(self, phys: phys_lib.PhysState, action: jax.Array, goal: jax.Array) -> phys_lib.PhysState:
        """One control period: the robot's action and the hand's path target at the period's end."""
        ctrl = self._ctrl(self.robot_targets(phys, action), goal, phys.time + self.physics.control_dt)
        return phys_lib.step(self.physics, phys, ctrl)

    def joint_state(self, phys: phys_lib.PhysState) -> jax.Array:
        """proprio [6] (LeRobot's observation.state): the motors' positions in the action's units."""
        q = phys.qpos[jnp.asarray(self.scene.robot_qpos_adr)]
        return so101.rad_to_normalized(q) if self.cfg.action_mode == "joint_normalized" else q

    def _obs(self, phys: phys_lib.PhysState, render_params, static=None) -> dict:
        site = self.scene.tcp_site
        jaw_qpos, jaw_servo = self.scene.robot_qpos_adr[5], self.scene.robot_actuators[5]
        obs = {"proprio": self.joint_state(phys), "joint_states": phys.qpos[jnp.asarray(self.scene.robot_qpos_adr)],
               "ee_pos": phys.site_xpos[site], "ee_ori": wxyz_to_xyzw(mat_to_quat(phys.site_xmat[site])),
               "gripper_states": jnp.stack([phys.qpos[jaw_qpos], phys.ctrl[jaw_servo]])}
        if self.cfg.state_obs:
            bodies = jnp.asarray(self.state_bodies)
            obs["state"] = flat_state(obs["joint_states"], phys.qvel[jnp.asarray(self.scene.robot_dof_adr)],
                                      obs["ee_pos"], obs["ee_ori"], phys.xpos[bodies], phys.xquat[bodies])
        return {**obs, **self.camera_images(phys, render_params, static)}


def make_so101_env(cfg: So101EnvConfig = So101EnvConfig(), *, batched: bool = False,
                   episode_length: int | None = None, auto_reset: bool = False) -> Env:
    """The env, optionally wrapped with brax's VmapWrapper / EpisodeWrapper / AutoResetWrapper."""
    return wrap(So101Env(cfg), batched=batched, episode_length=episode_length, auto_reset=auto_reset)
