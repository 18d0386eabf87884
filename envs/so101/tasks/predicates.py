"""HeteroMotion success predicates and the paper's partial-credit scorers (section 4.1).

Every function here is a jit-able function of (scene info, PhysState, goal) with the scene info
static: object names resolve to body ids at trace time. The words ("right", "behind", "released",
"held", "in") follow the conventions in the package docstring (envs/so101/tasks/__init__.py).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from envs.geometry import quat_to_mat, yaw_of_quat
from envs.physics import PhysState
from envs.so101 import scene as sc
from envs.so101.tasks.spec import G_BRANCH, HeteroTask

RESTING_TOL_M = 0.005  # "resting on the table": origin within this of the table top

# Thresholds of the predicates (m).
SIDE_Y_M = 0.11  # cond_sides: |y| >= this is "near the sides"
INWARD_Y_M = 0.05  # ... |y| <= this is "inward" (the middle band)
RIGHT_SIDE_Y_M = -0.11  # slide_block_right: y <= this
BOWL_CLEAR_M = 0.05  # cond_bowl: in front / behind the bowl by at least this along x ...
BOWL_LANE_M = 0.06  # ... and within this of the bowl's y
BOX_NEAR_M = 0.04  # cond_bin_or_box: origin within this of the box's faces (box frame)
BETWEEN_T = (0.3, 0.7)  # marker_between_blocks: fraction along the block-block segment ...
BETWEEN_OFF_M = 0.03  # ... and distance from it
LINE_X_SPREAD_M = 0.02  # blocks_in_line: spread of the blocks' x
LINE_MIN_GAP_M = 0.02  # ... and distinct positions along y
RIGHT_OF_DY_M = (0.03, 0.12)  # block_right_of_marker: marker.y - block.y in this range ...
RIGHT_OF_DX_M = 0.05  # ... and |x offset| below this
TOUCH_GAP_M = 0.003  # push_block_to_box: "touches" the box up to this gap (no contact without pressure)
STACK_XY_M = 0.015  # stack_blocks: xy offset of the top block's origin from the bottom one's
BIN_INNER_HALF_M = (sc.BIN_HALF_M[0] - sc.BIN_WALL_M, sc.BIN_HALF_M[1] - sc.BIN_WALL_M)
CUP_INNER_HALF_M = (sc.CUP_HALF_M - sc.CUP_WALL_M,) * 2


# ------------------------------------------------------------------------------------ predicates
# Every function below: (info static, phys, goal) -> jnp bool / float; names resolve at trace time.


def _pos(info: sc.So101SceneInfo, phys: PhysState, name: str) -> jax.Array:
    return phys.xpos[info.body(name)]


def _touching(info, phys, name: str, body: int) -> jax.Array:
    return phys.body_contact[info.body(name), body]


def released(info, phys, name: str) -> jax.Array:
    """Neither jaw touches the object."""
    return ~(_touching(info, phys, name, info.gripper_body) | _touching(info, phys, name, info.moving_jaw_body))


def held(info, phys, name: str) -> jax.Array:
    """Both jaws touch the object and it touches neither the table nor the floor (it is lifted)."""
    both = _touching(info, phys, name, info.gripper_body) & _touching(info, phys, name, info.moving_jaw_body)
    return both & ~_touching(info, phys, name, info.table_body) & ~_touching(info, phys, name, info.floor_body)


def resting_on_table(info, phys, name: str) -> jax.Array:
    """Origin at table height (within RESTING_TOL_M) and not held by the jaws."""
    z = _pos(info, phys, name)[2]
    return (jnp.abs(z - info.table_top_z) < RESTING_TOL_M) & released(info, phys, name)


def _in_frame(info, phys, name: str, ref: str) -> jax.Array:
    """Origin of `name` in the frame of `ref` [3]."""
    ref_body = info.body(ref)
    rot = quat_to_mat(phys.xquat[ref_body])
    return rot.T @ (_pos(info, phys, name) - phys.xpos[ref_body])


def in_container(info, phys, name: str, container: str) -> jax.Array:
    """Origin inside the bin's or a cup's inner footprint, between its floor and rim, released."""
    inner, height = (BIN_INNER_HALF_M, sc.BIN_HEIGHT_M) if container == "bin" else (CUP_INNER_HALF_M, sc.CUP_HEIGHT_M)
    d = _in_frame(info, phys, name, container)
    inside = (jnp.abs(d[0]) < inner[0]) & (jnp.abs(d[1]) < inner[1]) & (d[2] > -0.005) & (d[2] < height)
    return inside & released(info, phys, name)


def on_palm(info, phys, name: str) -> jax.Array:
    """Resting on the hand's palm: touching it, origin over the palm, at or above its top, released."""
    d = _pos(info, phys, name) - phys.xpos[info.hand_body]
    px, py, pz = sc.PALM_HALF_M
    over = (jnp.abs(d[0]) < px) & (jnp.abs(d[1]) < py) & (d[2] > pz - 0.005)
    return over & _touching(info, phys, name, info.hand_body) & released(info, phys, name)


