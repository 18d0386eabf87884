"""The 40 LIBERO tasks as data: registry order, exact instructions and goals (facts C.1), stored
initial states (deterministic, inside their placements, LIBERO's articulation ranges), and the
traced goal table against `envs.libero.predicates.goal_holds` on hand-built states.

No MJX here, and only eager jnp (no rollouts): the experts are tested in tests/test_suites.py.
"""

from __future__ import annotations

import math
import zlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.errors import ArvlaError
from envs.libero import bddl_facts
from envs.libero import predicates as P
from envs.physics import PhysState
from envs.libero.scenes import get_scene, parking_slot
from envs.libero.suites import build_suite_scene, suite_tasks
from envs.libero.tasks import TASKS, get_task
from envs.libero.tasks import goal_table as G
from envs.libero.tasks import init_states as I
from envs.libero.tasks.base import load_init_states, spare_columns

# facts C.1: task.language (the string fed to policies) and the goal, in LIBERO's order
BOWL = "akita_black_bowl_1"
ON_PLATE = (("on", BOWL, "plate_1"),)
EXPECTED = {
    "libero_spatial": [
        ("pick up the black bowl between the plate and the ramekin and place it on the plate", ON_PLATE),
        ("pick up the black bowl next to the ramekin and place it on the plate", ON_PLATE),
        ("pick up the black bowl from table center and place it on the plate", ON_PLATE),
        ("pick up the black bowl on the cookie box and place it on the plate", ON_PLATE),
        ("pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate", ON_PLATE),
        ("pick up the black bowl on the ramekin and place it on the plate", ON_PLATE),
        ("pick up the black bowl next to the cookie box and place it on the plate", ON_PLATE),
        ("pick up the black bowl on the stove and place it on the plate", ON_PLATE),
        ("pick up the black bowl next to the plate and place it on the plate", ON_PLATE),
        ("pick up the black bowl on the wooden cabinet and place it on the plate", ON_PLATE),
    ],
    "libero_object": [
        (f"pick up the {item} and place it in the basket",
         (("in", f"{item.replace(' ', '_')}_1", "basket_1_contain_region"),))
        for item in ("alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup", "tomato sauce",
                     "butter", "milk", "chocolate pudding", "orange juice")
    ],
    "libero_goal": [
        ("open the middle drawer of the cabinet", (("open", "wooden_cabinet_1_middle_region"),)),
        ("put the bowl on the stove", (("on", BOWL, "flat_stove_1_cook_region"),)),
        ("put the wine bottle on top of the cabinet", (("on", "wine_bottle_1", "wooden_cabinet_1_top_side"),)),
        ("open the top drawer and put the bowl inside", (("in", BOWL, "wooden_cabinet_1_top_region"),)),
        ("put the bowl on top of the cabinet", (("on", BOWL, "wooden_cabinet_1_top_side"),)),
        ("push the plate to the front of the stove", (("on", "plate_1", "main_table_stove_front_region"),)),
        ("put the cream cheese in the bowl", (("on", "cream_cheese_1", BOWL),)),
        ("turn on the stove", (("turnon", "flat_stove_1"),)),
        ("put the bowl on the plate", (("on", BOWL, "plate_1"),)),
        ("put the wine bottle on the rack", (("on", "wine_bottle_1", "wine_rack_1_top_region"),)),
    ],
    "libero_10": [
        ("put both the alphabet soup and the tomato sauce in the basket",
         (("in", "alphabet_soup_1", "basket_1_contain_region"), ("in", "tomato_sauce_1", "basket_1_contain_region"))),
        ("put both the cream cheese box and the butter in the basket",
         (("in", "cream_cheese_1", "basket_1_contain_region"), ("in", "butter_1", "basket_1_contain_region"))),
        ("turn on the stove and put the moka pot on it",
         (("turnon", "flat_stove_1"), ("on", "moka_pot_1", "flat_stove_1_cook_region"))),
        ("put the black bowl in the bottom drawer of the cabinet and close it",
         (("close", "white_cabinet_1_bottom_region"), ("in", BOWL, "white_cabinet_1_bottom_region"))),
        ("put the white mug on the left plate and put the yellow and white mug on the right plate",
         (("on", "porcelain_mug_1", "plate_1"), ("on", "white_yellow_mug_1", "plate_2"))),
        ("pick up the book and place it in the back compartment of the caddy",
         (("in", "black_book_1", "desk_caddy_1_back_contain_region"),)),
        ("put the white mug on the plate and put the chocolate pudding to the right of the plate",
         (("on", "porcelain_mug_1", "plate_1"), ("on", "chocolate_pudding_1", "living_room_table_plate_right_region"))),
        ("put both the alphabet soup and the cream cheese box in the basket",
         (("in", "alphabet_soup_1", "basket_1_contain_region"), ("in", "cream_cheese_1", "basket_1_contain_region"))),
        ("put both moka pots on the stove",
         (("on", "moka_pot_1", "flat_stove_1_cook_region"), ("on", "moka_pot_2", "flat_stove_1_cook_region"),
          ("turnon", "flat_stove_1"))),
        ("put the yellow and white mug in the microwave and close it",
         (("in", "white_yellow_mug_1", "microwave_1_heating_region"), ("close", "microwave_1"))),
    ],
}
MAX_STEPS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}


