"""LIBERO-Object on the floor arena (facts C.1-C.3): ten grocery items, one basket.

Every task puts one item in the basket. As in LIBERO's BDDL files (envs.libero.bddl_facts), a
task's scene holds its target, five other items and the basket, each object on its own floor
region: the target on `target_object_region`, the others on `other_object_region_0..4`, the
basket on `bin_region` (fixed at (0, 0.26), 0.6 m in front of the robot, which stands on the
floor at x = -0.6). Initial positions are drawn uniformly inside those 5 x 5 cm rectangles (the
basket's is 2 x 2 cm), yaw 0 (LIBERO's floor regions give no yaw range, and its grocery items
have fixed turns). The suite's shared model holds all ten items; the four a task does not use
are parked (envs.libero.scenes).
"""

from __future__ import annotations

from envs.libero import bddl_facts
from envs.libero.tasks.base import Step, TaskSpec, region_placement

SUITE = "libero_object"
SCENE = "libero_object"
MAX_STEPS = 280  # OpenVLA/openpi protocol (longest LIBERO-Object demo: 254 steps)

# LIBERO-Object's task order
ITEMS = ("alphabet_soup", "cream_cheese", "salad_dressing", "bbq_sauce", "ketchup", "tomato_sauce", "butter",
         "milk", "chocolate_pudding", "orange_juice")


def _task(index: int) -> TaskSpec:
    name = f"{SUITE}/{index}"
    target = ITEMS[index]
    facts = bddl_facts.task_facts(name)
    items = tuple(o for o in facts["objects"] if o != "basket_1")   # the target first, as LIBERO lists them
    return TaskSpec(
        name=name, suite=SUITE, index=index,
        instruction=f"pick up the {target.replace('_', ' ')} and place it in the basket", scene=SCENE,
        objects=items + ("basket_1",),
        placements=(region_placement(name, "basket_1"),) + tuple(region_placement(name, o) for o in items),
        goal=(("in", f"{target}_1", "basket_1_contain_region"),),
        plan=(Step("pick_place", f"{target}_1", "basket_1", (0.0, 0.0, 0.03)),),
        max_steps=MAX_STEPS, seed=index)


TASKS = tuple(_task(i) for i in range(10))
