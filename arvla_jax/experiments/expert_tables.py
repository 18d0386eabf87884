"""The SO-101 scripted experts' success table (envs/so101/heteromotion_experts.md).

    python -m arvla_jax.experiments.expert_tables [--tasks NAME ...] [--episodes N] [--out PATH]

measures every HeteroMotion expert from its task's first N initial states (MuJoCo C, no
rendering; `envs.so101.experts.make_expert_rollout`) and rewrites the markdown table.
"""

from __future__ import annotations

import argparse
import os

import jax.numpy as jnp
import numpy as np

from envs.so101 import experts as so101_experts
from envs.so101 import tasks as hm
from envs.so101.env import So101Env, So101EnvConfig
from envs.so101.experts import PLANS, make_expert_rollout

TABLE_PATH = os.path.join(os.path.dirname(so101_experts.__file__), "heteromotion_experts.md")  # beside the experts


def measure(task_names=None, n_episodes: int = hm.N_INIT_STATES) -> list[dict]:
    """Each expert's success over its task's first `n_episodes` initial states (MuJoCo C, no
    rendering). Host-side loop over tasks; each task is one jitted, vmapped rollout."""
    rows = []
    for name in task_names or tuple(PLANS):
        env = So101Env(So101EnvConfig(task=name, render=False))
        out = make_expert_rollout(env)(jnp.arange(n_episodes))
        success = np.asarray(out.success)
        first = np.asarray(out.first_success)
        rows.append(dict(task=name, category=env.task.category, instruction=env.task.instruction,
                         prompt=env.task.prompt,
                         successes=int(success.sum()), episodes=n_episodes,
                         final_successes=int(np.asarray(out.final_success).sum()),
                         mean_score=float(np.asarray(out.score).mean()),
                         mean_steps=float(first[success].mean()) if success.any() else float("nan"),
                         max_steps=env.task.max_steps))
    return rows


def write_table(rows: list[dict], path: str) -> None:
    """The rows of `measure` as the markdown table at `path`."""
    lines = [
        "# HeteroMotion scripted experts on the SO-101 (measured)",
        "",
        "`python -m arvla_jax.experiments.expert_tables` regenerates this file: every task's expert from",
        "each of its 50 initial states (envs/so101/tasks/initial_states.py), MuJoCo C physics at 300 Hz, 30 Hz control, no",
        "rendering. An episode succeeds when the task's success predicate holds at some step within",
        "its step budget (the env's `done`); *steps* is the mean number of control steps to that first",
        "success over the successful episodes (30 steps = 1 s). *at end* counts episodes whose goal",
        "still holds at the last step of the budget; *score* is the mean of the env's score (the",
        "paper's partial credit for the three downstream tasks, success otherwise).",
        "",
        "| task | category | instruction | successes / episodes | steps | at end | score | budget |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        said = r["instruction"] + (f" (prompt: \"{r['prompt']}\")" if r.get("prompt") else "")
        lines.append(f"| {r['task']} | {r['category']} | {said} | {r['successes']} / {r['episodes']} "
                     f"| {r['mean_steps']:.1f} | {r['final_successes']} | {r['mean_score']:.3f} | {r['max_steps']} |")
    total = sum(r["successes"] for r in rows), sum(r["episodes"] for r in rows)
    below = [r["task"] for r in rows if r["successes"] < 0.9 * r["episodes"]]
    lines += ["", f"All tasks: {total[0]} / {total[1]} episodes."
              f" Below 90 %: {', '.join(below) if below else 'none'}.", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="measure the SO-101 HeteroMotion experts and write the table")
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: all 18)")
    parser.add_argument("--episodes", type=int, default=hm.N_INIT_STATES)
    parser.add_argument("--out", default=TABLE_PATH)
    args = parser.parse_args(argv)
    rows = measure(args.tasks, args.episodes)
    for r in rows:
        print(f"{r['task']:24s} {r['successes']:3d} / {r['episodes']}  steps {r['mean_steps']:.1f}", flush=True)
    write_table(rows, args.out)


if __name__ == "__main__":
    main()
