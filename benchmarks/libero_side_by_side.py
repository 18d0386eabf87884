"""The real LIBERO's control loop beside this project's, on the same machine in one run.

  python benchmarks/libero_side_by_side.py --steps 50 --worlds 1,16 --out benchmarks/results/x.json

(a) LIBERO: `OffScreenRenderEnv` on a LIBERO-Spatial task (robosuite 1.4, MuJoCo 3.2.7, OSMesa),
    agentview + wrist at `--image-size`, then without camera observations, each stepped `--steps`
    control steps in a subprocess of its own venv (benchmarks/libero_venv.py builds or reuses it;
    the package never imports LIBERO).
(b) This project: the closed loop on the same task (tiny ARVLAT freshly initialised, both
    cameras rendered at `--image-size`, MuJoCo C physics), one `envs.rollout.rollout` of `--steps`
    control steps vmapped over each `--worlds` count, from the task's stored initial states after
    reset (reset and LIBERO's settle steps are not timed on either side). Compile is timed on its
    own, one burn-in call follows, then the best of `--repeats` calls. The same loop without
    rendering is measured too, beside LIBERO's camera-free loop.

Per-core figures: each side's CPU time over its timed region (process user + system time, every
thread) gives control steps per CPU-second; the ratio of those is the per-core ratio. The wall
ratio on the whole machine is reported as well. Load averages before and after say how busy the
machine was.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import libero_venv  # noqa: E402  (benchmarks/ is not a package)
import ours_loop  # noqa: E402


class ArgError(ValueError):
    """A bad command-line value: raised before anything slow starts."""


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="libero_spatial/0", help="a LIBERO-Spatial task, libero_spatial/<0-9>")
    ap.add_argument("--steps", type=int, default=50, help="control steps timed on every side")
    ap.add_argument("--worlds", default="1,16", help="comma-separated world counts of this project's loop")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3, help="timed calls of this project's loop (best kept)")
    ap.add_argument("--venv", default="/tmp/libero_venv", help="LIBERO's venv, created when missing")
    ap.add_argument("--no-libero", action="store_true", help="measure this project's side only")
    ap.add_argument("--out", required=True, help="JSON file to write")
    args = ap.parse_args(argv)
    check_args(args)
    return args


def check_args(args) -> None:
    suite, _, index = args.task.partition("/")
    if suite != "libero_spatial" or not index.isdigit() or not 0 <= int(index) <= 9:
        raise ArgError(f"--task must be libero_spatial/0 .. libero_spatial/9, got {args.task!r}")
    if args.steps < 1:
        raise ArgError(f"--steps must be >= 1, got {args.steps}")
    if args.repeats < 1:
        raise ArgError(f"--repeats must be >= 1, got {args.repeats}")
    if args.image_size < 8:
        raise ArgError(f"--image-size must be >= 8, got {args.image_size}")
    try:
        worlds = tuple(int(w) for w in args.worlds.split(","))
    except ValueError:
        raise ArgError(f"--worlds must be comma-separated integers, got {args.worlds!r}") from None
    if not worlds or min(worlds) < 1:
        raise ArgError(f"--worlds must be positive, got {args.worlds!r}")
    args.worlds = worlds
    out = pathlib.Path(args.out)
    if out.exists() and out.is_dir():
        raise ArgError(f"--out {out} is a directory; name a JSON file")


def run_libero(args, cameras: bool) -> dict:
    """One LIBERO measurement in the venv's Python; the child's last stdout line is its JSON."""
    setup = libero_venv.ensure_venv(pathlib.Path(args.venv), pathlib.Path(args.venv + ".log"))
    suite, _, index = args.task.partition("/")
    cmd = [setup["python"], str(HERE / "libero_real_loop.py"), "--suite", suite, "--task-index", index,
           "--steps", str(args.steps), "--image-size", str(args.image_size)] + (["--cameras"] if cameras else [])
    print(f"LIBERO, cameras {'on' if cameras else 'off'}: {args.steps} control steps", flush=True)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=libero_venv.child_env(setup["config_dir"]),
                          cwd="/tmp")
    if proc.returncode != 0:
        raise RuntimeError(f"the LIBERO subprocess failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row["venv_reused"] = setup["reused"]
    row["assets_files"] = setup["assets_files"]
    print(f"  {row['control_steps_per_s']:.2f} control steps/s, "
          f"{row['control_steps_per_cpu_s']:.2f} per CPU-second", flush=True)
    return row


def per_core_ratios(libero_rows: list[dict], ours_rows: list[dict]) -> list[dict]:
    """Each of our rows against LIBERO's row with the same camera setting: wall and per-core ratios."""
    by_cams = {row["cameras"]: row for row in libero_rows}
    ratios = []
    for row in ours_rows:
        ref = by_cams.get(row["cameras"])
        if ref is None:
            continue
        ratios.append({
            "cameras": row["cameras"], "n_worlds": row["n_worlds"],
            "wall_ratio": row["env_steps_per_s"] / ref["control_steps_per_s"],
            "per_core_ratio": row["env_steps_per_cpu_s"] / ref["control_steps_per_cpu_s"],
        })
    return ratios


def assemble(args, machine: dict, load_before, load_after, libero_rows: list[dict], ours: dict) -> dict:
    """The JSON written to --out."""
    return {
        "bench": "libero_side_by_side", "task": args.task, "steps": args.steps, "image_size": args.image_size,
        "machine": machine, "load_average_before": list(load_before), "load_average_after": list(load_after),
        "libero": libero_rows, "ours": ours["rows"], "ours_versions": ours["versions"],
        "ratios": per_core_ratios(libero_rows, ours["rows"]),
        "notes": "steps/s are control steps (20 Hz) per second of wall time; per CPU-second divides by the "
                 "process's user + system time over the timed region (all threads), so it is the rate per "
                 "busy core. Our rows are world-steps summed over the worlds.",
    }


def main(argv=None) -> dict:
    args = parse_args(argv)
    machine, load_before = ours_loop.machine_info(), os.getloadavg()
    print(f"machine: {machine['cpu']}, {machine['cores']} cores, load average {load_before}", flush=True)
    libero_rows = [] if args.no_libero else [run_libero(args, cameras=True), run_libero(args, cameras=False)]
    ours = ours_loop.measure(args.task, args.steps, args.worlds, args.image_size, args.repeats)
    result = assemble(args, machine, load_before, os.getloadavg(), libero_rows, ours)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    for r in result["ratios"]:
        print(f"cameras {r['cameras']}, {r['n_worlds']} worlds: {r['wall_ratio']:.1f}x wall, "
              f"{r['per_core_ratio']:.1f}x per core")
    print(f"wrote {out} (load average after {result['load_average_after']})")
    return result


if __name__ == "__main__":
    try:
        main()
    except ArgError as err:
        sys.exit(f"error: {err}")
