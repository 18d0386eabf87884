"""`arvla` command line: collect, train, eval, expert, bench, demo, ablation, adapt, init-states.

`eval` and `expert` take `--task T` (one task) or `--suite S` (every task of a LIBERO suite, one
compiled program per scene, reported per task and per suite in the layout of SpinVLA's Table 1).

Every command takes `--preset` (a named bundle of env, policy and training sizes) and flags that
override single fields. `arvla demo` runs the whole pipeline on the small embedded default.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

from envs.errors import ArvlaError, lookup


@dataclasses.dataclass(frozen=True)
class Preset:
    image_size: int  # camera images (square)
    n_demos: int  # expert demonstrations to collect
    collect_batch: int  # worlds per collection sweep
    policy: str  # "tiny" or "default" ARVLATConfig
    train: str  # "tiny" or "default" TrainConfig
    train_steps: int  # optimizer steps
    eval_episodes: int  # LIBERO: 50
    video_episodes: int  # episodes written to the MP4


PRESETS = {
    # Fits a 2-core CPU in minutes: small images, few demos, a short training run.
    "tiny": Preset(image_size=64, n_demos=50, collect_batch=50, policy="tiny", train="tiny",
                   train_steps=2500, eval_episodes=50, video_episodes=4),
    # The issue's GPU configuration: 50 demos, >= 10k steps.
    "default": Preset(image_size=128, n_demos=50, collect_batch=50, policy="default", train="default",
                      train_steps=10_000, eval_episodes=50, video_episodes=6),
}


def _setup_jax(args) -> None:
    import jax

    cache = os.environ.get("ARVLA_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "arvla_jax", "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _backend(name: str) -> str:
    if name != "auto":
        return name
    import jax

    return "c" if jax.default_backend() == "cpu" else "mjx"


def _policy_cfg(preset: Preset, image_size: int):
    return policy_config(preset.policy, image_size)


def policy_config(size: str, image_size: int):
    """The presets' ARVLAT configuration: `size` is "tiny" or "default"."""
    from arvla_jax.policy import ARVLATConfig

    cfg = ARVLATConfig.tiny() if size == "tiny" else ARVLATConfig()
    # Spatial-softmax pooling keeps where things are in the image, which a pick-and-place policy
    # needs; global average pooling throws it away.
    return dataclasses.replace(cfg, image_size=image_size, vision_pool="spatial_softmax")


def _train_cfg(preset: Preset, args):
    from arvla_jax.train import TrainConfig

    cfg = TrainConfig.tiny() if preset.train == "tiny" else TrainConfig()
    cfg = dataclasses.replace(cfg, steps=preset.train_steps)
    if getattr(args, "steps", None):
        cfg = dataclasses.replace(cfg, steps=args.steps, ckpt_every=min(cfg.ckpt_every, args.steps))
    if getattr(args, "batch_size", None):
        cfg = dataclasses.replace(cfg, batch_size=args.batch_size)
    return cfg


def _env(task: str, backend: str, image_size: int, render: bool = True):
    from envs.libero.env import EnvConfig, LiberoEnv

    return LiberoEnv(EnvConfig(task=task, backend=_backend(backend), image_size=image_size, render=render))


# ------------------------------------------------------------------------------------ commands


# Executed-motion noise while collecting. One task (the demo): 0.05. Whole suites: 0.02, because
# 0.05 breaks LIBERO-Object's grasps of the small grocery items (measured with MuJoCo C on 16
# states each of libero_object/0, /7, /9: 0, 0 and 2 successes at 0.05; 15, 16, 15 at 0.02).
TASK_EXPERT_NOISE = 0.05
SUITE_EXPERT_NOISE = 0.02


def _expert_noise(args, default: float = TASK_EXPERT_NOISE) -> float:
    value = getattr(args, "expert_noise", None)
    return default if value is None else value


