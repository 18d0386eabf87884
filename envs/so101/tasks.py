"""HeteroMotion on the SO-101: the 15 tasks of the paper's Table 2 and its three downstream tasks.

Every task is data over the one scene of envs/so101/scene.py: which objects it puts on the table,
seeded placement distributions for them, a success predicate, a step budget and, for the three
downstream tasks, the paper's partial-credit scorer (section 4.1). Objects a task does not list
stay parked under the table.

Conventions (world frame of envs/so101/scene.py; the robot stands at x = 0 facing +x):
  * "right" is the robot's right, world -y (also the right of the top camera's image);
  * "behind" an object is farther from the robot (larger x), "forward" / "in front" is nearer;
  * "horizontal line" is a row across the robot's view, i.e. along world y;
  * an object is "released" when neither jaw touches it, "held" when both jaws touch it and it
    touches neither the table nor the floor; "in" a bin or cup means its origin (bottom centre)
    is inside the container's inner footprint, between its floor and rim.

Conditional tasks decide their goal from the initial state: `goal_of` turns each initial state
into a small goal vector (the branch the instruction selects, plus the hand's path for the human
interaction tasks), which the success predicate reads. Everything that runs per step
(`success`, `score_stage`, `hand_target`) is a jit-able function of (scene info, PhysState, goal)
with the scene info static.

Initial states: 50 per task, generated on the fly, deterministic from (task.seed, index) —
placement by rejection sampling (footprints apart, centres inside the arm's reach) and 0.2 s of
settling in MuJoCo C with the arm at home. `init_states(name)` caches them per process.

The paper's Table 2 text of the second exclusion task ends after "to" (cut in the paper); the
instruction keeps that text, and `prompt` (what a policy is fed) completes it with the bin, the
only container in that task's scene. The downstream tasks have no instruction text in the paper;
theirs are this project's.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.errors import ArvlaError, lookup
from envs.so101 import scene as sc
from envs.geometry import quat_to_mat, yaw_of_quat
from envs.physics import PhysState

CATEGORIES = ("Conditional Manipulation", "Spatial Arrangement", "Non-Grasp Manipulation", "Exclusion Tasks",
              "Human Interaction Tasks", "Downstream")

N_INIT_STATES = 50
SETTLE_S = 0.2  # objects come to rest before a state is stored
MIN_GAP_M = 0.02  # clearance between footprints: the fixed jaw is 1.2 cm thick
RESTING_TOL_M = 0.005  # "resting on the table": origin within this of the table top

# Goal vector layout (float32 [GOAL_DIM] per initial state).
GOAL_DIM = 8
G_BRANCH = 0  # conditional tasks: which branch of the instruction applies (0 / 1)
G_AUX = 1  # task-specific (cond_sides: the side to move toward, +-1)
G_HAND_START = slice(2, 5)  # hand origin (palm centre) at t = 0, world
G_HAND_END = slice(5, 8)  # hand origin once it has arrived (the handover pose), world

# The hand's scripted path: it starts HAND_ENTRY_OFFSET_M away from its handover pose (across the
# table, beyond its far edge), waits HAND_T0_S, then moves there in HAND_MOVE_S along a
# smoothstep profile (peak 0.33 m/s, 1.0 m/s^2: a block on the palm does not slide) and stays.
HAND_ENTRY_OFFSET_M = (0.32, 0.0, 0.05)
HAND_T0_S = 0.3
HAND_MOVE_S = 1.5
HAND_ARRIVED_S = HAND_T0_S + HAND_MOVE_S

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

# Footprints for placement: (centre offset x, y, half-extent x, y) in the object's frame.
FOOTPRINTS: dict[str, tuple[float, float, float, float]] = {
    **{b: (0.0, 0.0, sc.BLOCK_HALF_M, sc.BLOCK_HALF_M) for b in sc.BLOCKS},
    **{c: (0.0, 0.0, sc.CUP_HALF_M, sc.CUP_HALF_M) for c in sc.CUPS},
    "marker": (0.0, 0.0, sc.MARKER_HALF_M[0], sc.MARKER_HALF_M[1]),
    "cracker": (0.0, 0.0, sc.CRACKER_HALF_M[0], sc.CRACKER_HALF_M[1]),
    "bin": (0.0, 0.0, *sc.BIN_HALF_M),
    "box": (0.0, 0.0, sc.BOX_HALF_M[0], sc.BOX_HALF_M[1]),
    "bowl": (0.0, 0.0, sc.BOWL_COLLISION_HALF_M[0], sc.BOWL_COLLISION_HALF_M[1]),
    "target_mark": (0.0, 0.0, *sc.MARK_HALF_M),
    # palm, fingers and forearm (the forearm runs +x from the palm toward the person)
    sc.HAND: (0.11, 0.0, 0.215, 0.05),
}


@dataclasses.dataclass(frozen=True)
class Placement:
    """Initial distribution of one object: uniform ranges, world frame, about a reference.

    x, y: ranges of the origin (m) — absolute, or offsets from `relative_to`'s sampled origin; with
    `polar`, x is a distance range (m) and y an angle range (rad) about `relative_to`. yaw (rad).
    z: height of the origin above the table (m); only the hand floats (its handover pose). An object
    placed relative to the hand rests on its palm, at the hand's starting pose.
    """

    obj: str
    x: tuple[float, float]
    y: tuple[float, float]
    yaw: tuple[float, float] = (0.0, 0.0)
    relative_to: str | None = None
    polar: bool = False
    z: tuple[float, float] = (0.0, 0.0)


SuccessFn = Callable[[sc.So101SceneInfo, PhysState, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class HeteroTask:
    name: str  # registry key
    category: str  # one of CATEGORIES (the paper's Table 2 categories, plus "Downstream")
    instruction: str  # the paper's Table 2 text, verbatim (downstream: this project's)
    objects: tuple[str, ...]  # objects on the table (the rest stay parked); the hand if it takes part
    placements: tuple[tuple[Placement, ...], ...]  # variants; initial state i draws from variant i % len
    success: SuccessFn  # (info, phys, goal [GOAL_DIM]) -> bool []
    max_steps: int  # episode budget at 30 Hz
    goal_branch: Callable[[dict], tuple[float, float]] | None = None  # origins -> (branch, aux)
    accept: Callable[[dict], bool] | None = None  # further test of a sampled layout {obj: (x, y, z, yaw)}
    score_stage: SuccessFn | None = None  # downstream: partial credit of the current state (float)
    prompt: str | None = None  # what a policy is fed when the instruction is incomplete
    n_init_states: int = N_INIT_STATES
    seed: int = 0

    @property
    def language(self) -> str:
        """The instruction fed to policies."""
        return self.prompt or self.instruction

    @property
    def uses_hand(self) -> bool:
        return sc.HAND in self.objects

    @property
    def has_scorer(self) -> bool:
        return self.score_stage is not None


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


def _cond_sides(info, phys, goal):
    y = _pos(info, phys, "block_green")[1]
    moved = jnp.where(goal[G_BRANCH] > 0.5, jnp.abs(y) <= INWARD_Y_M, jnp.abs(y) >= SIDE_Y_M)
    return moved & resting_on_table(info, phys, "block_green")


def _near_box(info, phys, name: str) -> jax.Array:
    d = _in_frame(info, phys, name, "box")
    hx, hy, hz = sc.BOX_HALF_M
    return (jnp.abs(d[0]) <= hx + BOX_NEAR_M) & (jnp.abs(d[1]) <= hy + BOX_NEAR_M) & (d[2] < 2 * hz + 0.01)


def _cond_bin_or_box(info, phys, goal):
    obj = "block_yellow"
    to_box = _near_box(info, phys, obj) & ~in_container(info, phys, obj, "bin") & released(info, phys, obj)
    return jnp.where(goal[G_BRANCH] > 0.5, to_box, in_container(info, phys, obj, "bin"))


def _cond_bowl(info, phys, goal):
    d = _pos(info, phys, "block_blue") - _pos(info, phys, "bowl")
    in_lane = jnp.abs(d[1]) < BOWL_LANE_M
    forward = d[0] < -BOWL_CLEAR_M
    behind = d[0] > BOWL_CLEAR_M
    return jnp.where(goal[G_BRANCH] > 0.5, forward, behind) & in_lane & resting_on_table(info, phys, "block_blue")


def _marker_between(info, phys, goal):
    a, b, m = (_pos(info, phys, n)[:2] for n in ("block_red", "block_blue", "marker"))
    ab = b - a
    length2 = jnp.maximum(ab @ ab, 1e-9)
    t = (m - a) @ ab / length2
    off = jnp.abs(ab[0] * (m - a)[1] - ab[1] * (m - a)[0]) / jnp.sqrt(length2)
    between = (t > BETWEEN_T[0]) & (t < BETWEEN_T[1]) & (off < BETWEEN_OFF_M)
    return _all(between, resting_on_table(info, phys, "marker"), resting_on_table(info, phys, "block_red"),
                resting_on_table(info, phys, "block_blue"))


LINE_BLOCKS = ("block_red", "block_green", "block_blue")


def _blocks_in_line(info, phys, goal):
    p = jnp.stack([_pos(info, phys, n)[:2] for n in LINE_BLOCKS])  # (3, 2)
    straight = jnp.max(p[:, 0]) - jnp.min(p[:, 0]) < LINE_X_SPREAD_M
    y = jnp.sort(p[:, 1])
    distinct = jnp.min(jnp.diff(y)) > LINE_MIN_GAP_M
    return _all(straight, distinct, *(resting_on_table(info, phys, n) for n in LINE_BLOCKS))


def _block_right_of_marker(info, phys, goal):
    d = _pos(info, phys, "marker") - _pos(info, phys, "block_yellow")
    right = (d[1] > RIGHT_OF_DY_M[0]) & (d[1] < RIGHT_OF_DY_M[1]) & (jnp.abs(d[0]) < RIGHT_OF_DX_M)
    return right & resting_on_table(info, phys, "block_yellow")


def _slide_right(info, phys, goal):
    return (_pos(info, phys, "block_red")[1] <= RIGHT_SIDE_Y_M) & resting_on_table(info, phys, "block_red")


def _push_to_region(info, phys, goal):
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


def _push_to_box(info, phys, goal):
    """Touching: in contact, or resting against it (a gap below TOUCH_GAP_M once the push stops)."""
    touching = phys.body_contact[info.body("block_yellow"), info.body("box")] | (
        box_gap(info, phys, "block_yellow") < TOUCH_GAP_M)
    return touching & resting_on_table(info, phys, "block_yellow")


def _bin_all_but_red(info, phys, goal):
    return _all(in_container(info, phys, "block_blue", "bin"), in_container(info, phys, "block_green", "bin"),
                ~in_container(info, phys, "block_red", "bin"))


def _bin_all_but_block(info, phys, goal):
    return _all(in_container(info, phys, "marker", "bin"), in_container(info, phys, "cracker", "bin"),
                ~in_container(info, phys, "block_yellow", "bin"))


def _bin_non_blue(info, phys, goal):
    return _all(in_container(info, phys, "block_red", "bin"), in_container(info, phys, "marker", "bin"),
                ~in_container(info, phys, "block_blue", "bin"))


def _give_block(info, phys, goal):
    return on_palm(info, phys, "block_red")


def _take_block(info, phys, goal):
    return in_container(info, phys, "block_blue", "bin")


def _give_cracker(info, phys, goal):
    return on_palm(info, phys, "cracker")


def _pick_place_cup(info, phys, goal):
    return in_container(info, phys, "block_red", "cup_blue")


def _stack(info, phys, goal):
    return stacked(info, phys, "block_red", "block_blue")


SORT_PAIRS = (("block_red", "cup_red"), ("block_blue", "cup_blue"))


def _sort(info, phys, goal):
    return _all(*(in_container(info, phys, b, c) for b, c in SORT_PAIRS))


# ---- the paper's partial-credit scorers (section 4.1), per state; an episode's score is the
# running maximum over its states (`score_update`).


def _score_pick_place(info, phys, goal):
    """1: the cube is in the designated cup; 0.5: the cube is grasped; 0: neither."""
    return jnp.where(_pick_place_cup(info, phys, goal), 1.0,
                     jnp.where(held(info, phys, "block_red"), 0.5, 0.0)).astype(jnp.float32)


def _score_stack(info, phys, goal):
    """1: the red cube rests on the blue one; 0.5: a cube is grasped; 0: failure to grasp."""
    grasped = held(info, phys, "block_red") | held(info, phys, "block_blue")
    return jnp.where(_stack(info, phys, goal), 1.0, jnp.where(grasped, 0.5, 0.0)).astype(jnp.float32)


def _score_sort(info, phys, goal):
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


# ------------------------------------------------------------------------------------ hand path


def hand_target(goal: jax.Array, time_s: jax.Array) -> jax.Array:
    """Hand origin (palm centre, world) [3] at time_s along its scripted path (goal [GOAL_DIM])."""
    start, end = goal[G_HAND_START], goal[G_HAND_END]
    s = jnp.clip((time_s - HAND_T0_S) / HAND_MOVE_S, 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    return start + (end - start) * s


def hand_ctrl(info: sc.So101SceneInfo, goal: jax.Array, time_s: jax.Array) -> jax.Array:
    """Targets [3] of the hand's slide actuators (offsets from its parked pose)."""
    return hand_target(goal, time_s) - jnp.asarray(info.hand_park_pos, jnp.float32)


