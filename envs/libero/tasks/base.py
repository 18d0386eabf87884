"""What a task is: data over its suite's shared scene, plus its stored initial states."""

from __future__ import annotations

import dataclasses
import math
import os

import mujoco
import numpy as np

from envs.errors import ArvlaError
from envs.libero import bddl_facts
from envs.libero.scenes import get_scene

INIT_STATE_DIR = os.path.join(os.path.dirname(__file__), "init_states")


@dataclasses.dataclass(frozen=True)
class Placement:
    """Initial-state distribution of one movable object: uniform xy box and yaw.

    `on` None: the box is in world coordinates on the table (or floor). `on` an object instance
    (e.g. `cookies_1`): the box is an offset from that object's origin and the object rests on
    its top. `on` a region site (e.g. `flat_stove_1_cook_region`): an offset from the site's
    centre, resting on the region's top face, or on its floor with `inside` (a drawer, the
    basket). Yaw is always about world z. Supports must be placed before what they carry.
    """

    obj: str
    x: tuple[float, float]
    y: tuple[float, float]
    yaw: tuple[float, float] = (0.0, 0.0)
    on: str | None = None
    inside: bool = False
    radius: float | None = None  # clearance radius, m (default: round every geom; a pan's long handle may overhang)
    region: str = ""  # LIBERO's BDDL region the box stands for (envs.libero.bddl_facts), "" if the project's own


def region_placement(task: str, obj: str, centre_xy: tuple[float, float] = (0.0, 0.0), **kw) -> Placement:
    """`obj` uniformly inside its init region of LIBERO task `task` (the table centred at
    `centre_xy`), with the region's yaw range (LIBERO's default (0, 0) where it gives none)."""
    region = bddl_facts.init_region(task, obj)
    x, y = bddl_facts.region_box(task, region, centre_xy)
    return Placement(obj, x=x, y=y, yaw=bddl_facts.region_yaw(task, region), region=region, **kw)


@dataclasses.dataclass(frozen=True)
class Step:
    """One primitive of a task's scripted expert plan (turned into arrays by envs.libero.experts).

    kind: "pick_place" (grasp `obj`, bring its origin to `target` + `offset`, release),
    "open_drawer" / "close_drawer" (`obj` is the drawer's region site), "turn_on" (`obj` is
    the stove), "push" (slide `obj` on the table until its origin is at `target` + `offset`),
    "close_door" (`obj` is the microwave).
    """

    kind: str
    obj: str
    target: str = ""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # world, m; z: release height of the origin
    grasp_yaw: float = math.pi / 2  # preferred world yaw of the fingers' closing axis (home: along y); push: their axis
    entry: tuple[float, float, float] = (0.0, 0.0, 0.0)  # pick_place: lower at target + entry, slide in
    clearance: float = 0.03  # pick_place: carried with its bottom this far above the target's top, m
    place_yaw: float | None = None  # pick_place: turn the held object to this world yaw (mod pi) before lowering
    slide_to: float | None = None  # open_drawer: pull the slide to this position, m (default past LIBERO's -0.14)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str  # registry key, "<suite>/<index>"
    suite: str  # LIBERO suite name
    index: int  # position in LIBERO's task order
    instruction: str  # LIBERO's task.language string (what policies are fed)
    scene: str  # envs.libero.scenes scene the task runs in (one compiled model per scene)
    objects: tuple[str, ...]  # the movable objects the task uses; the scene's others are parked
    placements: tuple[Placement, ...]  # movable objects' initial distributions, supports first
    goal: tuple[tuple[str, ...], ...]  # conjunction of (predicate, object/region, ...) by LIBERO name
    plan: tuple[Step, ...] = ()  # scripted expert, in order
    articulation: tuple[tuple[str, tuple[float, float]], ...] = ()  # (joint, range) beyond the defaults
    max_steps: int = 220  # LIBERO/OpenVLA protocol for the suite
    n_init_states: int = 50
    seed: int = 0  # seed of the initial-state distribution

    @property
    def file_stem(self) -> str:
        return self.name.replace("/", "_")

    @property
    def pick(self) -> str:
        """The object the first pick-and-place step grasps."""
        return next(s.obj for s in self.plan if s.kind == "pick_place")

    @property
    def place(self) -> str:
        """Where the first pick-and-place step puts it."""
        return next(s.target for s in self.plan if s.kind == "pick_place")


def init_state_path(task: TaskSpec) -> str:
    return os.path.join(INIT_STATE_DIR, task.file_stem + ".npz")


def load_init_states(task: TaskSpec, mj_model: mujoco.MjModel) -> np.ndarray:
    """The task's fixed initial qpos table [n_init_states, nq], shipped with the package."""
    path = init_state_path(task)
    if not os.path.exists(path):
        raise ArvlaError(f"no stored initial states for task {task.name!r} at {path}; "
                         f"run `arvla init-states --task {task.name}` to generate them")
    with np.load(path) as f:
        qpos = f["qpos"]
    if qpos.ndim == 2 and qpos.shape[1] != mj_model.nq:
        qpos = _with_spares(task, mj_model, qpos)
    if qpos.ndim != 2 or qpos.shape[1] != mj_model.nq:
        raise ArvlaError(f"initial states in {path} have shape {qpos.shape}; the scene needs "
                         f"[{task.n_init_states}, {mj_model.nq}] (regenerate with `arvla init-states`)")
    return qpos


def spare_columns(task: TaskSpec, mj_model: mujoco.MjModel) -> list[int]:
    """qpos columns of the free joints of the scene's spare distractors (envs.libero.scenes), sorted."""
    cols = set()
    for name in get_scene(task.scene).distractors:
        body = mj_model.body(name).id
        for j in range(mj_model.njnt):
            if int(mj_model.jnt_bodyid[j]) == body:
                adr = int(mj_model.jnt_qposadr[j])
                width = 7 if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 1
                cols.update(range(adr, adr + width))
    return sorted(cols)


def _with_spares(task: TaskSpec, mj_model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """Stored states without the scene's spare distractors' columns -> full width, spares at qpos0
    (parked). Returned unchanged when the widths do not match that layout either."""
    spare_cols = set(spare_columns(task, mj_model))
    keep = [c for c in range(mj_model.nq) if c not in spare_cols]
    if not spare_cols or qpos.shape[1] != len(keep):
        return qpos
    full = np.repeat(np.asarray(mj_model.qpos0, qpos.dtype)[None], qpos.shape[0], 0)
    full[:, keep] = qpos
    return full
