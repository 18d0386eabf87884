"""The stages of the LIBERO pipeline with every setting explicit: collect, train, reuse demos,
and the training configs of a preset.

Each stage prints the one line `arvla` shows for it and returns its summary; `arvla collect`,
`arvla train`, `arvla demo`, `arvla ablation` and `arvla adapt` are these calls with values
resolved from their flags and preset. Backends here are resolved names ("c" or "mjx").
"""

from __future__ import annotations

import dataclasses
import os
from typing import Sequence

from arvla_jax.dagger import DaggerConfig
from arvla_jax.data import DemoFile, read_demos
from arvla_jax.experiments.collect import collect_demos
from arvla_jax.experiments.suite_collect import collect_suite
from arvla_jax.experiments.dagger import run_dagger
from arvla_jax.language import get_encoder
from arvla_jax.policy import ACTION_DIM
from arvla_jax.presets import Preset, policy_config
from arvla_jax.regularizers import SpinVLAConfig
from arvla_jax.runs import load_demos
from arvla_jax.spin_train import SpinTrainConfig
from arvla_jax.train import TrainConfig, train
from envs.libero.env import EnvConfig, LiberoEnv


def train_config(preset: Preset, *, steps: int | None = None, batch_size: int | None = None) -> TrainConfig:
    """The preset's TrainConfig with its step count; `steps` (which also caps the checkpoint
    interval, so a short run still saves) and `batch_size` override when given."""
    cfg = TrainConfig.tiny() if preset.train == "tiny" else TrainConfig()
    cfg = dataclasses.replace(cfg, steps=preset.train_steps)
    if steps is not None:
        cfg = dataclasses.replace(cfg, steps=steps, ckpt_every=min(cfg.ckpt_every, steps))
    if batch_size is not None:
        cfg = dataclasses.replace(cfg, batch_size=batch_size)
    return cfg


def dagger_config(preset: Preset, *, init_steps: int, motion_noise: float) -> DaggerConfig:
    """The preset's DAgger rounds after `init_steps` of BC on the demos: the policy drives (beta 0)
    and the expert takes over where it strays (the gate), every round stays in the dataset beside
    the demos."""
    return DaggerConfig(rounds=preset.dagger_rounds, worlds=preset.dagger_worlds, train_steps=preset.dagger_round_steps,
                        buffer_rounds=preset.dagger_rounds, beta0=0.0, motion_noise=motion_noise,
                        horizon=preset.dagger_horizon, init_steps=init_steps, takeover=preset.dagger_takeover,
                        takeover_steps=preset.dagger_takeover_steps)


def spin_config(preset: Preset) -> SpinTrainConfig:
    """SpinVLA training settings; the tiny preset uses the tiny regularizer sizes."""
    cfg = SpinTrainConfig()
    return dataclasses.replace(cfg, reg=SpinVLAConfig.tiny()) if preset.policy == "tiny" else cfg


def libero_env(task: str, backend: str, image_size: int, *, render: bool = True) -> LiberoEnv:
    return LiberoEnv(EnvConfig(task=task, backend=backend, image_size=image_size, render=render))


def collect_task_demos(task: str, out: str, *, backend: str, image_size: int, n_demos: int, batch_worlds: int,
                       noise_std: float, seed: int = 0, mesh=None) -> dict:
    """`n_demos` successful expert demos of one task into the HDF5 file `out` (`mesh`: each batch's
    worlds split over its devices)."""
    env = libero_env(task, backend, image_size)
    summary = collect_demos(env, out, n_demos, batch_size=batch_worlds, noise_std=noise_std, seed=seed, mesh=mesh)
    print(f"collected {summary['n_demos']} demos (expert success {100 * summary['expert_success_rate']:.1f}% "
          f"over {summary['expert_attempts']} episodes) -> {out}")
    return summary


def collect_suite_demos(suites: str | Sequence[str], out: str, *, backend: str, image_size: int, n_demos: int,
                        batch_worlds: int, noise_std: float, seed: int = 0, mesh=None) -> dict:
    """Every task of `suites` into the directory `out`, one HDF5 per task (resumable; `mesh`: each
    batch's worlds split over its devices)."""
    summary = collect_suite(suites, out, n_demos, backend=backend, image_size=image_size,
                            batch_worlds=batch_worlds, noise_std=noise_std, seed=seed, mesh=mesh)
    if summary["collected"]:
        print(f"collected {summary['demos_collected']} demos of {len(summary['collected'])} task(s) "
              f"({len(summary['skipped'])} already complete, skipped) in {summary['wall_s']:.1f} s "
              f"(compile {summary['compile_s']:.1f} s) on {summary['device']} ({summary['backend']}); "
              f"expert success {100 * summary['expert_success_rate']:.1f}% over {summary['expert_attempts']} "
              f"episodes -> {out} ({summary['manifest']})")
    else:
        print(f"nothing to collect: all {len(summary['skipped'])} task(s) already complete in {out}")
    return summary


