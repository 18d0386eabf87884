"""The registered LIBERO tasks against LIBERO's own BDDL facts (envs/libero/tasks/libero_bddl_facts.json).

Every task's instruction, goal, objects by category, fixtures and initial predicates (which
object starts On / In which region, object or fixture; which drawer, door or stove starts Open /
Turnon), and, where a placement or fixture names its LIBERO region, its box and yaw range, are
compared by envs.libero.tasks.fidelity. The differences that remain are listed, one per line, in
tests/libero_fidelity_known.txt; the test requires exactly that list, so a new difference and a
fixed one both fail it, and the message names each line.
"""

import dataclasses
import pathlib

import mujoco
import numpy as np
import pytest

from envs.libero import bddl_facts, object_sizes
from envs.libero.scenes import get_scene
from envs.libero.suites import build_suite_scene
from envs.libero.tasks import TASKS
from envs.libero.tasks.base import Placement, load_init_states
from envs.libero.tasks.fidelity import differences, project_init

KNOWN = pathlib.Path(__file__).with_name("libero_fidelity_known.txt")
# tasks whose placements and fixtures come from LIBERO's regions: no difference may remain there
MATCHED = ("libero_spatial/", "libero_object/", "libero_goal/", "libero_10/")


def _known() -> list[str]:
    return [line for line in KNOWN.read_text().splitlines() if line and not line.startswith("#")]


def test_the_facts_cover_libero_s_forty_tasks_in_order():
    facts = bddl_facts.all_facts()
    assert list(facts) == [f"{s}/{i}" for s in ("libero_spatial", "libero_object", "libero_goal", "libero_10")
                           for i in range(10)]
    assert set(facts) == set(TASKS)
    assert facts["libero_object/1"]["objects"] == {
        "cream_cheese_1": "cream_cheese", "basket_1": "basket", "alphabet_soup_1": "alphabet_soup", "milk_1": "milk",
        "tomato_sauce_1": "tomato_sauce", "butter_1": "butter", "orange_juice_1": "orange_juice"}


def test_every_task_differs_from_libero_exactly_as_listed():
    found = [d for task in TASKS.values() for d in differences(task)]
    known = _known()
    new = [d for d in found if d not in known]
    fixed = [d for d in known if d not in found]
    assert not new and not fixed, ("differences not in " + KNOWN.name + ":\n  " + "\n  ".join(new)
                                   + "\nlisted but gone:\n  " + "\n  ".join(fixed))
    assert not [d for d in found if d.startswith(MATCHED)]


def test_libero_object_and_kitchen_tasks_use_libero_s_lists():
    assert set(TASKS["libero_object/8"].objects) == {
        "chocolate_pudding_1", "basket_1", "orange_juice_1", "bbq_sauce_1", "ketchup_1", "salad_dressing_1",
        "alphabet_soup_1"}
    fixtures = {t: {f.name for f in get_scene(TASKS[f"libero_10/{t}"].scene).fixtures} for t in (2, 3, 8, 9)}
    assert fixtures == {2: {"flat_stove_1"}, 3: {"white_cabinet_1", "wine_rack_1"}, 8: {"flat_stove_1"},
                        9: {"microwave_1"}}
    stove = {t: next(f for f in get_scene(TASKS[f"libero_10/{t}"].scene).fixtures) for t in (2, 8)}
    assert (stove[2].x, stove[2].y) == pytest.approx((-0.2, 0.2))
    assert (stove[8].x, stove[8].y) == pytest.approx((-0.2, -0.2))


