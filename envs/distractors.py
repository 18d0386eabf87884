"""Extra distractor objects: the "distractor" perturbation of `envs.perturb`.

At reset, up to `N_DISTRACTORS` objects that the task does not use -- its parked objects and the
scene's spares (`envs.libero.suites.SceneSpec.distractors`) -- are moved from their parking slots onto
free spots of the table in front of the robot that the agentview camera sees. Nothing else changes: the task's own objects,
the fixtures and the articulations keep their stored initial state, the goal and the compiled
model are the same, so one compiled rollout serves every condition.

The spots are drawn on the host (MuJoCo C, once per episode) from a generator seeded by
(seed, task name, initial-state index), so episode i of a task always gets the same clutter for
a given seed. A spot keeps `CLEARANCE_M` from every active object's footprint circle, every
fixture's footprint rectangle (drawers and doors as they stand), every table region site and
the other distractors. The objects start `DROP_M` above the table; the env's 10 settle steps
bring them to rest.
"""

from __future__ import annotations

import zlib

import mujoco
import numpy as np

from envs.errors import ArvlaError
from envs.libero import scene as scene_lib
from envs.libero.suites import get_scene
from envs.libero.tasks.init_states import fixture_footprint, footprint_radius

N_DISTRACTORS = 3        # objects brought onto the table per episode (fewer if the pool is smaller)
CLEARANCE_M = 0.03       # between a distractor's footprint and anything already there
DROP_M = 0.002
# where distractors may stand, relative to the table centre (x toward the camera, y to the left)
REGION_X_M = (-0.35, 0.25)
REGION_Y_M = (-0.45, 0.45)
TABLE_MARGIN_M = 0.06    # and this far inside the table's edge
MAX_TRIES = 1000
VIEW_MARGIN = 0.15       # a spot's centre is this fraction of the half-image inside agentview's edges


def distractor_pool(env, task_index: int) -> tuple[str, ...]:
    """Objects task `task_index` of `env` can be cluttered with: its parked objects, then the spares."""
    spec = get_scene(env.tasks[task_index].scene)
    used = set(env.tasks[task_index].objects)
    return tuple(o for o in spec.movable if o not in used)


def _region(env) -> tuple[tuple[float, float], tuple[float, float]]:
    arena = scene_lib.ARENAS[env.scene.arena]
    cx, cy = arena.table_center_xy
    x = (cx + REGION_X_M[0], cx + REGION_X_M[1])
    y = (cy + REGION_Y_M[0], cy + REGION_Y_M[1])
    if arena.table_half_size is not None:
        hx, hy = arena.table_half_size[0] - TABLE_MARGIN_M, arena.table_half_size[1] - TABLE_MARGIN_M
        x = (max(x[0], cx - hx), min(x[1], cx + hx))
        y = (max(y[0], cy - hy), min(y[1], cy + hy))
    return x, y


def _obstacles(env, d: mujoco.MjData, task_index: int):
    """(circles [(xy, r)], fixture footprints, region rectangles [(lo, hi)]) of the current state."""
    m = env.mj_model
    info = env.scene
    task = env.tasks[task_index]
    circles = [(d.xpos[env.body[o], :2].copy(), footprint_radius(m, env.body[o])) for o in task.objects
               if env.body.get(o) is not None and info.object_qpos_adr[info.object_names.index(o)] >= 0]
    fixtures = [fixture_footprint(m, d, b) for name, b, adr in
                zip(info.object_names, info.object_body, info.object_qpos_adr) if adr < 0]
    regions = []   # the table's own regions (a fixture's regions lie inside its footprint)
    table = {0, m.body("main_table").id}
    for s in range(m.nsite):
        if m.site(s).name.endswith("_region") and int(m.site_bodyid[s]) in table:
            half = np.abs(d.site_xmat[s].reshape(3, 3)) @ m.site_size[s]
            regions.append((d.site_xpos[s, :2] - half[:2], d.site_xpos[s, :2] + half[:2]))
    return circles, fixtures, regions


def _visible(m: mujoco.MjModel, d: mujoco.MjData, point: np.ndarray, margin: float = VIEW_MARGIN) -> bool:
    """Whether `point` projects inside the agentview image, `margin` of the half-width from its edges."""
    cam = m.camera("agentview").id
    p = d.cam_xmat[cam].reshape(3, 3).T @ (point - d.cam_xpos[cam])   # the camera looks along -z
    t = np.tan(np.deg2rad(m.cam_fovy[cam]) / 2) * (1.0 - margin)
    return bool(p[2] < 0 and abs(p[0] / -p[2]) < t and abs(p[1] / -p[2]) < t)


def episode_rng(seed: int, task_name: str, init_index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(task_name.encode()), int(init_index)])


def cluttered_qpos(env, task_index: int, qpos: np.ndarray, rng: np.random.Generator,
                   n: int = N_DISTRACTORS) -> tuple[np.ndarray, tuple[str, ...]]:
    """(qpos with up to `n` distractors on the table, their names) for one initial state."""
    m = env.mj_model
    pool = distractor_pool(env, task_index)
    if not pool:
        raise ArvlaError(f"task {env.tasks[task_index].name!r} has no object to use as a distractor "
                         "(its scene parks none and holds no spares)")
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    circles, fixtures, regions = _obstacles(env, d, task_index)
    (x_lo, x_hi), (y_lo, y_hi) = _region(env)
    picks = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    out = np.array(qpos, np.float64, copy=True)
    placed = []
    adr_of = dict(zip(env.scene.object_names, env.scene.object_qpos_adr))
    for k in picks:
        name = pool[int(k)]
        r = footprint_radius(m, env.body[name])
        for _ in range(MAX_TRIES):
            xy = np.array([rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)])
            if (_visible(m, d, np.array([xy[0], xy[1], env.scene.table_top_z + 0.02]))
                    and all(np.linalg.norm(xy - c) > r + rc + CLEARANCE_M for c, rc in circles)
                    and all(f.distance(xy) > r + CLEARANCE_M for f in fixtures)
                    and all(np.any(xy < lo - r - CLEARANCE_M) or np.any(xy > hi + r + CLEARANCE_M)
                            for lo, hi in regions)):
                break
        else:
            continue   # no room for this one: the episode gets fewer distractors
        yaw = rng.uniform(-np.pi, np.pi)
        adr = adr_of[name]
        out[adr:adr + 7] = [xy[0], xy[1], env.scene.table_top_z + DROP_M, np.cos(yaw / 2), 0.0, 0.0,
                            np.sin(yaw / 2)]
        circles.append((xy, r))
        placed.append(name)
    return out, tuple(placed)


def distractor_qpos(env, task_ids, init_indices, seed: int = 0, n: int = N_DISTRACTORS) -> np.ndarray:
    """[B, nq] initial qpos of worlds (task_ids[b], init_indices[b]) of `env`, cluttered."""
    table = np.asarray(env.task_init_qpos)
    task_ids = np.asarray(task_ids, np.int64).reshape(-1)
    init_indices = np.asarray(init_indices, np.int64).reshape(-1)
    out = np.empty((task_ids.size, table.shape[-1]), np.float32)
    cache: dict[tuple[int, int], np.ndarray] = {}
    for b, (t, i) in enumerate(zip(task_ids, init_indices)):
        if (t, i) not in cache:
            rng = episode_rng(seed, env.tasks[t].name, i)
            cache[(t, i)] = cluttered_qpos(env, int(t), table[t, i], rng, n)[0]
        out[b] = cache[(t, i)]
    return out
