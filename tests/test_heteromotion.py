"""HeteroMotion on the SO-101 (envs/so101/scene.py, envs/so101/tasks/, envs/so101/env.py,
envs/so101/experts.py): the shared scene, the task registry with the paper's instructions, the seeded
initial states, every success predicate and the paper's partial-credit scorers on hand-built states
on both sides of their thresholds, the env's action modes, and the scripted experts on a few initial
states (MuJoCo C)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from arvla_jax.experiments import expert_tables
from envs.errors import ArvlaError
from envs import physics as phys_lib
from envs import render as render_lib
from envs.so101 import robot as so101
from envs.so101 import experts as ex
from envs.so101 import scene as sc
from envs.so101.env import STATE_NAMES, So101Env, So101EnvConfig
from envs.so101 import tasks as hm

TABLE_Z = sc.TABLE_TOP_Z


@pytest.fixture(scope="module")
def scene():
    return sc.build_so101_scene()


@pytest.fixture(scope="module")
def base_phys(scene):
    """A real state (MuJoCo C forward) to edit: objects parked, arm at home."""
    m, info = scene
    physics = phys_lib.make_physics(m, backend="c", n_substeps=1, tcp_site=info.tcp_site, n_threads=1)
    return phys_lib.initial_state(physics, m.key_qpos[0], m.key_ctrl[0])


# ------------------------------------------------------------------------------------- scene


def test_scene_compiles_with_the_paper_cameras(scene):
    m, info = scene
    assert info.cameras == ("top", "side", "wrist_cam")
    for cam in ("top", "side"):
        w, h = m.cam_resolution[m.camera(cam).id]
        assert (w, h) == (640, 480)  # the paper's resolution: 4:3
    w, h = sc.DEFAULT_RENDER_SIZE
    assert w * 3 == h * 4
    assert m.nmat >= 1
    assert m.nkey == 1 and np.allclose(m.key_qpos[0][list(info.robot_qpos_adr)], so101.HOME_QPOS_RAD)
    # explicit pairs only, between boxes and planes (mujoco-mjx 3.17 has no box-cylinder collision)
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    allowed = {int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_PLANE)}
    assert m.npair > 100
    assert {int(m.geom_type[g]) for g in np.concatenate([m.pair_geom1, m.pair_geom2])} <= allowed
    pairs = {frozenset((m.geom(a).name, m.geom(b).name)) for a, b in zip(m.pair_geom1, m.pair_geom2)}

    def paired(a, b):
        return frozenset((a, b)) in pairs

    for obj in sc.GRASPABLES:
        assert paired("fixed_jaw_pad", f"{obj}_base") and paired("moving_jaw_pad", f"{obj}_base")
        assert paired(f"{obj}_base", "table_top") and paired("hand_palm", f"{obj}_base")
    assert paired("block_red_base", "cup_blue_wall_px") and paired("marker_base", "bin_base")
    assert paired("fixed_jaw_pad", "table_top") and paired("bin_base", "floor")
    assert not paired("marker_base", "cup_red_base")  # only blocks go into cups
    mjx.put_model(m)  # every collision pair has an MJX collision function


def test_parked_objects_are_out_of_the_workspace_and_collision(scene):
    """Parked objects rest on the floor under the table (inside its solid visual block), touch only
    the floor, do not move, and no camera sees them."""
    m, info = scene
    name = "pick_place_cup"
    task = hm.get_task(name)
    d = mujoco.MjData(m)
    d.qpos[:] = hm.init_states(name).qpos[0]
    d.ctrl[:] = m.key_ctrl[0]
    parked = [n for n in sc.OBJECTS if n not in task.objects]
    start = {n: d.qpos[info.qpos_adr(n):info.qpos_adr(n) + 3].copy() for n in parked}
    for _ in range(100):
        mujoco.mj_step(m, d)
    parked_bodies = {info.body(n) for n in parked}
    for n in parked:
        p = d.xpos[info.body(n)]
        assert np.linalg.norm(p - start[n]) < 1e-3, n
        assert p[2] < 0.1 and sc.TABLE_X_M[0] < p[0] < sc.TABLE_X_M[1] and sc.TABLE_Y_M[0] < p[1] < sc.TABLE_Y_M[1]
        assert np.linalg.norm(p - np.asarray(sc.ROBOT_BASE_POS)) > 0.6  # the arm reaches 0.44 m at most
    for c in d.contact[:d.ncon]:
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if b1 in parked_bodies or b2 in parked_bodies:
            assert 0 in (b1, b2) and (m.geom(c.geom1).name == "floor" or m.geom(c.geom2).name == "floor")
    # the cameras' segmentation never shows a parked object's geom (project renderer, tiny images)
    spec = render_lib.make_render_spec(m, ("top", "side"), 24, 32)
    mujoco.mj_forward(m, d)
    frames = jax.jit(render_lib.render, static_argnums=0)(
        spec, jnp.asarray(d.geom_xpos), jnp.asarray(d.geom_xmat), jnp.asarray(d.cam_xpos),
        jnp.asarray(d.cam_xmat), render_lib.default_params(spec))
    seen_bodies = {int(m.geom_bodyid[g]) for g in np.unique(np.asarray(frames.segmentation)) if g >= 0}
    assert not seen_bodies & parked_bodies
    assert {info.body("block_red"), info.body("cup_blue")} & seen_bodies


# ------------------------------------------------------------------------------------- registry


def test_registry_has_the_papers_tasks():
    assert len(hm.HETERO_TASKS) == 18 and len(hm.TABLE2_TASKS) == 15 and len(hm.DOWNSTREAM_TASKS) == 3
    table2 = [t for t in hm.TASKS if t.category != "Downstream"]
    for category in hm.CATEGORIES[:5]:
        assert sum(t.category == category for t in table2) == 3
    by_name = {t.name: t for t in hm.TASKS}
    assert by_name["cond_sides"].instruction == (
        "If the block is near the sides, move it inward; else move it toward the sides.")
    assert by_name["cond_bowl"].instruction == (
        "If the object is behind the bowl, pull it forward; else push it behind the bowl")
    assert by_name["push_block_to_box"].instruction == "Push the block until it touches the box"
    assert by_name["bin_non_blue"].instruction == "Move every non blue object to the bin"
    assert by_name["take_block_from_human"].instruction == "Take the block from the human hand and put it into the bin"
    # the paper's text ends after "to"; the policy prompt completes it
    assert by_name["bin_all_but_block"].instruction == "Move everything except the block to"
    assert by_name["bin_all_but_block"].language == "Move everything except the block to the bin"
    assert all(hm.get_task(n).has_scorer for n in hm.DOWNSTREAM_TASKS)
    assert not any(hm.get_task(n).has_scorer for n in hm.TABLE2_TASKS)
    assert set(ex.PLANS) == set(hm.HETERO_TASKS)
    with pytest.raises(ArvlaError, match="valid HeteroMotion tasks: .*blocks_in_line"):
        hm.get_task("pick_place")


# ------------------------------------------------------------------------------------- initial states


def _check_placement(p: hm.Placement, row: np.ndarray, placed: dict, tol: float = 1e-9):
    x, y, z, yaw = row
    assert p.yaw[0] - tol <= yaw <= p.yaw[1] + tol
    if p.relative_to is None:
        assert p.x[0] - tol <= x <= p.x[1] + tol and p.y[0] - tol <= y <= p.y[1] + tol
        return
    ref = placed[p.relative_to].copy()
    if p.relative_to == sc.HAND:
        ref[:3] += hm.HAND_ENTRY_OFFSET_M
    d = np.array([x, y]) - ref[:2]
    if p.polar:
        assert p.x[0] - tol <= np.linalg.norm(d) <= p.x[1] + tol
    else:
        assert p.x[0] - tol <= d[0] <= p.x[1] + tol and p.y[0] - tol <= d[1] <= p.y[1] + tol


def test_init_states_are_deterministic_and_inside_their_regions(scene):
    m, info = scene
    for task in hm.TASKS:
        states = hm.init_states(task.name)
        assert states.qpos.shape == (50, m.nq) and states.goal.shape == (50, hm.GOAL_DIM)
        for i in range(0, 50, 7):
            variant = task.placements[i % len(task.placements)]
            placed = {p.obj: states.placed[i, k] for k, p in enumerate(variant)}
            for k, p in enumerate(variant):
                _check_placement(p, states.placed[i, k], placed)
                if p.obj == sc.HAND:
                    continue
                a = info.qpos_adr(p.obj)
                settled = states.qpos[i, a:a + 3]
                assert np.linalg.norm(settled[:2] - states.placed[i, k, :2]) < 0.003, (task.name, p.obj)
                if p.relative_to != sc.HAND:
                    assert abs(settled[2] - TABLE_Z) < 0.002, (task.name, p.obj)
                    r = np.hypot(settled[0] - sc.PAN_AXIS_XY[0], settled[1] - sc.PAN_AXIS_XY[1])
                    assert sc.REACH_M[0] - 0.003 < r < sc.REACH_M[1] + 0.003, (task.name, p.obj)  # in reach
            for n in sc.OBJECTS:
                if n not in task.objects:
                    a = info.qpos_adr(n)
                    assert np.allclose(states.qpos[i, a:a + 3], info.park_pos(n), atol=1e-3), (task.name, n)
    again = hm.sample_init_states(hm.get_task("cond_bowl"), n=5)
    assert np.array_equal(again.qpos, hm.init_states("cond_bowl").qpos[:5])
    assert np.array_equal(again.goal, hm.init_states("cond_bowl").goal[:5])
    other = hm.sample_init_states(hm.get_task("cond_bowl"), n=5, seed=1)
    assert not np.allclose(other.qpos, again.qpos)
    # the conditional tasks meet both branches
    for name in ("cond_sides", "cond_bowl", "cond_bin_or_box"):
        branch = hm.init_states(name).goal[:, hm.G_BRANCH]
        assert 0.1 < branch.mean() < 0.9, name
    # the hand starts across the table, beyond its far edge
    hand = hm.init_states("give_block_to_human")
    assert np.all(hand.goal[:, hm.G_HAND_START][:, 0] > sc.TABLE_X_M[1] - 0.05)


def test_no_task_is_solved_at_the_start(scene):
    m, info = scene
    physics = phys_lib.make_physics(m, backend="c", n_substeps=1, tcp_site=info.tcp_site)
    for task in hm.TASKS:
        states = hm.init_states(task.name)
        phys = jax.vmap(lambda q: phys_lib.initial_state(physics, q, m.key_ctrl[0]))(jnp.asarray(states.qpos))
        solved = jax.vmap(lambda p, g: task.success(info, p, g))(phys, jnp.asarray(states.goal))
        assert not np.any(np.asarray(solved)), task.name


# ------------------------------------------------------------------------------------- predicates

GOAL0 = np.zeros(hm.GOAL_DIM, np.float32)


def _state(base, info, positions: dict, contacts=(), yaws: dict | None = None):
    """`base` with object origins moved to `positions` {name: (x, y, z)} (z relative to the table
    top), yaw set for `yaws`, and exactly the body contacts `contacts` [(a, b)]: names of objects or
    "table", "floor", "grip" (fixed jaw), "jaw" (moving jaw), "hand"."""
    special = {"table": info.table_body, "floor": info.floor_body, "grip": info.gripper_body,
               "jaw": info.moving_jaw_body, "hand": info.hand_body}
    xpos, xquat = base.xpos, base.xquat
    for name, (x, y, z) in positions.items():
        xpos = xpos.at[special.get(name) or info.body(name)].set(jnp.array([x, y, TABLE_Z + z]))
    for name, yaw in (yaws or {}).items():
        xquat = xquat.at[info.body(name)].set(jnp.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]))
    contact = jnp.zeros_like(base.body_contact)
    for a, b in contacts:
        ia, ib = special.get(a) or info.body(a), special.get(b) or info.body(b)
        contact = contact.at[ia, ib].set(True).at[ib, ia].set(True)
    return base.replace(xpos=xpos, xquat=xquat, body_contact=contact)


def _goal(branch=0.0, aux=0.0):
    g = GOAL0.copy()
    g[hm.G_BRANCH], g[hm.G_AUX] = branch, aux
    return jnp.asarray(g)


BIN_AT = (0.22, -0.12, 0.0)
BIN_IN = (0.22, -0.12, sc.BIN_FLOOR_M)
HAND_AT = (0.23, 0.0, 0.07)
ON_PALM = (0.23, 0.0, 0.07 + sc.PALM_HALF_M[2])

# (task, goal, positions, contacts, expected): both sides of each threshold
CASES = [
    ("cond_sides", _goal(1.0), {"block_green": (0.2, 0.045, 0)}, (), True),  # near a side -> moved inward
    ("cond_sides", _goal(1.0), {"block_green": (0.2, -0.055, 0)}, (), False),
    ("cond_sides", _goal(0.0, 1.0), {"block_green": (0.2, 0.115, 0)}, (), True),  # middle -> moved to a side
    ("cond_sides", _goal(0.0, 1.0), {"block_green": (0.2, -0.105, 0)}, (), False),
    ("cond_sides", _goal(1.0), {"block_green": (0.2, 0.0, 0.02)}, (), False),  # lifted, not put down
    ("cond_bin_or_box", _goal(0.0), {"bin": BIN_AT, "box": (0.22, 0.12, 0), "block_yellow": BIN_IN}, (), True),
    ("cond_bin_or_box", _goal(0.0), {"bin": BIN_AT, "box": (0.22, 0.12, 0), "block_yellow": (0.22, -0.04, 0)}, (),
     False),
    ("cond_bin_or_box", _goal(1.0), {"bin": BIN_AT, "box": (0.22, 0.12, 0), "block_yellow": (0.15, 0.12, 0)}, (),
     True),  # 7 cm from the box centre: 3.5 cm from its face
    ("cond_bin_or_box", _goal(1.0), {"bin": BIN_AT, "box": (0.22, 0.12, 0), "block_yellow": (0.14, 0.12, 0)}, (),
     False),
    ("cond_bin_or_box", _goal(1.0), {"bin": BIN_AT, "box": (0.22, 0.12, 0), "block_yellow": BIN_IN}, (), False),
    ("cond_bowl", _goal(1.0), {"bowl": (0.22, 0, 0), "block_blue": (0.165, 0.02, 0)}, (), True),  # pulled forward
    ("cond_bowl", _goal(1.0), {"bowl": (0.22, 0, 0), "block_blue": (0.175, 0.02, 0)}, (), False),
    ("cond_bowl", _goal(0.0), {"bowl": (0.22, 0, 0), "block_blue": (0.275, 0.05, 0)}, (), True),  # pushed behind
    ("cond_bowl", _goal(0.0), {"bowl": (0.22, 0, 0), "block_blue": (0.275, 0.07, 0)}, (), False),
    ("marker_between_blocks", GOAL0, {"block_red": (0.2, 0.1, 0), "block_blue": (0.2, -0.1, 0),
                                      "marker": (0.22, 0.03, 0)}, (), True),
    ("marker_between_blocks", GOAL0, {"block_red": (0.2, 0.1, 0), "block_blue": (0.2, -0.1, 0),
                                      "marker": (0.2, 0.05, 0)}, (), False),  # 25 % along
    ("marker_between_blocks", GOAL0, {"block_red": (0.2, 0.1, 0), "block_blue": (0.2, -0.1, 0),
                                      "marker": (0.235, 0.0, 0)}, (), False),  # 3.5 cm off the segment
    ("blocks_in_line", GOAL0, {"block_red": (0.2, 0.06, 0), "block_green": (0.21, 0.0, 0),
                               "block_blue": (0.219, -0.06, 0)}, (), True),
    ("blocks_in_line", GOAL0, {"block_red": (0.2, 0.06, 0), "block_green": (0.21, 0.0, 0),
                               "block_blue": (0.221, -0.06, 0)}, (), False),
    ("blocks_in_line", GOAL0, {"block_red": (0.2, 0.015, 0), "block_green": (0.2, 0.0, 0),
                               "block_blue": (0.2, -0.06, 0)}, (), False),  # two blocks on one spot
    ("block_right_of_marker", GOAL0, {"marker": (0.2, 0, 0), "block_yellow": (0.24, -0.035, 0)}, (), True),
    ("block_right_of_marker", GOAL0, {"marker": (0.2, 0, 0), "block_yellow": (0.2, -0.025, 0)}, (), False),
    ("block_right_of_marker", GOAL0, {"marker": (0.2, 0, 0), "block_yellow": (0.2, 0.05, 0)}, (), False),  # left
    ("block_right_of_marker", GOAL0, {"marker": (0.2, 0, 0), "block_yellow": (0.26, -0.05, 0)}, (), False),
    ("slide_block_right", GOAL0, {"block_red": (0.2, -0.115, 0)}, (), True),
    ("slide_block_right", GOAL0, {"block_red": (0.2, -0.105, 0)}, (), False),
    ("slide_block_right", GOAL0, {"block_red": (0.2, -0.13, 0)}, (("block_red", "grip"),), False),
    ("push_block_to_region", GOAL0, {sc.MARK: (0.2, 0, 0), "block_green": (0.235, 0.035, 0)}, (), True),
    ("push_block_to_region", GOAL0, {sc.MARK: (0.2, 0, 0), "block_green": (0.245, 0.0, 0)}, (), False),
    ("push_block_to_box", GOAL0, {"box": (0.2, 0, 0), "block_yellow": (0.2 - 0.035 - 0.0125 - 0.002, 0, 0)}, (),
     True),  # resting 2 mm from the box
    ("push_block_to_box", GOAL0, {"box": (0.2, 0, 0), "block_yellow": (0.2 - 0.035 - 0.0125 - 0.005, 0, 0)}, (),
     False),
    ("push_block_to_box", GOAL0, {"box": (0.2, 0, 0), "block_yellow": (0.14, 0, 0)}, (("block_yellow", "box"),),
     True),
    ("bin_all_but_red", GOAL0, {"bin": BIN_AT, "block_blue": BIN_IN, "block_green": BIN_IN,
                                "block_red": (0.2, 0.05, 0)}, (), True),
    ("bin_all_but_red", GOAL0, {"bin": BIN_AT, "block_blue": BIN_IN, "block_green": BIN_IN, "block_red": BIN_IN},
     (), False),
    ("bin_all_but_red", GOAL0, {"bin": BIN_AT, "block_blue": BIN_IN, "block_green": (0.22, -0.05, 0),
                                "block_red": (0.2, 0.05, 0)}, (), False),
    ("bin_all_but_block", GOAL0, {"bin": BIN_AT, "marker": BIN_IN, "cracker": BIN_IN,
                                  "block_yellow": (0.2, 0.05, 0)}, (), True),
    ("bin_all_but_block", GOAL0, {"bin": BIN_AT, "marker": BIN_IN, "cracker": BIN_IN,
                                  "block_yellow": BIN_IN}, (), False),
    ("bin_non_blue", GOAL0, {"bin": BIN_AT, "marker": BIN_IN, "block_red": BIN_IN,
                             "block_blue": (0.2, 0.05, 0)}, (), True),
    ("bin_non_blue", GOAL0, {"bin": BIN_AT, "marker": (0.22, -0.12 + 0.06, 0.0), "block_red": BIN_IN,
                             "block_blue": (0.2, 0.05, 0)}, (), False),  # marker beyond the bin's wall
    ("give_block_to_human", GOAL0, {"hand": HAND_AT, "block_red": ON_PALM}, (("block_red", "hand"),), True),
    ("give_block_to_human", GOAL0, {"hand": HAND_AT, "block_red": ON_PALM},
     (("block_red", "hand"), ("block_red", "jaw")), False),  # not let go yet
    ("give_block_to_human", GOAL0, {"hand": HAND_AT, "block_red": (0.23, 0.05, 0.08)}, (("block_red", "hand"),),
     False),  # beside the palm
    ("take_block_from_human", GOAL0, {"bin": BIN_AT, "block_blue": BIN_IN, "hand": HAND_AT}, (), True),
    ("take_block_from_human", GOAL0, {"bin": BIN_AT, "block_blue": ON_PALM, "hand": HAND_AT},
     (("block_blue", "hand"),), False),
    ("give_cracker_to_human", GOAL0, {"hand": HAND_AT, "cracker": ON_PALM}, (("cracker", "hand"),), True),
    ("give_cracker_to_human", GOAL0, {"hand": HAND_AT, "cracker": ON_PALM}, (), False),
    ("pick_place_cup", GOAL0, {"cup_blue": (0.2, 0, 0), "block_red": (0.2, 0.025, sc.CUP_FLOOR_M)}, (), True),
    ("pick_place_cup", GOAL0, {"cup_blue": (0.2, 0, 0), "block_red": (0.2, 0.035, sc.CUP_FLOOR_M)}, (), False),
    ("stack_blocks", GOAL0, {"block_blue": (0.2, 0, 0), "block_red": (0.21, 0.01, 0.025)},
     (("block_red", "block_blue"),), True),
    ("stack_blocks", GOAL0, {"block_blue": (0.2, 0, 0), "block_red": (0.212, 0.01, 0.025)},
     (("block_red", "block_blue"),), False),
    ("sort_blocks", GOAL0, {"cup_red": (0.2, 0.1, 0), "cup_blue": (0.2, -0.1, 0),
                            "block_red": (0.2, 0.1, sc.CUP_FLOOR_M), "block_blue": (0.2, -0.1, sc.CUP_FLOOR_M)}, (),
     True),
    ("sort_blocks", GOAL0, {"cup_red": (0.2, 0.1, 0), "cup_blue": (0.2, -0.1, 0),
                            "block_red": (0.2, -0.1, sc.CUP_FLOOR_M), "block_blue": (0.2, 0.1, sc.CUP_FLOOR_M)}, (),
     False),  # each in the other's cup
]


@pytest.mark.parametrize("name,goal,positions,contacts,expected", CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_success_predicates(scene, base_phys, name, goal, positions, contacts, expected):
    _, info = scene
    task = hm.get_task(name)
    phys = _state(base_phys, info, positions, contacts)
    assert bool(task.success(info, phys, goal)) is expected


def test_every_task_has_success_cases():
    assert {c[0] for c in CASES if c[-1]} == set(hm.HETERO_TASKS)
    assert {c[0] for c in CASES if not c[-1]} == set(hm.HETERO_TASKS)


def test_predicates_jit(scene, base_phys):
    _, info = scene
    task = hm.get_task("cond_bowl")
    fn = jax.jit(lambda phys, goal: task.success(info, phys, goal))
    phys = _state(base_phys, info, {"bowl": (0.22, 0, 0), "block_blue": (0.165, 0.02, 0)})
    assert bool(fn(phys, _goal(1.0))) and not bool(fn(phys, _goal(0.0)))


HELD = (("grip", None), ("jaw", None))  # both jaws on the object, nothing under it


def _held(name):
    return tuple((name, side) for side, _ in HELD)


def test_pick_place_scorer(scene, base_phys):
    _, info = scene
    task = hm.get_task("pick_place_cup")
    cup = {"cup_blue": (0.2, 0, 0)}
    cases = [
        ({**cup, "block_red": (0.25, 0.05, 0)}, (("block_red", "table"),), 0.0),  # failure
        ({**cup, "block_red": (0.25, 0.05, 0.05)}, _held("block_red"), 0.5),  # grasped, not placed
        ({**cup, "block_red": (0.25, 0.05, 0.0)}, _held("block_red") + (("block_red", "table"),),
         0.0),  # pinched, still on the table
        ({**cup, "block_red": (0.2, 0.0, sc.CUP_FLOOR_M)}, (), 1.0),  # in the cup
        ({**cup, "block_red": (0.2, 0.0, sc.CUP_FLOOR_M)}, _held("block_red"), 0.5),  # in the cup, still held
    ]
    for positions, contacts, expected in cases:
        assert float(task.score_stage(info, _state(base_phys, info, positions, contacts), GOAL0)) == expected


def test_stack_scorer(scene, base_phys):
    _, info = scene
    task = hm.get_task("stack_blocks")
    blue = {"block_blue": (0.2, 0, 0)}
    on_top = (("block_red", "block_blue"),)
    cases = [
        ({**blue, "block_red": (0.25, 0.05, 0)}, (), 0.0),  # failure to grasp
        ({**blue, "block_red": (0.25, 0.05, 0.05)}, _held("block_red"), 0.5),
        ({**blue, "block_red": (0.2, 0.0, 0.06)}, _held("block_blue"), 0.5),  # the other cube grasped
        ({**blue, "block_red": (0.2, 0.0, 0.025)}, on_top, 1.0),
        ({**blue, "block_red": (0.2, 0.0, 0.025)}, on_top + _held("block_red"), 0.5),  # not let go
        ({**blue, "block_red": (0.22, 0.0, 0.025)}, on_top, 0.0),  # 2 cm off: not stacked
    ]
    for positions, contacts, expected in cases:
        assert float(task.score_stage(info, _state(base_phys, info, positions, contacts), GOAL0)) == expected


def test_sort_scorer_quarter_steps(scene, base_phys):
    _, info = scene
    task = hm.get_task("sort_blocks")
    cups = {"cup_red": (0.2, 0.1, 0), "cup_blue": (0.2, -0.1, 0)}
    red_in, blue_in = (0.2, 0.1, sc.CUP_FLOOR_M), (0.2, -0.1, sc.CUP_FLOOR_M)
    red_out, blue_out = (0.26, 0.05, 0), (0.26, -0.05, 0)
    lifted_red, lifted_blue = (0.26, 0.05, 0.05), (0.26, -0.05, 0.05)
    cases = [
        ({"block_red": red_out, "block_blue": blue_out}, (), 0.0),
        ({"block_red": lifted_red, "block_blue": blue_out}, _held("block_red"), 0.25),  # first cube grasped
        ({"block_red": red_out, "block_blue": lifted_blue}, _held("block_blue"), 0.25),  # either may be first
        ({"block_red": red_in, "block_blue": blue_out}, (), 0.5),  # first cube placed
        ({"block_red": red_in, "block_blue": lifted_blue}, _held("block_blue"), 0.75),  # ... and second grasped
        ({"block_red": lifted_red, "block_blue": blue_in}, _held("block_red"), 0.75),
        ({"block_red": red_in, "block_blue": blue_in}, (), 1.0),
        ({"block_red": (0.2, -0.1, sc.CUP_FLOOR_M), "block_blue": blue_out}, (), 0.0),  # wrong cup
    ]
    for positions, contacts, expected in cases:
        phys = _state(base_phys, info, {**cups, **positions}, contacts)
        assert float(task.score_stage(info, phys, GOAL0)) == expected, (positions, contacts)
    # an episode keeps its best stage (the paper scores progress, not the last frame)
    phys = _state(base_phys, info, {**cups, "block_red": red_out, "block_blue": blue_out})
    assert float(hm.score_update(task, info, phys, GOAL0, jnp.float32(0.75))) == 0.75
    # tasks without a scorer score their success
    slide = hm.get_task("slide_block_right")
    phys = _state(base_phys, info, {"block_red": (0.2, -0.12, 0)})
    assert float(hm.score_update(slide, info, phys, GOAL0, jnp.float32(0.0))) == 1.0


def test_hand_path():
    goal = GOAL0.copy()
    goal[hm.G_HAND_START] = (0.55, 0.0, 0.87)
    goal[hm.G_HAND_END] = (0.23, 0.0, 0.82)
    goal = jnp.asarray(goal)
    assert np.allclose(hm.hand_target(goal, jnp.float32(0.0)), goal[hm.G_HAND_START])
    assert np.allclose(hm.hand_target(goal, jnp.float32(hm.HAND_ARRIVED_S + 1.0)), goal[hm.G_HAND_END])
    mid = hm.hand_target(goal, jnp.float32(hm.HAND_T0_S + hm.HAND_MOVE_S / 2))
    assert np.allclose(mid, (goal[hm.G_HAND_START] + goal[hm.G_HAND_END]) / 2, atol=1e-6)


# ------------------------------------------------------------------------------------- env


@pytest.fixture(scope="module")
def env():
    return So101Env(So101EnvConfig(task="give_block_to_human", render=False))


def test_env_joint_actions_and_the_hand(env):
    """Joint targets are tracked; the hand follows its scripted path to the handover pose."""
    state = jax.jit(env.reset_to)(3)
    assert set(state.obs) == {"proprio", "joint_states", "ee_pos", "ee_ori", "gripper_states"}
    assert state.obs["proprio"].shape == (6,)
    assert STATE_NAMES[0] == "shoulder_pan.pos" and STATE_NAMES[-1] == "gripper.pos"
    target = jnp.asarray([0.3, -0.2, 0.4, 1.1, -0.5, 0.6], jnp.float32)

    def run(state, _):
        state = env.step(state, target)
        return state, state.pipeline_state.xpos[env.scene.hand_body]

    state, hand = jax.jit(lambda s: jax.lax.scan(run, s, None, length=75))(state)  # 2.5 s
    assert np.allclose(state.obs["proprio"], target, atol=0.02)
    goal = hm.init_states("give_block_to_human").goal[3]
    assert np.linalg.norm(np.asarray(hand[0]) - goal[hm.G_HAND_START]) < 0.02
    assert np.linalg.norm(np.asarray(hand[-1]) - goal[hm.G_HAND_END]) < 0.005


def test_env_action_modes(env):
    phys = env.reset_to(0).pipeline_state
    normalized = So101Env(So101EnvConfig(task="give_block_to_human", render=False, action_mode="joint_normalized"))
    units = jnp.asarray([10.0, -20.0, 30.0, 40.0, 0.0, 50.0])
    assert np.allclose(normalized.robot_targets(phys, units), np.clip(
        so101.normalized_to_rad(units), env._ctrl_lo, env._ctrl_hi), atol=1e-6)
    assert np.allclose(normalized.joint_state(phys), so101.rad_to_normalized(env.joint_state(phys)), atol=1e-4)
    ee = So101Env(So101EnvConfig(task="give_block_to_human", render=False, action_mode="ee_delta"))
    tcp0 = so101.forward_kinematics(env.joint_state(phys)[:5]).tcp_pos
    q = ee.robot_targets(phys, jnp.asarray([0.01, 0.0, 0.0, 0.0, 0.0, 0.5]))
    moved = so101.forward_kinematics(q[:5]).tcp_pos - tcp0
    assert moved[0] > 0.006 and abs(float(moved[1])) < 0.002 and abs(float(moved[2])) < 0.002
    assert float(q[5]) == pytest.approx(0.5)
    with pytest.raises(ArvlaError, match=r"shape \[6\]"):
        env.robot_targets(phys, jnp.zeros(7))
    with pytest.raises(ArvlaError, match="valid action_modes"):
        So101Env(So101EnvConfig(action_mode="delta"))
    with pytest.raises(ArvlaError, match="valid HeteroMotion tasks"):
        So101Env(So101EnvConfig(task="nope"))


def test_env_renders_the_paper_views():
    env = So101Env(So101EnvConfig(task="sort_blocks", image_width=32, image_height=24))
    obs = jax.jit(env.reset_to)(0).obs
    assert obs["top_rgb"].shape == (24, 32, 3) and obs["side_rgb"].dtype == jnp.uint8
    assert env.observation_size["top_rgb"] == (24, 32, 3)
    assert env.instruction == "Put each cube into the cup of the same colour"


# ------------------------------------------------------------------------------------- experts

EXPERT_TASKS = ("pick_place_cup", "stack_blocks", "sort_blocks", "cond_sides", "slide_block_right",
                "give_block_to_human")


@pytest.mark.parametrize("name", EXPERT_TASKS)
def test_expert_solves_its_task(name):
    env = So101Env(So101EnvConfig(task=name, render=False))
    out = ex.make_expert_rollout(env)(jnp.arange(2))
    assert np.all(np.asarray(out.success)), (name, out)
    assert np.all(np.asarray(out.score) == 1.0)
    assert np.all(np.asarray(out.plan_step) == len(ex.plan_for(name)))  # every primitive finished


def test_expert_table_writer_matches_the_committed_table(tmp_path):
    row = dict(task="pick_place_cup", category="c", instruction="i", prompt=None, successes=49, episodes=50,
               final_successes=48, mean_score=0.99, mean_steps=60.0, max_steps=300)
    expert_tables.write_table([row], str(tmp_path / "t.md"))
    text = (tmp_path / "t.md").read_text()
    assert "| pick_place_cup | c | i | 49 / 50 | 60.0 | 48 | 0.990 | 300 |" in text and "All tasks: 49 / 50" in text
    assert open(expert_tables.TABLE_PATH).read().startswith(text.split("| pick_place_cup")[0])  # same writer
