"""`arvla retrieval-eval`: a trained policy vs the same policy wrapped with Retrieval-VLA."""

from __future__ import annotations

from arvla_jax.cli.common import floats, given, ints, names, resolve_backend
from arvla_jax.experiments.retrieval_eval import retrieval_eval
from arvla_jax.keypoints import KeypointConfig
from arvla_jax.presets import get_preset
from arvla_jax.runs import load_run, run_encoder


def cmd_retrieval_eval(args) -> dict:
    """Base vs Retrieval-base on `--task` or `--suite`, every lambda of `--lambdas` and seed of
    `--seeds`, under `--perturb`; the memory is built from `--demos` on first use."""
    preset = get_preset(args.preset)
    run = load_run(args.run_dir)
    encoder = run_encoder(run, args.encoder)
    cfg = KeypointConfig(image_size=args.keypoint_size, radius_m=args.keypoint_radius,
                         with_gripper=not args.no_gripper_keypoints)
    return retrieval_eval(run, encoder, task=None if args.suite else given(args.task, "libero_spatial/0"), suites=names(args.suite or ""),
                          demos=args.demos, memory=args.memory, out_dir=args.out or args.run_dir,
                          lambdas=floats(args.lambdas), seeds=ints(args.seeds),
                          n_episodes=given(args.episodes, preset.eval_episodes), backend=resolve_backend(args.backend),
                          conditions=names(args.perturb), n_per_task=args.n_per_task, progress=args.progress_pointer,
                          keypoint_cfg=cfg, batch_worlds=args.batch_worlds)