def stacked(info, phys, top: str, bottom: str) -> jax.Array:
    """`top` rests on `bottom` (both blocks): one block height above it, origins within STACK_XY_M."""
    d = _pos(info, phys, top) - _pos(info, phys, bottom)
    level = jnp.abs(d[2] - 2 * sc.BLOCK_HALF_M) < 0.005
    close = jnp.linalg.norm(d[:2]) < STACK_XY_M
    touching = phys.body_contact[info.body(top), info.body(bottom)]
    return level & close & touching & released(info, phys, top)


def _all(*conds) -> jax.Array:
    return functools.reduce(jnp.logical_and, conds)


# ---- task predicates


def cond_sides(info, phys, goal):
    y = _pos(info, phys, "block_green")[1]
    moved = jnp.where(goal[G_BRANCH] > 0.5, jnp.abs(y) <= INWARD_Y_M, jnp.abs(y) >= SIDE_Y_M)
    return moved & resting_on_table(info, phys, "block_green")


def _near_box(info, phys, name: str) -> jax.Array:
    d = _in_frame(info, phys, name, "box")
    hx, hy, hz = sc.BOX_HALF_M
    return (jnp.abs(d[0]) <= hx + BOX_NEAR_M) & (jnp.abs(d[1]) <= hy + BOX_NEAR_M) & (d[2] < 2 * hz + 0.01)


def cond_bin_or_box(info, phys, goal):
    obj = "block_yellow"
    to_box = _near_box(info, phys, obj) & ~in_container(info, phys, obj, "bin") & released(info, phys, obj)
    return jnp.where(goal[G_BRANCH] > 0.5, to_box, in_container(info, phys, obj, "bin"))


def cond_bowl(info, phys, goal):
    d = _pos(info, phys, "block_blue") - _pos(info, phys, "bowl")
    in_lane = jnp.abs(d[1]) < BOWL_LANE_M
    forward = d[0] < -BOWL_CLEAR_M
    behind = d[0] > BOWL_CLEAR_M
    return jnp.where(goal[G_BRANCH] > 0.5, forward, behind) & in_lane & resting_on_table(info, phys, "block_blue")


def marker_between(info, phys, goal):
    a, b, m = (_pos(info, phys, n)[:2] for n in ("block_red", "block_blue", "marker"))
    ab = b - a
    length2 = jnp.maximum(ab @ ab, 1e-9)
    t = (m - a) @ ab / length2
    off = jnp.abs(ab[0] * (m - a)[1] - ab[1] * (m - a)[0]) / jnp.sqrt(length2)
    between = (t > BETWEEN_T[0]) & (t < BETWEEN_T[1]) & (off < BETWEEN_OFF_M)
    return _all(between, resting_on_table(info, phys, "marker"), resting_on_table(info, phys, "block_red"),
                resting_on_table(info, phys, "block_blue"))


LINE_BLOCKS = ("block_red", "block_green", "block_blue")


def blocks_in_line(info, phys, goal):
    p = jnp.stack([_pos(info, phys, n)[:2] for n in LINE_BLOCKS])  # (3, 2)
    straight = jnp.max(p[:, 0]) - jnp.min(p[:, 0]) < LINE_X_SPREAD_M
    y = jnp.sort(p[:, 1])
    distinct = jnp.min(jnp.diff(y)) > LINE_MIN_GAP_M
    return _all(straight, distinct, *(resting_on_table(info, phys, n) for n in LINE_BLOCKS))


def block_right_of_marker(info, phys, goal):
    d = _pos(info, phys, "marker") - _pos(info, phys, "block_yellow")
    right = (d[1] > RIGHT_OF_DY_M[0]) & (d[1] < RIGHT_OF_DY_M[1]) & (jnp.abs(d[0]) < RIGHT_OF_DX_M)
    return right & resting_on_table(info, phys, "block_yellow")


def slide_right(info, phys, goal):
    return (_pos(info, phys, "block_red")[1] <= RIGHT_SIDE_Y_M) & resting_on_table(info, phys, "block_red")


