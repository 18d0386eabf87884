"""LIBERO's objects and fixtures (facts C.2, C.5): every builder compiles, follows the object
conventions, and the articulated fixtures carry LIBERO's joints and region sites.

Simulation here is MuJoCo C (a few hundred steps); MJX is only asked to accept the model.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver

from envs.errors import ArvlaError
from envs.libero import objects as objects_lib
from envs.libero import predicates as P
from envs.libero import scene as scene_lib
from envs.physics import PhysState

FIXTURES = ("wooden_cabinet", "white_cabinet", "flat_stove", "microwave", "wine_rack", "desk_caddy")
LIBERO_TYPES = (  # facts C.2: every object and fixture of the four suites (tables are the arena)
    "akita_black_bowl", "plate", "glazed_rim_porcelain_ramekin", "cookies", "alphabet_soup", "bbq_sauce",
    "butter", "chocolate_pudding", "cream_cheese", "ketchup", "milk", "orange_juice", "salad_dressing",
    "tomato_sauce", "basket", "porcelain_mug", "red_coffee_mug", "white_yellow_mug", "moka_pot",
    "chefmate_8_frypan", "wine_bottle", "black_book") + FIXTURES


def _subtree(model, root):
    return [b for b in range(model.nbody) if model.body_rootid[b] == root]


def _surface_points(model, g):
    """Points on geom g's surface (local frame) that include its extremes: box corners, rim circles."""
    size = model.geom_size[g]
    gtype = model.geom_type[g]
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        return np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3) * size
    angles = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return np.concatenate([ring * size[0] + [0, 0, z] for z in (-size[1], size[1])])
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.concatenate([ring * size[0], [[0, 0, size[0]], [0, 0, -size[0]]]])
    assert gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID, gtype
    return np.concatenate([ring * [size[0], size[1], 0], [[0, 0, size[2]], [0, 0, -size[2]]]])


def _build_two(type_name):
    """Two instances of `type_name` side by side in an empty spec, compiled and forwarded."""
    spec = mujoco.MjSpec()
    parts = []
    for k in (1, 2):
        parts.append(objects_lib.add_object(spec, spec.worldbody, f"{type_name}_{k}"))
        spec.body(f"{type_name}_{k}").pos = [0.8 * k, 0.0, 0.0]
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data, parts


def test_registry_covers_libero_s_objects():
    assert set(LIBERO_TYPES) <= set(objects_lib.OBJECTS), set(LIBERO_TYPES) - set(objects_lib.OBJECTS)
    with pytest.raises(ArvlaError, match="valid objects: .*basket"):
        objects_lib.add_object(mujoco.MjSpec(), mujoco.MjSpec().worldbody, "teapot_1")


@pytest.mark.parametrize("type_name", sorted(objects_lib.OBJECTS))
def test_builder_compiles_and_follows_conventions(type_name):
    model, data, parts = _build_two(type_name)
    for part in parts:
        root = model.body(part.body).id
        assert model.body_parentid[root] == 0
        assert part.movable == (type_name not in FIXTURES)
        if part.movable:
            joint = model.joint(f"{part.body}_joint")
            assert joint.bodyid[0] == root and model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_FREE
            assert model.body_jntnum[root] == 1 and part.joints == ()
        else:
            assert model.body_jntnum[root] == 0       # static: only child parts move
        bodies = _subtree(model, root)
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]
        collidable = {model.geom(g).name for g in geoms if model.geom_group[g] in (1, 3)}
        # every collision geom is a named box, listed in ObjectParts, and nothing collides by default
        assert collidable == set(part.collision_geoms), type_name
        assert part.base_geom == part.collision_geoms[0]
        assert len(set(part.collision_geoms)) == len(part.collision_geoms)
        for g in geoms:
            assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0
            assert model.geom_group[g] in (1, 2, 3)
            if model.geom_group[g] in (1, 3):
                assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX, model.geom(g).name
        # joints and sites carry the instance prefix, sites are boxes in the hidden group
        for name in part.joints + part.sites:
            assert name.startswith(part.body + "_")
        for name in part.sites:
            site = model.site(name)
            assert model.site_type[site.id] == mujoco.mjtGeom.mjGEOM_BOX
            assert model.site_group[site.id] == objects_lib.REGION_SITE_GROUP
            assert model.body_rootid[model.site_bodyid[site.id]] == root
        for name in part.joints:
            assert model.body_rootid[model.joint(name).bodyid[0]] == root
        # bottom-centre origin: nothing below it; the footprint and height bound every geom
        origin = data.xpos[root]
        points = [data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ p
                  for g in geoms for p in _surface_points(model, g)]
        rel = np.array(points) - origin
        assert rel[:, 2].min() > -1e-6, (type_name, rel[:, 2].min())
        assert rel[:, 2].max() < part.height_m + 0.005, (type_name, rel[:, 2].max(), part.height_m)
        assert np.linalg.norm(rel[:, :2], axis=1).max() < part.footprint_radius_m + 0.01, type_name
        assert model.body_subtreemass[root] > 0.05


