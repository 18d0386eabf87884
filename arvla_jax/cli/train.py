"""`arvla train`: behaviour cloning of ARVLAT on demonstration files."""

from __future__ import annotations

import os

from arvla_jax.cli.common import given
from arvla_jax.experiments.pipeline import train_on_demos
from arvla_jax.presets import get_preset


def cmd_train(args) -> dict:
    """Train on one demo file (one task), or on a directory / comma list of them: one task per
    file, named by its problem info (see `runs.load_demo_files`), one multi-task policy."""
    return train_on_demos(args.run_dir, given(args.demos, os.path.join(args.run_dir, "demos.hdf5")),
                          fallback_task=args.task, preset=get_preset(args.preset), steps=args.steps,
                          batch_size=args.batch_size, encoder=args.encoder)
