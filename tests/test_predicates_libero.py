"""LIBERO's predicates (facts C.4, C.5): both sides of every threshold, the resolver, jit.

Most states are built by hand (a `PhysState` with a few bodies and sites); the resolver and the
joint tests also run on a small compiled model with MuJoCo C's mj_forward behind the state.
Positions are near 1 m, where float32 resolves 1e-7 m, so EPS = 1e-4 m is well clear of rounding.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.errors import ArvlaError
from envs.libero import objects as objects_lib
from envs.libero import predicates as P
from envs.physics import PhysState

EPS = 1e-4
NBODY, NSITE, NQ = 6, 3, 8
A, B, PARENT, DRAWER = 1, 2, 3, 4          # body ids in the hand-built states
SITE = 1


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def blank(nbody=NBODY, nsite=NSITE, nq=NQ) -> PhysState:
    z = jnp.zeros
    return PhysState(
        time=z(()), qpos=z(nq), qvel=z(nq), ctrl=z(1), xpos=z((nbody, 3)),
        xquat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (nbody, 1)), geom_xpos=z((0, 3)), geom_xmat=z((0, 3, 3)),
        site_xpos=z((nsite, 3)), site_xmat=jnp.tile(jnp.eye(3), (nsite, 1, 1)), cam_xpos=z((0, 3)),
        cam_xmat=z((0, 3, 3)), tcp_jac=z((6, nq)), qfrc_bias=z(nq), body_contact=z((nbody, nbody), bool))


def at(state, body, pos):
    return state.replace(xpos=state.xpos.at[body].set(jnp.asarray(pos, jnp.float32)))


def site_at(state, site, pos, rot=np.eye(3)):
    return state.replace(site_xpos=state.site_xpos.at[site].set(jnp.asarray(pos, jnp.float32)),
                         site_xmat=state.site_xmat.at[site].set(jnp.asarray(rot, jnp.float32)))


def touching(state, a, b):
    return state.replace(body_contact=state.body_contact.at[a, b].set(True).at[b, a].set(True))


def with_qpos(state, values: dict):
    q = state.qpos
    for adr, v in values.items():
        q = q.at[adr].set(v)
    return state.replace(qpos=q)


# ------------------------------------------------------------------------------------------------
# In(a, site)

DRAWER_SIZE = objects_lib.DRAWER_REGION_HALF_M
SITE_POS = np.array([0.1, -0.2, 1.0])


@pytest.mark.parametrize("rot", [np.eye(3), _rot_y(math.pi / 2), _rot_z(2.6925) @ _rot_y(math.pi / 2)],
                         ids=["identity", "drawer", "drawer_yawed"])
def test_in_both_sides_of_each_face(rot):
    s = site_at(blank(), SITE, SITE_POS, rot)
    extent = np.abs(rot @ np.asarray(DRAWER_SIZE))
    assert bool(P.in_site(at(s, A, SITE_POS), A, SITE, DRAWER_SIZE))
    for axis in range(3):
        for sign in (1, -1):
            reach = extent[axis] + (P.IN_SITE_LOWER_Z_M if (axis == 2 and sign < 0) else 0.0)
            e = np.eye(3)[axis] * sign
            inside = at(s, A, SITE_POS + (reach - EPS) * e)
            outside = at(s, A, SITE_POS + (reach + EPS) * e)
            assert bool(P.in_site(inside, A, SITE, DRAWER_SIZE)), (axis, sign)
            assert not bool(P.in_site(outside, A, SITE, DRAWER_SIZE)), (axis, sign)


def test_in_lowered_bottom_only():
    s = site_at(blank(), SITE, SITE_POS)
    size = (0.05, 0.05, 0.05)
    # 9 mm under the box's bottom face is inside; 9 mm over its top face is not
    assert bool(P.in_site(at(s, A, SITE_POS - [0, 0, 0.059]), A, SITE, size))
    assert not bool(P.in_site(at(s, A, SITE_POS + [0, 0, 0.059]), A, SITE, size))
    assert not bool(P.in_site(at(s, A, SITE_POS - [0, 0, 0.061]), A, SITE, size))


def test_in_tests_abs_r_size_like_libero():
    # A drawer region of a cabinet yawed by 2.6925 rad: LIBERO's |R size| box is 2 x 2.37 cm across
    # world y, although the drawer's own box reaches 7.5 cm that way along its turned axis.
    rot = _rot_z(2.6925) @ _rot_y(math.pi / 2)
    extent = np.abs(rot @ np.asarray(DRAWER_SIZE))
    np.testing.assert_allclose(extent[:2], [0.1248, 0.0237], atol=2e-4)
    s = site_at(blank(), SITE, SITE_POS, rot)
    assert not bool(P.in_site(at(s, A, SITE_POS + [0, 0.03, 0]), A, SITE, DRAWER_SIZE))


# ------------------------------------------------------------------------------------------------
# On(a, site)

COOK = objects_lib.STOVE_COOK_REGION_HALF_M          # 0.075 x 0.075 x 0.0025


def test_on_site_z_window():
    s = site_at(blank(), SITE, SITE_POS)
    low, high = COOK[2] - P.ON_SITE_BELOW_M, COOK[2] + P.ON_SITE_ABOVE_M
    for dz, expected in ((low + EPS, True), (low - EPS, False), (high - EPS, True), (high + EPS, False),
                         (COOK[2], True)):
        state = at(s, A, SITE_POS + [0.0, 0.0, dz])
        assert bool(P.on_site(state, A, SITE, COOK)) == expected, dz


def test_on_site_xy_edges():
    s = site_at(blank(), SITE, SITE_POS)
    for axis in (0, 1):
        for sign in (1, -1):
            e = np.eye(3)[axis] * sign
            lift = np.array([0, 0, COOK[2]])
            assert bool(P.on_site(at(s, A, SITE_POS + lift + (COOK[axis] - EPS) * e), A, SITE, COOK))
            assert not bool(P.on_site(at(s, A, SITE_POS + lift + (COOK[axis] + EPS) * e), A, SITE, COOK))


def test_on_site_uses_r_times_delta_like_libero():
    # Site turned 45 deg about z, a thin box (8 x 1 cm); the point lies 5 cm along +x and +y.
    # LIBERO's R d = (0, 7.1 cm): outside. The site-frame R^T d = (7.1 cm, 0) would be inside.
    rot = _rot_z(math.pi / 4)
    size = (0.08, 0.01, 0.0025)
    s = site_at(blank(), SITE, SITE_POS, rot)
    p = SITE_POS + [0.05, 0.05, 0.0025]
    assert not bool(P.on_site(at(s, A, p), A, SITE, size))
    p_mirror = SITE_POS + [0.05, -0.05, 0.0025]
    assert bool(P.on_site(at(s, A, p_mirror), A, SITE, size))


def test_on_site_contact_with_parent_object():
    s = at(site_at(blank(), SITE, SITE_POS), A, SITE_POS + [0, 0, COOK[2]])
    parents = (PARENT, DRAWER)
    assert not bool(P.on_site(s, A, SITE, COOK, parents))                  # not touching the object
    assert bool(P.on_site(touching(s, A, DRAWER), A, SITE, COOK, parents))  # touching one of its bodies
    assert bool(P.on_site(touching(s, A, PARENT), A, SITE, COOK, parents))
    assert not bool(P.on_site(touching(s, A, B), A, SITE, COOK, parents))  # touching something else
    assert bool(P.on_site(s, A, SITE, COOK, ()))                           # table region: no contact test


# ------------------------------------------------------------------------------------------------
# On(a, b), Up(a)


def test_on_object_thresholds_and_extra_bodies():
    base = at(blank(), B, [0.2, 0.1, 0.9])
    above = at(base, A, [0.2 + 0.029, 0.1, 0.95])
    assert bool(P.on(touching(above, A, B), A, B))
    assert not bool(P.on(above, A, B))                                     # no contact
    far = at(base, A, [0.2 + 0.031, 0.1, 0.95])
    assert not bool(P.on(touching(far, A, B), A, B))
    below = at(base, A, [0.2, 0.1, 0.9 - EPS])
    assert not bool(P.on(touching(below, A, B), A, B))
    level = at(base, A, [0.2, 0.1, 0.9])
    assert bool(P.on(touching(level, A, B), A, B))                         # z_b <= z_a
    # a cabinet: contact with one of its drawers counts when the drawers are listed
    assert not bool(P.on(touching(above, A, DRAWER), A, B))
    assert bool(P.on(touching(above, A, DRAWER), A, B, (DRAWER,)))


def test_up_threshold():
    assert bool(P.up(at(blank(), A, [0, 0, 1.0 + EPS]), A))
    assert bool(P.up(at(blank(), A, [0, 0, 1.0]), A))
    assert not bool(P.up(at(blank(), A, [0, 0, 1.0 - EPS]), A))


# ------------------------------------------------------------------------------------------------
# Open / Close / TurnOn / TurnOff

DRAWERS = (2, 3, 4)      # qpos addresses
CAB = P.ARTICULATIONS["wooden_cabinet"]
MW = P.ARTICULATIONS["microwave"]
STOVE = P.ARTICULATIONS["flat_stove"]


def test_cabinet_open_close_both_sides():
    s = blank()
    closed = with_qpos(s, {2: 0.001, 3: 0.001, 4: 0.001})
    assert not bool(P.is_open(closed, DRAWERS, CAB.open_bound, CAB.open_below))
    assert bool(P.is_close(closed, DRAWERS, CAB.close_bound, CAB.close_above))
    one_open = with_qpos(closed, {3: -0.141})
    assert bool(P.is_open(one_open, DRAWERS, CAB.open_bound))             # any joint
    assert not bool(P.is_close(one_open, DRAWERS, CAB.close_bound))        # all joints
    almost = with_qpos(closed, {3: -0.139})
    assert not bool(P.is_open(almost, DRAWERS, CAB.open_bound))
    assert not bool(P.is_close(almost, DRAWERS, CAB.close_bound))          # neither open nor closed
    assert not bool(P.is_close(with_qpos(closed, {4: -0.001}), DRAWERS, CAB.close_bound))
    assert not bool(P.is_close(with_qpos(closed, {4: 0.0}), DRAWERS, CAB.close_bound))  # strictly > 0
    assert bool(P.is_open(with_qpos(s, {3: -0.141}), (3,), CAB.open_bound))
    assert not bool(P.is_open(with_qpos(s, {3: -0.141}), (2,), CAB.open_bound))   # another drawer's joint


def test_microwave_open_close_both_sides():
    s = blank()
    assert bool(P.is_open(with_qpos(s, {5: -1.31}), (5,), MW.open_bound))
    assert not bool(P.is_open(with_qpos(s, {5: -1.29}), (5,), MW.open_bound))
    assert bool(P.is_close(with_qpos(s, {5: -0.004}), (5,), MW.close_bound))
    assert not bool(P.is_close(with_qpos(s, {5: -0.006}), (5,), MW.close_bound))


def test_open_above_and_close_below_senses():
    short = P.ARTICULATIONS["short_cabinet"]
    s = blank()
    assert bool(P.is_open(with_qpos(s, {5: 0.101}), (5,), short.open_bound, short.open_below))
    assert not bool(P.is_open(with_qpos(s, {5: 0.099}), (5,), short.open_bound, short.open_below))
    assert bool(P.is_close(with_qpos(s, {5: -0.001}), (5,), short.close_bound, short.close_above))
    assert not bool(P.is_close(with_qpos(s, {5: 0.001}), (5,), short.close_bound, short.close_above))


def test_stove_turn_on_off_both_sides():
    s = blank()
    assert bool(P.turn_on(with_qpos(s, {6: 0.51}), (6,), STOVE.turnon_bound))
    assert bool(P.turn_on(with_qpos(s, {6: 0.5}), (6,), STOVE.turnon_bound))   # >= 0.5
    assert not bool(P.turn_on(with_qpos(s, {6: 0.49}), (6,), STOVE.turnon_bound))
    assert bool(P.turn_off(with_qpos(s, {6: -0.001}), (6,), STOVE.turnoff_bound))
    assert not bool(P.turn_off(with_qpos(s, {6: 0.0}), (6,), STOVE.turnoff_bound))   # < 0
    assert not bool(P.turn_off(with_qpos(s, {6: 0.001}), (6,), STOVE.turnoff_bound))


def test_thresholds_are_libero_s():
    assert (CAB.open_bound, CAB.close_bound) == (-0.14, 0.0)
    assert P.ARTICULATIONS["white_cabinet"] == CAB
    assert (MW.open_bound, MW.close_bound) == (-1.3, -0.005)
    assert (STOVE.turnon_bound, STOVE.turnoff_bound) == (0.5, 0.0)
    assert (P.ON_XY_TOLERANCE_M, P.UP_HEIGHT_M, P.ON_SITE_BELOW_M, P.ON_SITE_ABOVE_M, P.IN_SITE_LOWER_Z_M) == \
        (0.03, 1.0, 0.005, 0.10, 0.01)


# ------------------------------------------------------------------------------------------------
# goal_holds and jit

MIXED_GOAL = (
    ("on", A, B),                                      # the format envs/libero/env.py builds
    ("in", A, SITE, (0.05, 0.05, 0.05)),
    ("open", DRAWERS, -0.14, True),
    ("turnon", (6,), 0.5),
    ("up", A),
    ("true",),
)


def _mixed_state(drawer_q=-0.15, knob_q=0.6):
    s = site_at(blank(), SITE, [0.2, 0.1, 1.02])
    s = touching(at(at(s, B, [0.2, 0.1, 0.9]), A, [0.2, 0.1, 1.01]), A, B)
    return with_qpos(s, {3: drawer_q, 6: knob_q})


def test_goal_holds_is_the_and_of_its_conjuncts():
    s = _mixed_state()
    assert bool(P.goal_holds(s, MIXED_GOAL))
    assert not bool(P.goal_holds(_mixed_state(knob_q=0.4), MIXED_GOAL))
    assert not bool(P.goal_holds(_mixed_state(drawer_q=-0.1), MIXED_GOAL))
    assert not bool(P.goal_holds(s, MIXED_GOAL + (("false",),)))
    assert bool(P.goal_holds(s, ()))


def test_goal_holds_jits_and_does_not_retrace():
    fn = jax.jit(lambda s: P.goal_holds(s, MIXED_GOAL))
    assert bool(fn(_mixed_state()))
    assert not bool(fn(_mixed_state(knob_q=0.49)))
    assert fn._cache_size() == 1
    site_fn = jax.jit(lambda s: P.on_site(s, A, SITE, COOK, (PARENT,)))
    s = touching(at(site_at(blank(), SITE, SITE_POS), A, SITE_POS + [0, 0, COOK[2]]), A, PARENT)
    assert bool(site_fn(s)) and not bool(site_fn(at(s, A, SITE_POS + [0, 0, COOK[2] + 0.1 + EPS])))
    batched = jax.jit(jax.vmap(lambda q: P.goal_holds(_mixed_state().replace(qpos=q), MIXED_GOAL)))
    qs = jnp.stack([_mixed_state(knob_q=k).qpos for k in (0.3, 0.5, 0.7)])
    np.testing.assert_array_equal(np.asarray(batched(qs)), [False, True, True])


# ------------------------------------------------------------------------------------------------
# resolve_goal on a compiled model (objects only, no robot), states from MuJoCo C

SCENE_OBJECTS = ("akita_black_bowl_1", "plate_1", "alphabet_soup_1", "basket_1", "wooden_cabinet_1",
                 "flat_stove_1", "microwave_1")


@pytest.fixture(scope="module")
def small():
    spec = mujoco.MjSpec()
    parts = {}
    for k, name in enumerate(SCENE_OBJECTS):
        parts[name] = objects_lib.add_object(spec, spec.worldbody, name)
        spec.body(name).pos = [0.5 * k, 0.0, 0.9]
    objects_lib.add_region_site(spec, "main_table_stove_front_region", (-0.09, 0.17, -0.01, 0.25), 0.9)
    return spec.compile(), parts


def _state(small, qpos_by_joint: dict, body_pos: dict = {}) -> PhysState:
    """mj_forward at the given joint values and free-body positions, as a PhysState."""
    model = small[0]
    data = mujoco.MjData(model)
    for joint, value in qpos_by_joint.items():
        data.qpos[model.joint(joint).qposadr[0]] = value
    for body, pos in body_pos.items():
        adr = model.joint(f"{body}_joint").qposadr[0]
        data.qpos[adr:adr + 3] = pos
    mujoco.mj_forward(model, data)
    contact = np.zeros((model.nbody, model.nbody), bool)
    for c in data.contact[:data.ncon]:
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        contact[b1, b2] = contact[b2, b1] = c.dist < 0
    f32 = (lambda x: jnp.asarray(x, jnp.float32))
    return PhysState(
        time=f32(data.time), qpos=f32(data.qpos), qvel=f32(data.qvel), ctrl=f32(data.ctrl), xpos=f32(data.xpos),
        xquat=f32(data.xquat), geom_xpos=f32(data.geom_xpos), geom_xmat=f32(data.geom_xmat.reshape(-1, 3, 3)),
        site_xpos=f32(data.site_xpos), site_xmat=f32(data.site_xmat.reshape(-1, 3, 3)), cam_xpos=f32(data.cam_xpos),
        cam_xmat=f32(data.cam_xmat.reshape(-1, 3, 3)), tcp_jac=jnp.zeros((6, model.nv)), qfrc_bias=f32(data.qfrc_bias),
        body_contact=jnp.asarray(contact))


def _adr(model, joint):
    return int(model.joint(joint).qposadr[0])


def test_resolver_maps_names_to_ids(small):
    m = small[0]
    body, site = (lambda n: m.body(n).id), (lambda n: m.site(n).id)
    bowl = body("akita_black_bowl_1")
    levels = [_adr(m, f"wooden_cabinet_1_{lv}_level") for lv in ("bottom", "middle", "top")]
    got = P.resolve_goal(m, (
        ("On", "akita_black_bowl_1", "plate_1"),
        ("open", "wooden_cabinet_1_middle_region"),
        ("close", "wooden_cabinet_1"),
        ("Turnon", "flat_stove_1"),
        ("turnoff", "flat_stove_1"),
        ("close", "microwave_1"),
        ("in", "alphabet_soup_1", "basket_1_contain_region"),
        ("on", "akita_black_bowl_1", "flat_stove_1_cook_region"),
        ("on", "plate_1", "main_table_stove_front_region"),
        ("on", "akita_black_bowl_1", "wooden_cabinet_1"),
        ("up", "plate_1"),
    ))
    drawers = tuple(body(f"wooden_cabinet_1_{lv}_drawer") for lv in ("bottom", "middle", "top"))
    assert got[0] == ("on", bowl, body("plate_1"))
    assert got[1] == ("open", (_adr(m, "wooden_cabinet_1_middle_level"),), -0.14, True)
    assert got[2][0] == "close" and sorted(got[2][1]) == sorted(levels) and got[2][2:] == (0.0, True)
    assert got[3] == ("turnon", (_adr(m, "flat_stove_1_button"),), 0.5)
    assert got[4] == ("turnoff", (_adr(m, "flat_stove_1_button"),), 0.0)
    assert got[5] == ("close", (_adr(m, "microwave_1_microjoint"),), -0.005, True)
    assert got[6] == ("in", body("alphabet_soup_1"), site("basket_1_contain_region"),
                      pytest.approx(objects_lib.BASKET_CONTAIN_HALF_M))
    name, a, s, size, parents = got[7]
    assert (name, a, s) == ("on_site", bowl, site("flat_stove_1_cook_region"))
    assert size == pytest.approx(objects_lib.STOVE_COOK_REGION_HALF_M)
    assert set(parents) == {body("flat_stove_1"), body("flat_stove_1_knob")}
    assert got[8][0] == "on_site" and got[8][4] == ()                       # table region: no parent
    assert got[9] == ("on", bowl, body("wooden_cabinet_1"), drawers)
    assert got[10] == ("up", body("plate_1"))
    hash(got)                                                                # static: hashable


@pytest.mark.parametrize("goal, match", [
    ((("stack", "plate_1", "akita_black_bowl_1"),), r"unknown predicate 'stack'; valid predicates: close, false, in"),
    ((("on", "teapot_1", "plate_1"),), r"unknown object 'teapot_1'.*akita_black_bowl_1.*plate_1"),
    ((("in", "alphabet_soup_1", "basket_1_top_region"),), r"'basket_1_top_region'.*basket_1_contain_region"),
    ((("on", "plate_1", "kitchen_table_1"),), r"unknown object or region 'kitchen_table_1'"),
    ((("on", "plate_1"),), r"takes 2 argument"),
    ((("open", "plate_1"),), r"'plate'.*no joint states.*microwave_1, wooden_cabinet_1"),
    ((("turnon", "wooden_cabinet_1"),), r"no turnon state; it has: open, close"),
    ((("open", "flat_stove_1"),), r"no open state; it has: turnon, turnoff"),
    ((("in", "alphabet_soup_1", "basket_1"),), r"In needs a region site"),
    ((("close", "microwave_1_heating_region"),), r"body without joints; name the object 'microwave_1'"),
    ((("open", "main_table_stove_front_region"),), r"table region"),
    ((("open", "fridge_9"),), r"unknown object or region 'fridge_9'"),
    (((),), r"must start with a predicate name"),
])
def test_resolver_errors_name_the_bad_value(small, goal, match):
    with pytest.raises(ArvlaError, match=match):
        P.resolve_goal(small[0], goal)


def test_joint_states_from_mj_forward(small):
    m = small[0]
    goal = P.resolve_goal(m, (("open", "wooden_cabinet_1_top_region"),))
    close = P.resolve_goal(m, (("close", "wooden_cabinet_1_top_region"),))
    top = "wooden_cabinet_1_top_level"
    assert bool(P.goal_holds(_state(small, {top: -0.141}), goal))
    assert not bool(P.goal_holds(_state(small, {top: -0.139}), goal))
    assert bool(P.goal_holds(_state(small, {top: 0.001}), close))
    assert not bool(P.goal_holds(_state(small, {top: -0.001}), close))
    # the object form: any drawer open / every drawer closed
    obj_open = P.resolve_goal(m, (("open", "wooden_cabinet_1"),))
    obj_close = P.resolve_goal(m, (("close", "wooden_cabinet_1"),))
    all_closed = {f"wooden_cabinet_1_{lv}_level": 0.001 for lv in ("top", "middle", "bottom")}
    assert bool(P.goal_holds(_state(small, all_closed), obj_close))
    assert not bool(P.goal_holds(_state(small, all_closed), obj_open))
    one_open = dict(all_closed, wooden_cabinet_1_bottom_level=-0.15)
    assert bool(P.goal_holds(_state(small, one_open), obj_open))
    assert not bool(P.goal_holds(_state(small, one_open), obj_close))
    stove_on = P.resolve_goal(m, (("turnon", "flat_stove_1"),))
    assert bool(P.goal_holds(_state(small, {"flat_stove_1_button": 0.51}), stove_on))
    assert not bool(P.goal_holds(_state(small, {"flat_stove_1_button": 0.49}), stove_on))
    mw_close = P.resolve_goal(m, (("close", "microwave_1"),))
    assert bool(P.goal_holds(_state(small, {"microwave_1_microjoint": -0.004}), mw_close))
    assert not bool(P.goal_holds(_state(small, {"microwave_1_microjoint": -0.006}), mw_close))


def test_in_drawer_region_moves_with_the_drawer(small):
    m = small[0]
    goal = P.resolve_goal(m, (("in", "akita_black_bowl_1", "wooden_cabinet_1_top_region"),))
    cabinet = m.body("wooden_cabinet_1")
    region_centre = cabinet.pos + np.array([0.0, -0.16 - 0.0094, objects_lib.DRAWER_REGION_Z_M[2]])
    opened = {"wooden_cabinet_1_top_level": -0.16}
    s = _state(small, opened, {"akita_black_bowl_1": region_centre})
    np.testing.assert_allclose(s.site_xpos[m.site("wooden_cabinet_1_top_region").id], region_centre, atol=1e-3)
    assert bool(P.goal_holds(s, goal))
    floor = region_centre - [0, 0, DRAWER_SIZE[0]]
    assert bool(P.goal_holds(_state(small, opened, {"akita_black_bowl_1": floor - [0, 0, 0.0099]}), goal))
    assert not bool(P.goal_holds(_state(small, opened, {"akita_black_bowl_1": floor - [0, 0, 0.0101]}), goal))
    # the same point with the drawer shut is outside (the region went back into the cabinet)
    assert not bool(P.goal_holds(_state(small, {}, {"akita_black_bowl_1": region_centre}), goal))
