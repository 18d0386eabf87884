"""`arvla` command line: collect, train, eval, bench, demo, init-states.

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

from arvla_jax.errors import ArvlaError, lookup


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
    # The GPU configuration: 50 demos, >= 10k steps.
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
    from envs.libero_env import EnvConfig, LiberoEnv

    return LiberoEnv(EnvConfig(task=task, backend=_backend(backend), image_size=image_size, render=render))


# ------------------------------------------------------------------------------------ commands


def cmd_collect(args) -> dict:
    from arvla_jax.collect import collect_demos

    preset = lookup(PRESETS, args.preset, "preset")
    env = _env(args.task, args.backend, args.image_size or preset.image_size)
    out = args.out or os.path.join(args.run_dir, "demos.hdf5")
    summary = collect_demos(env, out, args.n_demos or preset.n_demos, batch_size=preset.collect_batch,
                            noise_std=args.expert_noise)
    print(f"collected {summary['n_demos']} demos (expert success {100 * summary['expert_success_rate']:.1f}% "
          f"over {summary['expert_attempts']} episodes) -> {out}")
    return summary


def cmd_expert(args) -> dict:
    """Expert success over the task's 50 fixed initial states (no rendering needed)."""
    import jax
    import jax.numpy as jnp

    from arvla_jax.evaluate import make_policy_rollout, summarize, timed

    env = _env(args.task, args.backend, 64, render=False)
    n = env.init_qpos.shape[0]
    rollout = jax.jit(make_policy_rollout(env, None, env.task.max_steps, expert=True))
    result, wall = timed(rollout, None, None, None, jnp.arange(n))
    row = summarize(env.task.name, result, wall, policy_name="expert")
    print(f"expert on {env.task.name}: {row['successes']}/{row['episodes']} = {100 * row['success_rate']:.1f}% "
          f"(mean length {row['mean_length']:.1f} steps, {wall:.1f} s incl. compile)")
    return row


def cmd_train(args) -> dict:
    from arvla_jax.data import read_demos
    from arvla_jax.language import get_encoder
    from arvla_jax.train import train

    preset = lookup(PRESETS, args.preset, "preset")
    demos = read_demos(args.demos or os.path.join(args.run_dir, "demos.hdf5"))
    image_size = demos.episodes[0].agentview_rgb.shape[1]
    policy_cfg = _policy_cfg(preset, image_size)
    train_cfg = _train_cfg(preset, args)
    encoder = get_encoder(args.encoder)
    task_name = demos.problem_info.get("problem_name", args.task) if demos.problem_info else args.task
    summary = train(args.run_dir, demos.episodes, policy_cfg=policy_cfg, train_cfg=train_cfg,
                    instructions=[demos.instruction], task_ids=[0] * len(demos.episodes),
                    task_names=[task_name], encoder=encoder)
    print(f"trained {summary['steps']} steps: final loss {summary['final'].get('loss', float('nan')):.4f}, "
          f"{summary['samples_per_s']:.0f} samples/s -> {summary['checkpoint_dir']}")
    return summary


def cmd_eval(args) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from arvla_jax.evaluate import format_table, make_policy_rollout, summarize, timed, write_json
    from arvla_jax.language import get_encoder
    from arvla_jax.train import load_policy
    from arvla_jax.video import grid, tile_cameras, write_mp4

    preset = lookup(PRESETS, args.preset, "preset")
    cfg_path = os.path.join(args.run_dir, "run_config.json")
    if not os.path.exists(cfg_path):
        raise ArvlaError(f"{args.run_dir} has no run_config.json: train there first (`arvla train --run-dir ...`)")
    with open(cfg_path) as f:
        run_cfg = json.load(f)
    from arvla_jax.policy import ARVLATConfig

    policy_cfg = ARVLATConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in run_cfg["policy"].items()})
    expected = {k: run_cfg[k] for k in ("policy", "tasks", "encoder")}
    params, stats, extras, _ = load_policy(args.run_dir, policy_cfg, expected_config=expected)
    env = _env(args.task, args.backend, policy_cfg.image_size)
    if env.task.instruction not in extras["instructions"]:
        print(f"note: task {env.task.name!r} was not in the training set {extras['instructions']}")
    encoder = get_encoder(run_cfg.get("encoder", "hash"))
    lang = jnp.asarray(encoder.encode([env.task.instruction])[0], jnp.float32)
    n = min(args.episodes or preset.eval_episodes, env.init_qpos.shape[0])
    rollout = jax.jit(make_policy_rollout(env, policy_cfg, env.task.max_steps, record=True))
    t0 = time.perf_counter()
    compiled = rollout.lower(params, stats, lang, jnp.arange(n)).compile()
    compile_s = time.perf_counter() - t0
    result, wall = timed(compiled, params, stats, lang, jnp.arange(n))
    row = summarize(env.task.name, {k: result[k] for k in ("success", "length", "nan_action")}, wall,
                    policy_name="arvlat")
    row.update(compile_s=compile_s, episodes_per_min=60 * n / wall, device=str(jax.devices()[0].device_kind),
               backend=env.cfg.backend)
    n_vid = min(args.video or preset.video_episodes, n)
    video_path = os.path.join(args.run_dir, "eval_" + env.task.file_stem + ".mp4")
    if n_vid:
        result = jax.device_get(result)
        succ = np.asarray(result["success"])
        tiles, captions = [], []
        for b in range(n_vid):
            T = int(result["length"][b]) + 1
            tiles.append(tile_cameras(result["agentview_rgb"][b, :T], result["eye_in_hand_rgb"][b, :T]))
            captions.append(f"ep {b} {'success' if succ[b] else 'fail'}")
        write_mp4(video_path, grid(tiles, captions=captions), fps=20, scale=2 if policy_cfg.image_size < 128 else 1)
        row["video"] = video_path
    print(format_table([row]))
    json_path = os.path.join(args.run_dir, "eval_" + env.task.file_stem + ".json")
    write_json(json_path, row)
    row["json"] = json_path
    return row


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
    eval_row = cmd_eval(args)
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


