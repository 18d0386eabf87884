"""Initial states of the HeteroMotion tasks: 50 per task, generated on the fly, deterministic
from (task.seed, index).

Placement by rejection sampling (footprints apart, centres inside the arm's reach) and 0.2 s of
settling in MuJoCo C with the arm at home. `init_states(name)` caches them per process.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import mujoco
import numpy as np

from envs.errors import ArvlaError
from envs.so101 import scene as sc
from envs.so101.tasks.spec import (
    G_AUX, G_BRANCH, G_HAND_END, G_HAND_START, GOAL_DIM, HAND_ENTRY_OFFSET_M, HeteroTask, Placement,
)
from envs.so101.tasks.table import get_task

SETTLE_S = 0.2  # objects come to rest before a state is stored
MIN_GAP_M = 0.02  # clearance between footprints: the fixed jaw is 1.2 cm thick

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

