"""The checks of `arvla export-lerobot`, `import-lerobot` and `plot`, made before their libraries are imported."""

from __future__ import annotations

import os

from envs.errors import ArvlaError


def _given(args, *names: str) -> None:
    missing = [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is None]
    if missing:
        raise ArvlaError(f"give {' and '.join(missing)}")


def export_lerobot(args) -> None:
    _given(args, "demos", "out")
    for part in (p.strip() for p in args.demos.split(",") if p.strip()):
        if not os.path.exists(part):
            raise ArvlaError(f"--demos {part!r} does not exist (give an HDF5 file, a directory of them or a comma list)")
    if os.path.isfile(args.out):
        raise ArvlaError(f"--out {args.out!r} is a file; give a directory for the LeRobotDataset")


def import_lerobot(args) -> None:
    _given(args, "root", "out")
    if not os.path.isfile(os.path.join(args.root, "meta", "info.json")):
        raise ArvlaError(f"--root {args.root!r} is not a LeRobotDataset (no meta/info.json)")


def plot(args) -> None:
    _given(args, "run_dir")
    if not os.path.isdir(args.run_dir):
        raise ArvlaError(f"--run-dir {args.run_dir!r} is not a directory")
