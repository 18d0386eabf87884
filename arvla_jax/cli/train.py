"""`arvla train`: behaviour cloning of ARVLAT on demonstration files; `arvla dagger`: DAgger rounds."""

from __future__ import annotations

import os

from arvla_jax import sharding
from arvla_jax.cli.common import expert_noise, given, names, policy_overrides, resolve_backend
from arvla_jax.dagger import DaggerConfig
from arvla_jax.experiments.dagger import run_dagger
from arvla_jax.experiments.pipeline import train_on_demos
from arvla_jax.language import DEFAULT_ENCODER, get_encoder
from arvla_jax.policy import ACTION_DIM, ACTION_SPACES
from arvla_jax.presets import get_preset, policy_config
from arvla_jax.runs import load_demos
from envs.libero.suites import suite_tasks


def action_space_fields(name: str | None) -> dict:
    """The ARVLATConfig fields `--action-space` sets (none when it is not given)."""
    return {} if name is None else {"action_space": name, "action_dim": ACTION_SPACES[name][1]}


def cmd_train(args) -> dict:
    """Train on one demo file (one task), or on a directory / comma list of them: one task per
    file, named by its problem info (see `runs.load_demo_files`), one multi-task policy."""
    return train_on_demos(args.run_dir, given(args.demos, os.path.join(args.run_dir, "demos.hdf5")),
                          fallback_task=args.task, preset=get_preset(args.preset), steps=args.steps,
                          batch_size=args.batch_size, encoder=given(args.encoder, DEFAULT_ENCODER),
                          policy_overrides={**policy_overrides(args), **action_space_fields(args.action_space)},
                          mesh=sharding.mesh_from_flag(args.mesh))


def cmd_dagger(args) -> dict:
    """DAgger on one task, or one multi-task policy on every task of --suite."""
    tasks = [args.task] if args.suite is None else [t.name for s in names(args.suite) for t in suite_tasks(s)]
    cfg = DaggerConfig(rounds=args.rounds, worlds=args.worlds, train_steps=args.round_steps,
                       buffer_rounds=args.buffer_rounds, beta0=args.beta0, beta_decay=args.beta_decay,
                       motion_noise=expert_noise(args.expert_noise), horizon=args.horizon, labels=args.labels,
                       mixing=args.mixing, init_steps=args.init_steps, action_bounds=args.action_bounds,
                       takeover=args.takeover, takeover_steps=args.takeover_steps)
    demos = None if args.demos is None else load_demos(args.demos, args.task, action_dim=ACTION_DIM, gather=True)
    preset = get_preset(args.preset)
    policy_cfg = policy_config(preset.policy, given(args.image_size, preset.image_size), **policy_overrides(args))
    summary = run_dagger(args.run_dir, tasks, backend=resolve_backend(args.backend), preset=preset, cfg=cfg,
                         encoder=get_encoder(given(args.encoder, DEFAULT_ENCODER)), batch_size=args.batch_size,
                         policy_cfg=policy_cfg, seed=args.seed, demos=demos, init_from=args.init_from,
                         mesh=sharding.mesh_from_flag(args.mesh))
    print(f"DAgger: {len(summary['rounds'])} round(s) run, policy at step {summary['steps']} -> "
          f"{summary['checkpoint_dir']} (evaluate it with `arvla eval --run-dir {args.run_dir}`)")
    return summary
