"""`arvla collect`, `arvla so101-collect`, `arvla init-states`: making the data the others read."""

from __future__ import annotations

import os

from arvla_jax import sharding
from arvla_jax.cli.common import expert_noise, given, resolve_backend
from arvla_jax.experiments import pipeline
from arvla_jax.experiments import so101_collect
from arvla_jax.experiments.suite_collect import SUITE_BATCH_WORLDS
from arvla_jax.presets import SUITE_EXPERT_NOISE, get_preset
from envs.libero.suites import suite_tasks
from envs.libero.tasks import get_task
from envs.libero.tasks.init_states import generate_and_save


def cmd_collect(args) -> dict:
    """Expert demos of one task into one HDF5 (`--task`, the default libero_spatial/0), or of every
    task of whole suites into a directory, one HDF5 per task plus manifest.json (`--suite`; a rerun
    skips the tasks already collected). Naming both is refused by `checks.collect`."""
    preset = get_preset(args.preset)
    n_demos = given(args.n_demos, preset.n_demos)
    image_size = given(args.image_size, preset.image_size)
    mesh = sharding.mesh_from_flag(args.mesh)
    if args.suite:
        return pipeline.collect_suite_demos(
            args.suite, given(args.out, os.path.join(args.run_dir, "demos")), backend=resolve_backend(args.backend),
            image_size=image_size, n_demos=n_demos, batch_worlds=given(args.batch_worlds, SUITE_BATCH_WORLDS),
            noise_std=expert_noise(args.expert_noise, SUITE_EXPERT_NOISE), seed=args.seed, mesh=mesh)
    return pipeline.collect_task_demos(
        given(args.task, "libero_spatial/0"), given(args.out, os.path.join(args.run_dir, "demos.hdf5")),
        backend=resolve_backend(args.backend), image_size=image_size, n_demos=n_demos,
        batch_worlds=given(args.batch_worlds, preset.collect_batch), noise_std=expert_noise(args.expert_noise),
        seed=args.seed, mesh=mesh)


def cmd_so101_collect(args) -> list:
    """SO-101 HeteroMotion expert demos, one LIBERO-layout file per task (DIR/<task>.hdf5), resumable."""
    tasks = so101_collect.resolve_tasks(args.tasks)
    return so101_collect.collect_tasks(tasks, args.out, args.n_demos, render=not args.no_render, width=args.width,
                                       height=args.height, batch_size=args.batch, noise_std_rad=args.noise,
                                       seed=args.seed)


def cmd_init_states(args) -> None:
    """Regenerate and store the fixed initial states of `--task`, or of every task of `--suite`."""
    tasks = suite_tasks(args.suite) if args.suite else (get_task(args.task),)
    for task in tasks:
        print(f"wrote {generate_and_save(task)}", flush=True)