# ------------------------------------------------------------------------------------ branches


def _branch_sides(p: dict) -> tuple[float, float]:
    y = p["block_green"][1]
    near_side = abs(y) >= SIDE_Y_M
    # from the middle: toward the side it already leans to (right, -y, when dead centre)
    return float(near_side), (1.0 if y > 0 else -1.0)


def _branch_bin_or_box(p: dict) -> tuple[float, float]:
    obj = p["block_yellow"][:2]
    closer_to_bin = np.linalg.norm(obj - p["bin"][:2]) < np.linalg.norm(obj - p["box"][:2])
    return float(closer_to_bin), 0.0  # 1: move it to the box


def _clear_bin_or_box(p: dict) -> bool:
    """The branch is clear-cut (distances differ by 3 cm) and the object is not at the box yet."""
    obj, bin_, box = p["block_yellow"][:2], p["bin"][:2], p["box"][:2]
    d_bin, d_box = np.linalg.norm(obj - bin_), np.linalg.norm(obj - box)
    return abs(d_bin - d_box) > 0.03 and d_box > sc.BOX_HALF_M[0] * math.sqrt(2) + BOX_NEAR_M + 0.01


def _push_start_reachable(obj: str, target: str) -> Callable[[dict], bool]:
    """The pusher's start, 4 cm behind the object as seen from the target, lies inside the reach."""
    def accept(p: dict) -> bool:
        away = p[obj][:2] - p[target][:2]
        start = p[obj][:2] + 0.04 * away / np.linalg.norm(away)
        r = float(np.hypot(start[0] - sc.PAN_AXIS_XY[0], start[1] - sc.PAN_AXIS_XY[1]))
        return sc.REACH_M[0] <= r <= sc.REACH_M[1] - 0.01
    return accept


