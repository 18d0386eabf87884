"""Property-based fuzzing (hypothesis) of the simulation's reliability guarantees.

Every property states what must come out of random, often hostile, input: a correct, finite
result, checked against an independent statement of the rule:
  * env step: random action tables with NaN, +-inf, huge, tiny and ordinary entries in random
    worlds, through `envs.rollout.rollout` (LIBERO's Franka with the evaluator's `unit_clip`, the
    SO-101 in its unbounded end-effector delta mode), from stored initial states with nudged arm
    joints: physics stays finite, a world given a non-finite action is flagged and held still, a
    world given only finite actions stays healthy and runs bit for bit as it does without the bad
    worlds beside it;
  * LIBERO's goal predicates (both the static form and the traced goal table) and SO-101's, near
    every threshold, against float64 NumPy restatements of their rules.
Hypothesis draws only values for fixed shapes, so each env compiles one program for the module;
the profile is derandomized, so CI sees the same examples on every run. The files and the
command line are fuzzed in tests/test_fuzz_io.py.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from envs.libero import predicates as P
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.tasks import goal_table as goal_lib
from envs.physics import PhysState
from envs.rollout import Agent, rollout, unit_clip
from envs.so101 import scene as sc
from envs.so101.env import So101Env, So101EnvConfig
from envs.so101.tasks import predicates as so101_preds

settings.register_profile("arvla-fuzz", max_examples=15, deadline=None, derandomize=True, database=None,
                          print_blob=False, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
FUZZ = settings.get_profile("arvla-fuzz")
FUZZ_CHEAP = settings(FUZZ, max_examples=20)  # a predicate, per probed condition: no physics
F32_MAX = float(np.finfo(np.float32).max)
F32_TINY = float(np.finfo(np.float32).smallest_subnormal)


def f32(x: float) -> float:
    return float(np.float32(x))


# ================================================================================================
# env step: random action tables through the one rollout

WORLDS, STEPS = 4, 4
SPECIAL_FINITE = [0.0, -0.0, 1.0, -1.0, f32(1e38), f32(-1e38), F32_MAX, -F32_MAX, F32_TINY, -F32_TINY, f32(1e-30)]
FINITE = st.one_of(st.floats(-1.5, 1.5, width=32), st.sampled_from(SPECIAL_FINITE))
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def action_tables(draw, width: int, finite=FINITE):
    """float32 [WORLDS, STEPS, width]: finite entries (ordinary, huge, tiny), then up to six
    non-finite ones at random (world, step, entry)."""
    table = draw(arrays(np.float32, (WORLDS, STEPS, width), elements=finite))
    spots = st.tuples(st.integers(0, WORLDS - 1), st.integers(0, STEPS - 1), st.integers(0, width - 1), NON_FINITE)
    for w, t, j, value in draw(st.lists(spots, max_size=6)):
        table[w, t, j] = value
    return table


INIT_DRAWS = arrays(np.int32, (WORLDS,), elements=st.integers(0, 10_000))  # taken modulo the table size
ARM_NUDGES = arrays(np.float32, (WORLDS, 7), elements=st.floats(f32(-0.05), f32(0.05), width=32))  # rad, first J used


def _replay_rollout(env, sanitize):
    """jit(vmap(world)): each world replays its action table [STEPS, A] from a stored initial
    state whose arm joints are nudged (within their limits); records what the health rules need."""
    arm_q = jnp.asarray(env.joint_speed_bound.qpos_adr)
    dof = jnp.asarray(env.joint_speed_bound.dof_adr)
    limits = env.mj_model.jnt_range[[int(np.where(env.mj_model.jnt_qposadr == a)[0][0])
                                     for a in env.joint_speed_bound.qpos_adr]]
    lo, hi = jnp.asarray(limits[:, 0], jnp.float32), jnp.asarray(limits[:, 1], jnp.float32)
    n_init, n_arm = env.init_qpos.shape[0], len(env.joint_speed_bound.qpos_adr)

    def world(actions, init_draw, nudge):
        index = init_draw % n_init
        stored = env.init_qpos[index]
        qpos = stored.at[arm_q].set(jnp.clip(stored[arm_q] + nudge[:n_arm], lo, hi))
        state = env.reset_to(index, qpos=qpos)
        agent = Agent(lambda s: jnp.int32(0), lambda t, s, key: (actions[t], t + 1, {}))

        def record(s, a, aux, s1):
            return {"action": a, "hold": env.hold_action(s), "arm_qvel": s1.pipeline_state.qvel[dof],
                    "qpos": s1.pipeline_state.qpos, "qvel": s1.pipeline_state.qvel}

        return rollout(env, agent, state, STEPS, sanitize=sanitize, record=record)

    return jax.jit(jax.vmap(world))


@pytest.fixture(scope="module")
def franka():
    """LIBERO's Franka on libero_spatial/0 (MuJoCo C, no cameras), the evaluator's `unit_clip`."""
    env = LiberoEnv(EnvConfig(task="libero_spatial/0", backend="c", render=False))
    return env, _replay_rollout(env, unit_clip)


@pytest.fixture(scope="module")
def so101_ee():
    """The SO-101 in its end-effector delta mode (the one action space without bounds on five of
    its six entries), the rollout's default `nan_to_num`."""
    env = So101Env(So101EnvConfig(task="pick_place_cup", backend="c", render=False, action_mode="ee_delta"))
    return env, _replay_rollout(env, jnp.nan_to_num)


