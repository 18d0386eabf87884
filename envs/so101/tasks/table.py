"""The HeteroMotion task table: the 15 tasks of the paper's Table 2 and its three downstream tasks.

Every task is data over the one scene of envs/so101/scene.py: which objects it puts on the table,
seeded placement distributions for them, a success predicate (envs/so101/tasks/predicates.py), a
step budget and, for the three downstream tasks, the paper's partial-credit scorer. Objects a
task does not list stay parked under the table. The conditional tasks' `goal_branch` functions
below read the branch off an initial layout; `accept` functions reject ambiguous layouts.

The paper's Table 2 text of the second exclusion task ends after "to" (cut in the paper); the
instruction keeps that text, and `prompt` (what a policy is fed) completes it with the bin, the
only container in that task's scene. The downstream tasks have no instruction text in the paper;
theirs are this project's.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from envs.errors import lookup
from envs.so101 import scene as sc
from envs.so101.tasks import predicates as pr
from envs.so101.tasks.spec import HeteroTask, Placement


# ------------------------------------------------------------------------------------ branches


def _branch_sides(p: dict) -> tuple[float, float]:
    y = p["block_green"][1]
    near_side = abs(y) >= pr.SIDE_Y_M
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
    return abs(d_bin - d_box) > 0.03 and d_box > sc.BOX_HALF_M[0] * math.sqrt(2) + pr.BOX_NEAR_M + 0.01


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
        success=pr.cond_sides, goal_branch=_branch_sides, max_steps=300),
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
        success=pr.cond_bin_or_box, goal_branch=_branch_bin_or_box, accept=_clear_bin_or_box, max_steps=300),
    HeteroTask(
        name="cond_bowl", category="Conditional Manipulation",
        instruction="If the object is behind the bowl, pull it forward; else push it behind the bowl",
        objects=("bowl", "block_blue"),
        placements=((P("bowl", x=(0.215, 0.222), y=(-0.05, 0.05)),
                     P("block_blue", x=(0.071, 0.077), y=(-0.03, 0.03), yaw=_ANY_YAW, relative_to="bowl")),
                    (P("bowl", x=(0.215, 0.222), y=(-0.05, 0.05)),
                     P("block_blue", x=(-0.077, -0.071), y=(-0.03, 0.03), yaw=_ANY_YAW, relative_to="bowl"))),
        success=pr.cond_bowl, goal_branch=_branch_bowl, max_steps=300),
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
        success=pr.marker_between, max_steps=300),
    HeteroTask(
        name="blocks_in_line", category="Spatial Arrangement",
        instruction="Arrange blocks in a straight horizontal line",
        objects=pr.LINE_BLOCKS,
        placements=tuple(
            (P("block_green", x=(0.20, 0.23), y=(-0.02, 0.02), yaw=_ANY_YAW),
             P("block_red", x=rx, y=(0.04, 0.11), yaw=_ANY_YAW),
             P("block_blue", x=bx, y=(-0.11, -0.04), yaw=_ANY_YAW))
            for rx, bx in (((0.14, 0.16), (0.265, 0.28)), ((0.265, 0.28), (0.14, 0.16)),
                           ((0.14, 0.16), (0.14, 0.16)), ((0.265, 0.28), (0.265, 0.28)))),
        success=pr.blocks_in_line, max_steps=500),
    HeteroTask(
        name="block_right_of_marker", category="Spatial Arrangement",
        instruction="Place the block to the right of the marker",
        objects=("marker", "block_yellow"),
        placements=((P("marker", x=(0.19, 0.24), y=(-0.03, 0.03), yaw=(-0.4, 0.4)),
                     P("block_yellow", x=(-0.04, 0.04), y=(0.06, 0.11), yaw=_ANY_YAW, relative_to="marker")),),
        success=pr.block_right_of_marker, max_steps=300),
    # ---- Non-Grasp Manipulation
    HeteroTask(
        name="slide_block_right", category="Non-Grasp Manipulation",
        instruction="Slide the block to the right side of the table",
        objects=("block_red",),
        placements=((P("block_red", x=(0.17, 0.25), y=(-0.03, 0.10), yaw=_ANY_YAW),),),
        success=pr.slide_right, max_steps=300),
    HeteroTask(
        name="push_block_to_region", category="Non-Grasp Manipulation",
        instruction="Push the block into the marked region",
        objects=(sc.MARK, "block_green"),
        placements=((P(sc.MARK, x=(0.18, 0.24), y=(-0.09, 0.09), yaw=(-0.5, 0.5)),
                     P("block_green", x=(0.085, 0.10), y=(-math.pi, math.pi), yaw=_ANY_YAW, relative_to=sc.MARK,
                       polar=True)),),
        success=pr.push_to_region, accept=_push_start_reachable("block_green", sc.MARK), max_steps=300),
    HeteroTask(
        name="push_block_to_box", category="Non-Grasp Manipulation",
        instruction="Push the block until it touches the box",
        objects=("box", "block_yellow"),
        placements=((P("box", x=(0.19, 0.24), y=(-0.08, 0.08), yaw=(-0.4, 0.4)),
                     P("block_yellow", x=(0.09, 0.11), y=(-math.pi, math.pi), yaw=_ANY_YAW, relative_to="box",
                       polar=True)),),
        success=pr.push_to_box, accept=_push_start_reachable("block_yellow", "box"), max_steps=300),
    # ---- Exclusion Tasks
    HeteroTask(
        name="bin_all_but_red", category="Exclusion Tasks",
        instruction="Put all blocks except the red one into the bin",
        objects=("bin", "block_red", "block_blue", "block_green"),
        placements=tuple(
            (P("bin", x=(0.21, 0.24), y=ys, yaw=(-0.2, 0.2)),
             *(P(b, x=_WORK_X, y=yb, yaw=_ANY_YAW) for b in ("block_red", "block_blue", "block_green")))
            for ys, yb in (((0.11, 0.13), (-0.13, 0.03)), ((-0.13, -0.11), (-0.03, 0.13)))),
        success=pr.bin_all_but_red, max_steps=550),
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
        success=pr.bin_all_but_block, max_steps=550),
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
        success=pr.bin_non_blue, max_steps=550),
    # ---- Human Interaction Tasks
    HeteroTask(
        name="give_block_to_human", category="Human Interaction Tasks",
        instruction="Pick the block and give it to the human",
        objects=(sc.HAND, "block_red"),
        placements=((_HAND, P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=pr.give_block, max_steps=350),
    HeteroTask(
        name="take_block_from_human", category="Human Interaction Tasks",
        instruction="Take the block from the human hand and put it into the bin",
        objects=(sc.HAND, "bin", "block_blue"),
        placements=((_HAND, P("bin", x=(0.19, 0.24), y=(0.11, 0.13), yaw=(-0.2, 0.2)),
                     P("block_blue", x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=_ANY_YAW, relative_to=sc.HAND)),
                    (_HAND, P("bin", x=(0.19, 0.24), y=(-0.13, -0.11), yaw=(-0.2, 0.2)),
                     P("block_blue", x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=_ANY_YAW, relative_to=sc.HAND))),
        success=pr.take_block, max_steps=350),
    HeteroTask(
        name="give_cracker_to_human", category="Human Interaction Tasks",
        instruction="Pick the cracker and give it to the human",
        objects=(sc.HAND, "cracker"),
        placements=((_HAND, P("cracker", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=pr.give_cracker, max_steps=350),
    # ---- Downstream (section 4.1)
    HeteroTask(
        name="pick_place_cup", category="Downstream",
        instruction="Pick up the red cube and place it in the blue cup",
        objects=("block_red", "cup_blue"),
        placements=((P("cup_blue", x=(0.18, 0.25), y=(-0.12, 0.12)),
                     P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=pr.pick_place_cup, score_stage=pr.score_pick_place, max_steps=300),
    HeteroTask(
        name="stack_blocks", category="Downstream",
        instruction="Stack the red cube on top of the blue cube",
        objects=("block_red", "block_blue"),
        placements=((P("block_blue", x=(0.17, 0.25), y=(-0.12, 0.12), yaw=_ANY_YAW),
                     P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=pr.stack, score_stage=pr.score_stack, max_steps=300),
    HeteroTask(
        name="sort_blocks", category="Downstream",
        instruction="Put each cube into the cup of the same colour",
        objects=("block_red", "block_blue", "cup_red", "cup_blue"),
        placements=((P("cup_red", x=(0.18, 0.25), y=(-0.13, 0.13)),
                     P("cup_blue", x=(0.18, 0.25), y=(-0.13, 0.13)),
                     P("block_red", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW),
                     P("block_blue", x=_WORK_X, y=_WORK_Y, yaw=_ANY_YAW)),),
        success=pr.sort, score_stage=pr.score_sort, max_steps=550),
)

HETERO_TASKS: dict[str, HeteroTask] = {t.name: t for t in TASKS}
TABLE2_TASKS = tuple(t.name for t in TASKS if t.category != "Downstream")
DOWNSTREAM_TASKS = tuple(t.name for t in TASKS if t.category == "Downstream")


def get_task(name: str) -> HeteroTask:
    """The registered HeteroMotion task `name`; ArvlaError lists the valid names."""
    return lookup(HETERO_TASKS, name, "HeteroMotion task")