def cmd_collect(args) -> dict:
    """Expert demos of one task into one HDF5 (`--task`, the default libero_spatial/0), or of every
    task of whole suites into a directory, one HDF5 per task plus manifest.json (`--suite`; a rerun
    skips the tasks already collected). Naming both is an error."""
    from arvla_jax.experiments.collect import SUITE_BATCH_WORLDS, collect_demos, collect_suite

    preset = lookup(PRESETS, args.preset, "preset")
    suite, task = getattr(args, "suite", None), getattr(args, "task", None)
    n_demos = args.n_demos or preset.n_demos
    image_size = args.image_size or preset.image_size
    if suite:
        if task:
            raise ArvlaError(f"give either --suite ({suite!r}: every task of the suite, one file each) or "
                             f"--task ({task!r}: one task, one file), not both")
        out = args.out or os.path.join(args.run_dir, "demos")
        summary = collect_suite(suite, out, n_demos, backend=_backend(args.backend), image_size=image_size,
                                batch_worlds=args.batch_worlds or SUITE_BATCH_WORLDS,
                                noise_std=_expert_noise(args, SUITE_EXPERT_NOISE),
                                seed=args.seed)
        if summary["collected"]:
            print(f"collected {summary['demos_collected']} demos of {len(summary['collected'])} task(s) "
                  f"({len(summary['skipped'])} already complete, skipped) in {summary['wall_s']:.1f} s "
                  f"(compile {summary['compile_s']:.1f} s) on {summary['device']} ({summary['backend']}); "
                  f"expert success {100 * summary['expert_success_rate']:.1f}% over {summary['expert_attempts']} "
                  f"episodes -> {out} ({summary['manifest']})")
        else:
            print(f"nothing to collect: all {len(summary['skipped'])} task(s) already complete in {out}")
        return summary
    env = _env(task or "libero_spatial/0", args.backend, image_size)
    out = args.out or os.path.join(args.run_dir, "demos.hdf5")
    summary = collect_demos(env, out, n_demos, batch_size=getattr(args, "batch_worlds", None) or preset.collect_batch,
                            noise_std=_expert_noise(args), seed=getattr(args, "seed", 0))
    print(f"collected {summary['n_demos']} demos (expert success {100 * summary['expert_success_rate']:.1f}% "
          f"over {summary['expert_attempts']} episodes) -> {out}")
    return summary


def cmd_expert(args) -> dict:
    """Expert success over the task's 50 fixed initial states (no rendering needed); with
    `--suite`, over every task of the suite, one compiled program per scene."""
    import jax
    import jax.numpy as jnp

    from arvla_jax.evaluate import make_policy_rollout, summarize, timed

    if getattr(args, "suite", None):
        return _suite_report(args, expert=True)
    env = _env(args.task, args.backend, 64, render=False)
    n = env.init_qpos.shape[0]
    rollout = jax.jit(make_policy_rollout(env, None, env.task.max_steps, expert=True))
    result, wall = timed(rollout, None, None, None, jnp.arange(n))
    row = summarize(env.task.name, result, wall, policy_name="expert")
    print(f"expert on {env.task.name}: {row['successes']}/{row['episodes']} = {100 * row['success_rate']:.1f}% "
          f"(mean length {row['mean_length']:.1f} steps, {wall:.1f} s incl. compile)")
    return row


def _suite_timing(summaries: list[dict]) -> dict:
    """Wall time of the evaluated suites, split into compile and run, with the device named."""
    compile_s = float(sum(s["compile_s"] for s in summaries))
    run_s = float(sum(s["wall_s"] for s in summaries))
    return {"suites": [s["suite"] for s in summaries], "policy": summaries[0]["policy"],
            "episodes": int(sum(s["episodes"] for s in summaries)),
            "compiled_programs": int(sum(s["compiled_programs"] for s in summaries)),
            "compile_s": compile_s, "run_s": run_s, "total_s": compile_s + run_s,
            "episodes_per_min_run": 60.0 * sum(s["episodes"] for s in summaries) / max(run_s, 1e-9),
            "device": summaries[0]["device"], "backend": summaries[0]["backend"],
            "render": all(s["render"] for s in summaries), "image_size": summaries[0]["image_size"]}


