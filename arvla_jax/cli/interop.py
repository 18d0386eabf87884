"""`arvla export-lerobot`, `arvla import-lerobot`, `arvla plot`: the project's data and logs in other tools' formats."""

from __future__ import annotations

import json

from arvla_jax import lerobot
from arvla_jax.experiments import run_plots


def cmd_export_lerobot(args) -> dict:
    """The HDF5 demos of `--demos` as a LeRobotDataset v3.0 in `--out`."""
    summary = lerobot.export_lerobot(args.demos, args.out, repo_id=args.repo_id, overwrite=args.overwrite)
    print(f"wrote {summary['episodes']} episodes ({summary['frames']} frames at {summary['fps']} fps, "
          f"{summary['robot_type']}) to {summary['out_dir']}; open it with "
          f"LeRobotDataset({summary['repo_id']!r}, root={summary['out_dir']!r})", flush=True)
    return summary


def cmd_import_lerobot(args) -> dict:
    """The episodes of the LeRobotDataset at `--root` as one HDF5 shard at `--out`."""
    summary = lerobot.import_lerobot(args.root, args.out, task_index=args.task_index)
    print(json.dumps(summary), flush=True)
    return summary


def cmd_plot(args) -> dict:
    """Training curves and success against step of `--run-dir`, as a PNG."""
    summary = run_plots.plot_run(args.run_dir, args.out)
    print(f"wrote {summary['png']} ({', '.join(summary['series'])})", flush=True)
    return summary