def cmd_init_states(args) -> None:
    from envs.tasks import get_task
    from envs.tasks.init_states import generate_and_save

    path = generate_and_save(get_task(args.task))
    print(f"wrote {path}")


def cmd_bench(args) -> None:
    from arvla_jax import bench

    bench.main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="arvla", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, run_dir_default="runs/latest"):
        sp.add_argument("--task", default="libero_spatial/0", help="task name (see envs.tasks.TASKS)")
        sp.add_argument("--preset", default="tiny", help=f"size preset: {', '.join(PRESETS)}")
        sp.add_argument("--backend", default="auto", help="physics backend: auto, c, mjx")
        sp.add_argument("--run-dir", default=run_dir_default, help="where outputs go")
        sp.add_argument("--image-size", type=int, default=None)
        sp.add_argument("--encoder", default="hash", help="instruction encoder")
        sp.add_argument("--expert-noise", type=float, default=0.05,
                        help="std of the noise added to executed expert motions while collecting (labels stay clean)")

    sp = sub.add_parser("collect", help="collect expert demonstrations as LIBERO HDF5")
    common(sp)
    sp.add_argument("--n-demos", type=int, default=None)
    sp.add_argument("--out", default=None, help="HDF5 path (default RUN_DIR/demos.hdf5)")
    sp.set_defaults(fn=cmd_collect)

    sp = sub.add_parser("expert", help="expert success rate over the task's fixed initial states")
    common(sp)
    sp.set_defaults(fn=cmd_expert)

    sp = sub.add_parser("train", help="train ARVLAT on demonstrations")
    common(sp)
    sp.add_argument("--demos", default=None, help="HDF5 path (default RUN_DIR/demos.hdf5)")
    sp.add_argument("--steps", type=int, default=None)
    sp.add_argument("--batch-size", type=int, default=None)
    sp.set_defaults(fn=cmd_train)

    sp = sub.add_parser("eval", help="closed-loop evaluation of a trained policy (LIBERO protocol)")
    common(sp)
    sp.add_argument("--episodes", type=int, default=None)
    sp.add_argument("--video", type=int, default=None, help="episodes to write to the MP4")
    sp.set_defaults(fn=cmd_eval)

    sp = sub.add_parser("demo", help="collect, train, evaluate and print a table on the small default")
    common(sp, run_dir_default="runs/demo")
    sp.add_argument("--n-demos", type=int, default=None)
    sp.add_argument("--steps", type=int, default=None)
    sp.add_argument("--batch-size", type=int, default=None)
    sp.add_argument("--episodes", type=int, default=None)
    sp.add_argument("--video", type=int, default=None)
    sp.set_defaults(fn=cmd_demo)

    sp = sub.add_parser("init-states", help="regenerate a task's stored initial states")
    sp.add_argument("--task", default="libero_spatial/0")
    sp.set_defaults(fn=cmd_init_states)

    sp = sub.add_parser("bench", help="throughput benchmarks, JSON lines")
    sp.add_argument("--task", default="libero_spatial/0")
    sp.add_argument("--what", default="physics,render,rollout,train",
                    help="comma list of: physics, render, rollout, train")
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