def test_grocery_items_are_distinct_and_graspable():
    colours = [objects_lib.GROCERIES[t].body_rgba for t in objects_lib.GROCERIES]
    assert len(set(colours)) == len(colours) == 10
    for type_name, style in objects_lib.GROCERIES.items():
        # the gripper opens 8 cm: every item has a horizontal width it can close on
        assert 2 * min(style.half_m[:2]) < 0.075, type_name


# ------------------------------------------------------------------------------------------------
# articulated fixtures: LIBERO's joints, ranges, damping and sites (facts C.5)


def _single(type_name):
    model, data, parts = _build_two(type_name)
    return model, data, parts[0]


@pytest.mark.parametrize("type_name", ["wooden_cabinet", "white_cabinet"])
def test_cabinet_drawers_and_regions(type_name):
    model, data, part = _single(type_name)
    inst = part.body
    assert part.joints == tuple(f"{inst}_{lv}_level" for lv in ("bottom", "middle", "top"))
    for level in ("top", "middle", "bottom"):
        joint = model.joint(f"{inst}_{level}_level")
        assert model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_SLIDE
        np.testing.assert_allclose(model.jnt_axis[joint.id], [0, 1, 0])
        np.testing.assert_allclose(model.jnt_range[joint.id], [-0.16, 0.01])
        assert model.jnt_limited[joint.id]
        assert model.dof_damping[model.jnt_dofadr[joint.id]] == pytest.approx(50.0)
        site = model.site(f"{inst}_{level}_region")
        np.testing.assert_allclose(model.site_size[site.id], [0.02993, 0.07561, 0.10224])
        np.testing.assert_allclose(model.site_quat[site.id], [math.sqrt(0.5), 0, math.sqrt(0.5), 0], atol=1e-9)
        assert model.site_bodyid[site.id] == joint.bodyid[0]          # the region rides on its drawer
        # the drawer floor lies between the region's bottom face and 1 cm under it, so a bowl on it is In
        floor = model.geom(f"{inst}_{level}_floor").id
        floor_top = data.geom_xpos[floor][2] + model.geom_size[floor][2]
        region_bottom = data.site_xpos[site.id][2] - 0.02993
        assert region_bottom - P.IN_SITE_LOWER_Z_M < floor_top < region_bottom + 0.005
        # the handle bar stands clear of the face: room for a finger behind it
        handle, face = model.geom(f"{inst}_{level}_handle").id, model.geom(f"{inst}_{level}_front").id
        face_front = data.geom_xpos[face][1] - model.geom_size[face][1]
        gap = face_front - (data.geom_xpos[handle][1] + model.geom_size[handle][1])
        assert gap > 0.02
    top_side = model.site(f"{inst}_top_side")
    np.testing.assert_allclose(model.site_size[top_side.id], [0.12534, 0.09438, 0.00147])
    assert model.site_bodyid[top_side.id] == model.body(inst).id
    top = model.geom(part.base_geom).id
    assert data.site_xpos[top_side.id][2] + 0.00147 == pytest.approx(data.geom_xpos[top][2] + model.geom_size[top][2])
    # the drawers open along -y: at the open limit the top region moves 16 cm toward -y
    closed = data.site_xpos[model.site(f"{inst}_top_region").id].copy()
    data.qpos[model.joint(f"{inst}_top_level").qposadr[0]] = -0.16
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site_xpos[model.site(f"{inst}_top_region").id] - closed, [0, -0.16, 0], atol=1e-9)