def _suite_report(args, *, expert: bool, policy=None, max_steps: int | None = None) -> dict:
    """`arvla expert|eval --suite S`: per-task and per-suite table, JSON, and (eval) an MP4 per task."""
    import numpy as np

    from arvla_jax.evaluate import evaluate_suite, format_suite_table, write_json
    from arvla_jax.video import grid, tile_cameras, write_mp4
    from envs.libero.suites import get_suite

    suites = [name.strip() for name in args.suite.split(",") if name.strip()]
    for name in suites:
        get_suite(name)
    preset = lookup(PRESETS, args.preset, "preset")
    n = getattr(args, "episodes", None) or preset.eval_episodes
    rows, summaries, per_suite = [], [], []
    kind = "expert" if expert else "eval"
    os.makedirs(args.run_dir, exist_ok=True)
    for name in suites:
        if expert:
            out = evaluate_suite(name, n_episodes=n, backend=_backend(args.backend), expert=True, policy_name="expert",
                                 max_steps=max_steps, render=True if getattr(args, "render", False) else None,
                                 batch_worlds=getattr(args, "batch_worlds", None),
                                 conditions=tuple(c.strip() for c in (getattr(args, "perturb", None) or "none").split(",")
                                                  if c.strip()),
                                 perturb_seed=getattr(args, "perturb_seed", 0) or 0,
                                 image_size=args.image_size or 128,
                                 progress=lambda r: print(f"  {r['task']:<18} {r['successes']:>3d}/{r['episodes']} "
                                                          f"mean length {r['mean_length']:.1f}", flush=True))
        else:
            params, stats, policy_cfg, encoder = policy
            n_vid = min(1 if args.video is None else args.video, n)
            conditions = tuple(c.strip() for c in (getattr(args, "perturb", None) or "none").split(",") if c.strip())
            out = evaluate_suite(name, n_episodes=n, backend=_backend(args.backend), image_size=policy_cfg.image_size,
                                 policy_cfg=policy_cfg, params=params, stats=stats, encoder=encoder,
                                 video_episodes=n_vid, max_steps=max_steps, conditions=conditions,
                                 perturb_seed=getattr(args, "perturb_seed", 0) or 0,
                                 batch_worlds=getattr(args, "batch_worlds", None))
            for task_name, (agent, wrist, succ, length) in out["videos"].items():
                tiles = [tile_cameras(agent[b, :int(length[b]) + 1], wrist[b, :int(length[b]) + 1])
                         for b in range(agent.shape[0])]
                captions = [f"ep {b} {'success' if succ[b] else 'fail'}" for b in range(agent.shape[0])]
                path = os.path.join(args.run_dir, f"eval_{task_name.replace('/', '_')}.mp4")
                write_mp4(path, grid(tiles, captions=captions), fps=20, scale=2 if policy_cfg.image_size < 128 else 1)
                next(r for r in out["rows"] if r["task"] == task_name)["video"] = path
        rows += out["rows"]
        conds = out.get("conditions", {"none": out["suite"]})
        summaries += list(conds.values())
        per_suite.append(dict(out["suite"], episodes=sum(c["episodes"] for c in conds.values())))
        json_path = os.path.join(args.run_dir, f"{kind}_{name}.json")
        write_json(json_path, {"suite": out["suite"], "conditions": conds, "tasks": out["rows"]})
        for c, summ in conds.items():
            summ["json"] = json_path
            label = "" if c == "none" else f" [{c}]"
            print(f"{name}{label}: {100 * summ['success_rate']:.1f}% over {summ['episodes']} episodes "
                  f"({summ['compiled_programs']} compiled program(s), {summ['wall_s']:.0f} s) -> {json_path}")
    print()
    print(format_suite_table(rows, summaries))
    timing = _suite_timing(per_suite)
    timing_path = os.path.join(args.run_dir, f"{kind}_timing.json")
    write_json(timing_path, timing)
    print(f"\n{timing['episodes']} episodes on {timing['device']} ({timing['backend']}, rendering "
          f"{'on' if timing['render'] else 'off'}): compile {timing['compile_s']:.1f} s + run {timing['run_s']:.1f} s "
          f"= {timing['total_s']:.1f} s -> {timing_path}")
    return {"rows": rows, "timing": timing, "suites": summaries, "mean_success": float(np.mean([s["success_rate"] for s in summaries]))}


def cmd_train(args) -> dict:
    """Train on one demo file (one task), or on a directory / comma list of them: one task per
    file, named by its problem info (see `_load_demo_files`), one multi-task policy."""
    from arvla_jax.language import get_encoder
    from arvla_jax.train import train

    preset = lookup(PRESETS, args.preset, "preset")
    spec = args.demos or os.path.join(args.run_dir, "demos.hdf5")
    if "," not in spec and not os.path.isdir(spec):
        from arvla_jax.data import read_demos

        demos = read_demos(spec)
        episodes, instructions, task_ids = demos.episodes, [demos.instruction], [0] * len(demos.episodes)
        task_names = [demos.problem_info.get("problem_name", args.task) if demos.problem_info else args.task]
    else:
        episodes, instructions, task_ids, task_names = _load_demo_files(spec)
    image_size = episodes[0].agentview_rgb.shape[1]
    policy_cfg = _policy_cfg(preset, image_size)
    train_cfg = _train_cfg(preset, args)
    encoder = get_encoder(args.encoder)
    summary = train(args.run_dir, episodes, policy_cfg=policy_cfg, train_cfg=train_cfg,
                    instructions=instructions, task_ids=task_ids, task_names=task_names, encoder=encoder)
    summary["tasks"] = list(task_names)
    print(f"trained {summary['steps']} steps: final loss {summary['final'].get('loss', float('nan')):.4f}, "
          f"{summary['samples_per_s']:.0f} samples/s -> {summary['checkpoint_dir']}")
    return summary