def _finite_leaves(tree) -> bool:
    return all(np.all(np.isfinite(x)) for x in jax.tree.leaves(tree) if np.issubdtype(np.asarray(x).dtype,
                                                                                       np.inexact))


def _check_worlds(env, run, actions, init_draw, nudge):
    tr = jax.device_get(run(jnp.asarray(actions), jnp.asarray(init_draw), jnp.asarray(nudge)))
    bad_world = ~np.isfinite(actions).all(axis=(1, 2))  # [W]
    # every world's physics stays finite, every step
    assert _finite_leaves(tr.final.pipeline_state)
    assert np.all(np.isfinite(tr.steps["qpos"])) and np.all(np.isfinite(tr.steps["qvel"]))
    assert np.all(np.isfinite(tr.steps["action"]))
    # a world given a non-finite action is flagged; one given only finite (even huge) actions is not
    np.testing.assert_array_equal(tr.nan_action, bad_world)
    np.testing.assert_array_equal(tr.healthy, ~bad_world)
    first_bad = np.where(bad_world, np.argmax(~np.isfinite(actions).all(axis=2), axis=1), -1)
    np.testing.assert_array_equal(tr.unhealthy_step, first_bad)
    # ... and held still: the hold action was sent at its non-finite steps, and no arm joint ever
    # moved faster than the env's bound (the lurch of zeroed controls is ~8 dq_max)
    bad_step = ~np.isfinite(actions).all(axis=2)  # [W, T]
    np.testing.assert_array_equal(tr.steps["action"][bad_step], tr.steps["hold"][bad_step])
    bound = np.asarray(env.joint_speed_bound.max_rad_s)
    assert np.all(np.abs(tr.steps["arm_qvel"]) <= bound), np.abs(tr.steps["arm_qvel"]).max(axis=(1, 2))
    # independence: the finite worlds run bit for bit as they do with the bad worlds' tables zeroed
    if bad_world.any():
        clean = np.where(bad_world[:, None, None], np.float32(0.0), actions)
        ref = jax.device_get(run(jnp.asarray(clean), jnp.asarray(init_draw), jnp.asarray(nudge)))
        for leaf, ref_leaf in zip(jax.tree.leaves((tr.steps, tr.final.pipeline_state)),
                                  jax.tree.leaves((ref.steps, ref.final.pipeline_state))):
            np.testing.assert_array_equal(np.asarray(leaf)[~bad_world], np.asarray(ref_leaf)[~bad_world])
        assert np.all(ref.healthy)


@FUZZ
@given(actions=action_tables(7), init_draw=INIT_DRAWS, nudge=ARM_NUDGES)
def test_franka_step_any_action_is_finite_flagged_and_independent(franka, actions, init_draw, nudge):
    env, run = franka
    _check_worlds(env, run, actions, init_draw, nudge)


@FUZZ
@given(actions=action_tables(6), init_draw=INIT_DRAWS, nudge=ARM_NUDGES)
def test_so101_ee_delta_step_any_action_is_finite_flagged_and_independent(so101_ee, actions, init_draw, nudge):
    env, run = so101_ee
    _check_worlds(env, run, actions, init_draw, nudge)


# ================================================================================================
# predicates near every threshold, against float64 restatements of LIBERO's (and SO-101's) rules