def _branch_bowl(p: dict) -> tuple[float, float]:
    return float(p["block_blue"][0] > p["bowl"][0]), 0.0  # 1: behind, pull it forward


# ------------------------------------------------------------------------------------ registry

P = Placement
_WORK_X = (0.16, 0.27)
_WORK_Y = (-0.13, 0.13)
_ANY_YAW = (-math.pi / 4, math.pi / 4)  # cubes and crackers: a quarter turn covers every pose
_ALONG = (-0.5, 0.5)  # the marker lying roughly along x (pointing away from the robot)
_HAND = P(sc.HAND, x=(0.21, 0.25), y=(-0.08, 0.08), z=(0.06, 0.08))

TASKS: tuple[HeteroTask, ...] = (
    # ---- Conditional Manipulation
    HeteroTask(
        name="cond_sides", category="Conditional Manipulation",
        instruction="If the block is near the sides, move it inward; else move it toward the sides.",
        objects=("block_green",),
        placements=((P("block_green", x=(0.17, 0.25), y=(0.12, 0.15), yaw=_ANY_YAW),),
                    (P("block_green", x=(0.17, 0.25), y=(-0.04, 0.04), yaw=_ANY_YAW),),
                    (P("block_green", x=(0.17, 0.25), y=(-0.15, -0.12), yaw=_ANY_YAW),),
                    (P("block_green", x=(0.17, 0.25), y=(-0.04, 0.04), yaw=_ANY_YAW),)),
        success=_cond_sides, goal_branch=_branch_sides, max_steps=300),
    HeteroTask(
        name="cond_bin_or_box", category="Conditional Manipulation",
        instruction="If the object is closer to the bin than the box, move it to the box; else move it to the bin.",
        objects=("block_yellow", "bin", "box"),
        placements=((P("bin", x=(0.20, 0.24), y=(0.11, 0.13), yaw=(-0.2, 0.2)),
                     P("box", x=(0.19, 0.24), y=(-0.14, -0.11), yaw=(-0.3, 0.3)),
                     P("block_yellow", x=(0.15, 0.20), y=(-0.05, 0.08), yaw=_ANY_YAW)),
                    (P("bin", x=(0.20, 0.24), y=(-0.13, -0.11), yaw=(-0.2, 0.2)),
                     P("box", x=(0.19, 0.24), y=(0.11, 0.14), yaw=(-0.3, 0.3)),
                     P("block_yellow", x=(0.15, 0.20), y=(-0.08, 0.05), yaw=_ANY_YAW))),
        success=_cond_bin_or_box, goal_branch=_branch_bin_or_box, accept=_clear_bin_or_box, max_steps=300),
    HeteroTask(
        name="cond_bowl", category="Conditional Manipulation",
        instruction="If the object is behind the bowl, pull it forward; else push it behind the bowl",
        objects=("bowl", "block_blue"),
        placements=((P("bowl", x=(0.215, 0.222), y=(-0.05, 0.05)),
                     P("block_blue", x=(0.071, 0.077), y=(-0.03, 0.03), yaw=_ANY_YAW, relative_to="bowl")),
                    (P("bowl", x=(0.215, 0.222), y=(-0.05, 0.05)),
                     P("block_blue", x=(-0.077, -0.071), y=(-0.03, 0.03), yaw=_ANY_YAW, relative_to="bowl"))),
        success=_cond_bowl, goal_branch=_branch_bowl, max_steps=300),
    # ---- Spatial Arrangement
    HeteroTask(
        name="marker_between_blocks", category="Spatial Arrangement",
        instruction="Place the marker between two blocks",
        objects=("block_red", "block_blue", "marker"),
        placements=((P("block_red", x=(0.19, 0.23), y=(0.08, 0.11), yaw=_ANY_YAW),
                     P("block_blue", x=(0.19, 0.23), y=(-0.11, -0.08), yaw=_ANY_YAW),
                     P("marker", x=(0.14, 0.15), y=(-0.03, 0.03), yaw=_ALONG)),
                    (P("block_red", x=(0.17, 0.21), y=(0.08, 0.11), yaw=_ANY_YAW),
                     P("block_blue", x=(0.17, 0.21), y=(-0.11, -0.08), yaw=_ANY_YAW),
                     P("marker", x=(0.265, 0.28), y=(-0.03, 0.03), yaw=_ALONG))),
        success=_marker_between, max_steps=300),
    HeteroTask(
        name="blocks_in_line", category="Spatial Arrangement",
        instruction="Arrange blocks in a straight horizontal line",
        objects=LINE_BLOCKS,
        placements=tuple(
            (P("block_green", x=(0.20, 0.23), y=(-0.02, 0.02), yaw=_ANY_YAW),
             P("block_red", x=rx, y=(0.04, 0.11), yaw=_ANY_YAW),
             P("block_blue", x=bx, y=(-0.11, -0.04), yaw=_ANY_YAW))
            for rx, bx in (((0.14, 0.16), (0.265, 0.28)), ((0.265, 0.28), (0.14, 0.16)),
                           ((0.14, 0.16), (0.14, 0.16)), ((0.265, 0.28), (0.265, 0.28)))),
        success=_blocks_in_line, max_steps=500),
    HeteroTask(
        name="block_right_of_marker", category="Spatial Arrangement",
        instruction="Place the block to the right of the marker",
        objects=("marker", "block_yellow"),
        placements=((P("marker", x=(0.19, 0.24), y=(-0.03, 0.03), yaw=(-0.4, 0.4)),
                     P("block_yellow", x=(-0.04, 0.04), y=(0.06, 0.11), yaw=_ANY_YAW, relative_to="marker")),),
        success=_block_right_of_marker, max_steps=300),
    # ---- Non-Grasp Manipulation
    HeteroTask(
        name="slide_block_right", category="Non-Grasp Manipulation",
        instruction="Slide the block to the right side of the table",
        objects=("block_red",),
        placements=((P("block_red", x=(0.17, 0.25), y=(-0.03, 0.10), yaw=_ANY_YAW),),),
        success=_slide_right, max_steps=300),
    HeteroTask(
        name="push_block_to_region", category="Non-Grasp Manipulation",
        instruction="Push the block into the marked region",
        objects=(sc.MARK, "block_green"),
        placements=((P(sc.MARK, x=(0.18, 0.24), y=(-0.09, 0.09), yaw=(-0.5, 0.5)),
                     P("block_green", x=(0.085, 0.10), y=(-math.pi, math.pi), yaw=_ANY_YAW, relative_to=sc.MARK,
                       polar=True)),),
        success=_push_to_region, accept=_push_start_reachable("block_green", sc.MARK), max_steps=300),
    HeteroTask(
        name="push_block_to_box", category="Non-Grasp Manipulation",
        instruction="Push the block until it touches the box",
        objects=("box", "block_yellow"),
        placements=((P("box", x=(0.19, 0.24), y=(-0.08, 0.08), yaw=(-0.4, 0.4)),
                     P("block_yellow", x=(0.09, 0.11), y=(-math.pi, math.pi), yaw=_ANY_YAW, relative_to="box",
                       polar=True)),),
        success=_push_to_box, accept=_push_start_reachable("block_yellow", "box"), max_steps=300),
    # ---- Exclusion Tasks
    HeteroTask(
        name="bin_all_but_red", category="Exclusion Tasks",
        instruction="Put all blocks except the red one into the bin",
        objects=("bin", "block_red", "block_blue", "block_green"),
        placements=tuple(
            (P("bin", x=(0.21, 0.24), y=ys, yaw=(-0.2, 0.2)),
             *(P(b, x=_WORK_X, y=yb, yaw=_ANY_YAW) for b in ("block_red", "block_blue", "block_green")))
            for ys, yb in (((0.11, 0.13), (-0.13, 0.03)), ((-0.13, -0.11), (-0.03, 0.13)))),
        success=_bin_all_but_red, max_steps=550),
    HeteroTask(
        name="bin_all_but_block", category="Exclusion Tasks",
        instruction="Move everything except the block to",
        prompt="Move everything except the block to the bin",
        objects=("bin", "block_yellow", "marker", "cracker"),
        placements=tuple(
            (P("bin", x=(0.21, 0.24), y=ys, yaw=(-0.2, 0.2)),
             P("marker", x=_WORK_X, y=yb, yaw=_ALONG),
             P("cracker", x=_WORK_X, y=yb, yaw=_ANY_YAW),
             P("block_yellow", x=_WORK_X, y=yb, yaw=_ANY_YAW))
            for ys, yb in (((0.11, 0.13), (-0.13, 0.03)), ((-0.13, -0.11), (-0.03, 0.13)))),
        success=_bin_all_but_block, max_steps=550),
    HeteroTask(
        name="bin_non_blue", category="Exclusion Tasks",
        instruction="Move every non blue object to the bin",
        objects=("bin", "block_blue", "block_red", "marker"),
        placements=tuple(
            (P("bin", x=(0.21, 0.24), y=ys, yaw=(-0.2, 0.2)),
             P("marker", x=_WORK_X, y=yb, yaw=_ALONG),
             P("block_red", x=_WORK_X, y=yb, yaw=_ANY_YAW),
             P("block_blue", x=_WORK_X, y=yb, yaw=_ANY_YAW))
            for ys, yb in (((0.11, 0.13), (-0.13, 0.03)), ((-0.13, -0.11), (-0.03, 0.13)))),
        success=_bin_non_blue, max_steps=550),
    # ---- Human Interaction Tasks
    HeteroTask(
        name="give_block_to_human", category="Human Interaction Tasks",
        instruction="Pick the block and give it to the human",
        objects=(sc.HAND, "block_red"),
        placements=((_HAND, P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=_give_block, max_steps=350),
    HeteroTask(
        name="take_block_from_human", category="Human Interaction Tasks",
        instruction="Take the block from the human hand and put it into the bin",
        objects=(sc.HAND, "bin", "block_blue"),
        placements=((_HAND, P("bin", x=(0.19, 0.24), y=(0.11, 0.13), yaw=(-0.2, 0.2)),
                     P("block_blue", x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=_ANY_YAW, relative_to=sc.HAND)),
                    (_HAND, P("bin", x=(0.19, 0.24), y=(-0.13, -0.11), yaw=(-0.2, 0.2)),
                     P("block_blue", x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=_ANY_YAW, relative_to=sc.HAND))),
        success=_take_block, max_steps=350),
    HeteroTask(
        name="give_cracker_to_human", category="Human Interaction Tasks",
        instruction="Pick the cracker and give it to the human",
        objects=(sc.HAND, "cracker"),
        placements=((_HAND, P("cracker", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=_give_cracker, max_steps=350),
    # ---- Downstream (section 4.1)
    HeteroTask(
        name="pick_place_cup", category="Downstream",
        instruction="Pick up the red cube and place it in the blue cup",
        objects=("block_red", "cup_blue"),
        placements=((P("cup_blue", x=(0.18, 0.25), y=(-0.12, 0.12)),
                     P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=_pick_place_cup, score_stage=_score_pick_place, max_steps=300),
    HeteroTask(
        name="stack_blocks", category="Downstream",
        instruction="Stack the red cube on top of the blue cube",
        objects=("block_red", "block_blue"),
        placements=((P("block_blue", x=(0.17, 0.25), y=(-0.12, 0.12), yaw=_ANY_YAW),
                     P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=_stack, score_stage=_score_stack, max_steps=300),
    HeteroTask(
        name="sort_blocks", category="Downstream",
        instruction="Put each cube into the cup of the same colour",
        objects=("block_red", "block_blue", "cup_red", "cup_blue"),
        placements=((P("cup_red", x=(0.18, 0.25), y=(-0.13, 0.13)),
                     P("cup_blue", x=(0.18, 0.25), y=(-0.13, 0.13)),
                     P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW),
                     P("block_blue", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=_sort, score_stage=_score_sort, max_steps=550),
)

HETERO_TASKS: dict[str, HeteroTask] = {t.name: t for t in TASKS}
TABLE2_TASKS = tuple(t.name for t in TASKS if t.category != "Downstream")
DOWNSTREAM_TASKS = tuple(t.name for t in TASKS if t.category == "Downstream")


def get_task(name: str) -> HeteroTask:
    """The registered HeteroMotion task `name`; ArvlaError lists the valid names."""
    return lookup(HETERO_TASKS, name, "HeteroMotion task")


# ------------------------------------------------------------------------------------ initial states


class InitStates(NamedTuple):
    qpos: np.ndarray  # float64 [n, nq] settled initial configurations
    goal: np.ndarray  # float32 [n, GOAL_DIM] per-state goal vectors (branch, hand path)
    placed: np.ndarray  # float64 [n, len(placements), 4] sampled (x, y, z, yaw) per placement, world


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _corners(name: str, xy: np.ndarray, yaw: float, grow: float) -> np.ndarray:
    cx, cy, hx, hy = FOOTPRINTS[name]
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    local = np.array([[sx * (hx + grow), sy * (hy + grow)] for sx in (-1, 1) for sy in (-1, 1)]) + [cx, cy]
    return xy + local @ rot.T


def _apart(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads [4, 2]: True when they do not overlap."""
    for quad in (a, b):
        for i in range(2):
            edge = quad[[1, 2][i]] - quad[0]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return True
    return False


def _reachable(xy: np.ndarray) -> bool:
    r = float(np.hypot(xy[0] - sc.PAN_AXIS_XY[0], xy[1] - sc.PAN_AXIS_XY[1]))
    return sc.REACH_M[0] <= r <= sc.REACH_M[1]


def _sample_layout(task: HeteroTask, variant: tuple[Placement, ...], rng: np.random.Generator) -> np.ndarray:
    """[len(variant), 4] (x, y, z, yaw) per placement, footprints apart and inside the reach."""
    for _ in range(2000):
        placed: dict[str, np.ndarray] = {}
        quads: dict[str, np.ndarray] = {}
        ok = True
        for p in variant:
            a, b = rng.uniform(*p.x), rng.uniform(*p.y)
            yaw, z = rng.uniform(*p.yaw), rng.uniform(*p.z)
            if p.relative_to is None:
                xy = np.array([a, b])
            else:
                ref = placed[p.relative_to]
                if p.relative_to == sc.HAND:  # on the palm, where the hand starts
                    ref = ref + np.append(HAND_ENTRY_OFFSET_M, 0.0)
                    z = ref[2] + sc.PALM_HALF_M[2]
                offset = np.array([a * math.cos(b), a * math.sin(b)]) if p.polar else np.array([a, b])
                xy = ref[:2] + offset
            if p.obj != sc.HAND and p.relative_to != sc.HAND and not _reachable(xy):
                ok = False
                break
            quad = _corners(p.obj, xy, yaw, MIN_GAP_M / 2)
            others = [q for name, q in quads.items() if not (p.relative_to == sc.HAND and name == sc.HAND)]
            if not all(_apart(quad, q) for q in others):
                ok = False
                break
            placed[p.obj] = np.array([xy[0], xy[1], z, yaw])
            quads[p.obj] = quad
        if ok and (task.accept is None or task.accept(placed)):
            return np.stack([placed[p.obj] for p in variant])
    raise ArvlaError(f"could not place the objects of task {task.name!r} (variant {[p.obj for p in variant]})")


@functools.lru_cache(maxsize=1)
def _scene() -> tuple[mujoco.MjModel, sc.So101SceneInfo]:
    return sc.build_so101_scene()


def sample_init_states(task: HeteroTask, n: int | None = None, seed: int | None = None) -> InitStates:
    """`n` initial states of `task` (default task.n_init_states), deterministic from (seed, index).

    State i draws from placement variant i % len(task.placements) with its own generator, seeded by
    (seed, i), so it does not depend on n. Host side, MuJoCo C.
    """
    m, info = _scene()
    n = task.n_init_states if n is None else n
    seed = task.seed if seed is None else seed
    d = mujoco.MjData(m)
    home = np.asarray(m.key_qpos[0])
    home_ctrl = np.asarray(m.key_ctrl[0])
    park = np.asarray(info.hand_park_pos)
    qpos_out = np.zeros((n, m.nq))
    goal_out = np.zeros((n, GOAL_DIM), np.float32)
    placed_out = np.zeros((n, max(len(v) for v in task.placements), 4))
    for i in range(n):
        variant = task.placements[i % len(task.placements)]
        layout = _sample_layout(task, variant, np.random.default_rng([seed, i]))
        qpos = home.copy()
        hand_start = hand_end = park
        for p, (x, y, z, yaw) in zip(variant, layout):
            if p.obj == sc.HAND:
                hand_end = np.array([x, y, info.table_top_z + z])
                hand_start = hand_end + np.asarray(HAND_ENTRY_OFFSET_M)
                continue
            base_z = info.table_top_z if p.relative_to != sc.HAND else info.table_top_z + z
            a = info.qpos_adr(p.obj)
            qpos[a:a + 7] = [x, y, base_z + 0.0005, *_yaw_quat(yaw)]
        qpos[list(info.hand_qpos_adr)] = hand_start - park
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.ctrl[:] = home_ctrl
        d.ctrl[list(info.hand_actuators)] = hand_start - park
        for _ in range(int(round(SETTLE_S / m.opt.timestep))):
            mujoco.mj_step(m, d)
        qpos_out[i] = d.qpos
        origins = {name: d.qpos[info.qpos_adr(name):info.qpos_adr(name) + 3].copy() for name in task.objects
                   if name != sc.HAND}
        branch, aux = task.goal_branch(origins) if task.goal_branch else (0.0, 0.0)
        goal_out[i, G_BRANCH], goal_out[i, G_AUX] = branch, aux
        goal_out[i, G_HAND_START], goal_out[i, G_HAND_END] = hand_start, hand_end
        placed_out[i, :len(variant)] = layout
    return InitStates(qpos_out, goal_out, placed_out)


@functools.lru_cache(maxsize=None)
def init_states(name: str) -> InitStates:
    """The task's fixed table of initial states (cached per process)."""
    return sample_init_states(get_task(name))