def test_stove_knob_and_cook_region():
    model, data, part = _single("flat_stove")
    joint = model.joint("flat_stove_1_button")
    assert part.joints == ("flat_stove_1_button",)
    assert model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(model.jnt_axis[joint.id], [0, 0, 1])
    np.testing.assert_allclose(model.jnt_range[joint.id], [-0.005, 2.1])
    assert model.dof_damping[model.jnt_dofadr[joint.id]] == pytest.approx(1.0)
    assert part.handle_geoms == ("flat_stove_1_knob_bar",)
    assert model.geom_bodyid[model.geom("flat_stove_1_knob_bar").id] == joint.bodyid[0]
    site = model.site("flat_stove_1_cook_region").id
    np.testing.assert_allclose(model.site_size[site], [0.075, 0.075, 0.0025])
    base = model.geom(part.base_geom).id
    assert data.site_xpos[site][2] + 0.0025 == pytest.approx(data.geom_xpos[base][2] + model.geom_size[base][2])


def test_microwave_door_and_heating_region():
    model, data, part = _single("microwave")
    joint = model.joint("microwave_1_microjoint")
    assert model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(model.jnt_axis[joint.id], [0, 0, 1])
    np.testing.assert_allclose(model.jnt_range[joint.id], [-2.094, 0.0])
    assert model.dof_damping[model.jnt_dofadr[joint.id]] == pytest.approx(0.5)
    site = model.site("microwave_1_heating_region").id
    np.testing.assert_allclose(model.site_size[site], [0.12, 0.0835, 0.08])
    floor = model.geom(part.base_geom).id
    floor_top = data.geom_xpos[floor][2] + model.geom_size[floor][2]
    assert data.site_xpos[site][2] - 0.08 == pytest.approx(floor_top)
    # opening (negative angle) swings the door's free edge out toward -y
    panel = model.geom("microwave_1_door_panel").id
    y_closed = data.geom_xpos[panel][1]
    data.qpos[joint.qposadr[0]] = -1.5
    mujoco.mj_forward(model, data)
    assert data.geom_xpos[panel][1] < y_closed - 0.1


def test_basket_caddy_and_rack_regions():
    model, data, part = _single("basket")
    site = model.site("basket_1_contain_region").id
    np.testing.assert_allclose(model.site_size[site], [0.06108, 0.06108, 0.06949])
    assert model.site_pos[site][2] == pytest.approx(0.07185)
    model, data, part = _single("desk_caddy")
    site = model.site("desk_caddy_1_back_contain_region").id
    np.testing.assert_allclose(model.site_size[site], [0.02775, 0.06216, 0.06046])
    assert model.site_pos[site][2] - 0.06046 == pytest.approx(objects_lib.CADDY_FLOOR_TOP_M)
    # the back compartment takes the book standing up
    assert 2 * objects_lib.BLACK_BOOK_HALF_M[0] < 2 * 0.02775 and 2 * objects_lib.BLACK_BOOK_HALF_M[1] < 2 * 0.06216
    model, data, part = _single("wine_rack")
    site = model.site("wine_rack_1_top_region").id
    np.testing.assert_allclose(model.site_size[site], [0.10087, 0.022, 0.00251])
    np.testing.assert_allclose(model.site_quat[site], np.array([0.8549119, -0.5187733, 0, 0]) / np.linalg.norm(
        [0.8549119, -0.5187733]), atol=1e-7)
    tilt_deg = math.degrees(math.acos(data.site_xmat[site].reshape(3, 3)[2, 2]))
    assert tilt_deg == pytest.approx(62.5, abs=0.05)


def test_add_region_site():
    spec = mujoco.MjSpec()
    name = objects_lib.add_region_site(spec, "main_table_stove_front_region", (-0.09, 0.17, -0.01, 0.25), 0.9)
    model = spec.compile()
    site = model.site(name).id
    assert model.site_bodyid[site] == 0
    np.testing.assert_allclose(model.site_pos[site], [-0.05, 0.21, 0.9 - 0.007])
    np.testing.assert_allclose(model.site_size[site], [0.04, 0.04, 0.007])
    with pytest.raises(ArvlaError, match="x_min, y_min, x_max, y_max"):
        objects_lib.add_region_site(spec, "bad_region", (0.1, 0.0, 0.0, 0.1), 0.9)


# ------------------------------------------------------------------------------------------------
# in a scene: contact pairs, MJX, and objects coming to rest where LIBERO's goals test them