def _load_demo_files(spec: str) -> tuple[list, list[str], list[int], list[str]]:
    """(episodes, instructions, task_ids, task_names) of the demo files `spec` names (a directory,
    a comma list; `data.resolve_demo_paths`). A file's task is its env_args "task" (what `arvla
    collect` writes), else its problem_name when that is a registered task, else its file stem
    (LIBERO's own files all share one problem_name per scene); files of the same task share its id.
    All files must hold images of one size."""
    from pathlib import Path

    from arvla_jax.data import read_demo_info, read_demos, resolve_demo_paths
    from envs.libero.tasks import TASKS

    paths = resolve_demo_paths(spec)
    infos = [read_demo_info(p) for p in paths]  # cheap checks before loading every frame
    for info in infos[1:]:
        if info.image_shape != infos[0].image_shape:
            raise ArvlaError(f"demo file {str(info.path)!r} has {info.image_shape[0]}x{info.image_shape[1]} images but "
                             f"{str(infos[0].path)!r} has {infos[0].image_shape[0]}x{infos[0].image_shape[1]}; "
                             "one policy trains on one image size")
    episodes, instructions, task_ids, task_names, first_file = [], [], [], [], []
    for path, info in zip(paths, infos):
        name = info.env_args.get("task")
        if not name:
            name = info.problem_info.get("problem_name")
            name = name if name in TASKS else Path(path).stem
        demos = read_demos(path)
        if name in task_names:
            k = task_names.index(name)
            if instructions[k] != demos.instruction:
                raise ArvlaError(f"demo files {str(first_file[k])!r} and {str(path)!r} are both task {name!r} but "
                                 f"their instructions differ ({instructions[k]!r} vs {demos.instruction!r})")
        else:
            k = len(task_names)
            task_names.append(name)
            instructions.append(demos.instruction)
            first_file.append(path)
        episodes += demos.episodes
        task_ids += [k] * len(demos.episodes)
    print(f"training on {len(episodes)} demos of {len(task_names)} task(s) from {len(paths)} file(s): "
          f"{', '.join(task_names)}")
    return episodes, instructions, task_ids, task_names


def _load_run(run_dir: str):
    """(params, stats, extras, policy_cfg, run_cfg) of a trained run directory."""
    from arvla_jax.policy import ARVLATConfig
    from arvla_jax.train import load_policy

    cfg_path = os.path.join(run_dir, "run_config.json")
    if not os.path.exists(cfg_path):
        raise ArvlaError(f"{run_dir} has no run_config.json: train there first (`arvla train --run-dir ...`)")
    with open(cfg_path) as f:
        run_cfg = json.load(f)
    policy_cfg = ARVLATConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in run_cfg["policy"].items()})
    expected = {k: run_cfg[k] for k in ("policy", "tasks", "encoder", "spinvla") if k in run_cfg}
    params, stats, extras, _ = load_policy(run_dir, policy_cfg, expected_config=expected)
    return params, stats, extras, policy_cfg, run_cfg


def cmd_eval(args) -> list[dict]:
    import jax
    import numpy as np

    from arvla_jax.evaluate import format_table, make_evaluator, write_json
    from arvla_jax.language import get_encoder
    from arvla_jax.video import grid, tile_cameras, write_mp4
    from envs.perturb import get_perturbation

    preset = lookup(PRESETS, args.preset, "preset")
    conditions = [c.strip() for c in getattr(args, "perturb", "none").split(",") if c.strip()]
    for c in conditions:
        get_perturbation(c)
    params, stats, extras, policy_cfg, run_cfg = _load_run(args.run_dir)
    if getattr(args, "suite", None):
        encoder = get_encoder(run_cfg.get("encoder", "hash"))
        return [_suite_report(args, expert=False, policy=(params, stats, policy_cfg, encoder))]
    env = _env(args.task, args.backend, policy_cfg.image_size)
    if env.task.instruction not in extras["instructions"]:
        print(f"note: task {env.task.name!r} was not in the training set {extras['instructions']}")
    encoder = get_encoder(run_cfg.get("encoder", "hash"))
    n = min(args.episodes or preset.eval_episodes, env.init_qpos.shape[0])
    evaluate = make_evaluator(env, policy_cfg, encoder, n, record=True)
    rows = []
    for condition in conditions:
        row, result = evaluate(params, stats, condition, getattr(args, "perturb_seed", 0))
        suffix = "" if condition == "none" else "_" + condition
        n_vid = min(args.video or preset.video_episodes, n)
        if n_vid:
            result = jax.device_get(result)
            succ = np.asarray(result["success"])
            tiles, captions = [], []
            for b in range(n_vid):
                T = int(result["length"][b]) + 1
                tiles.append(tile_cameras(result["agentview_rgb"][b, :T], result["eye_in_hand_rgb"][b, :T]))
                captions.append(f"ep {b} {'success' if succ[b] else 'fail'}")
            video_path = os.path.join(args.run_dir, f"eval_{env.task.file_stem}{suffix}.mp4")
            write_mp4(video_path, grid(tiles, captions=captions), fps=20,
                      scale=2 if policy_cfg.image_size < 128 else 1)
            row["video"] = video_path
        json_path = os.path.join(args.run_dir, f"eval_{env.task.file_stem}{suffix}.json")
        write_json(json_path, row)
        row["json"] = json_path
        rows.append(row)
    print(format_table(rows))
    return rows


