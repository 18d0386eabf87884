"""The paper studies: `arvla ablation` and `arvla adapt` (SpinVLA), `arvla joint-variance` and
`arvla pretrain-scale` (HeteroMotion)."""

from __future__ import annotations

import dataclasses
import os

from arvla_jax import sharding
from arvla_jax.cli.common import expert_noise, floats, given, ints, names, resolve_backend
from arvla_jax.experiments import ablation, arvlat_report, pretrain_scale, reports
from arvla_jax.experiments.pipeline import demos_or_collect, libero_env, spin_config, train_config
from arvla_jax.train import TrainConfig
from arvla_jax.language import DEFAULT_ENCODER, get_encoder
from arvla_jax.presets import Preset, get_preset, lora_config, policy_config
from arvla_jax.runs import load_run, run_encoder
from envs.errors import ArvlaError, lookup
from envs.perturb import get_perturbation

PRETRAIN_SCALE_PRESETS = {"default": pretrain_scale.PretrainScaleConfig, "tiny": pretrain_scale.PretrainScaleConfig.tiny}
ADAPT_DEMO_SEED = 1000  # perturbation seed of the target demos, apart from the evaluation's draws


def _task_demos(args, preset: Preset, path: str, n_demos: int, perturbation: str = "none", seed: int = 0):
    """`--task`'s demos at `path`, collected (few worlds per sweep for few demos) if missing."""
    return demos_or_collect(path, task=args.task, backend=resolve_backend(args.backend),
                            image_size=given(args.image_size, preset.image_size), n_demos=n_demos,
                            batch_worlds=min(preset.collect_batch, max(n_demos, 10)),
                            noise_std=expert_noise(args.expert_noise), perturbation=perturbation,
                            perturbation_seed=seed)


def _chunk_fields(args) -> dict:
    """The ARVLATConfig fields `flags.chunks` sets (the ones given)."""
    fields = {"action_horizon": args.action_horizon, "chunk_exec": args.chunk_exec, "chunk_steps": args.chunk_steps}
    return {k: v for k, v in fields.items() if v is not None}


def cmd_ablation(args) -> dict:
    """SpinVLA's Table 2: each regularizer switched off in turn, 3 seeds, in distribution and shifted."""
    if args.report:
        table = ablation.report(args.run_dir, args.task)
        print(table)
        return {"table": table}
    preset = get_preset(args.preset)
    conditions = names(args.conditions)
    for condition in conditions:
        get_perturbation(condition)
    demos = _task_demos(args, preset, os.path.join(args.run_dir, "demos.hdf5"), given(args.n_demos, preset.n_demos))
    image_size = demos.episodes[0].agentview_rgb.shape[1]
    env = libero_env(args.task, resolve_backend(args.backend), image_size)
    out = ablation.run_ablation(
        args.run_dir, env, demos.episodes, policy_cfg=policy_config(preset.policy, image_size, **_chunk_fields(args)),
        train_cfg=train_config(preset, steps=args.steps, batch_size=args.batch_size), spin=spin_config(preset),
        seeds=ints(args.seeds), conditions=conditions, n_episodes=given(args.episodes, preset.eval_episodes),
        encoder=get_encoder(given(args.encoder, DEFAULT_ENCODER)), rows=names(args.rows) if args.rows else None,
        mesh=sharding.mesh_from_flag(args.mesh))
    print()
    print(out["table"])
    print(f"\nresults: {os.path.join(args.run_dir, 'ablation.json')} (device: {out['device']})")
    return out


def cmd_adapt(args) -> dict:
    """Plain vs spectral LoRA: adapt a trained policy to a perturbed look from a few demos."""
    preset = get_preset(args.preset)
    if get_perturbation(args.condition).kind != "render":
        raise ArvlaError(f"adaptation needs a visual perturbation, not {args.condition!r}")
    base_run = given(args.base_run, os.path.join(args.run_dir, "no_reg", "seed0"))
    base_demos = _task_demos(args, preset, os.path.join(args.run_dir, "demos.hdf5"), preset.n_demos)
    out_dir = os.path.join(args.run_dir, f"adapt_{args.condition}")
    target = _task_demos(args, preset, os.path.join(out_dir, "demos.hdf5"), args.n_target_demos, args.condition,
                         seed=ADAPT_DEMO_SEED)
    run = load_run(base_run)
    adapt_cfg = ablation.AdaptConfig()
    if args.adapt_steps is not None:
        adapt_cfg = dataclasses.replace(adapt_cfg, steps=args.adapt_steps)
    env = libero_env(args.task, resolve_backend(args.backend), run.policy_cfg.image_size)
    out = ablation.run_adaptation(
        out_dir, env, base_run, base_demos.episodes, target.episodes, policy_cfg=run.policy_cfg, adapt_cfg=adapt_cfg,
        lora_cfg=lora_config(preset), encoder=run_encoder(run, args.encoder), condition=args.condition,
        seeds=ints(args.seeds), n_episodes=given(args.episodes, preset.eval_episodes))
    print()
    print(out["table"])
    print(f"\nresults: {os.path.join(out_dir, 'adaptation.json')} (device: {out['device']})")
    return out


def cmd_joint_variance(args) -> dict:
    """Per-joint variance over normalised episode time for named sets of demonstration files."""
    sets = {}
    for item in args.set:
        if "=" not in item:
            raise ArvlaError(f"--set takes NAME=GLOB[,GLOB...], got {item!r}")
        label, patterns = item.split("=", 1)
        sets[label] = patterns.split(",")
    return reports.joint_variance_report(sets, args.bins, args.out)


def cmd_pretrain_scale(args) -> dict:
    """Pretrain on fractions of the HeteroMotion demos, fine-tune per downstream task, Table 1 with 95 % CIs."""
    base = lookup(PRETRAIN_SCALE_PRESETS, args.preset, "preset")()
    over = {"fractions": floats(args.fractions) if args.fractions else None,
            "pretrain_steps": args.pretrain_steps, "finetune_steps": args.finetune_steps,
            "n_finetune_demos": args.finetune_demos, "eval_episodes": args.episodes, "batch_size": args.batch_size, "seed": args.seed,
            "backend": args.backend,
            "downstream_tasks": tuple(args.downstream.split(",")) if args.downstream else None}
    cfg = dataclasses.replace(base, **{k: v for k, v in over.items() if v is not None})
    out = pretrain_scale.run(args.demos, args.out, cfg, mesh=sharding.mesh_from_flag(args.mesh))
    print(out["markdown"])
    return out


def cmd_arvlat_report(args) -> dict:
    """The ARVLAT paper's configurations on one DROID-style dataset: Tables 3-7, t-tests, timing."""
    base = TrainConfig.tiny() if args.preset == "tiny" else TrainConfig()
    train = dataclasses.replace(base, steps=given(args.steps, base.steps), batch_size=given(args.batch_size,
                                                                                           base.batch_size))
    cfg = arvlat_report.ReportConfig(policy=get_preset(args.preset).policy, train=train, seeds=ints(args.seeds),
                                     variants=names(args.configs), max_eval_windows=args.eval_windows,
                                     timing_batches=ints(args.timing_batches))
    report = arvlat_report.run(args.run_dir, cfg, get_encoder(given(args.encoder, DEFAULT_ENCODER)), demos=args.demos)
    print(arvlat_report.markdown(report))
    print(f"results: {os.path.join(args.run_dir, 'report.md')} and report.json (device: {report['device']})")
    return report