LAYOUT = {   # spread over and beyond the table; only MJX acceptance and resting are tested
    "wooden_cabinet_1": (0.30, -0.45, 0.0), "white_cabinet_1": (0.30, 0.45, 0.0), "flat_stove_1": (-0.35, -0.35, 0.0),
    "microwave_1": (0.75, 0.0, 0.0), "wine_rack_1": (0.0, -0.9, objects_lib.WINE_RACK_YAW),
    "desk_caddy_1": (0.0, 0.9, 0.0),
    "akita_black_bowl_1": (-0.15, 0.1, 0.0), "basket_1": (0.0, 0.0, 0.0), "alphabet_soup_1": (-0.2, 0.3, 0.0),
    "porcelain_mug_1": (0.1, 0.2, 0.0), "moka_pot_1": (-0.3, 0.0, 0.0), "chefmate_8_frypan_1": (0.1, -0.2, 0.0),
    "wine_bottle_1": (-0.1, -0.1, 0.0), "black_book_1": (-0.3, 0.2, 0.0),
}


@pytest.fixture(scope="module")
def big_scene():
    saved = dict(scene_lib.DEFAULT_LAYOUT)
    scene_lib.DEFAULT_LAYOUT.update(LAYOUT)
    try:
        yield scene_lib.build_scene(tuple(LAYOUT), fixture_contacts=True)
    finally:
        scene_lib.DEFAULT_LAYOUT.clear()
        scene_lib.DEFAULT_LAYOUT.update(saved)


def test_fixture_contacts_pairs():
    plain, _ = scene_lib.build_scene()
    with_fixtures, _ = scene_lib.build_scene(fixture_contacts=True)
    # Spatial scene: 7 handle geoms (3 drawer handles, 3 fronts, the knob bar) x 3 finger geoms, and
    # 9 cabinet support geoms (3 floors, backs, fronts) x 5 movable bases
    assert with_fixtures.npair - plain.npair == 7 * 3 + 9 * 5
    names = {with_fixtures.pair(i).name for i in range(with_fixtures.npair)}
    assert "left_finger_pad__wooden_cabinet_1_top_handle" in names
    assert "akita_black_bowl_1_base__wooden_cabinet_1_top_floor" in names
    assert "hand_collision__flat_stove_1_knob_bar" in names


def test_scene_with_every_fixture_puts_on_mjx(big_scene):
    model, info = big_scene
    table_top = model.geom("table_top").id
    for i in range(model.npair):
        g1, g2 = model.pair_geom1[i], model.pair_geom2[i]
        for g in (g1, g2):
            assert g == table_top or model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX, model.geom(g).name
        t1, t2 = sorted((model.geom_type[g1], model.geom_type[g2]))
        assert collision_driver.has_collision_fn(mujoco.mjtGeom(t1), mujoco.mjtGeom(t2)), model.pair(i).name
    names = {model.pair(i).name for i in range(model.npair)}
    assert "alphabet_soup_1_base__basket_1_wall_px" in names        # items push on the basket's walls
    assert "black_book_1_base__desk_caddy_1_back_wall" in names
    assert "right_finger_pad__microwave_1_door_handle" in names
    mjx_model = mjx.put_model(model)
    assert mjx_model.nq == model.nq


def _phys(model, data) -> PhysState:
    """The predicates' view of MuJoCo C's state after mj_forward."""
    contact = np.zeros((model.nbody, model.nbody), bool)
    for c in data.contact[:data.ncon]:
        if c.dist < 0:
            b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
            contact[b1, b2] = contact[b2, b1] = True
    f32 = (lambda x: jnp.asarray(x, jnp.float32))
    return PhysState(
        time=f32(data.time), qpos=f32(data.qpos), qvel=f32(data.qvel), ctrl=f32(data.ctrl), xpos=f32(data.xpos),
        xquat=f32(data.xquat), geom_xpos=f32(data.geom_xpos), geom_xmat=f32(data.geom_xmat.reshape(-1, 3, 3)),
        site_xpos=f32(data.site_xpos), site_xmat=f32(data.site_xmat.reshape(-1, 3, 3)), cam_xpos=f32(data.cam_xpos),
        cam_xmat=f32(data.cam_xmat.reshape(-1, 3, 3)), tcp_jac=jnp.zeros((6, model.nv)),
        qfrc_bias=f32(data.qfrc_bias), body_contact=jnp.asarray(contact))


def _put(model, data, obj, pos, quat=(1.0, 0.0, 0.0, 0.0)):
    adr = model.joint(f"{obj}_joint").qposadr[0]
    data.qpos[adr:adr + 7] = list(pos) + list(quat)