def test_a_changed_task_is_reported_field_by_field():
    task = TASKS["libero_object/1"]
    first = task.placements[1]
    moved = Placement(first.obj, x=(first.x[0] + 0.01, first.x[1]), y=first.y, yaw=(0.0, 0.3), region=first.region)
    other = dataclasses.replace(task, instruction="pick the cheese", objects=task.objects[:-2] + ("ketchup_1", "basket_1"),
                                placements=(task.placements[0], moved) + task.placements[2:-1],
                                goal=(("in", "basket_1", "cream_cheese_1"),))
    lines = differences(other)
    assert f"libero_object/1: instruction: project 'pick the cheese', LIBERO '{task.instruction}'" in lines
    assert any(line.startswith("libero_object/1: goal: project [['in', 'basket_1', 'cream_cheese_1']]")
               for line in lines)
    assert any(line.startswith("libero_object/1: objects: ") and "'ketchup_1': 'ketchup'" in line for line in lines)
    assert any("LIBERO has ('on', 'orange_juice_1', 'floor_other_object_region_4'), the project does not" in line
               for line in lines)
    assert any(f"{first.obj} x range" in line for line in lines)
    assert any(f"{first.obj} yaw range" in line for line in lines)


def test_initial_articulation_reads_as_libero_s_predicates():
    assert ("open", "white_cabinet_1_bottom_region") in project_init(TASKS["libero_10/3"])
    assert ("turnon", "flat_stove_1") in project_init(TASKS["libero_10/8"])
    assert ("open", "microwave_1") in project_init(TASKS["libero_10/9"])
    assert ("open", "wooden_cabinet_1_top_region") in project_init(TASKS["libero_spatial/4"])


def test_libero_goal_fixtures_stand_in_their_regions_with_the_burner_where_libero_s_is():
    """The cabinet, stove and rack name their BDDL regions (the fidelity test checks the poses);
    the project's stove body stands off LIBERO's origin so that its cook region's centre is
    LIBERO's, 15 cm along +x of the origin (tasks/libero_object_sizes.json)."""
    fixtures = {f.name: f for f in get_scene("libero_goal").fixtures}
    assert {n: f.region for n, f in fixtures.items()} == {
        "wooden_cabinet_1": "main_table_cabinet_region", "flat_stove_1": "main_table_stove_region",
        "wine_rack_1": "main_table_wine_rack_region"}
    m, _ = build_suite_scene("libero_goal", "libero_goal")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    stove = fixtures["flat_stove_1"]
    cook = object_sizes.all_sizes()["flat_stove"]["sites"]["cook_region"]["centre_m"]
    np.testing.assert_allclose(d.site_xpos[m.site("flat_stove_1_cook_region").id][:2],
                               (stove.x + cook[0], stove.y + cook[1]), atol=1e-9)


@pytest.mark.parametrize("name", ["libero_spatial/0", "libero_spatial/4", "libero_object/4", "libero_goal/0",
                                  "libero_10/3", "libero_10/4", "libero_10/9"])
def test_stored_states_start_inside_libero_s_regions(name):
    """All 50 stored states: each region-placed object's settled origin inside its region (+1.5 cm,
    the generator's settling slack) and its yaw inside the region's range (+-0.05 rad)."""
    task = TASKS[name]
    m, info = build_suite_scene(task.suite, task.scene)
    qpos = load_init_states(task, m)
    adr = dict(zip(info.object_names, info.object_qpos_adr))
    assert any(p.region for p in task.placements)
    for p in task.placements:
        if not p.region:           # on or in another object or a fixture's region
            continue
        (x0, x1), (y0, y1) = bddl_facts.region_box(name, p.region)
        q = qpos[:, adr[p.obj]:adr[p.obj] + 7]
        inside = (q[:, 0] > x0 - 0.015) & (q[:, 0] < x1 + 0.015) & (q[:, 1] > y0 - 0.015) & (q[:, 1] < y1 + 0.015)
        assert np.all(inside), p.obj
        yaw = 2 * np.arctan2(q[:, 6], q[:, 3])
        lo, hi = bddl_facts.region_yaw(name, p.region)
        assert np.all((yaw > lo - 0.05) & (yaw < hi + 0.05)), (p.obj, yaw.min(), yaw.max())
