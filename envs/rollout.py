"""The one closed-loop rollout: an agent acts in one env world for `n_steps` control steps.

Every loop that drives an env goes through `rollout`: policy evaluation, expert tables,
demonstration collection (an expert with motion noise), benchmarks. What differs between them
is the agent (`Agent`) and what is recorded per step (`record`), never the loop.

An agent is a pair of pure functions over a carry of its own (a policy's frame window, an
expert's plan pointer):

    init(state) -> carry
    act(carry, state, key) -> (action, carry, aux)

`key` is the step's key (`None` when the rollout is given no key); `aux` is a dict the recorder
sees (e.g. the clean expert action under motion noise). The rollout is ONE world, unbatched, and
never jitted here: callers `vmap` it over worlds and `jit` at their entry point (STYLE.md habit 3).
With the C backend the physics callback still receives the whole batch at once
(`vmap_method="broadcast_all"`).

Conventions:
  * `stop_on_success`: LIBERO's protocol. Once the goal holds the world is frozen (its state no
    longer changes; physics still runs for it, since a vmapped scan cannot stop one world), and
    `length` counts the steps up to and including the first success. Without it the world runs
    the whole budget, and `length` is the same count (`n_steps` if the goal never held).
  * `sanitize` maps the agent's action before it reaches the env (LIBERO: `unit_clip`);
    `nan_action` records whether the agent's raw action was ever non-finite.
  * World health. A step whose raw action is non-finite anywhere sends `env.hold_action(state)`
    instead (the robots' hold-still action; an env without one gets `sanitize(action)`), and the
    world is marked unhealthy: a NaN never reaches the physics (MuJoCo would zero every control and
    the servos would lurch to q = 0). After each step the world is checked: an env that states a
    `joint_speed_bound` (`JointSpeedBound`, over an `envs.physics.PhysState` pipeline state) by
    `physics_healthy` (finite state and control, joint speeds within the bound, the clock advanced
    by one period), any other env by a NaN/inf check of its pipeline state. `healthy` is False
    when any counted step (with `stop_on_success`, those up to the first success; a frozen world
    is not checked again) had a problem, and `unhealthy_step` is the first such step (-1 if
    none). Healthy worlds run exactly as they would without the check.
  * The per-step keys are `jax.random.split(key, n_steps)`, so a recorded demonstration is a
    function of (key, initial state) alone.
  * `on_step(t)`, when given, is a host function called from inside the compiled scan once per
    control step with the 0-based step index (`jax.experimental.io_callback`, unordered, on
    the unbatched step counter: once per step however many worlds are vmapped). `StepBar` is the
    terminal progress bar built on it. XLA does not write programs with host callbacks to the
    persistent compile cache, so callers pass one only where someone watches (a terminal).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State
from jax.experimental import io_callback
from tqdm import tqdm

from envs.batching import batched_like


class Agent(NamedTuple):
    """What acts in a rollout: `init(state) -> carry`, `act(carry, state, key) -> (action, carry, aux)`."""

    init: Callable[[State], Any]
    act: Callable[[Any, State, jax.Array | None], tuple[jax.Array, Any, dict]]


class Trajectory(NamedTuple):
    """One world's rollout."""

    final: State  # the state after the last step (frozen at first success with stop_on_success)
    carry: Any  # the agent's carry after the last step
    success: jax.Array  # bool []: the goal held after some step
    length: jax.Array  # int32 []: steps up to and including the first success (n_steps if never)
    nan_action: jax.Array  # bool []: the agent's raw action was non-finite at some step
    steps: dict  # what `record` returned, each leaf [n_steps, ...]
    healthy: jax.Array  # bool []: no counted step had a non-finite action or an unhealthy world
    unhealthy_step: jax.Array  # int32 []: 0-based index of the first such step, -1 if none

    @property
    def first_success(self) -> jax.Array:
        """int32 []: 0-based index of the step after which the goal first held, -1 if never."""
        return jnp.where(self.success, self.length - 1, -1)


def unit_clip(action: jax.Array) -> jax.Array:
    """LIBERO's action space: finite and inside [-1, 1] (NaN -> 0, +-inf -> +-1)."""
    return jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class JointSpeedBound:
    """Where an arm's joints are and the speed past which its world counts as broken (not as a
    fast but physical motion): `physics_healthy` checks it."""

    qpos_adr: tuple[int, ...]  # [J] the arm joints' qpos addresses
    dof_adr: tuple[int, ...]  # [J] their qvel addresses
    max_rad_s: tuple[float, ...]  # [J] the bound (rad/s)
    source: str  # one line: where the bound comes from


def physics_healthy(bound: JointSpeedBound, control_dt: float, phys, next_phys) -> jax.Array:
    """bool []: the control period from `phys` to `next_phys` (`envs.physics.PhysState`) stayed
    physical: qpos, qvel and ctrl finite; every arm joint's speed at the period's end and its mean
    speed over the period (|dq| / dt) within `bound`; the clock advanced by one period. The last
    two catch MuJoCo C's silent reset, which puts a diverged world back at qpos0 and time 0 with
    finite values (a jump of the joints and of the clock). A rollout is one episode: a wrapper
    that resets the world inside it (brax's AutoResetWrapper) would read as such a jump."""
    finite = jnp.all(jnp.isfinite(next_phys.qpos)) & jnp.all(jnp.isfinite(next_phys.qvel)) & jnp.all(
        jnp.isfinite(next_phys.ctrl))
    max_rad_s = jnp.asarray(bound.max_rad_s, jnp.float32)
    speed = jnp.abs(next_phys.qvel[jnp.asarray(bound.dof_adr)])
    qpos_adr = jnp.asarray(bound.qpos_adr)
    mean_speed = jnp.abs(next_phys.qpos[qpos_adr] - phys.qpos[qpos_adr]) / control_dt
    slow = jnp.all(speed <= max_rad_s) & jnp.all(mean_speed <= max_rad_s)
    ticked = next_phys.time >= phys.time + 0.5 * control_dt
    return finite & slow & ticked