TOL = 1e-5  # m or rad: inputs are float32 near 1 m (1e-7 m resolution); closer calls may go either way
NBODY, NSITE, NQ = 6, 3, 8
A, B, PARENT, DRAWER = 1, 2, 3, 4  # body ids of the hand-built states
SITE = 1
NEAR = st.one_of(st.floats(3 * TOL, 1e-3), st.floats(-1e-3, -3 * TOL))  # just inside / outside a threshold
FAR = st.one_of(st.floats(3e-3, 0.05), st.floats(-0.05, -3e-3))
OFFSET = st.one_of(NEAR, NEAR, NEAR, FAR)  # from a threshold: mostly near it
INSIDE = st.floats(0.05, 0.95)  # a fraction of an interval: comfortably inside it
COORD = st.floats(-0.5, 0.5)
AXIS_ANGLE = st.tuples(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
HALF = st.tuples(st.floats(0.01, 0.3), st.floats(0.01, 0.3), st.floats(0.005, 0.2))  # a region's half-extents
holds_table = jax.jit(goal_lib.conjuncts_hold)  # one program: the predicate is traced (lax.switch)


def _rotation(axis_angle) -> np.ndarray:
    """float64 [3, 3] (Rodrigues)."""
    w = np.asarray(axis_angle, np.float64)
    angle = np.linalg.norm(w)
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _hand_state(xpos=None, site_xpos=None, site_xmat=None, qpos=None, contacts=(), nbody=NBODY, xquat=None):
    """A PhysState with only what predicates read: body and site poses, joints, body contacts."""
    z = jnp.zeros
    contact = np.zeros((nbody, nbody), bool)
    for a, b in contacts:
        contact[a, b] = contact[b, a] = True
    return PhysState(
        time=z(()), qpos=jnp.asarray(np.zeros(NQ) if qpos is None else qpos, jnp.float32), qvel=z(NQ), ctrl=z(1),
        xpos=jnp.asarray(np.zeros((nbody, 3)) if xpos is None else xpos, jnp.float32),
        xquat=jnp.asarray(np.tile([1.0, 0, 0, 0], (nbody, 1)) if xquat is None else xquat, jnp.float32),
        geom_xpos=z((0, 3)), geom_xmat=z((0, 3, 3)),
        site_xpos=jnp.asarray(np.zeros((NSITE, 3)) if site_xpos is None else site_xpos, jnp.float32),
        site_xmat=jnp.asarray(np.tile(np.eye(3), (NSITE, 1, 1)) if site_xmat is None else site_xmat, jnp.float32),
        cam_xpos=z((0, 3)), cam_xmat=z((0, 3, 3)), tcp_jac=z((6, NQ)), qfrc_bias=z(NQ),
        body_contact=jnp.asarray(contact))


def _row(name: str, **kw) -> goal_lib.GoalTable:
    """A one-conjunct goal table (G = 1) for the hand-built states."""
    t = dict(pred=[goal_lib.PREDICATE_IDS[name]], body_a=[kw.get("a", 0)], body_b=[kw.get("b", 0)],
             site=[kw.get("site", 0)], half_extents=[kw.get("half", (0.0, 0.0, 0.0))],
             contact=[[b in kw.get("contact", ()) for b in range(NBODY)]], need_contact=[kw.get("need_contact", False)],
             qpos_adr=[list(kw.get("qpos_adr", ())) + [0] * (goal_lib.MAX_JOINTS - len(kw.get("qpos_adr", ())))],
             qpos_mask=[[j < len(kw.get("qpos_adr", ())) for j in range(goal_lib.MAX_JOINTS)]],
             bound=[kw.get("bound", 0.0)], above=[kw.get("above", False)])
    dtypes = dict(half_extents=np.float32, bound=np.float32, contact=bool, need_contact=bool, qpos_mask=bool,
                  above=bool)
    return goal_lib.GoalTable(**{k: jnp.asarray(np.asarray(v, dtypes.get(k, np.int32))) for k, v in t.items()})


def _check(results, expected: bool, margin: float) -> None:
    """Each result is a boolean scalar; equal to the float64 rule unless within TOL of a threshold."""
    for r in results:
        r = np.asarray(r)
        assert r.dtype == np.bool_ and r.shape == (), (r.dtype, r.shape)
        if margin > TOL:
            assert bool(r) == expected, (bool(r), expected, margin)


def _f64(x) -> np.ndarray:
    return np.asarray(np.asarray(x, np.float32), np.float64)  # exactly what the state holds


@pytest.mark.parametrize("probe", ["z", "xy", "contact"])
@FUZZ_CHEAP
@given(pb=st.tuples(COORD, COORD, st.floats(0.8, 1.2)), near=OFFSET,
       inside=st.tuples(INSIDE, INSIDE), theta=st.floats(0, 2 * math.pi), touch=st.sampled_from(["b", "drawer", None]))
def test_libero_on_object_matches_the_float64_rule(pb, probe, near, inside, theta, touch):
    """On(a, b): z_b <= z_a, |xy_a - xy_b| < 3 cm, a touches b or one of b's bodies (its drawers).
    One condition sits near its threshold (or the contact is drawn), the others hold."""
    dz = near if probe == "z" else 0.1 * inside[0]
    r = abs(P.ON_XY_TOLERANCE_M + near) if probe == "xy" else 0.03 * inside[1]
    touch = touch if probe == "contact" else "b"
    pa = np.asarray(pb) + [r * math.cos(theta), r * math.sin(theta), dz]
    xpos = np.zeros((NBODY, 3))
    xpos[A], xpos[B] = pa, pb
    phys = _hand_state(xpos=xpos, contacts={"b": [(A, B)], "drawer": [(A, DRAWER)], None: []}[touch])
    a64, b64 = _f64(pa), _f64(pb)
    dist = math.hypot(*(a64[:2] - b64[:2]))
    expected = b64[2] <= a64[2] and dist < 0.03 and touch is not None
    _check([P.on(phys, A, B, (DRAWER,)), holds_table(phys, _row("on", a=A, b=B, contact=(B, DRAWER)))[0]],
           expected, abs(dist - 0.03))  # z_b <= z_a compares the same float32 numbers: no margin


def _probe(intervals, probe: int, side: bool, near: float, inside) -> list[float]:
    """One coordinate per (low, high) interval: the probed one `near` its low or high end, the
    others at fractions `inside` of theirs."""
    out = []
    for i, (lo, hi) in enumerate(intervals):
        out.append((hi if side else lo) + near if i == probe else lo + inside[i] * (hi - lo))
    return out


@pytest.mark.parametrize("probe", [0, 1, 2, 3])
@FUZZ_CHEAP
@given(ps=st.tuples(COORD, COORD, st.floats(0.8, 1.2)), rot=AXIS_ANGLE, half=HALF,
       side=st.booleans(), near=OFFSET, inside=st.tuples(INSIDE, INSIDE, INSIDE), need_contact=st.booleans(),
       touching=st.booleans())
def test_libero_on_region_matches_the_float64_rule(ps, rot, half, probe, side, near, inside, need_contact, touching):
    """On(a, region): Delta = R_site (p_a - p_site) (LIBERO's R, not R^T); size_z - 5 mm < Delta_z <
    size_z + 10 cm, |Delta_x| < size_x, |Delta_y| < size_y; touching the region's object if it has
    one. One bound is probed (3: the contact), the others hold."""
    R = _rotation(rot)
    hx, hy, hz = half
    delta = _probe([(-hx, hx), (-hy, hy), (hz - 0.005, hz + 0.10)], probe, side, near, inside)
    touching = touching if probe == 3 else True
    pa = np.asarray(ps) + np.linalg.solve(R, delta)
    xpos, site_xpos, site_xmat = np.zeros((NBODY, 3)), np.zeros((NSITE, 3)), np.tile(np.eye(3), (NSITE, 1, 1))
    xpos[A], site_xpos[SITE], site_xmat[SITE] = pa, ps, R
    phys = _hand_state(xpos=xpos, site_xpos=site_xpos, site_xmat=site_xmat, contacts=[(A, PARENT)] * touching)
    h = _f64(half)
    d = _f64(R) @ (_f64(pa) - _f64(ps))
    expected = (h[2] - 0.005 < d[2] < h[2] + 0.10 and abs(d[0]) < h[0] and abs(d[1]) < h[1]
                and (touching or not need_contact))
    margin = min(abs(d[2] - (h[2] - 0.005)), abs(d[2] - (h[2] + 0.10)), abs(abs(d[0]) - h[0]), abs(abs(d[1]) - h[1]))
    parents = (PARENT,) if need_contact else ()
    _check([P.on_site(phys, A, SITE, tuple(h), parents),
            holds_table(phys, _row("on_site", a=A, site=SITE, half=h, contact=parents, need_contact=need_contact))[0]],
           expected, margin)


@pytest.mark.parametrize("probe", [0, 1, 2])
@FUZZ_CHEAP
@given(ps=st.tuples(COORD, COORD, st.floats(0.8, 1.2)), rot=AXIS_ANGLE, half=HALF, side=st.booleans(), near=OFFSET, inside=st.tuples(INSIDE, INSIDE, INSIDE))
def test_libero_in_region_matches_the_float64_rule(ps, rot, half, probe, side, near, inside):
    """In(a, region): p_a strictly inside p_site +- |R_site size| (LIBERO's box), the lower z face
    1 cm lower. One face is probed, the other coordinates are inside."""
    R = _rotation(rot)
    extent = np.abs(_f64(R) @ _f64(half))
    centre = _f64(ps)
    lower, upper = centre - extent - [0, 0, 0.01], centre + extent
    pa = np.asarray(_probe(list(zip(lower, upper)), probe, side, near, inside))
    xpos, site_xpos, site_xmat = np.zeros((NBODY, 3)), np.zeros((NSITE, 3)), np.tile(np.eye(3), (NSITE, 1, 1))
    xpos[A], site_xpos[SITE], site_xmat[SITE] = pa, ps, R
    phys = _hand_state(xpos=xpos, site_xpos=site_xpos, site_xmat=site_xmat)
    p = _f64(pa)
    expected = bool(np.all(p > lower) and np.all(p < upper))
    margin = float(np.min(np.minimum(np.abs(p - lower), np.abs(p - upper))))
    _check([P.in_site(phys, A, SITE, tuple(_f64(half))),
            holds_table(phys, _row("in", a=A, site=SITE, half=_f64(half)))[0]], expected, margin)


@FUZZ_CHEAP
@given(bound=st.sampled_from([-1.3, -0.14, -0.005, 0.0, 0.5, 2.0]), n=st.integers(1, 3),
       offsets=st.tuples(NEAR, NEAR, NEAR), direction=st.booleans(), z=NEAR)
def test_libero_joint_and_height_predicates_match_the_float64_rule(bound, n, offsets, direction, z):
    """Open: any joint past the bound; Close: every joint past it (below or above, per type); TurnOn:
    any q >= bound; TurnOff: every q < bound; Up: z >= 1 m."""
    adr = (2, 5, 7)[:n]
    qpos = np.zeros(NQ)
    qpos[list(adr)] = bound + np.asarray(offsets[:n])
    xpos = np.zeros((NBODY, 3))
    xpos[A, 2] = 1.0 + z
    phys = _hand_state(qpos=qpos, xpos=xpos)
    q = _f64(qpos)[list(adr)]
    b = float(np.float32(bound))
    past = q > b if direction else q < b
    margin = float(np.min(np.abs(q - b)))
    # Open's direction is `open_below` (q < bound), Close's `close_above` (q > bound)
    open_past = q < b if direction else q > b
    _check([P.is_open(phys, adr, bound, direction), holds_table(phys, _row("open", qpos_adr=adr, bound=bound,
                                                                           above=not direction))[0]],
           bool(open_past.any()), margin)
    _check([P.is_close(phys, adr, bound, direction), holds_table(phys, _row("close", qpos_adr=adr, bound=bound,
                                                                            above=direction))[0]],
           bool(past.all()), margin)
    _check([P.turn_on(phys, adr, bound), holds_table(phys, _row("turnon", qpos_adr=adr, bound=bound))[0]],
           bool((q >= b).any()), margin)
    _check([P.turn_off(phys, adr, bound), holds_table(phys, _row("turnoff", qpos_adr=adr, bound=bound))[0]],
           bool((q < b).all()), margin)
    height = _f64(xpos)[A, 2]
    _check([P.up(phys, A), holds_table(phys, _row("up", a=A))[0]], bool(height >= 1.0), abs(height - 1.0))


def _quat_wxyz(axis_angle) -> np.ndarray:
    w = np.asarray(axis_angle, np.float64)
    angle = np.linalg.norm(w)
    axis = w / angle if angle > 1e-12 else np.array([0.0, 0.0, 1.0])
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _quat_matrix(q) -> np.ndarray:
    """float64 [3, 3] of a (w, x, y, z) quaternion, normalised first."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("probe", [0, 1, 2, 3])
@FUZZ_CHEAP
@given(pc=st.tuples(st.floats(0.1, 0.3), st.floats(-0.15, 0.15), st.floats(0.0, 0.1)), rot=AXIS_ANGLE,
       side=st.booleans(), near=OFFSET, inside=st.tuples(INSIDE, INSIDE, INSIDE),
       jaw=st.sampled_from(["none", "grip", "jaw"]))
def test_so101_block_in_cup_matches_the_float64_rule(so101_ee, pc, rot, probe, side, near, inside, jaw):
    """pick_place_cup: d = R_cup^T (p_block - p_cup) inside the cup's inner footprint
    (|d_x|, |d_y| < half - wall), -5 mm < d_z < the cup's height, and neither jaw touches the block.
    One bound is probed (3: the jaws), the others hold."""
    env, _ = so101_ee
    info, nbody = env.scene, env.mj_model.nbody
    block, cup = info.body("block_red"), info.body("cup_blue")
    ix = iy = sc.CUP_HALF_M - sc.CUP_WALL_M
    d_want = _probe([(-ix, ix), (-iy, iy), (-0.005, sc.CUP_HEIGHT_M)], probe, side, near, inside)
    jaw = jaw if probe == 3 else "none"
    quat = _quat_wxyz(rot)
    xpos, xquat = np.zeros((nbody, 3)), np.tile([1.0, 0, 0, 0], (nbody, 1))
    xpos[cup], xquat[cup] = pc, quat
    xpos[block] = np.asarray(pc) + _quat_matrix(quat) @ d_want
    grip = {"none": (), "grip": ((block, info.gripper_body),), "jaw": ((block, info.moving_jaw_body),)}[jaw]
    phys = _hand_state(xpos=xpos, xquat=xquat, contacts=grip, nbody=nbody)
    d = _quat_matrix(_f64(quat)).T @ (_f64(xpos[block]) - _f64(pc))
    expected = abs(d[0]) < ix and abs(d[1]) < iy and -0.005 < d[2] < sc.CUP_HEIGHT_M and jaw == "none"
    margin = min(abs(abs(d[0]) - ix), abs(abs(d[1]) - iy), abs(d[2] + 0.005), abs(d[2] - sc.CUP_HEIGHT_M))
    task = so101_preds.pick_place_cup(info, phys, jnp.zeros(8))
    _check([task, so101_preds.in_container(info, phys, "block_red", "cup_blue")], expected, margin)


@pytest.mark.parametrize("probe", ["level", "xy", "touch", "jaw"])
@FUZZ_CHEAP
@given(pb=st.tuples(st.floats(0.1, 0.3), st.floats(-0.15, 0.15), st.floats(0.75, 0.8)), near=OFFSET, inside=st.tuples(INSIDE, INSIDE),
       theta=st.floats(0, 2 * math.pi), above=st.booleans(), touching=st.booleans(),
       jaw=st.sampled_from(["none", "grip", "jaw"]))
def test_so101_stack_matches_the_float64_rule(so101_ee, pb, probe, near, inside, theta, above, touching, jaw):
    """stack_blocks: |z_red - z_blue - 2 half| < 5 mm, |xy_red - xy_blue| < 1.5 cm, the blocks
    touch, and neither jaw touches the red block. One condition is probed, the others hold."""
    env, _ = so101_ee
    info, nbody = env.scene, env.mj_model.nbody
    red, blue = info.body("block_red"), info.body("block_blue")
    r = abs(so101_preds.STACK_XY_M + near) if probe == "xy" else so101_preds.STACK_XY_M * inside[0]
    gap = 0.005 + near if probe == "level" else 0.005 * inside[1]
    touching, jaw = (touching if probe == "touch" else True), (jaw if probe == "jaw" else "none")
    xpos = np.zeros((nbody, 3))
    xpos[blue] = pb
    xpos[red] = np.asarray(pb) + [r * math.cos(theta), r * math.sin(theta), 2 * sc.BLOCK_HALF_M + (gap if above else -gap)]
    contacts = [(red, blue)] * touching + {"none": [], "grip": [(red, info.gripper_body)],
                                           "jaw": [(red, info.moving_jaw_body)]}[jaw]
    phys = _hand_state(xpos=xpos, contacts=contacts, nbody=nbody)
    d = _f64(xpos[red]) - _f64(xpos[blue])
    dist, level = math.hypot(d[0], d[1]), abs(d[2] - 2 * sc.BLOCK_HALF_M)
    expected = level < 0.005 and dist < so101_preds.STACK_XY_M and touching and jaw == "none"
    _check([so101_preds.stack(info, phys, jnp.zeros(8))], expected,
           min(abs(level - 0.005), abs(dist - so101_preds.STACK_XY_M)))
