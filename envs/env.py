"""What every robot's env shares: the env protocol, the observation layout, the action space and
brax's wrappers.

The protocol (`RobotEnv`, a brax `Env`): ONE unbatched world,
  reset(rng) -> State                    a random initial state
  reset_to(init_index, render_params=None, task_index=0, qpos=None) -> State
                                         initial state `init_index` of task `task_index`'s table;
                                         `qpos` [nq], when given, replaces the stored state
  step(state, action) -> State           one control period
  observation_size, action_size, backend brax's contract
  action_spec                            `ActionSpec`: the controller's action space
  cameras                                the rendered cameras, in order (empty with render off)
  hold_action(state) -> action           the hold-still action, sent by envs.rollout in place of a
                                         non-finite one
  joint_speed_bound                      `envs.rollout.JointSpeedBound`: the arm's joints and the
                                         speed past which the world counts as broken

Observation layout, the same keys for every robot (robosuite's names):
  <camera>_rgb    uint8 [H, W, 3] per rendered camera (`camera_key`)
  proprio         float32 [P] the policy's low-dim input (LIBERO: `proprio_from_obs`, 8;
                  SO-101: the 6 joint positions in the action's units)
  joint_states    float32 [J] the arm's joint positions (rad)
  ee_pos          float32 [3] the TCP site's position, world frame (m)
  ee_ori          float32 [4] the TCP's orientation, quaternion (x, y, z, w)
  gripper_states  float32 [2] the gripper (LIBERO: finger joint positions; SO-101: jaw joint
                  position and jaw servo target, rad)
  state           float32 [S], only with the config's `state_obs` on: the flat vector brax's
                  trainers read (`flat_state`; each robot's docstring lists its joints and bodies)
`state.info` holds at least `INFO_KEYS`, and "render_static" (`envs.render.StaticLayer`) where the
render spec caches the static geoms of its fixed cameras (drawn once at reset, read by every step);
`state.reward` and `state.done` are the success as float32.
"""

from __future__ import annotations

import abc
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from brax.envs.wrappers import training as brax_training

from envs import render as render_lib
from envs.errors import ArvlaError
from envs.geometry import wxyz_to_xyzw

LOW_DIM_KEYS = ("proprio", "joint_states", "ee_pos", "ee_ori", "gripper_states")
INFO_KEYS = ("success", "init_index", "task_index", "render_params")


def camera_key(camera: str) -> str:
    """The observation key of camera `camera`'s image: `<camera>_rgb`."""
    return f"{camera}_rgb"


@dataclasses.dataclass(frozen=True)
class ActionSpec:
    """An env's action space: `size` values, each inside [low[i], high[i]] (inf: unbounded)."""

    size: int
    low: tuple[float, ...]  # [size]
    high: tuple[float, ...]  # [size]
    units: str  # one line: what each value means and in which units

    def __post_init__(self):
        if len(self.low) != self.size or len(self.high) != self.size:
            raise ArvlaError(f"ActionSpec: low and high need {self.size} values, got {len(self.low)} and "
                             f"{len(self.high)}")


def observation_sizes(cameras, image_hw: tuple[int, int], *, proprio: int, joints: int, state: int = 0) -> dict:
    """`observation_size` of the common layout: {key: shape}; `state` > 0 adds the flat `state`."""
    sizes = {"proprio": (proprio,), "joint_states": (joints,), "ee_pos": (3,), "ee_ori": (4,),
             "gripper_states": (2,)}
    if state:
        sizes["state"] = (state,)
    for cam in cameras:
        sizes[camera_key(cam)] = (*image_hw, 3)
    return sizes


def flat_state(joint_pos, joint_vel, ee_pos, ee_ori, body_xpos, body_xquat) -> jax.Array:
    """The flat `state` observation, float32 [2 J + 7 + 7 B], world frame, in this order: joint
    positions [J] (rad or m), joint velocities [J], TCP position [3] (m) and orientation [4]
    (x, y, z, w), then for each of the B bodies its position [3] and orientation [4] (x, y, z, w).
    `body_xpos` [B, 3], `body_xquat` [B, 4] in MuJoCo's (w, x, y, z)."""
    poses = jnp.concatenate([body_xpos, wxyz_to_xyzw(body_xquat)], axis=-1).reshape(-1)  # [7 B]
    return jnp.concatenate([joint_pos, joint_vel, ee_pos, ee_ori, poses]).astype(jnp.float32)