def test_objects_come_to_rest_where_the_goals_hold(big_scene):
    model, info = big_scene
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    data.qpos[model.joint("wooden_cabinet_1_top_level").qposadr[0]] = -0.16
    data.qpos[model.joint("flat_stove_1_button").qposadr[0]] = 1.0
    mujoco.mj_forward(model, data)
    site = (lambda n: data.site_xpos[model.site(n).id].copy())
    lift = np.array([0, 0, 0.004])
    _put(model, data, "akita_black_bowl_1", site("wooden_cabinet_1_top_region") - [0, 0, 0.02993] + lift)
    _put(model, data, "alphabet_soup_1", site("basket_1_contain_region") - [0, 0, 0.06949] + [0, 0, 0.008])
    _put(model, data, "porcelain_mug_1", site("wooden_cabinet_1_top_side") + [0, 0, 0.00147] + lift)
    _put(model, data, "moka_pot_1", site("flat_stove_1_cook_region") + [0, 0, 0.0025] + lift)
    _put(model, data, "black_book_1", site("desk_caddy_1_back_contain_region") - [0, 0, 0.06046] + lift)
    # the bottle lies in the rack's cradle, axis along the cradle, 1 cm up-slope of its stop
    across, along = objects_lib.wine_rack_axes()
    rack = data.xpos[model.body("wine_rack_1").id]
    rack_rot = data.xmat[model.body("wine_rack_1").id].reshape(3, 3)
    rest = (rack + rack_rot @ np.asarray(objects_lib.WINE_RACK_BOTTLE_REST_M) + 0.01 * np.asarray(along)
            + 0.002 * np.asarray(across))
    tilt = math.atan2(-along[1], along[2])            # turns the bottle's +z onto `along`
    _put(model, data, "wine_bottle_1", rest, (math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0))
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    goal = P.resolve_goal(model, (
        ("in", "akita_black_bowl_1", "wooden_cabinet_1_top_region"),
        ("open", "wooden_cabinet_1_top_region"),
        ("in", "alphabet_soup_1", "basket_1_contain_region"),
        ("on", "porcelain_mug_1", "wooden_cabinet_1_top_side"),
        ("on", "moka_pot_1", "flat_stove_1_cook_region"),
        ("turnon", "flat_stove_1"),
        ("in", "black_book_1", "desk_caddy_1_back_contain_region"),
        ("on", "wine_bottle_1", "wine_rack_1_top_region"),
    ))
    phys = _phys(model, data)
    held = {conjunct[0] + str(k): bool(P.goal_holds(phys, (conjunct,))) for k, conjunct in enumerate(goal)}
    assert all(held.values()), held
    # at rest, not falling through: the bowl on the drawer floor, the bottle against the stop
    bowl_z = data.xpos[model.body("akita_black_bowl_1").id][2]
    floor = model.geom("wooden_cabinet_1_top_floor").id
    assert bowl_z == pytest.approx(data.geom_xpos[floor][2] + model.geom_size[floor][2], abs=2e-3)
    assert np.abs(data.qvel).max() < 0.05


def test_drawer_door_and_knob_move_under_force(big_scene):
    """External forces stand in for the gripper: the joints move within LIBERO's ranges and the
    joint-state predicates follow."""
    model, info = big_scene
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    drawer = model.body("white_cabinet_1_middle_drawer").id
    door = model.body("microwave_1_door").id
    knob = model.body("flat_stove_1_knob").id
    rot = data.xmat[drawer].reshape(3, 3)
    data.xfrc_applied[drawer, :3] = rot @ [0.0, -20.0, 0.0]      # pull the middle drawer out
    data.xfrc_applied[door, 3:] = [0.0, 0.0, -1.0]               # swing the door open
    data.xfrc_applied[knob, 3:] = [0.0, 0.0, 1.0]                # turn the knob on (1 rad/s against its damping)
    for _ in range(int(1.5 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    q = (lambda j: data.qpos[model.joint(j).qposadr[0]])
    assert q("white_cabinet_1_middle_level") == pytest.approx(-0.16, abs=3e-3)
    assert q("microwave_1_microjoint") == pytest.approx(-2.094, abs=0.01)
    assert 1.0 < q("flat_stove_1_button") < 2.1
    phys = _phys(model, data)
    for conjunct, expected in ((("open", "white_cabinet_1_middle_region"), True),
                               (("open", "white_cabinet_1_top_region"), False),
                               (("close", "white_cabinet_1"), False),
                               (("open", "microwave_1"), True),
                               (("turnon", "flat_stove_1"), True),
                               (("turnoff", "flat_stove_1"), False)):
        assert bool(P.goal_holds(phys, P.resolve_goal(model, (conjunct,)))) == expected, conjunct
