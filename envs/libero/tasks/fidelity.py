"""How a registered task differs from LIBERO's BDDL facts (envs.libero.bddl_facts), in words.

`differences(task)` compares the instruction (LIBERO's, from the BDDL file name), the goal
(predicates, arguments, conjunct order), the movable objects by LIBERO category, the fixtures
(the arena's support stands for LIBERO's table or floor fixture), the initial predicates --
which object starts On / In which region, object or fixture, and which drawer, door or stove
starts Open / Turnon -- and, where a placement names its LIBERO region, that its box is the
region's rectangle and its yaw range the region's; fixtures that name their region must stand
inside its rectangle and yaw range. Each difference is one line naming the task, the field and
both values, so a failing test says what to fix.
"""

from __future__ import annotations

from envs.libero import bddl_facts, scene as scene_lib
from envs.libero.objects import object_type
from envs.libero.scenes import get_scene
from envs.libero.tasks.base import TaskSpec
from envs.libero.tasks.init_states import DEFAULT_ARTICULATION

TOL_M = 1e-9


def _articulation_predicates(task: TaskSpec) -> set[tuple[str, ...]]:
    """The Open / Turnon predicates a task's `articulation` overrides put in its initial states."""
    out = set()
    for joint, (lo, hi) in task.articulation:
        if joint.endswith("_level"):                       # a drawer: '<cabinet>_<level>_level'
            region = joint[: -len("_level")] + "_region"
            cabinet = region.rsplit("_", 2)[0]
            closed_lo = DEFAULT_ARTICULATION[object_type(cabinet)][0]
            out.add(("open" if hi < closed_lo else "close", region))
        elif joint.endswith("_button"):                     # a stove's knob
            out.add(("turnon" if lo > 0.0 else "turnoff", joint[: -len("_button")]))
        elif joint.endswith("_microjoint"):                 # a microwave's door
            out.add(("open" if hi < DEFAULT_ARTICULATION["microwave"][0] else "close", joint[: -len("_microjoint")]))
        else:
            out.add(("articulated", joint))
    return out


def project_init(task: TaskSpec) -> set[tuple[str, ...]]:
    """The task's initial predicates in LIBERO's form, from its placements, fixtures and articulation."""
    scene = get_scene(task.scene)
    init = set()
    for p in task.placements:
        if p.on is None:
            init.add(("on", p.obj, p.region or "<the project's own box>"))
        else:
            init.add(("in" if p.inside else "on", p.obj, p.on))
    for f in scene.fixtures:
        init.add(("on", f.name, f.region or "<the project's own pose>"))
    return init | _articulation_predicates(task)


def _box_differences(task: TaskSpec, centre: tuple[float, float]) -> list[str]:
    out = []
    for p in task.placements:
        if p.on is not None or not p.region:
            continue
        x, y = bddl_facts.region_box(task.name, p.region, centre)
        yaw = bddl_facts.region_yaw(task.name, p.region)
        for field, ours, theirs in (("x", p.x, x), ("y", p.y, y), ("yaw", p.yaw, yaw)):
            if any(abs(a - b) > TOL_M for a, b in zip(ours, theirs)):
                out.append(f"{task.name}: {p.obj} {field} range {ours} is not region {p.region}'s {theirs}")
    for f in get_scene(task.scene).fixtures:
        if not f.region:
            continue
        (x0, x1), (y0, y1) = bddl_facts.region_box(task.name, f.region, centre)
        lo, hi = bddl_facts.region_yaw(task.name, f.region)
        inside = x0 - TOL_M <= f.x <= x1 + TOL_M and y0 - TOL_M <= f.y <= y1 + TOL_M
        if not (inside and lo - TOL_M <= f.yaw <= hi + TOL_M):
            out.append(f"{task.name}: fixture {f.name} at {(f.x, f.y, f.yaw)} is outside region {f.region} "
                       f"({(x0, x1)}, {(y0, y1)}, yaw {(lo, hi)})")
    return out


def differences(task: TaskSpec) -> list[str]:
    """Every way `task` differs from LIBERO's facts, one line each ([] when it matches)."""
    facts = bddl_facts.task_facts(task.name)
    scene = get_scene(task.scene)
    arena = scene_lib.ARENAS[scene.arena]
    out = []

    def compare(field, ours, theirs):
        if ours != theirs:
            out.append(f"{task.name}: {field}: project {ours!r}, LIBERO {theirs!r}")

    compare("instruction", task.instruction, facts["instruction"])
    compare("goal", [list(g) for g in task.goal], facts["goal"])
    compare("objects", {o: object_type(o) for o in sorted(task.objects)}, dict(sorted(facts["objects"].items())))
    support, category = bddl_facts.ARENA_SUPPORT[scene.arena]
    ours = {support: category} | {f.name: object_type(f.name) for f in scene.fixtures}
    compare("fixtures", dict(sorted(ours.items())), dict(sorted(facts["fixtures"].items())))
    ours_init, theirs_init = project_init(task), {tuple(p) for p in facts["init"]}
    only_ours, only_theirs = ours_init - theirs_init, theirs_init - ours_init
    placed = lambda preds: {p[1]: p for p in preds if p[0] in ("on", "in")}   # noqa: E731
    ours_at, theirs_at = placed(only_ours), placed(only_theirs)
    for obj in sorted(set(ours_at) & set(theirs_at)):
        out.append(f"{task.name}: init: {obj}: project {ours_at[obj]}, LIBERO {theirs_at[obj]}")
    paired = {ours_at[o] for o in set(ours_at) & set(theirs_at)} | {theirs_at[o] for o in set(ours_at) & set(theirs_at)}
    for pred in sorted(only_ours - paired):
        out.append(f"{task.name}: init: project has {pred}, LIBERO does not")
    for pred in sorted(only_theirs - paired):
        out.append(f"{task.name}: init: LIBERO has {pred}, the project does not")
    return out + _box_differences(task, arena.table_center_xy)
