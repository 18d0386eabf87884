"""LIBERO-Object on the floor arena (facts C.1-C.3): ten grocery items, one basket.

Every task puts one item in the basket; its scene holds the target, five distractors and the
basket, and the suite's shared model holds all ten items (the four a task does not use are
parked, envs.libero.scenes). LIBERO's basket region (facts C.2) fixes the basket at (0, 0.26), 0.6 m
in front of the robot (which stands on the floor at x = -0.6). Distractors: task 0's are
LIBERO's (salad dressing, cream cheese, milk, tomato sauce, butter); for the other tasks this
project takes the five items that follow the target in the cyclic order of `DISTRACTOR_ORDER`
(LIBERO's own lists are in its BDDL files). The six items stand on a 3 x 2 grid of slots in
front of the basket, each jittered by +-1 cm and turned by up to 0.3 rad; the target's slot
changes from task to task.
"""

from __future__ import annotations

from envs.libero.tasks.base import Placement, Step, TaskSpec

SUITE = "libero_object"
SCENE = "libero_object"
MAX_STEPS = 280  # OpenVLA/openpi protocol (longest LIBERO-Object demo: 254 steps)

# LIBERO-Object's task order
ITEMS = ("alphabet_soup", "cream_cheese", "salad_dressing", "bbq_sauce", "ketchup", "tomato_sauce", "butter",
         "milk", "chocolate_pudding", "orange_juice")
# task 0's distractors follow its target in this order (facts C.2)
DISTRACTOR_ORDER = ("alphabet_soup", "salad_dressing", "cream_cheese", "milk", "tomato_sauce", "butter", "ketchup",
                    "orange_juice", "bbq_sauce", "chocolate_pudding")
SLOTS = ((-0.19, -0.22), (-0.04, -0.22), (0.11, -0.21), (-0.19, -0.06), (-0.04, -0.06), (0.11, -0.05))
JITTER_M = 0.01
TURN = (-0.3, 0.3)
BASKET = Placement("basket_1", x=(-0.01, 0.01), y=(0.25, 0.27))   # LIBERO's bin_region


def distractors(target: str) -> tuple[str, ...]:
    k = DISTRACTOR_ORDER.index(target)
    return tuple(DISTRACTOR_ORDER[(k + i) % len(DISTRACTOR_ORDER)] for i in range(1, 6))


def _task(index: int) -> TaskSpec:
    target = ITEMS[index]
    items = (target,) + distractors(target)
    first = (2 * index) % len(SLOTS)           # the target's slot
    placements = [BASKET]
    for i, item in enumerate(items):
        x, y = SLOTS[(first + i) % len(SLOTS)]
        placements.append(Placement(f"{item}_1", x=(x - JITTER_M, x + JITTER_M), y=(y - JITTER_M, y + JITTER_M),
                                    yaw=TURN))
    name = target.replace("_", " ")
    return TaskSpec(
        name=f"{SUITE}/{index}", suite=SUITE, index=index,
        instruction=f"pick up the {name} and place it in the basket", scene=SCENE,
        objects=tuple(f"{item}_1" for item in items) + ("basket_1",), placements=tuple(placements),
        goal=(("in", f"{target}_1", "basket_1_contain_region"),),
        plan=(Step("pick_place", f"{target}_1", "basket_1", (0.0, 0.0, 0.03)),),
        max_steps=MAX_STEPS, seed=index)


TASKS = tuple(_task(i) for i in range(10))