def cmd_demo(args) -> None:
    """Make demos, train, evaluate, print a table: the whole pipeline on the small default."""
    from arvla_jax.evaluate import format_table, write_json

    t0 = time.perf_counter()
    run_dir = args.run_dir
    os.makedirs(run_dir, exist_ok=True)
    print(f"== arvla demo: task {args.task}, preset {args.preset}, backend {_backend(args.backend)}, run dir {run_dir}")
    expert_row = cmd_expert(args)
    args.out = os.path.join(run_dir, "demos.hdf5")
    collect_summary = cmd_collect(args)
    args.demos = args.out
    train_summary = cmd_train(args)
    eval_row = cmd_eval(args)[0]
    print()
    print(format_table([expert_row, eval_row]))
    summary = {"expert": expert_row, "collect": collect_summary, "train": train_summary, "eval": eval_row,
               "total_wall_s": time.perf_counter() - t0}
    write_json(os.path.join(run_dir, "demo_summary.json"), summary)
    print(f"\nexpert success:  {100 * expert_row['success_rate']:.1f}% over {expert_row['episodes']} initial states")
    print(f"policy success:  {100 * eval_row['success_rate']:.1f}% over {eval_row['episodes']} episodes")
    print(f"dataset:         {collect_summary['path']}")
    print(f"checkpoint:      {train_summary['checkpoint_dir']}")
    print(f"video:           {eval_row.get('video')}")
    print(f"results JSON:    {eval_row['json']} and {os.path.join(run_dir, 'demo_summary.json')}")
    print(f"total time:      {summary['total_wall_s']:.0f} s")


def _spin_cfg(preset: Preset):
    from arvla_jax.regularizers import SpinVLAConfig
    from arvla_jax.spin_train import SpinTrainConfig

    cfg = SpinTrainConfig()
    return dataclasses.replace(cfg, reg=SpinVLAConfig.tiny()) if preset.policy == "tiny" else cfg


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ArvlaError(f"expected a comma list of integers, got {text!r}") from None


def _demos_or_collect(args, path: str, n_demos: int, perturbation: str = "none", perturbation_seed: int = 0):
    """The demonstrations at `path`, collected first if the file is not there yet."""
    from arvla_jax.experiments.collect import collect_demos
    from arvla_jax.data import read_demos

    if not os.path.exists(path):
        preset = lookup(PRESETS, args.preset, "preset")
        env = _env(args.task, args.backend, args.image_size or preset.image_size)
        summary = collect_demos(env, path, n_demos, batch_size=min(preset.collect_batch, max(n_demos, 10)),
                                noise_std=_expert_noise(args), perturbation=perturbation,
                                perturbation_seed=perturbation_seed)
        print(f"collected {summary['n_demos']} demos under {perturbation!r} -> {path}")
    return read_demos(path)


def cmd_ablation(args) -> dict:
    """SpinVLA's Table 2: each regularizer switched off in turn, 3 seeds, in distribution and shifted."""
    from arvla_jax.experiments.ablation import run_ablation
    from arvla_jax.language import get_encoder
    from envs.perturb import get_perturbation

    if args.report:
        from arvla_jax.experiments.ablation import report

        table = report(args.run_dir, args.task)
        print(table)
        return {"table": table}
    preset = lookup(PRESETS, args.preset, "preset")
    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    for c in conditions:
        get_perturbation(c)
    demos = _demos_or_collect(args, os.path.join(args.run_dir, "demos.hdf5"), args.n_demos or preset.n_demos)
    image_size = demos.episodes[0].agentview_rgb.shape[1]
    policy_cfg = _policy_cfg(preset, image_size)
    env = _env(args.task, args.backend, image_size)
    rows = tuple(r for r in args.rows.split(",") if r) if args.rows else None
    out = run_ablation(args.run_dir, env, demos.episodes, policy_cfg=policy_cfg, train_cfg=_train_cfg(preset, args),
                       spin=_spin_cfg(preset), seeds=_ints(args.seeds), conditions=conditions,
                       n_episodes=args.episodes or preset.eval_episodes, encoder=get_encoder(args.encoder), rows=rows)
    print()
    print(out["table"])
    print(f"\nresults: {os.path.join(args.run_dir, 'ablation.json')} (device: {out['device']})")
    return out


def cmd_adapt(args) -> dict:
    """Plain vs spectral LoRA: adapt a trained policy to a perturbed look from a few demos."""
    from arvla_jax.experiments.ablation import AdaptConfig, run_adaptation
    from arvla_jax.language import get_encoder
    from arvla_jax.lora import LoRAConfig
    from envs.perturb import get_perturbation

    preset = lookup(PRESETS, args.preset, "preset")
    if get_perturbation(args.condition).kind != "render":
        raise ArvlaError(f"adaptation needs a visual perturbation, not {args.condition!r}")
    base_run = args.base_run or os.path.join(args.run_dir, "no_reg", "seed0")
    base_demos = _demos_or_collect(args, os.path.join(args.run_dir, "demos.hdf5"), preset.n_demos)
    out_dir = os.path.join(args.run_dir, f"adapt_{args.condition}")
    target = _demos_or_collect(args, os.path.join(out_dir, "demos.hdf5"), args.n_target_demos, args.condition,
                               perturbation_seed=1000)
    _, _, _, policy_cfg, run_cfg = _load_run(base_run)
    adapt_cfg = AdaptConfig()
    if args.adapt_steps:
        adapt_cfg = dataclasses.replace(adapt_cfg, steps=args.adapt_steps)
    env = _env(args.task, args.backend, policy_cfg.image_size)
    lora_cfg = LoRAConfig.tiny() if preset.policy == "tiny" else LoRAConfig()
    out = run_adaptation(out_dir, env, base_run, base_demos.episodes, target.episodes, policy_cfg=policy_cfg,
                         adapt_cfg=adapt_cfg, lora_cfg=lora_cfg, encoder=get_encoder(run_cfg.get("encoder", "hash")),
                         condition=args.condition, seeds=_ints(args.seeds),
                         n_episodes=args.episodes or preset.eval_episodes)
    print()
    print(out["table"])
    print(f"\nresults: {os.path.join(out_dir, 'adaptation.json')} (device: {out['device']})")
    return out


