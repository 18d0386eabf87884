"""What a HeteroMotion task is: the task record, its placement distributions, the per-state goal
vector's layout and the human hand's scripted path.

Conditional tasks decide their goal from the initial state: each initial state comes with a small
goal vector (the branch the instruction selects, from `HeteroTask.goal_branch`, plus the hand's
path for the human interaction tasks), which the success predicate reads.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from envs.physics import PhysState
from envs.so101 import scene as sc

CATEGORIES = ("Conditional Manipulation", "Spatial Arrangement", "Non-Grasp Manipulation", "Exclusion Tasks",
              "Human Interaction Tasks", "Downstream")

N_INIT_STATES = 50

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

