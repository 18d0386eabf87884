"""envs.rollout: the one closed-loop scan's conventions, on a tiny pure-JAX env.

The fake env is a point on a line: `x += action[0]` each step, success once x >= GOAL. Its
state is a brax `State`, so the rollout sees exactly what it sees from the robots' envs.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from envs import physics as phys_lib
from envs.libero.env import EnvConfig, LiberoEnv
from envs.rollout import Agent, StepBar, constant_agent, physics_healthy, rollout, unit_clip, with_motion_noise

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


def test_on_step_is_called_once_per_step_in_order_however_many_worlds():
    env, seen = LineEnv(), []
    run = jax.jit(jax.vmap(lambda x0: rollout(env, constant_agent(jnp.array([1.0, 0.0])), env.reset(x0), STEPS,
                                              on_step=lambda t: seen.append(int(t))).length))
    np.testing.assert_array_equal(run(jnp.zeros(5)), [3] * 5)  # the hook changes nothing
    jax.effects_barrier()
    assert sorted(seen) == list(range(STEPS))  # once per step, not once per world
    seen.clear()
    run(jnp.zeros(5))  # the second call of the same program reports again
    jax.effects_barrier()
    assert sorted(seen) == list(range(STEPS))


def test_step_bar_counts_every_step_and_closes_after_the_last(capsys):
    bar = StepBar("steps", STEPS)
    env = LineEnv()
    run = jax.jit(lambda x0: rollout(env, constant_agent(jnp.array([1.0, 0.0])), env.reset(x0), STEPS,
                                     on_step=bar).length)
    for _ in range(2):
        run(jnp.float32(0.0))
        jax.effects_barrier()
        assert bar.bar is None  # closed after step STEPS - 1
    err = capsys.readouterr().err
    assert err.count(f"{STEPS}/{STEPS}") == 2  # one finished bar per call


# ------------------------------------------------------------------------------------------------
# world health: a non-finite action is replaced by the env's hold action, broken physics is flagged


class HoldLineEnv(LineEnv):
    """LineEnv with a hold-still action ([0, 7]: no motion, 7 marks it) and physics that break
    (x becomes NaN) past x = 100."""

    def hold_action(self, state):
        return jnp.array([0.0, 7.0])

    def step(self, state, action):
        nxt = super().step(state, action)
        x = jnp.where(nxt.pipeline_state > 100.0, jnp.nan, nxt.pipeline_state)
        return nxt.replace(pipeline_state=x, obs={"x": x})


def _run_in(env, agent, n_steps=STEPS, **kw):
    return jax.jit(lambda s: rollout(env, agent, s, n_steps, **kw))(env.reset())


def test_nan_action_is_replaced_by_the_hold_action_and_the_world_flagged():
    tr = _run_in(HoldLineEnv(), _nan_at(1), record=_record_x)
    np.testing.assert_array_equal(tr.steps["action"][1], [0.0, 7.0])   # the hold action, not NaN
    np.testing.assert_array_equal(tr.steps["next_x"], [1, 1, 2, 3, 4, 5])  # held still for that step
    assert bool(tr.nan_action) and not bool(tr.healthy) and int(tr.unhealthy_step) == 1
    clean = _run_in(HoldLineEnv(), _nan_at(99))
    assert bool(clean.healthy) and int(clean.unhealthy_step) == -1 and not bool(clean.nan_action)
    # an env without a hold action gets `sanitize`'s action, and is flagged all the same
    plain = _run(_nan_at(2), record=_record_x)
    np.testing.assert_array_equal(plain.steps["action"][2], [0.0, 0.0])
    assert not bool(plain.healthy) and int(plain.unhealthy_step) == 2


def test_broken_physics_is_flagged_at_its_first_step():
    tr = _run_in(HoldLineEnv(goal=1e9), _nan_at(2, 1000.0), record=_record_x)   # a finite action breaks it
    assert np.isnan(tr.steps["next_x"][2]) and not bool(tr.nan_action)
    assert not bool(tr.healthy) and int(tr.unhealthy_step) == 2
    # the plain env (no hold action, no bound): NaN/inf anywhere in its pipeline state
    inf = _run(constant_agent(jnp.array([2e38, 0.0])))   # x overflows float32 at the second step
    assert not bool(inf.nan_action) and not bool(inf.healthy) and int(inf.unhealthy_step) == 1


def test_health_counts_the_steps_up_to_the_first_success_with_stop():
    late = _run_in(HoldLineEnv(), _nan_at(5), stop_on_success=True)   # success after step 3, NaN at 5
    assert bool(late.success) and bool(late.nan_action) and bool(late.healthy) and int(late.unhealthy_step) == -1
    early = _run_in(HoldLineEnv(), _nan_at(1), stop_on_success=True)
    assert bool(early.success) and int(early.length) == 4 and not bool(early.healthy)
    assert int(early.unhealthy_step) == 1
    worlds = jax.jit(jax.vmap(lambda x0: rollout(HoldLineEnv(), _nan_at(1), HoldLineEnv().reset(x0), STEPS,
                                                 stop_on_success=True)))(jnp.array([0.0, 2.5]))
    np.testing.assert_array_equal(worlds.healthy, [False, True])   # the second succeeded before the NaN
    np.testing.assert_array_equal(worlds.unhealthy_step, [1, -1])


def test_on_step_is_called_once_per_step_in_order_however_many_worlds():
    env, seen = LineEnv(), []
    run = jax.jit(jax.vmap(lambda x0: rollout(env, constant_agent(jnp.array([1.0, 0.0])), env.reset(x0), STEPS,
                                              on_step=lambda t: seen.append(int(t))).length))
    np.testing.assert_array_equal(run(jnp.zeros(5)), [3] * 5)  # the hook changes nothing
    jax.effects_barrier()
    assert sorted(seen) == list(range(STEPS))  # once per step, not once per world
    seen.clear()
    run(jnp.zeros(5))  # the second call of the same program reports again
    jax.effects_barrier()
    assert sorted(seen) == list(range(STEPS))


def test_step_bar_counts_every_step_and_closes_after_the_last(capsys):
    bar = StepBar("steps", STEPS)
    env = LineEnv()
    run = jax.jit(lambda x0: rollout(env, constant_agent(jnp.array([1.0, 0.0])), env.reset(x0), STEPS,
                                     on_step=bar).length)
    for _ in range(2):
        run(jnp.float32(0.0))
        jax.effects_barrier()
        assert bar.bar is None  # closed after step STEPS - 1
    err = capsys.readouterr().err
    assert err.count(f"{STEPS}/{STEPS}") == 2  # one finished bar per call


# ------------------------------------------------------------------------------------------------
# world health on the Franka (MuJoCo C, render off)

HOLD_STEPS = 5
NOOP = [0.0] * 6 + [-1.0]


@pytest.fixture(scope="module")
def franka():
    """libero_spatial/0 and one jitted, vmapped rollout of worlds replaying action tables [W, T, 7]
    from their own initial states; records the arm's joints and the controls after each step."""
    env = LiberoEnv(EnvConfig(render=False))
    dof = jnp.asarray(env.joint_speed_bound.dof_adr)

    def world(actions, state):
        agent = Agent(lambda s: jnp.int32(0), lambda t, s, key: (actions[t], t + 1, {}))
        record = lambda s, a, aux, s1: {"qpos": s1.pipeline_state.qpos, "arm_qvel": s1.pipeline_state.qvel[dof],
                                        "ctrl": s1.pipeline_state.ctrl, "action": a}
        return rollout(env, agent, state, HOLD_STEPS, sanitize=unit_clip, record=record)

    return env, jax.jit(jax.vmap(world)), jax.jit(env.reset_to)(0)