def cmd_joint_variance(args) -> dict:
    """Per-joint variance over normalised episode time for named sets of demonstration files."""
    import numpy as np

    from arvla_jax.experiments import joint_variance as jv
    from arvla_jax.evaluate import write_json

    sets, names = {}, None
    for item in args.set:
        if "=" not in item:
            raise ArvlaError(f"--set takes NAME=GLOB[,GLOB...], got {item!r}")
        label, patterns = item.split("=", 1)
        trajs, joint_names, files = jv.load_joint_states(patterns.split(","))
        if names is not None and joint_names != names:
            raise ArvlaError(f"set {label!r} has joints {joint_names}, the first set {names}: one robot at a time")
        names = joint_names
        var = jv.joint_variance(trajs, args.bins)
        sets[label] = {"files": files, "episodes": len(trajs), "variance": var.tolist(),
                       "summary": jv.summary(var, joint_names)}
    if not sets:
        raise ArvlaError("give at least one --set NAME=GLOB")
    os.makedirs(args.out, exist_ok=True)
    png = jv.plot({k: np.asarray(v["variance"]) for k, v in sets.items()}, names,
                  os.path.join(args.out, "joint_variance.png"), title="per-joint variance across episodes")
    result = {"joint_names": names, "n_bins": args.bins, "sets": sets, "figure": png}
    write_json(os.path.join(args.out, "joint_variance.json"), result)
    for label, v in sets.items():
        print(f"{label} ({v['episodes']} episodes): " + ", ".join(
            f"{j} {s['mean_variance']:.4f}" for j, s in v["summary"].items()))
    print(f"figure: {png}")
    return result


def cmd_so101_collect(args) -> list:
    """SO-101 HeteroMotion expert demos, one LIBERO-layout file per task (DIR/<task>.hdf5), resumable."""
    from arvla_jax.experiments import so101_collect as so101_data

    tasks = so101_data.resolve_tasks(args.tasks)
    return so101_data.collect_tasks(tasks, args.out, args.n_demos, render=not args.no_render, width=args.width,
                                    height=args.height, batch_size=args.batch, noise_std_rad=args.noise,
                                    seed=args.seed)


def cmd_pretrain_scale(args) -> dict:
    """Pretrain on fractions of the HeteroMotion demos, fine-tune per downstream task, Table 1 with 95 % CIs."""
    from arvla_jax.experiments import pretrain_scale as ps

    base = ps.PretrainScaleConfig.tiny() if args.preset == "tiny" else ps.PretrainScaleConfig()
    over = {"fractions": tuple(float(f) for f in args.fractions.split(",")) if args.fractions else None,
            "pretrain_steps": args.pretrain_steps, "finetune_steps": args.finetune_steps,
            "eval_episodes": args.episodes, "batch_size": args.batch_size, "seed": args.seed,
            "backend": args.backend,
            "downstream_tasks": tuple(args.downstream.split(",")) if args.downstream else None}
    cfg = dataclasses.replace(base, **{k: v for k, v in over.items() if v is not None})
    out = ps.run(args.demos, args.out, cfg)
    print(out["markdown"])
    return out


def cmd_init_states(args) -> None:
    from envs.libero.suites import suite_tasks
    from envs.libero.tasks import get_task
    from envs.libero.tasks.init_states import generate_and_save

    tasks = suite_tasks(args.suite) if args.suite else (get_task(args.task),)
    for task in tasks:
        print(f"wrote {generate_and_save(task)}", flush=True)


