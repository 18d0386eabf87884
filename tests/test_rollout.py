"""envs.rollout: the one closed-loop scan's conventions, on a tiny pure-JAX env.

The fake env is a point on a line: `x += action[0]` each step, success once x >= GOAL. Its
state is a brax `State`, so the rollout sees exactly what it sees from the robots' envs.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from envs.rollout import Agent, constant_agent, rollout, unit_clip, with_motion_noise

GOAL = 3.0
STEPS = 6


class LineEnv:
    """x += action[0]; success while x >= goal (float32 scalars)."""

    def __init__(self, goal: float = GOAL):
        self.goal = goal

    def reset(self, x0: float = 0.0) -> State:
        x = jnp.float32(x0)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=x, obs={"x": x}, reward=zero, done=zero, metrics={},
                     info={"success": x >= self.goal})

    def step(self, state: State, action: jax.Array) -> State:
        x = state.pipeline_state + action[0]
        return state.replace(pipeline_state=x, obs={"x": x}, info={"success": x >= self.goal})


def _record_x(state, action, aux, next_state):
    return {"x": state.pipeline_state, "next_x": next_state.pipeline_state, "action": action}


def _run(agent, n_steps=STEPS, goal=GOAL, **kw):
    env = LineEnv(goal)
    return jax.jit(lambda s: rollout(env, agent, s, n_steps, **kw))(env.reset())


def test_stop_on_success_freezes_the_world_and_counts_to_the_first_success():
    tr = _run(constant_agent(jnp.array([1.0, 0.0])), stop_on_success=True, record=_record_x)
    assert bool(tr.success) and int(tr.length) == 3  # x = 3 after the third step
    assert float(tr.final.pipeline_state) == 3.0  # frozen from then on
    # record sees the pre-step and the post-step state (both frozen after the success)
    np.testing.assert_array_equal(tr.steps["x"], [0, 1, 2, 3, 3, 3])
    np.testing.assert_array_equal(tr.steps["next_x"], [1, 2, 3, 3, 3, 3])
    assert tr.steps["action"].shape == (STEPS, 2)


def test_without_stop_the_world_runs_on_and_length_is_the_same():
    tr = _run(constant_agent(jnp.array([1.0, 0.0])), record=_record_x)
    assert bool(tr.success) and int(tr.length) == 3
    assert float(tr.final.pipeline_state) == STEPS
    np.testing.assert_array_equal(tr.steps["x"], np.arange(STEPS))
    np.testing.assert_array_equal(tr.steps["next_x"], np.arange(1, STEPS + 1))


def test_first_success_is_zero_based_and_minus_one_when_never():
    hit = _run(constant_agent(jnp.array([1.0, 0.0])))
    assert int(hit.first_success) == int(hit.length) - 1 == 2
    miss = _run(constant_agent(jnp.array([1.0, 0.0])), goal=100.0)
    assert not bool(miss.success) and int(miss.length) == STEPS and int(miss.first_success) == -1
    assert miss.steps == {}  # nothing recorded without `record`


def _nan_at(step_with_nan: int, value=jnp.nan) -> Agent:
    """Sends [1, 0], but [value, 0] at step `step_with_nan`; its carry counts the steps."""
    def act(t, state, key):
        action = jnp.where(t == step_with_nan, jnp.array([value, 0.0]), jnp.array([1.0, 0.0]))
        return action, t + 1, {}
    return Agent(lambda state: jnp.int32(0), act)


def test_nan_action_flag_and_sanitize():
    tr = _run(_nan_at(1), record=_record_x)
    assert bool(tr.nan_action)
    np.testing.assert_array_equal(tr.steps["action"][1], [0.0, 0.0])  # default sanitize: nan_to_num
    assert np.all(np.isfinite(tr.steps["next_x"]))
    assert int(tr.carry) == STEPS  # the agent's carry after the last step
    # the flag is kept over every step, also after a frozen success
    late = _run(_nan_at(5), stop_on_success=True)
    assert bool(late.success) and int(late.length) == 3 and bool(late.nan_action)
    assert not bool(_run(_nan_at(99)).nan_action)
    # a custom sanitize is what reaches the env and the recorder
    clipped = _run(_nan_at(0, 5.0), sanitize=unit_clip, record=_record_x)
    np.testing.assert_array_equal(clipped.steps["action"][0], [1.0, 0.0])
    assert not bool(clipped.nan_action)
    np.testing.assert_array_equal(unit_clip(jnp.array([jnp.nan, jnp.inf, -jnp.inf, 0.5, -3.0])),
                                  [0.0, 1.0, -1.0, 0.5, -1.0])


def _key_agent() -> Agent:
    def act(carry, state, key):
        return jnp.array([1.0, 0.0]), carry, ({} if key is None else {"key": key})
    return Agent(lambda state: (), act)


def test_step_keys_are_split_of_the_rollout_key():
    key = jax.random.PRNGKey(7)
    tr = _run(_key_agent(), key=key, record=lambda s, a, aux, s1: aux)
    np.testing.assert_array_equal(tr.steps["key"], jax.random.split(key, STEPS))
    assert _run(_key_agent(), record=lambda s, a, aux, s1: aux).steps == {}  # no key: the agent sees None


def test_with_motion_noise_labels_the_clean_action():
    clean = jnp.array([1.0, 0.25])
    mask = jnp.array([1.0, 0.0])
    key = jax.random.PRNGKey(3)
    agent = with_motion_noise(constant_agent(clean), 0.1, mask)
    tr = _run(agent, key=key, record=lambda s, a, aux, s1: {"action": a, "label": aux["label"]})
    np.testing.assert_array_equal(tr.steps["label"], np.broadcast_to(clean, (STEPS, 2)))
    noise = jax.vmap(lambda k: 0.1 * mask * jax.random.normal(k, (2,)))(jax.random.split(key, STEPS))
    np.testing.assert_array_equal(tr.steps["action"], clean + noise)
    np.testing.assert_array_equal(tr.steps["action"][:, 1], 0.25)  # masked: never noisy
    assert np.all(tr.steps["action"][:, 0] != 1.0)
    # a traced std: one compile serves every noise level
    run = jax.jit(lambda std: rollout(LineEnv(), with_motion_noise(constant_agent(clean), std, mask),
                                      LineEnv().reset(), STEPS, key=key).final.pipeline_state)
    assert float(run(jnp.float32(0.0))) == pytest.approx(STEPS * 1.0)
    assert float(run(jnp.float32(0.1))) != pytest.approx(STEPS * 1.0)


def test_vmapped_over_worlds():
    env = LineEnv()
    tr = jax.jit(jax.vmap(lambda x0: rollout(env, constant_agent(jnp.array([1.0, 0.0])), env.reset(x0), STEPS,
                                             stop_on_success=True)))(jnp.array([0.0, 2.5, -10.0]))
    np.testing.assert_array_equal(tr.length, [3, 1, STEPS])
    np.testing.assert_array_equal(tr.success, [True, True, False])
    np.testing.assert_array_equal(tr.final.pipeline_state, [3.0, 3.5, -4.0])
