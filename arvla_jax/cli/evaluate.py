"""`arvla expert` and `arvla eval`: success rates of the scripted experts and of a trained policy,
on one task (`--task`) or on every task of whole suites (`--suite`)."""

from __future__ import annotations

from arvla_jax import sharding
from arvla_jax.cli.common import given, names, resolve_backend
from arvla_jax.experiments import reports
from arvla_jax.experiments.policy_server import policy_server_report
from arvla_jax.openpi_protocol import RENDER_SIZE, REPLAN_STEPS, RESIZE_SIZE
from arvla_jax.presets import get_preset
from arvla_jax.runs import load_run, run_encoder
from envs.perturb import get_perturbation

SUITE_IMAGE_SIZE = 128  # expert --suite --render: camera size when --image-size is not given
SUITE_VIDEO_EPISODES = 1  # eval --suite: MP4 episodes per task when --video is not given


def cmd_expert(args) -> dict:
    """Expert success over the task's fixed initial states (no rendering needed); with `--suite`,
    over every task of the suite, one compiled program per scene."""
    preset = get_preset(args.preset)
    n_episodes = given(args.episodes, preset.eval_episodes)
    backend = resolve_backend(args.backend)
    mesh = sharding.mesh_from_flag(args.mesh)
    if not args.suite:
        return reports.expert_task(args.task, backend, n_episodes, mesh=mesh)
    return reports.suite_report(args.run_dir, names(args.suite), n_episodes=n_episodes, backend=backend,
                                conditions=names(args.perturb), perturb_seed=args.perturb_seed,
                                batch_worlds=args.batch_worlds, image_size=given(args.image_size, SUITE_IMAGE_SIZE),
                                render=args.render, mesh=mesh)


def cmd_eval(args) -> list[dict]:
    """The trained policy in RUN_DIR on `--task` (a row and a JSON per perturbation, an MP4 of
    `--video` episodes) or on every task of `--suite`; with `--policy-server HOST:PORT`, the
    policy served there instead (outputs in RUN_DIR)."""
    preset = get_preset(args.preset)
    conditions = names(args.perturb)
    for condition in conditions:
        get_perturbation(condition)
    n_episodes = given(args.episodes, preset.eval_episodes)
    backend = resolve_backend(args.backend)
    if args.policy_server:
        return policy_server_report(
            args.policy_server, args.run_dir, task=args.task, suites=names(args.suite or ""), backend=backend,
            n_episodes=n_episodes, conditions=conditions, perturb_seed=args.perturb_seed,
            batch_worlds=args.batch_worlds, image_size=given(args.image_size, RENDER_SIZE),
            resize_size=given(args.resize_size, RESIZE_SIZE), replan_steps=given(args.replan_steps, REPLAN_STEPS),
            video_episodes=given(args.video, SUITE_VIDEO_EPISODES if args.suite else preset.video_episodes))
    run = load_run(args.run_dir)
    encoder = run_encoder(run, args.encoder)
    if args.suite:
        return [reports.suite_report(args.run_dir, names(args.suite), n_episodes=n_episodes, backend=backend,
                                     policy=(run.params, run.stats, run.policy_cfg, encoder),
                                     conditions=conditions, perturb_seed=args.perturb_seed,
                                     batch_worlds=args.batch_worlds, mesh=sharding.mesh_from_flag(args.mesh),
                                     video_episodes=given(args.video, SUITE_VIDEO_EPISODES))]
    return reports.eval_task(run, args.run_dir, args.task, backend=backend, encoder=encoder, n_episodes=n_episodes,
                             conditions=conditions, perturb_seed=args.perturb_seed,
                             video_episodes=given(args.video, preset.video_episodes),
                             mesh=sharding.mesh_from_flag(args.mesh))