def cmd_bench(args) -> None:
    from arvla_jax.experiments import bench

    bench.main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="arvla", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, run_dir_default="runs/latest"):
        sp.add_argument("--task", default="libero_spatial/0", help="task name (see envs.libero.tasks.TASKS)")
        sp.add_argument("--preset", default="tiny", help=f"size preset: {', '.join(PRESETS)}")
        sp.add_argument("--backend", default="auto", help="physics backend: auto, c, mjx")
        sp.add_argument("--run-dir", default=run_dir_default, help="where outputs go")
        sp.add_argument("--image-size", type=int, default=None)
        sp.add_argument("--encoder", default="hash", help="instruction encoder")
        sp.add_argument("--expert-noise", type=float, default=None,
                        help="std of the noise added to executed expert motions while collecting (labels stay "
                             f"clean; default {TASK_EXPERT_NOISE}, with collect --suite {SUITE_EXPERT_NOISE})")

    sp = sub.add_parser("collect", help="collect expert demonstrations as LIBERO HDF5")
    common(sp)
    sp.add_argument("--suite", default=None,
                    help="comma list of suites to collect instead of --task (libero_spatial, libero_object, "
                         "libero_goal, libero_10): one HDF5 per task in --out plus manifest.json, one compiled "
                         "program per scene; rerunning skips the tasks already complete")
    sp.add_argument("--n-demos", type=int, default=None, help="successful demos per task (default: the preset's 50)")
    sp.add_argument("--out", default=None,
                    help="HDF5 path (default RUN_DIR/demos.hdf5); with --suite a directory (default RUN_DIR/demos)")
    sp.add_argument("--batch-worlds", type=int, default=None,
                    help="worlds per collection sweep (default: the preset's for --task, 100 for --suite); each "
                         "world holds both cameras' frames of every step on the device")
    sp.add_argument("--seed", type=int, default=0, help="seed of the expert noise and the first initial state")
    sp.set_defaults(fn=cmd_collect, task=None)

    sp = sub.add_parser("expert", help="expert success rate over the task's fixed initial states")
    common(sp)
    sp.add_argument("--suite", default=None,
                    help="comma list of suites to run instead of --task: libero_spatial, libero_object, libero_goal, "
                         "libero_10 (one compiled program per scene)")
    sp.add_argument("--episodes", type=int, default=None, help="initial states per task (default: the preset's 50)")
    sp.add_argument("--perturb", default="none",
                    help="with --suite: comma list of perturbations to run the experts under (e.g. none,distractor; "
                         "the experts never look, so only distractor changes what they face)")
    sp.add_argument("--perturb-seed", type=int, default=0, help="seed of the per-episode perturbation draws")
    sp.add_argument("--render", action="store_true",
                    help="render both cameras every step while the experts run (--suite; for timing a full evaluation)")
    sp.add_argument("--batch-worlds", type=int, default=None,
                    help="with --suite: run the worlds in calls of this many (bounds device memory)")
    sp.set_defaults(fn=cmd_expert)

    sp = sub.add_parser("train", help="train ARVLAT on demonstrations")
    common(sp)
    sp.add_argument("--demos", default=None,
                    help="HDF5 path (default RUN_DIR/demos.hdf5), a directory of them (one task per file, e.g. "
                         "`arvla collect --suite` output) or a comma list of files")
    sp.add_argument("--steps", type=int, default=None)
    sp.add_argument("--batch-size", type=int, default=None)
    sp.set_defaults(fn=cmd_train)

    sp = sub.add_parser("eval", help="closed-loop evaluation of a trained policy (LIBERO protocol)")
    common(sp)
    sp.add_argument("--episodes", type=int, default=None)
    sp.add_argument("--video", type=int, default=None, help="episodes to write to the MP4")
    sp.add_argument("--perturb", default="none",
                    help="comma list of perturbations to evaluate under: none, light, color, camera, distractor, "
                         "paraphrase (with --suite: all in one compiled program per scene)")
    sp.add_argument("--batch-worlds", type=int, default=None,
                    help="with --suite: run the worlds in calls of this many (bounds device memory)")
    sp.add_argument("--perturb-seed", type=int, default=0, help="seed of the per-episode perturbation draws")
    sp.add_argument("--suite", default=None,
                    help="comma list of suites to evaluate instead of --task (per-task and per-suite table, JSON, "
                         "an MP4 per task of --video episodes, default 1)")
    sp.set_defaults(fn=cmd_eval)

    sp = sub.add_parser("demo", help="collect, train, evaluate and print a table on the small default")
    common(sp, run_dir_default="runs/demo")
    sp.add_argument("--n-demos", type=int, default=None)
    sp.add_argument("--steps", type=int, default=None)
    sp.add_argument("--batch-size", type=int, default=None)
    sp.add_argument("--episodes", type=int, default=None)
    sp.add_argument("--video", type=int, default=None)
    sp.set_defaults(fn=cmd_demo)

    sp = sub.add_parser("ablation", help="SpinVLA ablation (paper Table 2): rows x seeds, in distribution and shifted")
    common(sp, run_dir_default="runs/ablation")
    sp.add_argument("--n-demos", type=int, default=None)
    sp.add_argument("--steps", type=int, default=None, help="train steps per run (default: the preset's)")
    sp.add_argument("--batch-size", type=int, default=None)
    sp.add_argument("--episodes", type=int, default=None, help="evaluation episodes per run and condition")
    sp.add_argument("--seeds", default="0,1,2")
    sp.add_argument("--conditions", default="none,color,light", help="perturbations to evaluate under")
    sp.add_argument("--rows", default=None, help="subset of: full, no_infonce, no_consist, no_temporal, no_reg")
    sp.add_argument("--report", action="store_true", help="only tabulate the evaluations already in RUN_DIR")
    sp.set_defaults(fn=cmd_ablation)

    sp = sub.add_parser("adapt", help="plain vs spectral LoRA adaptation to a perturbed look from few demos")
    common(sp, run_dir_default="runs/ablation")
    sp.add_argument("--base-run", default=None, help="trained run to adapt (default RUN_DIR/no_reg/seed0)")
    sp.add_argument("--condition", default="color", help="visual perturbation to adapt to: color, light, camera")
    sp.add_argument("--n-target-demos", type=int, default=10)
    sp.add_argument("--adapt-steps", type=int, default=None)
    sp.add_argument("--episodes", type=int, default=None)
    sp.add_argument("--seeds", default="0,1,2")
    sp.set_defaults(fn=cmd_adapt)

    sp = sub.add_parser("joint-variance", help="per-joint variance over normalised time (HeteroMotion Fig. 3)")
    sp.add_argument("--set", action="append", default=[], help="NAME=GLOB[,GLOB]: demonstration files of one set")
    sp.add_argument("--bins", type=int, default=100, help="points of normalised time")
    sp.add_argument("--out", default="runs/joint_variance")
    sp.set_defaults(fn=cmd_joint_variance)

    sp = sub.add_parser("so101-collect", help="SO-101 HeteroMotion expert demos, one HDF5 per task")
    sp.add_argument("--tasks", default="all", help="all, table2, downstream or a comma list of task names")
    sp.add_argument("--n-demos", type=int, default=50)
    sp.add_argument("--out", default="data/so101", help="directory; files are OUT/<task>.hdf5")
    sp.add_argument("--width", type=int, default=128)
    sp.add_argument("--height", type=int, default=96)
    sp.add_argument("--no-render", action="store_true", help="skip the cameras (blank 1x1 frames; joint analysis only)")
    sp.add_argument("--batch", type=int, default=25, help="worlds per sweep")
    sp.add_argument("--noise", type=float, default=0.02, help="joint noise (rad) on repeat passes over the states")
    sp.add_argument("--seed", type=int, default=0)
    sp.set_defaults(fn=cmd_so101_collect)

    sp = sub.add_parser("pretrain-scale", help="HeteroMotion Table 1: pretraining fraction vs downstream score")
    sp.add_argument("--demos", default="data/so101", help="directory of so101-collect files")
    sp.add_argument("--out", default="runs/pretrain_scale")
    sp.add_argument("--preset", default="default", help="default or tiny")
    sp.add_argument("--fractions", default=None, help="comma list, e.g. 0,0.1,0.25,0.5,1")
    sp.add_argument("--downstream", default=None, help="comma list of downstream tasks")
    sp.add_argument("--pretrain-steps", type=int, default=None, help="steps at 100 %% (scaled by the fraction)")
    sp.add_argument("--finetune-steps", type=int, default=None)
    sp.add_argument("--batch-size", type=int, default=None)
    sp.add_argument("--episodes", type=int, default=None, help="evaluation episodes per task")
    sp.add_argument("--seed", type=int, default=None)
    sp.add_argument("--backend", default=None, help="evaluation physics: c (CPU) or mjx (GPU)")
    sp.set_defaults(fn=cmd_pretrain_scale)

    sp = sub.add_parser("init-states", help="regenerate a task's (or a whole suite's) stored initial states")
    sp.add_argument("--task", default="libero_spatial/0")
    sp.add_argument("--suite", default=None, help="regenerate every task of this suite instead")
    sp.set_defaults(fn=cmd_init_states)

    sp = sub.add_parser("bench", help="throughput benchmarks, JSON lines")
    sp.add_argument("--task", default="libero_spatial/0")
    sp.add_argument("--what", default="physics,render,rollout,train",
                    help="comma list of: physics, render, rollout, train, spin_train, suite_eval")
    sp.add_argument("--suites", default="libero_spatial,libero_object,libero_goal,libero_10",
                    help="suite_eval: the suites whose full protocol is timed")
    sp.add_argument("--episodes", type=int, default=50, help="suite_eval: episodes per task")
    sp.add_argument("--batch-worlds", type=int, default=None, help="suite_eval: worlds per call")
    sp.add_argument("--backends", default="c,mjx")
    sp.add_argument("--worlds", default="16,64", help="comma list of world counts")
    sp.add_argument("--image-size", type=int, default=128)
    sp.add_argument("--policy", default="tiny", help="policy size for rollout/train: tiny, default")
    sp.add_argument("--out", default="benchmarks/results.jsonl")
    sp.set_defaults(fn=cmd_bench)
    return p


def main(argv=None) -> None:
    args = build_parser().parse_args(argv)
    _setup_jax(args)
    try:
        args.fn(args)
    except ArvlaError as e:
        print(f"arvla {args.command}: error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