def test_all_40_tasks_registered_in_libero_order_with_exact_instructions_and_goals():
    names = [f"{suite}/{i}" for suite in EXPECTED for i in range(10)]
    assert sorted(TASKS) == sorted(names)
    for suite, rows in EXPECTED.items():
        tasks = suite_tasks(suite)
        assert [t.index for t in tasks] == list(range(10))
        for task, (instruction, goal) in zip(tasks, rows):
            assert task.name == f"{suite}/{task.index}" and task.suite == suite
            assert task.instruction == instruction, task.name
            assert task.goal == goal, task.name
            assert task.max_steps == MAX_STEPS[suite]
            assert task.n_init_states == 50


def test_unknown_task_and_suite_list_valid_names():
    with pytest.raises(ArvlaError, match="libero_10/9"):
        get_task("libero_10/10")
    with pytest.raises(ArvlaError, match="libero_goal"):
        suite_tasks("libero_90")


# ------------------------------------------------------------------------------------------------
# stored initial states

def _models():
    cache = {}

    def get(task):
        if task.scene not in cache:
            cache[task.scene] = build_suite_scene(task.suite, task.scene)
        return cache[task.scene]
    return get


MODEL = _models()
CHECKED_STATES = 8   # of the 50 per task, to keep the test short (the generator checks all)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_stored_states_satisfy_placements_articulations_and_parking(name):
    task = get_task(name)
    m, info = MODEL(task)
    qpos = load_init_states(task, m)
    assert qpos.shape == (50, m.nq) and np.all(np.isfinite(qpos))
    assert len({tuple(np.round(q, 5)) for q in qpos}) == 50           # 50 distinct states
    scene = I._scene(task)
    d = mujoco.MjData(m)
    fixtures = {n: b for n, b, a in zip(info.object_names, info.object_body, info.object_qpos_adr) if a < 0}
    joints = I.articulated_joints(m, fixtures)
    overrides = dict(task.articulation)
    goal = P.resolve_goal(m, task.goal)
    for q in qpos[:CHECKED_STATES]:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        phys = I.phys_from_data(m, d)
        for p in task.placements:
            assert I.placement_holds(scene, d, phys, p), (name, p.obj)
        # LIBERO's ranges, strictly on the closed / off side unless the task opens the joint
        for joint, adr, default in joints:
            lo, hi = overrides.get(joint, default)
            assert lo <= q[adr] <= hi, (name, joint, q[adr])
        for joint, adr, _ in joints:
            if joint not in overrides and "cabinet" in joint:
                assert q[adr] > 0.0, (name, joint)                     # Close needs q > 0
            if joint.endswith("_button") and joint not in overrides:
                assert q[adr] < 0.0, (name, joint)                     # TurnOff needs q < 0
        for obj in scene.parked:
            x, y, _ = parking_slot(get_scene(task.scene), obj)
            np.testing.assert_allclose(d.xpos[scene.body[obj], :2], (x, y), atol=0.01)
        assert not bool(P.goal_holds(phys, goal)), name


@pytest.mark.parametrize("name", ["libero_spatial/0", "libero_spatial/4", "libero_object/3", "libero_goal/5",
                                  "libero_10/3", "libero_10/9"])
def test_initial_states_are_deterministic(name):
    task = get_task(name)
    m, _ = MODEL(task)
    stored = load_init_states(task, m)
    again = I.sample_init_states(task, n=2)   # the generator draws states in order: the first two
    # The stored states predate the scene's spare distractors: regenerated, the spares settle a few
    # micrometres into the plane they are parked on, and the solver's shared pass moves the other
    # columns at round-off level only.
    spares = spare_columns(task, m)
    keep = [c for c in range(m.nq) if c not in spares]
    np.testing.assert_allclose(again[:, keep], stored[:2, keep], rtol=0, atol=1e-9)
    np.testing.assert_allclose(again[:, spares], stored[:2, spares], rtol=0, atol=1e-4)


