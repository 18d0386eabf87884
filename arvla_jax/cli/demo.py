"""`arvla demo`: the whole pipeline on one task at the small default, with every value explicit:
expert success, demonstrations, training, closed-loop evaluation, a summary table."""

from __future__ import annotations

import os
import time

from arvla_jax.cli.common import expert_noise, given, policy_overrides, resolve_backend
from arvla_jax.evaluate import format_table
from arvla_jax.experiments import pipeline, reports
from arvla_jax.language import DEFAULT_ENCODER
from arvla_jax.presets import RECIPES, get_preset
from arvla_jax.runs import load_run, run_encoder
from envs.fileio import write_json


def _print_summary(summary: dict, summary_path: str) -> None:
    expert_row, eval_row = summary["expert"], summary["eval"]
    print(f"\nrecipe:          {summary['recipe']} ({RECIPES[summary['recipe']]}), chunks {summary['chunks']}")
    print(f"expert success:  {100 * expert_row['success_rate']:.1f}% over {expert_row['episodes']} initial states")
    print(f"policy success:  {100 * eval_row['success_rate']:.1f}% over {eval_row['episodes']} episodes")
    print(f"dataset:         {summary['collect']['path']}")
    print(f"checkpoint:      {summary['train']['checkpoint_dir']}")
    print(f"video:           {eval_row.get('video')}")
    print(f"results JSON:    {eval_row['json']} and {summary_path}")
    print(f"total time:      {summary['total_wall_s']:.0f} s")


def _stage(number: int, text: str) -> float:
    """Prints the stage's line before it starts (some stages compile for a minute first); returns its start."""
    print(f"\n[{number}/4] {text}", flush=True)
    return time.perf_counter()


def _stage_done(t_start: float) -> None:
    print(f"      done in {time.perf_counter() - t_start:.0f} s", flush=True)


def _chunks(args, preset) -> dict:
    """The demo's action chunks: the preset's, each flag given overriding its field."""
    chunks = {"action_horizon": preset.demo_action_horizon, "chunk_exec": preset.demo_chunk_exec}
    return {**chunks, **policy_overrides(args)}


def _train_stage(args, preset, recipe: str, demos: str, backend: str, steps: int) -> dict:
    encoder = given(args.encoder, DEFAULT_ENCODER)
    if recipe == "dagger":
        t = _stage(3, f"train: {steps} steps of the ARVLAT policy on the demos, then {preset.dagger_rounds} DAgger "
                      f"rounds: {preset.dagger_worlds} worlds driven by the policy, the expert taking over where it "
                      f"strays and labelling those steps, {preset.dagger_round_steps} steps each (progress bars per "
                      "stage)")
        summary = pipeline.dagger_on_demos(args.run_dir, demos, task=args.task, backend=backend, preset=preset,
                                           steps=args.steps, batch_size=args.batch_size, encoder=encoder,
                                           motion_noise=expert_noise(args.expert_noise),
                                           policy_overrides=_chunks(args, preset))
    else:
        t = _stage(3, f"train: {steps} steps of the ARVLAT policy (the step compiles first, then a progress bar)")
        summary = pipeline.train_on_demos(args.run_dir, demos, fallback_task=args.task, preset=preset,
                                          steps=args.steps, batch_size=args.batch_size, encoder=encoder,
                                          policy_overrides=_chunks(args, preset))
    _stage_done(t)
    return summary


def cmd_demo(args) -> dict:
    """Make demos, train, evaluate, print a table: the whole pipeline on the small default."""
    t0 = time.perf_counter()
    preset, backend, run_dir = get_preset(args.preset), resolve_backend(args.backend), args.run_dir
    n_demos, steps = given(args.n_demos, preset.n_demos), given(args.steps, preset.train_steps)
    n_episodes = given(args.episodes, preset.eval_episodes)
    recipe = given(args.recipe, preset.recipe)
    chunks = _chunks(args, preset)
    os.makedirs(run_dir, exist_ok=True)
    chunk_text = "single-step actions" if chunks["action_horizon"] == 1 else \
        f"{chunks['action_horizon']}-action chunks, {chunks['chunk_exec']} execution"
    print(f"== arvla demo: task {args.task}, preset {args.preset}, backend {backend}, recipe {recipe} "
          f"({RECIPES[recipe]}; {chunk_text}); outputs go to {run_dir}/ (with the tiny preset about 23 min on a "
          "2-core CPU, most of it training)")
    t = _stage(1, "expert: the scripted expert on every fixed initial state of the task (one rollout of all "
                  "of them: it compiles first, then a progress bar over its control steps)")
    expert_row = reports.expert_task(args.task, backend)
    _stage_done(t)
    t = _stage(2, f"collect: {n_demos} successful expert demonstrations with camera images (the collection "
                  "rollout compiles first, then a progress bar)")
    demos = os.path.join(run_dir, "demos.hdf5")
    collect_summary = pipeline.collect_task_demos(
        args.task, demos, backend=backend, image_size=given(args.image_size, preset.image_size),
        n_demos=n_demos, batch_worlds=preset.collect_batch, noise_std=expert_noise(args.expert_noise), seed=0)
    _stage_done(t)
    train_summary = _train_stage(args, preset, recipe, demos, backend, steps)
    t = _stage(4, f"evaluate: {n_episodes} closed-loop episodes of the trained policy (one rollout of all "
                  "of them: it compiles first, then a progress bar over its control steps)")
    run = load_run(run_dir)
    eval_row = reports.eval_task(run, run_dir, args.task, backend=backend, encoder=run_encoder(run),
                                 n_episodes=n_episodes, video_episodes=given(args.video, preset.video_episodes),
                                 print_table=False)[0]
    _stage_done(t)
    print()
    print(format_table([expert_row, eval_row]))
    summary = {"recipe": recipe, "chunks": chunks, "expert": expert_row, "collect": collect_summary, "train": train_summary,
               "eval": eval_row,
               "total_wall_s": time.perf_counter() - t0}
    summary_path = os.path.join(run_dir, "demo_summary.json")
    write_json(summary_path, summary)
    _print_summary(summary, summary_path)
    return summary