def flat_state_size(n_joints: int, n_bodies: int) -> int:
    """The length of `flat_state` for `n_joints` joints and `n_bodies` bodies."""
    return 2 * n_joints + 7 + 7 * n_bodies


def proprio_from_obs(ee_pos, ee_ori, gripper_states):
    """The proprio vector [..., 8]: ee_pos 3, ee_ori quaternion (x, y, z, w) 4, gripper width 1.

    The width is |q_left| + |q_right|: our Franka's fingers both range 0..0.04 m, robosuite's
    range 0..0.04 and -0.04..0, and this is the opening in either convention. The quaternion's
    sign (q and -q are one orientation) is the one with x >= 0: a TCP pointing down is pi about x,
    q = (+-1, 0, 0, 0), exactly where a w >= 0 rule flips, and unnormalised the sign flipped
    between +1 and -1 from one control step to the next of a rollout (measured on
    libero_spatial/0), a jump the policy saw for a rotation of a fraction of a degree. Works on
    NumPy and JAX arrays (and under jit); returns the same kind of array as its inputs, in float32.
    """
    xp = jnp if any(isinstance(a, jax.Array) for a in (ee_pos, ee_ori, gripper_states)) else np
    width = xp.sum(xp.abs(gripper_states), axis=-1, keepdims=True)
    quat = xp.asarray(ee_ori, dtype=xp.float32)
    quat = xp.where(quat[..., :1] < 0, -quat, quat)
    parts = [xp.asarray(ee_pos, dtype=xp.float32), quat, width.astype(xp.float32)]
    return xp.concatenate(parts, axis=-1)


class RobotEnv(Env):
    """The protocol every robot's env follows (module docstring); `cfg.backend` names the physics."""

    @property
    @abc.abstractmethod
    def action_spec(self) -> ActionSpec:
        """The controller's action space."""

    @property
    @abc.abstractmethod
    def cameras(self) -> tuple[str, ...]:
        """The rendered cameras, in order: the observation holds `camera_key(c)` for each."""

    @abc.abstractmethod
    def reset_to(self, init_index: jax.Array, render_params=None, task_index: jax.Array | int = 0,
                 qpos: jax.Array | None = None) -> State:
        """Initial state `init_index` of task `task_index`'s table (`qpos` [nq] overrides it)."""

    @property
    def action_size(self) -> int:
        return self.action_spec.size

    def camera_images(self, phys, render_params, static=None) -> dict:
        """{`camera_key(c)`: uint8 [H, W, 3]} for every rendered camera (`self.render_spec`), or {}
        with rendering off; `static`: the episode's `render_static` (the same images, less work)."""
        if self.render_spec is None:
            return {}
        frames = self._renderer()(phys.geom_xpos, phys.geom_xmat, phys.cam_xpos, phys.cam_xmat, render_params, static)
        return {camera_key(cam): frames.rgb[i] for i, cam in enumerate(self.cameras)}

    def _renderer(self):
        """`render_lib.render` of `self.render_spec` as a `jax.jit` made once per spec: inside a
        program that renders at reset and at every step, JAX traces the renderer once (per
        argument shapes) and both call sites reuse it; XLA inlines the calls."""
        spec = self.render_spec
        made = self.__dict__.get("_render_jit")
        if made is None or made[0] is not spec:
            made = (spec, jax.jit(functools.partial(render_lib.render, spec)))
            self.__dict__["_render_jit"] = made
        return made[1]

    def render_static(self, phys, render_params) -> dict:
        """{"render_static": the fixed cameras' static geoms (`envs.render.render_static`)} for
        `state.info` at reset, or {} where the render spec caches nothing (or rendering is off)."""
        spec = self.render_spec
        if spec is None or not spec.static_cache:
            return {}
        return {"render_static": render_lib.render_static(spec, phys.geom_xpos, phys.geom_xmat, phys.cam_xpos,
                                                          phys.cam_xmat, render_params)}

    @property
    def backend(self) -> str:
        return self.cfg.backend


def wrap(env: Env, *, batched: bool = False, episode_length: int | None = None, auto_reset: bool = False) -> Env:
    """`env` with brax's EpisodeWrapper (when `episode_length`), VmapWrapper (`batched`) and
    AutoResetWrapper (`auto_reset`), in that order."""
    if episode_length is not None:
        env = brax_training.EpisodeWrapper(env, episode_length, action_repeat=1)
    if batched:
        env = brax_training.VmapWrapper(env)
    if auto_reset:
        env = brax_training.AutoResetWrapper(env)
    return env
