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
  * The per-step keys are `jax.random.split(key, n_steps)`, so a recorded demonstration is a
    function of (key, initial state) alone.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State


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

    @property
    def first_success(self) -> jax.Array:
        """int32 []: 0-based index of the step after which the goal first held, -1 if never."""
        return jnp.where(self.success, self.length - 1, -1)


def unit_clip(action: jax.Array) -> jax.Array:
    """LIBERO's action space: finite and inside [-1, 1] (NaN -> 0, +-inf -> +-1)."""
    return jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)


def rollout(env, agent: Agent, init_state: State, n_steps: int, *, key: jax.Array | None = None,
            stop_on_success: bool = False, sanitize: Callable[[jax.Array], jax.Array] = jnp.nan_to_num,
            record: Callable[[State, jax.Array, dict, State], dict] | None = None) -> Trajectory:
    """Runs `agent` in `env` from `init_state` for `n_steps` control steps (one `lax.scan`).

    `record(state, action, aux, next_state) -> dict` is called every step with the state the agent
    saw, the action sent (after `sanitize`), the agent's aux and the state after the step (both
    frozen after success with `stop_on_success`); its leaves stack to [n_steps, ...].
    """
    steps = jnp.arange(n_steps, dtype=jnp.int32)
    keys = None if key is None else jax.random.split(key, n_steps)

    def body(carry, xs):
        state, agent_carry, done, length, nan = carry
        t, step_key = xs
        action, agent_carry, aux = agent.act(agent_carry, state, step_key)
        nan = nan | jnp.any(~jnp.isfinite(action))
        action = sanitize(action)
        next_state = env.step(state, action)
        if stop_on_success:
            next_state = jax.tree.map(lambda old, new: jnp.where(done, old, new), state, next_state)
        out = {} if record is None else record(state, action, aux, next_state)
        length = jnp.where(done, length, t + 1)
        done = done | next_state.info["success"]
        return (next_state, agent_carry, done, length, nan), out

    carry0 = (init_state, agent.init(init_state), jnp.bool_(False), jnp.int32(0), jnp.bool_(False))
    (final, agent_carry, done, length, nan), recorded = jax.lax.scan(body, carry0, (steps, keys))
    return Trajectory(final, agent_carry, done, length, nan, recorded)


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