def test_spatial_relations_hold_in_every_stored_state():
    """The instruction's relation, checked on all 50 states of the relational Spatial tasks."""
    m, info = build_suite_scene("libero_spatial")
    adr = dict(zip(info.object_names, info.object_qpos_adr))

    def xy(q, name):
        return q[:, adr[name]:adr[name] + 2]

    def states(i):
        return load_init_states(get_task(f"libero_spatial/{i}"), m)

    q = states(0)   # between the plate and the ramekin, along x
    assert np.all((xy(q, "glazed_rim_porcelain_ramekin_1")[:, 0] < xy(q, BOWL)[:, 0])
                  & (xy(q, BOWL)[:, 0] < xy(q, "plate_1")[:, 0]))
    for i, anchor in ((1, "glazed_rim_porcelain_ramekin_1"), (6, "cookies_1"), (8, "plate_1")):
        q = states(i)   # next to X: the target bowl is the one nearer X, and close to it
        near = np.linalg.norm(xy(q, BOWL) - xy(q, anchor), axis=1)
        far = np.linalg.norm(xy(q, "akita_black_bowl_2") - xy(q, anchor), axis=1)
        assert np.all(near < 0.23) and np.all(far > near + 0.1), i   # rims at most 6.5 cm apart
    q = states(2)   # table centre: inside LIBERO's main_table_table_center (5 x 2 cm) with the settling slack
    (x0, x1), (y0, y1) = bddl_facts.region_box("libero_spatial/2", "main_table_table_center")
    assert (x0, x1, y0, y1) == pytest.approx((-0.1, -0.05, -0.01, 0.01))
    assert np.all((xy(q, BOWL) > [x0 - 0.015, y0 - 0.015]) & (xy(q, BOWL) < [x1 + 0.015, y1 + 0.015]))


# ------------------------------------------------------------------------------------------------
# goal table vs predicates.goal_holds on hand-built states

NBODY, NSITE, NQ = 8, 3, 6
A, B, PARENT, PART = 1, 2, 3, 4
SITE = 1


def _blank(key) -> PhysState:
    """A random state of a small world: bodies near 1 m, random site frames, contacts, joints."""
    k = jax.random.split(key, 6)
    z = jnp.zeros
    site_rot = jax.vmap(lambda a: _rot(a))(jax.random.normal(k[2], (NSITE, 3)))
    return PhysState(
        time=z(()), qpos=jax.random.uniform(k[0], (NQ,), minval=-0.2, maxval=0.8), qvel=z(NQ), ctrl=z(1),
        xpos=jnp.array([0.0, 0.0, 0.9]) + 0.05 * jax.random.normal(k[1], (NBODY, 3)),
        xquat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (NBODY, 1)), geom_xpos=z((0, 3)), geom_xmat=z((0, 3, 3)),
        site_xpos=jnp.array([0.0, 0.0, 0.9]) + 0.05 * jax.random.normal(k[3], (NSITE, 3)), site_xmat=site_rot,
        cam_xpos=z((0, 3)), cam_xmat=z((0, 3, 3)), tcp_jac=z((6, NQ)), qfrc_bias=z(NQ),
        body_contact=_symmetric(jax.random.bernoulli(k[4], 0.5, (NBODY, NBODY))))


def _symmetric(c):
    return c | c.T


def _rot(v):
    angle = jnp.linalg.norm(v)
    axis = v / angle
    K = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * K + (1 - jnp.cos(angle)) * K @ K


class _Model:
    nbody = NBODY


HALF = (0.06, 0.04, 0.03)
CONJUNCTS = {
    "on": ("on", A, B),
    "on_parts": ("on", A, PARENT, (PART,)),
    "on_site_parent": ("on_site", A, SITE, HALF, (PARENT, PART)),
    "on_site_table": ("on_site", A, SITE, HALF, ()),
    "in": ("in", A, SITE, HALF),
    "open_below": ("open", (0, 1, 2), 0.1, True),
    "open_above": ("open", (3,), 0.5, False),
    "close_above": ("close", (0, 1, 2), 0.1, True),
    "close_below": ("close", (4,), 0.3, False),
    "turnon": ("turnon", (5,), 0.5),
    "turnoff": ("turnoff", (2, 5), 0.3),
    "up": ("up", A),
    "in_contact": ("in_contact", A, B),
    "true": ("true",),
    "false": ("false",),
}