def push_to_region(info, phys, goal):
    d = _in_frame(info, phys, "block_green", sc.MARK)
    inside = (jnp.abs(d[0]) < sc.MARK_HALF_M[0]) & (jnp.abs(d[1]) < sc.MARK_HALF_M[1])
    return inside & resting_on_table(info, phys, "block_green")


def box_gap(info, phys, name: str) -> jax.Array:
    """Horizontal gap (m) between a block's and the box's footprints (negative: overlapping)."""
    d = _in_frame(info, phys, name, "box")
    rel_yaw = yaw_of_quat(phys.xquat[info.body(name)]) - yaw_of_quat(phys.xquat[info.body("box")])
    extent = sc.BLOCK_HALF_M * (jnp.abs(jnp.cos(rel_yaw)) + jnp.abs(jnp.sin(rel_yaw)))
    gaps = jnp.abs(d[:2]) - jnp.asarray(sc.BOX_HALF_M[:2], jnp.float32) - extent
    return jnp.where(jnp.all(gaps > 0), jnp.linalg.norm(gaps), jnp.max(gaps))


def push_to_box(info, phys, goal):
    """Touching: in contact, or resting against it (a gap below TOUCH_GAP_M once the push stops)."""
    touching = phys.body_contact[info.body("block_yellow"), info.body("box")] | (
        box_gap(info, phys, "block_yellow") < TOUCH_GAP_M)
    return touching & resting_on_table(info, phys, "block_yellow")


def bin_all_but_red(info, phys, goal):
    return _all(in_container(info, phys, "block_blue", "bin"), in_container(info, phys, "block_green", "bin"),
                ~in_container(info, phys, "block_red", "bin"))


def bin_all_but_block(info, phys, goal):
    return _all(in_container(info, phys, "marker", "bin"), in_container(info, phys, "cracker", "bin"),
                ~in_container(info, phys, "block_yellow", "bin"))


def bin_non_blue(info, phys, goal):
    return _all(in_container(info, phys, "block_red", "bin"), in_container(info, phys, "marker", "bin"),
                ~in_container(info, phys, "block_blue", "bin"))


def give_block(info, phys, goal):
    return on_palm(info, phys, "block_red")


def take_block(info, phys, goal):
    return in_container(info, phys, "block_blue", "bin")


def give_cracker(info, phys, goal):
    return on_palm(info, phys, "cracker")


def pick_place_cup(info, phys, goal):
    return in_container(info, phys, "block_red", "cup_blue")


def stack(info, phys, goal):
    return stacked(info, phys, "block_red", "block_blue")


SORT_PAIRS = (("block_red", "cup_red"), ("block_blue", "cup_blue"))


def sort(info, phys, goal):
    return _all(*(in_container(info, phys, b, c) for b, c in SORT_PAIRS))


# ---- the paper's partial-credit scorers (section 4.1), per state; an episode's score is the
# running maximum over its states (`score_update`).


def score_pick_place(info, phys, goal):
    """1: the cube is in the designated cup; 0.5: the cube is grasped; 0: neither."""
    return jnp.where(pick_place_cup(info, phys, goal), 1.0,
                     jnp.where(held(info, phys, "block_red"), 0.5, 0.0)).astype(jnp.float32)


def score_stack(info, phys, goal):
    """1: the red cube rests on the blue one; 0.5: a cube is grasped; 0: failure to grasp."""
    grasped = held(info, phys, "block_red") | held(info, phys, "block_blue")
    return jnp.where(stack(info, phys, goal), 1.0, jnp.where(grasped, 0.5, 0.0)).astype(jnp.float32)


def score_sort(info, phys, goal):
    """0.25 first cube grasped, 0.5 first cube in its cup, 0.75 ... and the second grasped, 1 both in."""
    (b1, c1), (b2, c2) = SORT_PAIRS
    in1, in2 = in_container(info, phys, b1, c1), in_container(info, phys, b2, c2)
    h1, h2 = held(info, phys, b1), held(info, phys, b2)
    one_in_other_held = (in1 & h2) | (in2 & h1)
    stage = jnp.where(in1 & in2, 1.0,
                      jnp.where(one_in_other_held, 0.75,
                                jnp.where(in1 | in2, 0.5, jnp.where(h1 | h2, 0.25, 0.0))))
    return stage.astype(jnp.float32)


def score_update(task: HeteroTask, info, phys: PhysState, goal, progress) -> jax.Array:
    """The episode's score so far: max(progress, stage of this state) (float32 []); success as 0/1
    for tasks without a partial-credit scorer."""
    fn = task.score_stage or (lambda i, p, g: task.success(i, p, g).astype(jnp.float32))
    return jnp.maximum(progress, fn(info, phys, goal))

