"""HeteroMotion on the SO-101: the 15 tasks of the paper's Table 2 and its three downstream tasks.

Every task is data over the one scene of envs/so101/scene.py: which objects it puts on the table,
seeded placement distributions for them, a success predicate, a step budget and, for the three
downstream tasks, the paper's partial-credit scorer (section 4.1). Objects a task does not list
stay parked under the table. The package, one concern per module:

  spec            the task record (HeteroTask, Placement), the goal vector's layout, the hand's path
  predicates      success predicates and partial-credit scorers, jit-able (info static, phys, goal)
  table           the 18 tasks (TASKS, HETERO_TASKS, get_task)
  initial_states  50 seeded, settled initial states per task (init_states, sample_init_states)

Conventions (world frame of envs/so101/scene.py; the robot stands at x = 0 facing +x):
  * "right" is the robot's right, world -y (also the right of the top camera's image);
  * "behind" an object is farther from the robot (larger x), "forward" / "in front" is nearer;
  * "horizontal line" is a row across the robot's view, i.e. along world y;
  * an object is "released" when neither jaw touches it, "held" when both jaws touch it and it
    touches neither the table nor the floor; "in" a bin or cup means its origin (bottom centre)
    is inside the container's inner footprint, between its floor and rim.

The names below are the package's interface (`from envs.so101 import tasks as hm; hm.get_task(...)`).
"""

from __future__ import annotations

from envs.so101.tasks.initial_states import InitStates, init_states, sample_init_states
from envs.so101.tasks.predicates import RIGHT_SIDE_Y_M, score_update
from envs.so101.tasks.spec import (
    CATEGORIES, G_AUX, G_BRANCH, G_HAND_END, G_HAND_START, GOAL_DIM, HAND_ARRIVED_S, HAND_ENTRY_OFFSET_M,
    HAND_MOVE_S, HAND_T0_S, N_INIT_STATES, HeteroTask, Placement, SuccessFn, hand_ctrl, hand_target,
)
from envs.so101.tasks.table import DOWNSTREAM_TASKS, HETERO_TASKS, TABLE2_TASKS, TASKS, get_task

__all__ = [
    "CATEGORIES", "DOWNSTREAM_TASKS", "GOAL_DIM", "G_AUX", "G_BRANCH", "G_HAND_END", "G_HAND_START",
    "HAND_ARRIVED_S", "HAND_ENTRY_OFFSET_M", "HAND_MOVE_S", "HAND_T0_S", "HETERO_TASKS", "HeteroTask",
    "InitStates", "N_INIT_STATES", "Placement", "RIGHT_SIDE_Y_M", "SuccessFn", "TABLE2_TASKS", "TASKS",
    "get_task", "hand_ctrl", "hand_target", "init_states", "sample_init_states", "score_update",
]