def _health_check(env) -> Callable[[State, State], jax.Array]:
    """`healthy(state, next_state) -> bool []` for `env` (module docstring, world health)."""
    bound = getattr(env, "joint_speed_bound", None)
    if bound is not None:
        control_dt = env.physics.control_dt
        return lambda state, next_state: physics_healthy(bound, control_dt, state.pipeline_state,
                                                         next_state.pipeline_state)

    def finite(state, next_state):
        leaves = [x for x in jax.tree.leaves(next_state.pipeline_state) if jnp.issubdtype(x.dtype, jnp.inexact)]
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else jnp.bool_(True)

    return finite


def rollout(env, agent: Agent, init_state: State, n_steps: int, *, key: jax.Array | None = None,
            stop_on_success: bool = False, sanitize: Callable[[jax.Array], jax.Array] = jnp.nan_to_num,
            record: Callable[[State, jax.Array, dict, State], dict] | None = None,
            on_step: Callable[[int], None] | None = None) -> Trajectory:
    """Runs `agent` in `env` from `init_state` for `n_steps` control steps (one `lax.scan`).

    `record(state, action, aux, next_state) -> dict` is called every step with the state the agent
    saw, the action sent (after `sanitize`, or the hold action in place of a non-finite one), the
    agent's aux and the state after the step (both frozen after success with `stop_on_success`);
    its leaves stack to [n_steps, ...]. `on_step`: see the module docstring.
    """
    steps = jnp.arange(n_steps, dtype=jnp.int32)
    keys = None if key is None else jax.random.split(key, n_steps)
    hold_action = getattr(env, "hold_action", None)
    health = _health_check(env)

    def body(carry, xs):
        state, agent_carry, done, length, nan, bad_step = carry
        t, step_key = xs
        if on_step is not None:
            io_callback(on_step, None, t, ordered=False)
        action, agent_carry, aux = agent.act(agent_carry, state, step_key)
        bad_action = jnp.any(~jnp.isfinite(action))
        nan = nan | bad_action
        action = sanitize(action)
        if hold_action is not None:
            action = jnp.where(bad_action, jnp.asarray(hold_action(state), action.dtype), action)
        next_state = env.step(state, action)
        problem = bad_action | ~health(state, next_state)
        if stop_on_success:
            problem = problem & ~done
            next_state = jax.tree.map(lambda old, new: jnp.where(done, old, new), state, next_state)
        bad_step = jnp.where((bad_step < 0) & problem, t, bad_step)
        out = {} if record is None else record(state, action, aux, next_state)
        length = jnp.where(done, length, t + 1)
        done = done | next_state.info["success"]
        return (next_state, agent_carry, done, length, nan, bad_step), out

    carry0 = (init_state, agent.init(init_state), jnp.bool_(False), jnp.int32(0), jnp.bool_(False), jnp.int32(-1))
    carry0 = batched_like(carry0, init_state.pipeline_state)  # one batching pass under vmap (envs.batching)
    (final, agent_carry, done, length, nan, bad_step), recorded = jax.lax.scan(body, carry0, (steps, keys))
    return Trajectory(final, agent_carry, done, length, nan, recorded, bad_step < 0, bad_step)


class StepBar:
    """`on_step` for `rollout`: a progress bar over the control steps of every call of the compiled
    program (steps done, rate, ETA) on stderr. The bar opens at a call's first step, so the compile
    before it is not in the ETA, and closes after step `n_steps - 1`. `terminal()` builds one only
    when stderr is a terminal (None otherwise: no callback, and the program stays cacheable)."""

    def __init__(self, desc: str, n_steps: int):
        self.desc, self.n_steps, self.bar = desc, int(n_steps), None

    @classmethod
    def terminal(cls, desc: str, n_steps: int) -> "StepBar | None":
        return cls(desc, n_steps) if sys.stderr.isatty() else None

    def __call__(self, t) -> None:
        t = int(t)
        if t == 0 or self.bar is None:
            self.bar = tqdm(total=self.n_steps, desc=self.desc, unit="step", mininterval=1.0, leave=True)
        self.bar.update(t + 1 - self.bar.n)
        if t + 1 >= self.n_steps:
            self.bar.close()
            self.bar = None


def constant_agent(action: jax.Array) -> Agent:
    """Sends the same action every step (benchmarks)."""
    return Agent(lambda state: (), lambda carry, state, key: (action, carry, {}))


def with_motion_noise(agent: Agent, std: jax.Array | float, mask: jax.Array) -> Agent:
    """DART-style collection: executes `action + std * mask * N(0, 1)` (drawn from the step key)
    and hands the clean action on as `aux["label"]`. `std` may be traced (one compile serves
    several noise levels)."""

    def act(carry, state, key):
        action, carry, aux = agent.act(carry, state, key)
        noisy = action + std * mask * jax.random.normal(key, action.shape)
        return noisy, carry, {**aux, "label": action}

    return agent._replace(act=act)
