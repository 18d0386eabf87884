"""Each task's 50 stored initial object positions over LIBERO's BDDL region rectangles.

    python benchmarks/libero_regions_figure.py

writes benchmarks/results/libero_init_regions.png: one panel per suite (LIBERO-Spatial,
-Object, -Goal, -10), world x (away from the robot) up and y (the robot's left) to the left, as
the agentview camera sees the table. Rectangles: every table / floor region that a task's BDDL
:init puts a movable object or fixture on (outlined, labelled by task index); dots: each movable
object's settled origin in the task's 50 states (envs/libero/tasks/init_states); black crosses:
the fixtures' (x, y) (for the flat stove in LIBERO-Goal, LIBERO's origin, which the project's stove
body stands off by envs.libero.scenes.STOVE_BODY_OFFSET_M). A placement from a box of the
project's own (none is left) would show its dots outside the rectangles.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from envs.libero import bddl_facts, scene as scene_lib  # noqa: E402
from envs.libero.scenes import get_scene  # noqa: E402
from envs.libero.suites import build_suite_scene, suite_tasks  # noqa: E402
from envs.libero.tasks.base import load_init_states  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "results", "libero_init_regions.png")
SUITES = (("libero_spatial", "LIBERO-Spatial"), ("libero_object", "LIBERO-Object"), ("libero_goal", "LIBERO-Goal"),
          ("libero_10", "LIBERO-10"))


def _panel(ax, suite: str, title: str) -> None:
    cmap = plt.get_cmap("tab10")
    for task in suite_tasks(suite):
        colour = cmap(task.index % 10)
        centre = scene_lib.ARENAS[get_scene(task.scene).arena].table_center_xy
        facts = bddl_facts.task_facts(task.name)
        for pred in facts["init"]:
            if pred[0] != "on" or not facts["regions"].get(pred[2], {}).get("ranges"):
                continue
            (x0, x1), (y0, y1) = bddl_facts.region_box(task.name, pred[2], centre)
            # plot axes: horizontal = -y (robot's right to the right), vertical = x
            ax.add_patch(Rectangle((-y1, x0), y1 - y0, x1 - x0, fill=False, ec=colour, lw=0.8))
        m, info = build_suite_scene(task.suite, task.scene)
        qpos = load_init_states(task, m)
        adr = dict(zip(info.object_names, info.object_qpos_adr))
        for obj in task.objects:
            a = adr[obj]
            ax.scatter(-qpos[:, a + 1], qpos[:, a], s=2, color=colour, alpha=0.6,
                       label=f"{task.index}" if obj == task.objects[0] else None)
    fixtures = {(f.name, f.x, f.y): f for task in suite_tasks(suite) for f in get_scene(task.scene).fixtures}.values()
    ax.scatter([-f.y for f in fixtures], [f.x for f in fixtures], marker="x", s=25, color="black", lw=1.0)
    ax.set_title(title)
    ax.set_aspect("equal")
    ax.set_xlabel("-y (m, robot's right)")
    ax.set_ylabel("x (m, away from the robot)")
    ax.legend(title="task", fontsize=6, title_fontsize=7, markerscale=3, loc="best", ncol=2)


def main() -> None:
    fig, axes = plt.subplots(1, 4, figsize=(20, 5.5))
    for ax, (suite, title) in zip(axes, SUITES):
        _panel(ax, suite, title)
    fig.suptitle("Stored initial positions (dots, 50 per task) over LIBERO's BDDL init regions (rectangles)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
