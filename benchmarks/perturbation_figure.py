"""A picture of every perturbation: the agentview camera of a few LIBERO tasks at reset, in
distribution and under light, colour, camera-pose and distractor shifts (seed 0, episode 0).

    .venv/bin/python benchmarks/perturbation_figure.py --out benchmarks/results/perturbations.png
"""

from __future__ import annotations

import argparse

import cv2
import jax
import numpy as np

from envs import perturb
from envs.libero.env import EnvConfig, LiberoEnv

TASKS = ("libero_spatial/0", "libero_object/3", "libero_goal/5", "libero_10/3")
CONDITIONS = ("none", "light", "color", "camera", "distractor")


def frame(env, condition: str, episode: int, seed: int) -> np.ndarray:
    looks = perturb.render_params_for(env, condition, episode + 1, seed)
    look = jax.tree.map(lambda x: x[episode], looks)
    qpos = perturb.init_qpos_for(env, condition, [0], [episode], seed)[0]
    state = env.reset_to(episode, look, task_index=0, qpos=qpos)
    return np.asarray(state.obs["agentview_rgb"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/results/perturbations.png")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episode", type=int, default=0)
    args = ap.parse_args()
    rows = []
    for task in TASKS:
        env = LiberoEnv(EnvConfig(task=task, backend="c", image_size=args.image_size))
        tiles = []
        for c in CONDITIONS:
            img = frame(env, c, args.episode, args.seed)
            img = np.array(img, np.uint8)   # writable, for the label
            cv2.putText(img, c, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
        rows.append(np.concatenate(tiles, 1))
        print(task, "done", flush=True)
    grid = np.concatenate(rows, 0)
    cv2.imwrite(args.out, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    print(f"{len(TASKS)} tasks x {len(CONDITIONS)} conditions -> {args.out}")


if __name__ == "__main__":
    main()
