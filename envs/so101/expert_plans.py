"""The SO-101 experts' plans: each HeteroMotion task's primitives (data), and the grasp geometry.

A plan is a tuple of primitives run in order by envs.so101.experts.expert_step:
  * `PickPlace(obj, place, ...)`: grasp `obj`, carry it, release it with its origin at
    `place(info, phys, goal)` (world [3]); the release point is a function of the current state
    (a cup, the bin, the hand's palm, a spot next to another object), so it follows moving targets;
    optional gates hold the pick or the place until a condition holds (the human's hand arrived).
  * `Push(obj, goal, done)`: push `obj` on the table toward `goal(info, phys, goal)` (world xy [2])
    until `done` holds.
`GRASPS` holds each object family's grasp: the half-width pinched, the TCP height above the
object's origin, the opening while approaching and the candidate closing directions.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp

from envs.errors import lookup
from envs.geometry import quat_to_mat
from envs.physics import PhysState
from envs.so101 import scene as sc
from envs.so101 import tasks as hm
from envs.so101.tasks import predicates as preds

@dataclasses.dataclass(frozen=True)
class Grasp:
    half_width_m: float  # object half-size along the closing direction
    height_m: float  # TCP height above the object's origin at the grasp
    open_rad: float  # gripper opening while approaching
    n_faces: int  # closing directions 2 pi / n_faces apart (4: any side of a square)
    face_yaw_rad: float = 0.0  # first closing direction relative to the object's x axis


GRASPS = {
    "block": Grasp(sc.BLOCK_HALF_M, sc.BLOCK_HALF_M, 0.8, 4),
    "cracker": Grasp(sc.CRACKER_HALF_M[1], 0.010, 0.7, 2, math.pi / 2),  # across the narrow side
    "marker": Grasp(sc.MARKER_HALF_M[1], 0.009, 0.6, 2, math.pi / 2),  # across the long axis
}

Fn = Callable[[sc.So101SceneInfo, PhysState, jax.Array], jax.Array]  # (info, phys, goal) -> array


@dataclasses.dataclass(frozen=True)
class PickPlace:
    obj: str
    place: Fn  # world position [3] of the object's origin when released
    place_dir: Fn | None = None  # closing direction [3] wanted at release (None: keep the grasp's)
    gate_pick: Fn | None = None  # descend only once this holds
    gate_place: Fn | None = None  # lower only once this holds
    place_tol_m: float | None = None  # release-point tolerance (default ExpertConfig.pos_tol_m)
    placed: Fn | None = None  # the primitive's goal holds (None: released, resting at the release point)


@dataclasses.dataclass(frozen=True)
class Push:
    obj: str
    goal: Fn  # world xy [2] the object is pushed toward
    done: Fn  # stop pushing


def grasp_of(name: str) -> Grasp:
    """The grasp of object `name` (every `block_*` shares the block's)."""
    return GRASPS["block" if name.startswith("block_") else name]


def _p(name):
    return lambda info, phys, goal: phys.xpos[info.body(name)]


def _on_table(xy_fn):
    def place(info, phys, goal):
        xy = xy_fn(info, phys, goal)
        return jnp.stack([xy[0], xy[1], jnp.float32(info.table_top_z + 0.004)])
    return place


def _in_bin(spot_xy=(0.0, 0.0)):
    def place(info, phys, goal):
        b = info.body("bin")
        rot = quat_to_mat(phys.xquat[b])
        return phys.xpos[b] + rot @ jnp.array([spot_xy[0], spot_xy[1], sc.BIN_HEIGHT_M + 0.012])
    return place


def _inside(name, container):
    """`placed` of a primitive that drops `name` into `container` (the bin or a cup)."""
    return lambda info, phys, goal: preds.in_container(info, phys, name, container)


def _bin_long_axis_across(info, phys, goal):
    """Closing direction that lays a long object along the bin's long side: the bin's y axis."""
    return quat_to_mat(phys.xquat[info.body("bin")])[:, 1]


def _in_cup(cup):
    def place(info, phys, goal):
        return phys.xpos[info.body(cup)] + jnp.array([0.0, 0.0, sc.CUP_HEIGHT_M + 0.01])
    return place


def _on_palm(info, phys, goal):
    return phys.xpos[info.hand_body] + jnp.array([0.0, 0.0, sc.PALM_HALF_M[2] + 0.02])


def _hand_arrived(info, phys, goal):
    return phys.time >= hm.HAND_ARRIVED_S + 0.2


def _sides_target(info, phys, goal):
    y = jnp.where(goal[hm.G_BRANCH] > 0.5, 0.0, goal[hm.G_AUX] * 0.135)
    return jnp.stack([jnp.float32(0.21), y])


def _bin_or_box_target(info, phys, goal):
    box = phys.xpos[info.body("box")] + jnp.array([-0.065, 0.0, 0.0])
    at_box = box.at[2].set(info.table_top_z + 0.004)
    return jnp.where(goal[hm.G_BRANCH] > 0.5, at_box, _in_bin()(info, phys, goal))


def _bowl_target(info, phys, goal):
    bowl = phys.xpos[info.body("bowl")]
    dx = jnp.where(goal[hm.G_BRANCH] > 0.5, -0.075, 0.075)
    return jnp.stack([bowl[0] + dx, bowl[1]])


def _between_blocks(info, phys, goal):
    return 0.5 * (phys.xpos[info.body("block_red")][:2] + phys.xpos[info.body("block_blue")][:2])


def _beside_green(dy):
    def xy(info, phys, goal):
        g = phys.xpos[info.body("block_green")]
        return jnp.stack([g[0], g[1] + dy])
    return xy


def _right_of_marker(info, phys, goal):
    m = phys.xpos[info.body("marker")]
    return jnp.stack([m[0], m[1] - 0.065])


def _slide_goal(info, phys, goal):
    return jnp.stack([phys.xpos[info.body("block_red")][0], jnp.float32(-0.14)])


def _slid(info, phys, goal):
    return phys.xpos[info.body("block_red")][1] <= hm.RIGHT_SIDE_Y_M - 0.012


def _mark_centre(info, phys, goal):
    return phys.xpos[info.body(sc.MARK)][:2]


def _on_mark(info, phys, goal):
    d = phys.xpos[info.body("block_green")][:2] - phys.xpos[info.body(sc.MARK)][:2]
    return jnp.linalg.norm(d) < 0.012


def _box_centre(info, phys, goal):
    return phys.xpos[info.body("box")][:2]


def _touches_box(info, phys, goal):
    return phys.body_contact[info.body("block_yellow"), info.body("box")]


def _stack_on_blue(info, phys, goal):
    return phys.xpos[info.body("block_blue")] + jnp.array([0.0, 0.0, 2 * sc.BLOCK_HALF_M + 0.004])


PLANS: dict[str, tuple] = {
    "cond_sides": (PickPlace("block_green", _on_table(_sides_target)),),
    "cond_bin_or_box": (PickPlace("block_yellow", _bin_or_box_target),),
    "cond_bowl": (PickPlace("block_blue", _on_table(_bowl_target)),),
    "marker_between_blocks": (PickPlace("marker", _on_table(_between_blocks)),),
    "blocks_in_line": (PickPlace("block_red", _on_table(_beside_green(0.065))),
                       PickPlace("block_blue", _on_table(_beside_green(-0.065)))),
    "block_right_of_marker": (PickPlace("block_yellow", _on_table(_right_of_marker)),),
    "slide_block_right": (Push("block_red", _slide_goal, _slid),),
    "push_block_to_region": (Push("block_green", _mark_centre, _on_mark),),
    "push_block_to_box": (Push("block_yellow", _box_centre, _touches_box),),
    "bin_all_but_red": (PickPlace("block_blue", _in_bin((-0.035, 0.0)), placed=_inside("block_blue", "bin")),
                        PickPlace("block_green", _in_bin((0.035, 0.0)), placed=_inside("block_green", "bin"))),
    "bin_all_but_block": (PickPlace("marker", _in_bin((0.0, -0.02)), _bin_long_axis_across,
                                    placed=_inside("marker", "bin")),
                          PickPlace("cracker", _in_bin((0.0, 0.03)), placed=_inside("cracker", "bin"))),
    "bin_non_blue": (PickPlace("marker", _in_bin((0.0, -0.02)), _bin_long_axis_across,
                               placed=_inside("marker", "bin")),
                     PickPlace("block_red", _in_bin((0.0, 0.03)), placed=_inside("block_red", "bin"))),
    "give_block_to_human": (PickPlace("block_red", _on_palm, gate_place=_hand_arrived),),
    "take_block_from_human": (PickPlace("block_blue", _in_bin(), gate_pick=_hand_arrived,
                                        placed=_inside("block_blue", "bin")),),
    "give_cracker_to_human": (PickPlace("cracker", _on_palm, gate_place=_hand_arrived),),
    "pick_place_cup": (PickPlace("block_red", _in_cup("cup_blue"), placed=_inside("block_red", "cup_blue")),),
    "stack_blocks": (PickPlace("block_red", _stack_on_blue, place_tol_m=0.003),),
    "sort_blocks": (PickPlace("block_red", _in_cup("cup_red"), placed=_inside("block_red", "cup_red")),
                    PickPlace("block_blue", _in_cup("cup_blue"), placed=_inside("block_blue", "cup_blue"))),
}


def plan_for(task_name: str) -> tuple:
    """The expert's plan for a HeteroMotion task; ArvlaError lists the tasks that have one."""
    hm.get_task(task_name)
    return lookup(PLANS, task_name, "task with a scripted expert")
