"""Gymnasium's API over the project's envs: `RobotVectorEnv`, a `gymnasium.vector.VectorEnv` of N
worlds of one `envs.env.RobotEnv`, and `RobotGymEnv`, the single-world `gymnasium.Env` view.

NumPy in and out: actions are float32 arrays [N, A] inside the env's `action_spec`; observations
are the env's layout (`envs.env`) as a `spaces.Dict` of NumPy arrays, batched on a leading N axis
(camera images uint8 [N, H, W, 3], low-dim keys float32 [N, D]). The worlds step together in one
jitted, vmapped `env.step` (one compile per adapter, whatever the number of calls).

Episodes follow Gymnasium 1.x:
  terminated   the task's success predicate holds (the env's `done`; LIBERO's sparse reward is 1 then)
  truncated    the world has taken `max_episode_steps` steps (default: the task's budget)
  autoreset    `metadata["autoreset_mode"]` is NEXT_STEP: the `step` after a world ended resets that
               world, ignoring its action, and returns its first observation with reward 0 and
               terminated = truncated = False (https://farama.org/Vector-Autoreset-Mode)
`reset(seed=..., options=...)` draws each world's initial state (and task, for a multi-task LIBERO
env) from the adapter's seeded generator; `options` may name them ({"init_index": [N],
"task_index": [N]}) and may carry Gymnasium's {"reset_mask": bool [N]} to reset only some worlds.
`info` holds NumPy arrays [N]: "success", "init_index", "task_index", "elapsed_steps".

`render()` (render_mode "rgb_array") returns one uint8 [H, W, 3] frame per world from the
project's renderer (`envs.render`, the same frames as the observation's `<camera>_rgb`) of
`render_camera` (default: the env's first camera).

This is the only module that imports gymnasium.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.env import RobotEnv, camera_key
from envs.errors import ArvlaError

RENDER_MODES = ("rgb_array",)
INFO_KEYS = ("success", "init_index", "task_index", "elapsed_steps")


def observation_space(env: RobotEnv) -> spaces.Dict:
    """The single-world observation space of `env`: uint8 images, unbounded float32 low-dim keys."""
    images = {camera_key(c) for c in env.cameras}
    fields = {}
    for key, shape in env.observation_size.items():
        if key in images:
            fields[key] = spaces.Box(0, 255, tuple(shape), np.uint8)
        else:
            fields[key] = spaces.Box(-np.inf, np.inf, tuple(shape), np.float32)
    return spaces.Dict(fields)


def action_space(env: RobotEnv) -> spaces.Box:
    """The single-world action space: `env.action_spec` as a float32 Box."""
    spec = env.action_spec
    return spaces.Box(np.asarray(spec.low, np.float32), np.asarray(spec.high, np.float32), (spec.size,), np.float32)


def _task_budget(env: RobotEnv) -> int | None:
    task = getattr(env, "task", None)
    return getattr(task, "max_steps", None)


class RobotVectorEnv(VectorEnv):
    """`num_envs` worlds of `env` as a Gymnasium vector env (module docstring)."""

    def __init__(self, env: RobotEnv, num_envs: int, *, max_episode_steps: int | None = None,
                 render_mode: str | None = None, render_camera: str | None = None, autoreset: bool = True):
        if num_envs < 1:
            raise ArvlaError(f"num_envs={num_envs}; must be >= 1")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ArvlaError(f"unknown render_mode {render_mode!r}; valid render modes: {', '.join(RENDER_MODES)}")
        if render_mode is not None and not env.cameras:
            raise ArvlaError("render_mode 'rgb_array' needs an env built with rendering on (its config's render=True)")
        if render_camera is not None and render_camera not in env.cameras:
            raise ArvlaError(f"unknown render_camera {render_camera!r}; the env renders: {', '.join(env.cameras)}")
        self.env = env
        self.num_envs = int(num_envs)
        self.max_episode_steps = _task_budget(env) if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = render_mode
        self.render_camera = render_camera or (env.cameras[0] if env.cameras else None)
        self.autoreset = autoreset  # False: RobotGymEnv's single world, which the caller resets
        control_hz = getattr(getattr(env, "cfg", None), "control_hz", None)
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": list(RENDER_MODES),
                         "render_fps": control_hz}
        self.single_observation_space = observation_space(env)
        self.single_action_space = action_space(env)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.n_init = int(env.init_qpos.shape[0])
        self.n_tasks = int(getattr(env, "n_tasks", 1))
        self._reset_fn = jax.jit(jax.vmap(lambda i, t: env.reset_to(i, task_index=t)))
        self._step_fn = jax.jit(jax.vmap(env.step))
        self._merge_fn = jax.jit(lambda m, new, old: jax.tree.map(
            lambda a, b: jnp.where(m.reshape(m.shape + (1,) * (a.ndim - 1)), a, b), new, old))
        self._state = None
        self._elapsed = np.zeros(self.num_envs, np.int64)
        self._ended = np.zeros(self.num_envs, bool)  # worlds the next step resets (NEXT_STEP)
        self._obs = None

    # ------------------------------------------------------------------------------ helpers
    def _draw(self, options: dict, key: str, high: int) -> np.ndarray:
        if key in options:
            value = np.broadcast_to(np.asarray(options[key], np.int32), (self.num_envs,))
            if np.any(value < 0) or np.any(value >= high):
                raise ArvlaError(f"reset option {key}={value.tolist()}: each must be in 0..{high - 1}")
            return value.copy()
        return self.np_random.integers(0, high, self.num_envs).astype(np.int32)

    def _fresh(self, options: dict):
        init_index = self._draw(options, "init_index", self.n_init)
        task_index = self._draw(options, "task_index", self.n_tasks)
        return self._reset_fn(jnp.asarray(init_index), jnp.asarray(task_index))

    def _host(self, state) -> tuple[dict, dict]:
        obs = {k: np.asarray(v) for k, v in jax.device_get(state.obs).items()}
        info = jax.device_get({k: state.info[k] for k in ("success", "init_index", "task_index")})
        info = {"success": np.asarray(info["success"], bool), "init_index": np.asarray(info["init_index"]),
                "task_index": np.asarray(info["task_index"]), "elapsed_steps": self._elapsed.copy()}
        self._obs = obs
        return obs, info

    def _merge(self, mask: np.ndarray, new, old):
        """The pytree `new` where `mask` [N] is True, else `old` (one jitted program for every leaf)."""
        return self._merge_fn(jnp.asarray(mask), new, old)

    # ------------------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Every world (or those of `options["reset_mask"]`) at a drawn or given initial state."""
        super().reset(seed=seed)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        fresh = self._fresh(options)
        if mask is None or self._state is None:
            self._state = fresh
            mask = np.ones(self.num_envs, bool)
        else:
            mask = np.asarray(mask, bool).reshape(self.num_envs)
            self._state = self._merge(mask, fresh, self._state)
        self._elapsed[mask] = 0
        self._ended[mask] = False
        return self._host(self._state)

    def step(self, actions):
        """One control period of every world; worlds that ended at the last step are reset instead."""
        if self._state is None:
            raise ArvlaError("step() before reset(): call reset() first")
        actions = np.asarray(actions, np.float32)
        if actions.shape != self.action_space.shape:
            raise ArvlaError(f"actions have shape {actions.shape}; expected {self.action_space.shape}")
        bad = ~np.all(np.isfinite(actions), axis=1)
        if np.any(bad):
            raise ArvlaError(f"non-finite action for world(s) {np.flatnonzero(bad).tolist()}: {actions[bad].tolist()}")
        stepped = self._step_fn(self._state, jnp.asarray(actions))
        resetting = self._ended.copy()
        if np.any(resetting):
            stepped = self._merge(resetting, self._fresh({}), stepped)
        self._state = stepped
        self._elapsed = np.where(resetting, 0, self._elapsed + 1)
        obs, info = self._host(stepped)
        reward = np.where(resetting, 0.0, np.asarray(jax.device_get(stepped.reward), np.float64))
        terminated = ~resetting & np.asarray(jax.device_get(stepped.done) > 0)
        limit = self.max_episode_steps
        truncated = ~resetting & ~terminated & (limit is not None) & (self._elapsed >= (limit or 0))
        self._ended = (terminated | truncated) if self.autoreset else np.zeros(self.num_envs, bool)
        return obs, reward, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One uint8 [H, W, 3] frame per world of `render_camera` (None with render_mode None)."""
        if self.render_mode is None:
            return None
        if self._obs is None:
            raise ArvlaError("render() before reset(): call reset() first")
        frames = self._obs[camera_key(self.render_camera)]
        return tuple(frames[i] for i in range(self.num_envs))


class RobotGymEnv(gymnasium.Env):
    """One world of `env` as a `gymnasium.Env` (a `RobotVectorEnv` of one world without autoreset):
    the caller resets after `terminated` or `truncated`, as Gymnasium's single-env API has it."""

    def __init__(self, env: RobotEnv, *, max_episode_steps: int | None = None, render_mode: str | None = None,
                 render_camera: str | None = None):
        self.vector = RobotVectorEnv(env, 1, max_episode_steps=max_episode_steps, render_mode=render_mode,
                                     render_camera=render_camera, autoreset=False)
        self.metadata = {"render_modes": list(RENDER_MODES), "render_fps": self.vector.metadata["render_fps"]}
        self.render_mode = render_mode
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space

    @staticmethod
    def _one(obs: dict, info: dict) -> tuple[dict, dict]:
        return ({k: v[0] for k, v in obs.items()},
                {k: (bool(v[0]) if k == "success" else int(v[0])) for k, v in info.items()})

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self._one(*self.vector.reset(seed=seed, options=options))

    def step(self, action):
        obs, reward, terminated, truncated, info = self.vector.step(np.asarray(action, np.float32)[None])
        obs, info = self._one(obs, info)
        return obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self) -> np.ndarray | None:
        frames = self.vector.render()
        return None if frames is None else frames[0]
