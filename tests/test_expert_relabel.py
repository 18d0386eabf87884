"""The experts' memory rebuilt from the state (envs.libero.expert_resume, envs.so101.expert_resume).

One compiled program per robot (module fixtures, MuJoCo C, no rendering) runs a few worlds, each
ONE rollout whose agent is random motion for `k` steps and then the expert with its memory
rebuilt from the state at the switch (`switched_agent`; k = 0: the expert from reset). Every step
records the memory the expert acted with and the memory rebuilt from that step's state, so the
tests compare: the rebuild at reset is `expert_init()`; along the expert's own episode the
rebuild agrees with its memory wherever it carries an object (and pulls a drawer); at a state
random motion reached the expert acts with the rebuild, and finishes the task from there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.libero import expert_resume
from envs.libero import experts as libero_ex
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.expert_resume import expert_label, expert_state_from, resumed_expert_agent, switched_agent
from envs.libero.experts import task_expert
from envs.rollout import Agent, rollout, unit_clip
from envs.so101 import expert_resume as so101_resume
from envs.so101 import experts as so101_ex
from envs.so101.env import So101Env, So101EnvConfig

PREFIX = 20
# bowl on the plate (pick_place), open the middle drawer, open the top drawer and put the bowl in it
LIBERO_TASKS = ("libero_goal/8", "libero_goal/0", "libero_goal/3")


def _random_agent(n: int, scale: float) -> Agent:
    """Smoothed random actions [n] (the benchmark's kind of disturbance)."""
    def act(last, state, key):
        action = jnp.clip(0.8 * last + scale * jax.random.normal(key, (n,)), -1.0, 1.0)
        return action, action, {}
    return Agent(lambda state: jnp.zeros(n, jnp.float32), act)


def _or_stateless(agent: Agent, cfg, row, stateless) -> Agent:
    """`agent`, or where `stateless` (a traced bool) the expert whose memory is rebuilt from every
    state it acts at (`expert_label`, what DAgger's rebuilt labels are); `agent` still runs."""
    def act(carry, state, key):
        action, carry, aux = agent.act(carry, state, key)
        return jnp.where(stateless, expert_label(cfg, row, state.pipeline_state), action), carry, aux
    return Agent(agent.init, act)


def _record(rebuild, geometry=None):
    def record(state, action, aux, next_state):
        out = {"driven": aux["then_carry"], "rebuilt": rebuild(state), "action": action,
               "success": next_state.info["success"], "qpos": state.pipeline_state.qpos,
               "qvel": state.pipeline_state.qvel}
        if geometry is not None:
            out["geometry"] = geometry(state.pipeline_state)
        return out
    return record


def _grasp_geometry(cfg, row, phys):
    """[3]: the TCP's horizontal distance from the first row's grasp point, its height over that
    point, and its depth below the row's approach height."""
    tcp = phys.site_xpos[cfg.tcp_site]
    grasp, _ = libero_ex._grasp_frame(cfg, row, phys, phys.site_xmat[cfg.tcp_site][:, 1])
    approach_z = phys.xpos[row.obj][2] + row.approach_dz
    return jnp.stack([jnp.linalg.norm((grasp - tcp)[:2]), tcp[2] - grasp[2], approach_z - tcp[2]])


@pytest.fixture(scope="module")
def libero():
    env = LiberoEnv(EnvConfig(tasks=LIBERO_TASKS, render=False))
    cfg, plans = task_expert(env)
    n_steps = PREFIX + env.task.max_steps

    def world(task_id, prefix, stateless, key):
        state = env.reset_to(0, task_index=task_id)
        row = jax.tree.map(lambda x: x[task_id], plans)
        agent = _or_stateless(switched_agent(_random_agent(7, 0.45), resumed_expert_agent(cfg, row), prefix),
                              cfg, row, stateless)
        record = _record(lambda s: expert_state_from(cfg, row, s.pipeline_state),
                         lambda phys: _grasp_geometry(cfg, libero_ex._row(row, 0), phys))
        return rollout(env, agent, state, n_steps, key=key, sanitize=unit_clip, record=record).steps

    # worlds: the resumed expert from reset on the first two tasks (prefix 0: the expert's own
    # episode, its memory rebuilt once, at reset), then random motion for PREFIX steps followed by
    # the resumed expert: four on the bowl, two on the drawer; then the stateless expert (its
    # memory rebuilt at every step, DAgger's labeller driving) on the bowl and on drawer-then-bowl
    task = jnp.array([0, 1, 0, 0, 0, 0, 1, 1, 0, 2])
    prefix = jnp.array([0, 0] + [PREFIX] * 6 + [0, 0])
    stateless = jnp.arange(task.shape[0]) >= 8
    out = jax.jit(jax.vmap(world))(task, prefix, stateless, jax.random.split(jax.random.PRNGKey(0), task.shape[0]))
    return env, cfg, plans, jax.tree.map(np.asarray, out)


def _steady(phases: np.ndarray, phase: int) -> np.ndarray:
    """Steps in `phase` that stay in it at the next step (not the step whose done test fires)."""
    return np.flatnonzero((phases[:-1] == phase) & (phases[1:] == phase))


def _same_memory(out, world: int, steps: np.ndarray) -> None:
    """The rebuilt (row, phase) is the driven expert's at `steps` of `world` (the timer is 0, not the
    driven count: it only ends a phase stuck for max_phase_steps, and no action reads it)."""
    for field in ("step", "phase"):
        np.testing.assert_array_equal(getattr(out["rebuilt"], field)[world, steps],
                                      getattr(out["driven"], field)[world, steps])


def test_libero_rebuild_at_reset_is_expert_init(libero):
    """Rebuilt at every reset state: (0, 0, 0), so the resumed expert from reset IS the expert."""
    _, _, _, out = libero
    for field in ("step", "phase", "timer"):
        assert np.all(getattr(out["rebuilt"], field)[:, 0] == 0)


def test_libero_rebuild_continues_the_carry_and_the_pull(libero):
    """Wherever the expert carries the bowl (CARRY, but for its last CARRY step, whose done test
    fires) and its fingers have stopped closing, the rebuild is (row 0, CARRY); at carry steps
    where they still close, CLOSE (the grip is not yet firm: the rebuild waits for it); wherever
    it pulls the drawer, (row 0, D_MOVE)."""
    _, cfg, _, out = libero
    carry = _steady(out["driven"].phase[0], libero_ex.CARRY)
    closing = out["qvel"][0, carry][:, list(cfg.finger_dof_adr)].mean(axis=1) <= -expert_resume.SETTLED_MPS
    assert closing.sum() <= 3, closing          # only the first carry steps, just after the lift
    np.testing.assert_array_equal(out["rebuilt"].phase[0, carry[closing]], libero_ex.CLOSE)
    carry = carry[~closing]
    pull = _steady(out["driven"].phase[1], libero_ex.D_MOVE)
    assert carry.size >= 5 and pull.size >= 3
    _same_memory(out, 0, carry)
    _same_memory(out, 1, pull)
    assert np.all(out["rebuilt"].phase[0, carry] == libero_ex.CARRY)
    assert np.all(out["rebuilt"].phase[1, pull] == libero_ex.D_MOVE)


def test_libero_rebuild_converges_on_the_grasp_from_beside_its_line(libero):
    """A hand off the expert's descent line -- the bowl moved 1.8 cm under a hand that was coming
    down onto it, so the hand is 8 mm to 3 cm beside the grasp point, between it and the approach
    height, fingers open -- is rebuilt as DESCEND: the label centres and turns the hand at its
    height and never sends it back up to the hover point (APPROACH), which, as a label at every
    step of a policy descending a little off the line, teaches the policy to rise over the bowl."""
    env, cfg, plans, out = libero
    row = jax.tree.map(lambda x: x[0], plans)
    descend = _steady(out["driven"].phase[0], libero_ex.DESCEND)
    high = descend[out["geometry"][0, descend, 1] > 0.03]        # still above the rim
    assert high.size >= 4
    frames = high[np.linspace(0, high.size - 1, 4).astype(int)]
    adr = int(env.mj_model.jnt_qposadr[env.mj_model.body_jntadr[int(row.obj[0])]])
    angles = np.arange(4) * np.pi / 2 + np.pi / 4
    qpos = np.repeat(out["qpos"][0, frames], angles.size, axis=0)
    qpos[:, adr:adr + 2] += 0.018 * np.tile(np.stack([np.cos(angles), np.sin(angles)], 1), (frames.size, 1))
    first = libero_ex._row(row, 0)

    def rebuilt(q):
        phys = env.reset_to(0, task_index=0, qpos=q).pipeline_state
        return expert_state_from(cfg, row, phys).phase, expert_label(cfg, row, phys), _grasp_geometry(cfg, first, phys)

    phase, label, geometry = map(np.asarray, jax.jit(jax.vmap(rebuilt))(jnp.asarray(qpos)))
    beside = ((geometry[:, 0] > cfg.pos_tol_m) & (geometry[:, 0] < 0.03) & (geometry[:, 1] >= -0.01)
              & (geometry[:, 2] >= -cfg.pos_tol_m))
    assert beside.sum() >= 12, geometry
    np.testing.assert_array_equal(phase[beside], libero_ex.DESCEND)
    assert np.all(label[beside, 2] <= 0.05), label[beside, 2]     # holds its height or comes down
    assert np.all(label[beside, 6] == -1.0)                       # fingers open
    assert np.all(np.abs(label[beside, :2]).max(axis=1) > 0.05)   # and moves sideways, onto the line


def test_libero_label_at_a_random_state_is_expert_step_with_the_rebuilt_memory(libero):
    env, cfg, plans, out = libero
    # at the switch the expert acts with the memory rebuilt at that state: its action is
    # expert_step(rebuilt) and is finite
    switch = np.arange(2, 8)
    np.testing.assert_array_equal(out["driven"].step[switch, PREFIX], out["rebuilt"].step[switch, PREFIX])
    np.testing.assert_array_equal(out["driven"].phase[switch, PREFIX], out["rebuilt"].phase[switch, PREFIX])
    assert np.all(np.isfinite(out["action"][switch, PREFIX]))
    # the pure form: expert_label with no memory rebuilds it (at a reset state: expert_init())
    row = jax.tree.map(lambda x: x[0], plans)

    def labels(init_index):
        phys = env.reset_to(init_index, task_index=0).pipeline_state
        return expert_label(cfg, row, phys), libero_ex.expert_step(cfg, row, phys, libero_ex.expert_init())[0]

    a, b = jax.jit(labels)(3)
    assert np.all(np.isfinite(np.asarray(a))) and np.abs(np.asarray(a)).max() > 0.1
    np.testing.assert_array_equal(a, b)


def test_libero_expert_finishes_from_random_states(libero):
    _, _, _, out = libero
    after = out["success"][:, PREFIX:].any(axis=1)
    assert not out["success"][2:, :PREFIX].any()
    assert after[:2].all()
    assert after[2:6].sum() >= 3, after     # bowl on the plate: 4 worlds disturbed for 20 steps
    assert after[6:8].sum() >= 1, after     # the drawer: 2 worlds


def test_libero_stateless_expert_releases_backs_away_and_finishes_its_rows(libero):
    """Rebuilt at every step (no memory of its own), the expert still runs each row to its end:
    on the bowl it lowers, lets go (RELEASE) and rises (RETREAT) until the row is done; on the top
    drawer it goes in to the handle (D_INSERT), closes round it (D_CLOSE), pulls (D_MOVE), lets
    go and backs away, then puts the bowl in the drawer. Both succeed."""
    _, _, _, out = libero
    assert out["success"][8].any() and out["success"][9].any(), out["success"][8:].any(axis=1)
    rows, phases = out["rebuilt"].step, out["rebuilt"].phase
    bowl = set(phases[8][rows[8] == 0].tolist())
    assert {libero_ex.LOWER, libero_ex.RELEASE, libero_ex.RETREAT} <= bowl, bowl
    assert rows[8, -1] == 3          # every row of the plan done (its rows are padded to 3)
    drawer = set(phases[9][rows[9] == 0].tolist())
    assert {libero_ex.D_INSERT, libero_ex.D_CLOSE, libero_ex.D_MOVE, libero_ex.D_RETREAT} <= drawer, drawer
    assert {libero_ex.RELEASE, libero_ex.RETREAT} <= set(phases[9][rows[9] == 1].tolist())
    # the stateless expert's row index never steps back once the next row has begun its grasp
    begun = np.flatnonzero((rows[9] == 1) & (phases[9] >= libero_ex.CLOSE))
    assert begun.size and np.all(rows[9, begun[0]:] >= 1)


@pytest.fixture(scope="module")
def so101():
    env = So101Env(So101EnvConfig(task="sort_blocks", render=False))
    plan = so101_ex.plan_for(env.task.name)
    cfg = so101_ex.ExpertConfig(control_hz=env.cfg.control_hz)
    n_steps = PREFIX + 300   # the expert sorts both cubes in about 130 steps
    info = env.scene

    def random_joints(last, state, key):
        delta = 0.8 * last + jnp.array([0.02] * 5 + [0.1]) * jax.random.normal(key, (6,))
        return state.pipeline_state.ctrl[jnp.asarray(info.robot_actuators)] + delta, delta, {}

    def world(init_index, prefix, key):
        state = env.reset_to(init_index)
        agent = switched_agent(Agent(lambda s: jnp.zeros(6, jnp.float32), random_joints),
                               so101_resume.resumed_expert_agent(cfg, plan, info), prefix)
        record = _record(lambda s: so101_resume.expert_state_from(
            cfg, plan, info, so101_resume.resynced(info, s.pipeline_state), s.info["goal"]))
        return rollout(env, agent, state, n_steps, key=key, record=record).steps

    init = jnp.array([0, 0, 1, 2, 3])
    prefix = jnp.array([0] + [PREFIX] * 4)
    out = jax.jit(jax.vmap(world))(init, prefix, jax.random.split(jax.random.PRNGKey(1), init.shape[0]))
    out["driven"], out["first"] = out["driven"]  # the resumed agent's carry: (memory, first step)
    return jax.tree.map(np.asarray, out)


def test_so101_rebuild_at_reset_and_along_the_expert(so101):
    """sort_blocks (two primitives): rebuilt (0, 0, 0) at reset; while the expert carries either
    cube the rebuild is (that primitive, CARRY)."""
    assert np.all(so101["rebuilt"].step[:, 0] == 0) and np.all(so101["rebuilt"].phase[:, 0] == 0)
    carry = _steady(so101["driven"].phase[0], so101_ex.CARRY)
    assert carry.size >= 5
    assert set(so101["driven"].step[0, carry].tolist()) == {0, 1}
    _same_memory(so101, 0, carry)


def test_so101_expert_finishes_from_random_states(so101):
    np.testing.assert_array_equal(so101["driven"].phase[1:, PREFIX], so101["rebuilt"].phase[1:, PREFIX])
    assert np.all(np.isfinite(so101["action"][1:, PREFIX]))
    assert not so101["success"][1:, :PREFIX].any()
    assert so101["success"][:, PREFIX:].any(axis=1).sum() >= 4, so101["success"].any(axis=1)


def test_so101_plans_from_the_measured_joints_where_the_command_ran_away(so101):
    """`resynced`: an arm command more than RESYNC_RAD from its measured joint is replaced by the
    measured position; commands within it, and the jaw's, stay; the resumed agent does it on its
    first step only."""
    env = So101Env(So101EnvConfig(task="sort_blocks", render=False))
    info = env.scene
    phys = env.reset_to(0).pipeline_state
    act, adr = np.asarray(info.robot_actuators), np.asarray(info.robot_qpos_adr)
    off = np.array([0.3, -0.1, -0.4, 0.0, 0.16, 0.5], np.float32)
    ctrl = np.asarray(phys.ctrl).copy()
    ctrl[act] = np.asarray(phys.qpos)[adr] + off
    got = np.asarray(so101_resume.resynced(info, phys.replace(ctrl=jnp.asarray(ctrl))).ctrl)[act]
    q = np.asarray(phys.qpos)[adr]
    want = np.where(np.abs(off) > so101_resume.RESYNC_RAD, q, q + off)
    want[5] = q[5] + off[5]  # the jaw is never resynced
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert so101["first"][1:, PREFIX].all() and not so101["first"][1:, PREFIX + 1].any()