def test_franka_nan_action_holds_still_and_a_blown_up_world_is_flagged(franka):
    env, run, state = franka
    nan = float("nan")
    actions = jnp.asarray([[NOOP] * HOLD_STEPS,                      # 0: healthy, holds still
                           [NOOP[:6] + [nan]] * HOLD_STEPS,          # 1: NaN in the gripper only
                           [[nan] + NOOP[1:]] * HOLD_STEPS,          # 2: NaN in the arm
                           [NOOP] * HOLD_STEPS,                      # 3: NaN joint velocity: diverges
                           [NOOP] * HOLD_STEPS], jnp.float32)        # 4: a huge finite joint velocity
    states = jax.tree.map(lambda x: jnp.stack([x] * 5), state)
    qvel = states.pipeline_state.qvel
    dof0 = env.joint_speed_bound.dof_adr[0]
    qvel = qvel.at[3, dof0].set(jnp.nan).at[4, dof0].set(1e6)
    states = states.replace(pipeline_state=states.pipeline_state.replace(qvel=qvel))
    tr = jax.device_get(run(actions, states))
    np.testing.assert_array_equal(tr.healthy, [True, False, False, False, False])
    np.testing.assert_array_equal(tr.unhealthy_step, [-1, 0, 0, 0, 0])
    np.testing.assert_array_equal(tr.nan_action, [False, True, True, False, False])
    # the NaN worlds were sent the hold action (no motion, gripper command kept: open), so they
    # replay the healthy no-op world exactly: no lurch toward q = 0
    np.testing.assert_array_equal(tr.steps["action"][1], tr.steps["action"][0])
    np.testing.assert_array_equal(tr.steps["action"][2], tr.steps["action"][0])
    for w in (1, 2):
        np.testing.assert_array_equal(tr.steps["qpos"][w], tr.steps["qpos"][0])
        np.testing.assert_array_equal(tr.steps["ctrl"][w], tr.steps["ctrl"][0])
    bound = np.asarray(env.joint_speed_bound.max_rad_s)
    assert np.all(np.abs(tr.steps["arm_qvel"][:3]) < bound)
    assert np.all(np.isfinite(tr.steps["ctrl"][:3]))
    # MuJoCo C resets a diverged world to a finite state and runs on: only the flag tells
    assert np.all(np.isfinite(tr.final.pipeline_state.qpos[3]))


def test_the_speed_bound_catches_the_lurch_of_zeroed_controls(franka):
    """What a NaN control used to do: MuJoCo zeroes every control and the servos drive to q = 0."""
    env, _, state = franka
    bound, dt = env.joint_speed_bound, env.physics.control_dt
    phys, flags, speeds = state.pipeline_state, [], []
    for _ in range(HOLD_STEPS):
        nxt = phys_lib.step(env.physics, phys, jnp.zeros(env.mj_model.nu))
        flags.append(bool(physics_healthy(bound, dt, phys, nxt)))
        speeds.append(np.abs(np.asarray(nxt.qvel)[list(bound.dof_adr)]))
        phys = nxt
    assert np.max(speeds) > max(bound.max_rad_s) and not all(flags), (np.max(speeds, axis=1), flags)
    assert not bool(physics_healthy(bound, dt, phys, phys))   # the clock did not advance
    assert "franka_ros" in bound.source
