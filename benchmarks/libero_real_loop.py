"""Times the real LIBERO's control loop. Runs ONLY inside the LIBERO venv (benchmarks/libero_venv.py),
as a subprocess of benchmarks/libero_side_by_side.py; prints one JSON object on its last line.

`OffScreenRenderEnv` on one task of a suite, from the task's first stored initial state, stepped
`--steps` control steps with a fixed seeded action sequence (7-D OSC_POSE in [-1, 1]: small
random motion, gripper open). With `--cameras` the env renders agentview + the wrist camera at
`--image-size` every step through MuJoCo's OpenGL renderer (OSMesa here); without, no camera
observation is made. Reset and the first `--warmup` steps are not timed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task-index", type=int, default=0)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--cameras", action="store_true")
    args = ap.parse_args()

    import mujoco
    import robosuite
    import libero.libero
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import OffScreenRenderEnv

    suite = benchmark.get_benchmark_dict()[args.suite]()
    task = suite.get_task(args.task_index)
    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    kwargs = {"bddl_file_name": bddl, "camera_heights": args.image_size, "camera_widths": args.image_size}
    if not args.cameras:
        kwargs["use_camera_obs"] = False
    t0 = time.perf_counter()
    env = OffScreenRenderEnv(**kwargs)
    build_s = time.perf_counter() - t0
    env.seed(0)
    env.reset()
    obs = env.set_init_state(suite.get_task_init_states(args.task_index)[0])
    rng = np.random.default_rng(0)
    actions = np.clip(rng.normal(0.0, 0.3, (args.warmup + args.steps, 7)), -1, 1)
    actions[:, 6] = -1.0  # gripper open
    for a in actions[:args.warmup]:
        obs, *_ = env.step(a)
    t0, cpu0 = time.perf_counter(), time.process_time()
    for a in actions[args.warmup:]:
        obs, *_ = env.step(a)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    images = sorted(k for k in obs if k.endswith("_image"))
    shapes = {k: list(np.asarray(obs[k]).shape) for k in images}
    inner = env.env  # the robosuite env (ControlEnv.close deletes it)
    control_freq = getattr(inner, "control_freq", None)
    timestep, ngeom = float(inner.sim.model.opt.timestep), int(inner.sim.model.ngeom)
    env.close()
    print(json.dumps({
        "side": "libero", "cameras": bool(args.cameras), "image_size": args.image_size, "images": shapes,
        "task": f"{args.suite}/{args.task_index}", "language": task.language, "steps": args.steps,
        "wall_s": wall, "cpu_s": cpu, "control_steps_per_s": args.steps / wall,
        "control_steps_per_cpu_s": args.steps / cpu, "cores_busy": cpu / wall, "env_build_s": build_s,
        "control_freq_hz": control_freq, "model_timestep_s": timestep, "ngeom": ngeom,
        "versions": {"mujoco": mujoco.__version__, "robosuite": robosuite.__version__,
                     "libero": getattr(libero.libero, "__version__", None), "python": platform.python_version()},
    }))


if __name__ == "__main__":
    main()