def demos_or_collect(path: str, *, task: str, backend: str, image_size: int, n_demos: int, batch_worlds: int,
                     noise_std: float, perturbation: str = "none", perturbation_seed: int = 0) -> DemoFile:
    """The demonstrations at `path`, collected first (under `perturbation`) if the file is not there yet."""
    if not os.path.exists(path):
        env = libero_env(task, backend, image_size)
        summary = collect_demos(env, path, n_demos, batch_size=batch_worlds, noise_std=noise_std,
                                perturbation=perturbation, perturbation_seed=perturbation_seed)
        print(f"collected {summary['n_demos']} demos under {perturbation!r} -> {path}")
    return read_demos(path)


def throughput(samples_per_s: float | None) -> str:
    """"N samples/s", or what happened when no step ran (a finished run reports None or 0)."""
    return f"{samples_per_s:.0f} samples/s" if samples_per_s else "no new steps (the run was already finished)"


def dagger_on_demos(run_dir: str, demos: str, *, task: str, backend: str, preset: Preset, steps: int | None,
                    batch_size: int | None, encoder: str, motion_noise: float,
                    policy_overrides: dict | None = None) -> dict:
    """The "dagger" recipe on one task: `steps` (default the preset's) of BC on the demo file
    `demos`, then the preset's DAgger rounds (`dagger_config`) in the same run; `arvla eval` opens it.
    Under jax.distributed each process reads its share of the demos and the shares are gathered:
    DAgger's buffer is replicated on every device (`runs.load_demos(gather=True)`)."""
    demo_set = load_demos(demos, task, action_dim=ACTION_DIM, gather=True)
    image_size = demo_set.episodes[0].agentview_rgb.shape[1]
    cfg = dagger_config(preset, init_steps=preset.train_steps if steps is None else steps, motion_noise=motion_noise)
    summary = run_dagger(run_dir, list(demo_set.task_names), backend=backend, preset=preset, cfg=cfg,
                         encoder=get_encoder(encoder), batch_size=batch_size, demos=demo_set,
                         policy_cfg=policy_config(preset.policy, image_size, **(policy_overrides or {})))
    print(f"BC {cfg.init_steps} steps + DAgger {cfg.rounds} rounds x {cfg.worlds} worlds x {cfg.train_steps} steps: "
          f"policy at step {summary['steps']} -> {summary['checkpoint_dir']}")
    return summary


def train_on_demos(run_dir: str, demos: str, *, fallback_task: str, preset: Preset, steps: int | None,
                   batch_size: int | None, encoder: str, policy_overrides: dict | None = None, mesh=None) -> dict:
    """Train the preset's policy on the demo files `demos` names (`runs.load_demos`); the image
    size is the demos'. `steps` and `batch_size` override the preset's when given, and
    `policy_overrides` fields of its ARVLATConfig (e.g. action chunks); `mesh` splits the batch
    over devices (`train.train`); under jax.distributed each process loads and trains on its own
    share of the demos (`multihost_data`)."""
    demo_set = load_demos(demos, fallback_task, action_dim=ACTION_DIM, local=True)  # this process's share
    image_size = demo_set.episodes[0].agentview_rgb.shape[1]
    summary = train(run_dir, demo_set.episodes, policy_cfg=policy_config(preset.policy, image_size,
                                                                         **(policy_overrides or {})),
                    train_cfg=train_config(preset, steps=steps, batch_size=batch_size),
                    instructions=demo_set.instructions, task_ids=demo_set.task_ids,
                    task_names=demo_set.task_names, encoder=get_encoder(encoder), mesh=mesh)
    summary["tasks"] = list(demo_set.task_names)
    if summary["steps_run"]:
        print(f"trained {summary['steps_run']} steps (step {summary['start_step']} -> {summary['steps']}): final "
              f"loss {summary['final']['loss']:.4f}, {throughput(summary['samples_per_s'])} -> "
              f"{summary['checkpoint_dir']}")
    else:
        print(f"trained 0 steps: {throughput(None)} at step {summary['steps']} -> {summary['checkpoint_dir']}")
    return summary