def _near_thresholds(phys: PhysState, key) -> PhysState:
    """Move body A close to B, the site or the parent so that the spatial tests fall on both sides often."""
    k1, k2, k3 = jax.random.split(key, 3)
    mode = jax.random.randint(k1, (), 0, 4)
    other = jnp.where(mode == 3, PARENT, B)                        # mode 3: A near a parent with parts
    near_b = phys.xpos[other] + jnp.array([0.0, 0.0, 0.01]) + 0.025 * jax.random.normal(k2, (3,))
    site = phys.site_xpos[SITE]
    near_site = site + phys.site_xmat[SITE].T @ (jnp.asarray(HALF) * jax.random.uniform(k3, (3,), minval=-1.3,
                                                                                       maxval=1.3))
    a = jnp.where(mode == 1, near_site, jnp.where(mode == 2, phys.xpos[A], near_b))
    up = jnp.where(mode == 2, a.at[2].set(1.0 + 0.02 * jax.random.normal(k2)), a)
    return phys.replace(xpos=phys.xpos.at[A].set(up))


@pytest.mark.parametrize("name", sorted(CONJUNCTS))
def test_goal_table_matches_goal_holds_per_predicate(name):
    goal = (CONJUNCTS[name],)
    table = G.build(_Model(), goal)
    keys = jax.random.split(jax.random.PRNGKey(zlib.crc32(name.encode()) % 1000), 64)
    phys = jax.vmap(lambda k: _near_thresholds(_blank(k), jax.random.fold_in(k, 7)))(keys)
    expected = jax.vmap(lambda s: P.goal_holds(s, goal))(phys)
    got = jax.vmap(lambda s: G.holds(s, table))(phys)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(expected))
    if name not in ("true", "false"):
        assert 0 < int(np.sum(expected)) < 64 or name in ("up",), (name, int(np.sum(expected)))


def test_goal_rows_are_traced_per_world():
    """One vmapped evaluation, a different goal per world (as the suite rollout does)."""
    goals = [(CONJUNCTS["on"],), (CONJUNCTS["in"], CONJUNCTS["turnon"]),
             (CONJUNCTS["close_above"], CONJUNCTS["on_site_parent"], CONJUNCTS["open_above"])]
    tables = G.stack([G.build(_Model(), g) for g in goals])
    keys = jax.random.split(jax.random.PRNGKey(3), 30)
    phys = jax.vmap(lambda k: _near_thresholds(_blank(k), jax.random.fold_in(k, 1)))(keys)
    task = jnp.arange(30) % 3
    rows = jax.tree.map(lambda x: jnp.asarray(x)[task], tables)
    got = jax.jit(jax.vmap(G.holds))(phys, rows)
    for i in range(30):
        s = jax.tree.map(lambda x: x[i], phys)
        assert bool(got[i]) == bool(P.goal_holds(s, goals[i % 3])), i


def test_goal_table_rejects_oversized_goals():
    with pytest.raises(ArvlaError, match="at most"):
        G.build(_Model(), (CONJUNCTS["true"],) * (G.MAX_CONJUNCTS + 1))
    with pytest.raises(ArvlaError, match="joints"):
        G.build(_Model(), (("open", (0, 1, 2, 3), 0.1, True),))


def test_every_task_goal_resolves_in_its_scene_model():
    for task in TASKS.values():
        m, _ = MODEL(task)
        resolved = P.resolve_goal(m, task.goal)
        table = G.build(m, resolved)
        assert table.pred.shape == (G.MAX_CONJUNCTS,)
        assert int(np.sum(table.pred != G.PRED_TRUE)) == len(task.goal), task.name


def test_drawer_at_zero_is_not_closed():
    """LIBERO's strict thresholds: a drawer exactly at q = 0 is neither Close nor Open."""
    m, _ = build_suite_scene("libero_spatial")
    for predicate, expected in (("close", False), ("open", False)):
        goal = P.resolve_goal(m, ((predicate, "wooden_cabinet_1_top_region"),))
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)          # every joint at 0
        phys = I.phys_from_data(m, d)
        assert bool(G.holds(phys, G.build(m, goal))) is expected
        assert bool(P.goal_holds(phys, goal)) is expected
    assert math.isclose(I.DEFAULT_ARTICULATION["wooden_cabinet"][0], 0.001)
