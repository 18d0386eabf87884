"""Pretraining-scale study on the SO-101 (HeteroMotion, section 3.2 / Table 1).

ARVLAT (6 joint targets out, 6 joint positions in, proprio="joints") is pretrained on 0 / 10 /
25 / 50 / 100 % of the 15 Table-2 task demos (0 % = no pretraining, fine-tuning starts from a
random init), then each variant is fine-tuned on each downstream task's demos and evaluated in
closed loop in So101Env over the task's initial states with the env's partial-credit `score`
(0 / 0.5 / 1 for pick-and-place and stacking, quarters for sorting). Protocol choices:

  * subsets: fraction f takes round(f x n) demos of EVERY pretraining task (at least one), drawn
    by a seeded permutation: uniform within a task and every task kept (the paper's "sampled
    uniformly and maintained task diversity");
  * pretraining steps are proportional to the subset (equal epochs): round(f x pretrain_steps);
    fine-tuning is a fixed `finetune_steps` for every variant (the paper's 20k for adaptation);
  * fine-tuning starts from the pretrained weights with a fresh optimizer, action normalisation
    refitted on the fine-tuning demos;
  * the SO-101's 4:3 frames are letterboxed to a square and resized to the policy's image size
    (`square_frames`), identically in training and in the rollout.

Reported: the mean per-episode score per (variant, task) in %, with a 95 % confidence interval
from the normal approximation of the mean, mean +- 1.96 x s / sqrt(n) (s: sample standard
deviation, ddof = 1, of the n per-episode scores); the Average column is the mean of the task
means with half-width 1.96 x sqrt(sum_i s_i^2 / n_i) / n_tasks (independent tasks).

Every run is resumable: a finished training run is recognised by its checkpoint at the final
step, a finished evaluation by its JSON (`<out>/eval/<variant>__<task>.json`), and is skipped.

Full run (GPU; demos from `arvla so101-collect --tasks all --n-demos 50 --out data/so101`):

    arvla pretrain-scale --demos data/so101 --out runs/pretrain_scale --preset default \\
        --fractions 0,0.1,0.25,0.5,1 --pretrain-steps 20000 --finetune-steps 20000 --episodes 50 \\
        --backend mjx

Outputs: `<out>/pretrain_scale.json` and `<out>/pretrain_scale.md` (Table 1 layout).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax.agents import policy_agent
from arvla_jax.demos import read_demos
from arvla_jax.evaluate import compile_rollout
from arvla_jax.experiments import so101_collect
from arvla_jax.language import DEFAULT_ENCODER, get_encoder
from arvla_jax.train import CheckpointSpec, LogSpec, TrainConfig, TrainState, make_optimizer, make_train_step
from arvla_jax.train import prepare_dataset, train_loop
from envs import rollout as rollout_lib
from envs.env import camera_key
from envs.errors import ArvlaError
from envs.fileio import atomic_write, write_json
from envs.so101 import tasks as hm

Z_95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
COLUMN_TITLES = {"pick_place_cup": "Pick and Place", "stack_blocks": "Stacking", "sort_blocks": "Sorting"}
CAMERAS = ("top", "side")  # -> policy camera slots 0, 1 (agentview_rgb, eye_in_hand_rgb in the demo files)


@dataclasses.dataclass(frozen=True)
class PretrainScaleConfig:
    fractions: tuple[float, ...] = (0.0, 0.1, 0.25, 0.5, 1.0)  # shares of the pretraining demos
    pretrain_tasks: tuple[str, ...] = hm.TABLE2_TASKS  # the 15 HeteroMotion tasks
    downstream_tasks: tuple[str, ...] = hm.DOWNSTREAM_TASKS  # fine-tune + evaluate each
    pretrain_steps: int = 20_000  # optimizer steps at 100 %; fraction f gets round(f x this)
    finetune_steps: int = 20_000  # per (variant, downstream task)
    batch_size: int = 64  # windows per step
    learning_rate: float = 3e-4  # peak AdamW rate, both stages
    n_finetune_demos: int = 50  # demos of the downstream task used for fine-tuning
    eval_episodes: int = 50  # initial states 0..n-1 of the task's table
    policy: str = "default"  # "default" or "tiny" ARVLATConfig
    encoder: str = DEFAULT_ENCODER  # instruction encoder ("minilm"; "hash" needs no weights)
    backend: str = "c"  # So101Env physics for evaluation: "c" (CPU) or "mjx" (GPU)
    seed: int = 0

    @classmethod
    def tiny(cls) -> "PretrainScaleConfig":
        return cls(fractions=(0.0, 1.0), downstream_tasks=("pick_place_cup",), pretrain_steps=4, finetune_steps=3,
                   batch_size=4, n_finetune_demos=2, eval_episodes=2, policy="tiny")


def policy_config(cfg: PretrainScaleConfig) -> policy_lib.ARVLATConfig:
    base = policy_lib.ARVLATConfig.tiny() if cfg.policy == "tiny" else policy_lib.ARVLATConfig()
    return dataclasses.replace(base, action_dim=6, proprio_dim=6, n_cameras=2)


def variant_name(fraction: float) -> str:
    return f"pt{int(round(100 * fraction)):03d}"


# ------------------------------------------------------------------------------------ statistics


def mean_ci95(scores) -> dict:
    """Mean of per-episode scores and its 95 % normal-approximation interval (ddof = 1)."""
    x = np.asarray(scores, np.float64)
    if x.size == 0:
        raise ArvlaError("mean_ci95: no scores")
    mean = float(x.mean())
    se = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0
    return {"mean": mean, "se": se, "ci_low": mean - Z_95 * se, "ci_high": mean + Z_95 * se, "n": int(x.size)}


def average_ci95(cells: list[dict]) -> dict:
    """Mean of task means; half-width from their standard errors (independent tasks)."""
    mean = float(np.mean([c["mean"] for c in cells]))
    se = math.sqrt(sum(c["se"] ** 2 for c in cells)) / len(cells)
    return {"mean": mean, "se": se, "ci_low": mean - Z_95 * se, "ci_high": mean + Z_95 * se,
            "n": int(sum(c["n"] for c in cells))}


def build_table(scores: dict, fractions, tasks) -> dict:
    """scores[variant][task] = per-episode scores -> {"rows": [...], "markdown": str}."""
    rows = []
    for f in fractions:
        v = variant_name(f)
        cells = {t: mean_ci95(scores[v][t]) for t in tasks}
        rows.append({"variant": v, "fraction": f, "cells": cells, "average": average_ci95(list(cells.values()))})
    titles = [COLUMN_TITLES.get(t, t) for t in tasks]
    lines = ["| Model Configuration | " + " | ".join(titles) + " | Average |",
             "|---|" + "---|" * (len(tasks) + 1)]

    def fmt(c):
        return f"{100 * c['mean']:.1f} ± {100 * Z_95 * c['se']:.1f}"

    for r in rows:
        label = f"ARVLAT ({100 * r['fraction']:g}% Pre-trained)"
        lines.append(f"| {label} | " + " | ".join(fmt(r["cells"][t]) for t in tasks) + f" | {fmt(r['average'])} |")
    lines += ["", "Mean per-episode score (%, the env's partial credit) ± the 95 % CI half-width "
              "(normal approximation, 1.96 s / sqrt(n), ddof = 1)."]
    return {"rows": rows, "markdown": "\n".join(lines)}


# ------------------------------------------------------------------------------------ frames


def square_frames(images: jax.Array, size: int) -> jax.Array:
    """uint8 [..., H, W, 3] -> uint8 [..., size, size, 3]: zero-letterboxed to a square, then resized."""
    images = jnp.asarray(images)
    h, w = images.shape[-3], images.shape[-2]
    side = max(h, w)
    pad = [(0, 0)] * (images.ndim - 3) + [((side - h) // 2, side - h - (side - h) // 2),
                                          ((side - w) // 2, side - w - (side - w) // 2), (0, 0)]
    images = jnp.pad(images, pad)
    if side == size:
        return images
    lead = images.shape[:-3]
    out = jax.image.resize(images.astype(jnp.float32), (*lead, size, size, 3), "bilinear")
    return jnp.clip(jnp.round(out), 0, 255).astype(jnp.uint8)


def squared_episodes(episodes, size: int):
    """Host side: every episode's two camera slots through `square_frames`."""
    _square = jax.jit(square_frames, static_argnums=1)
    return [dataclasses.replace(e, agentview_rgb=np.asarray(_square(e.agentview_rgb, size)),
                                eye_in_hand_rgb=np.asarray(_square(e.eye_in_hand_rgb, size))) for e in episodes]


# ------------------------------------------------------------------------------------ data


def load_task_demos(demo_dir: str, task: str):
    path = os.path.join(demo_dir, f"{task}.hdf5")
    demos = read_demos(path)
    if demos.env_args.get("robot") != "so101" or not demos.env_args.get("rendered", True):
        raise ArvlaError(f"{path}: needs rendered SO-101 demos (env_args robot=so101, rendered=true); "
                         f"got robot={demos.env_args.get('robot')!r}, rendered={demos.env_args.get('rendered')!r}")
    return demos


def subset_indices(n: int, fraction: float, seed: int, task_index: int) -> np.ndarray:
    """round(fraction x n) demo indices (at least 1 when fraction > 0), a seeded uniform draw."""
    if fraction <= 0:
        return np.zeros(0, np.int64)
    k = min(n, max(1, int(round(fraction * n))))
    perm = np.random.default_rng([seed, task_index]).permutation(n)
    return np.sort(perm[:k])


# ------------------------------------------------------------------------------------ training


def fit(run_dir: str, episodes, instructions, task_ids, *, policy_cfg, steps: int, cfg: PretrainScaleConfig,
        encoder, init_params=None, progress: bool = True, mesh=None) -> dict:
    """Behaviour cloning on `episodes` (`train.train_loop`), from `init_params` or a random init;
    skipped when `run_dir` holds a checkpoint at `steps` (any other step is not resumed: the run
    starts over). `mesh`: the batch split over its devices. Returns params, stats."""
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    config = {"policy": dataclasses.asdict(policy_cfg), "steps": steps, "encoder": encoder.name,
              "instructions": list(instructions)}
    template = policy_lib.init(jax.random.PRNGKey(cfg.seed), policy_cfg)
    if ckpt_lib.latest_step(ckpt_dir) == steps:
        _, params, _, _, extras = ckpt_lib.load_checkpoint(ckpt_dir, expected_config=config, params_template=template)
        return {"params": params, "stats": norm_lib.from_dict(extras["action_stats"]), "skipped": True}
    train_cfg = TrainConfig(steps=steps, batch_size=cfg.batch_size, learning_rate=cfg.learning_rate,
                            warmup_steps=min(500, max(1, steps // 10)), seed=cfg.seed)
    ds, stats = prepare_dataset(episodes, policy_cfg, task_ids=task_ids, proprio="joints")  # 6-D: no passthrough
    lang_table = jnp.asarray(encoder.encode(list(instructions)), jnp.float32)
    optimizer = make_optimizer(train_cfg)
    params = template if init_params is None else init_params
    key = jax.random.PRNGKey(cfg.seed + 1)
    name = os.path.basename(run_dir)
    log = LogSpec(500, bar=None, name=f"{run_dir}: training",
                  on_log=(lambda s, m: print(f"  {name} step {s}/{steps} loss {m['loss']:.4f}", flush=True))
                  if progress else None)
    ckpt = CheckpointSpec(ckpt_dir, config, lambda m: {"action_stats": norm_lib.to_dict(stats), "final_loss": m["loss"]})
    out = train_loop(jax.jit(make_train_step(policy_cfg, optimizer, train_cfg.batch_size, mesh)),
                     TrainState(0, params, optimizer.init(params)), (ds, lang_table), steps=steps,
                     key_for=lambda s: jax.random.fold_in(key, s), log=log, ckpt=ckpt, progress=False, mesh=mesh)
    return {"params": out.state.params, "stats": stats, "skipped": False, "final_loss": out.final.get("loss"),
            "train_wall_s": out.compile_s + out.wall_s}


# ------------------------------------------------------------------------------------ rollout


def make_policy_rollout(env, policy_cfg, max_steps: int):
    """`rollout(params, stats, lang_emb [Dl], init_indices [B]) -> dict` (jit at the call site).

    The policy (`arvla_jax.agents.policy_agent`, fed the top and side cameras through
    `square_frames` and `proprio`, the joints) in So101Env ("joint" actions): one
    `envs.rollout.rollout` per episode, vmapped; an episode stops (its world freezes) at the first
    success. Returns score [B] (the env's running partial credit), success [B], length [B],
    nan_action [B], healthy [B] (envs.rollout's world health).
    """
    def frame(obs):
        images = jnp.stack([obs[camera_key(c)] for c in CAMERAS], 0)  # (C, H, W, 3)
        return square_frames(images, policy_cfg.image_size), obs["proprio"]

    def one_world(params, stats, lang_emb, init_index):
        agent = policy_agent(params, policy_cfg, stats, lang_emb, frame)
        traj = rollout_lib.rollout(env, agent, env.reset_to(init_index), max_steps, stop_on_success=True)
        return {"score": traj.final.info["score"], "success": traj.success, "length": traj.length,
                "nan_action": traj.nan_action, "healthy": traj.healthy}

    def rollout(params, stats, lang_emb, init_indices):
        return jax.vmap(lambda i: one_world(params, stats, lang_emb, i))(init_indices)

    return rollout


def make_evaluator(task: str, policy_cfg, encoder, n_episodes: int, *, width: int, height: int,
                   backend: str = "c", mesh=None):
    """`evaluate(params, stats) -> row` over initial states 0..n-1 (`mesh`: split over its devices,
    padded, the padding never scored). The rollout goes through
    `arvla_jax.evaluate.compile_rollout` (compiled once, on the first call, whose row carries
    `compile_s`; NaN/inf actions refused) and serves every checkpoint; the row is the scoring:
    per-episode scores, `mean_ci95`, success rate, mean length (these three over the healthy
    episodes; `unhealthy_episodes` lists the others), wall time, device."""
    env = so101_collect.make_env(task, render=True, width=width, height=height, backend=backend)
    n = min(n_episodes, int(env.init_qpos.shape[0]))
    lang = jnp.asarray(encoder.encode([env.task.language])[0], jnp.float32)
    run = compile_rollout(make_policy_rollout(env, policy_cfg, env.task.max_steps), nan_context=f"task {task!r}",
                          mesh=mesh)

    def evaluate(params, stats) -> dict:
        result, timing = run(params, stats, lang, jnp.arange(n))
        result = jax.device_get(result)
        scores = np.asarray(result["score"], np.float64)
        ok = np.asarray(result["healthy"], bool)
        if not ok.any():
            raise ArvlaError(f"every episode of task {task!r} broke its physics (envs.rollout's world health)")
        row = {"compile_s": timing["compile_s"]} if "compile_s" in timing else {}
        row.update({"task": task, "episodes": n, "scores": scores.tolist(), **mean_ci95(scores[ok]),
                    "success_rate": float(np.mean(result["success"][ok])),
                    "mean_length": float(np.mean(result["length"][ok])), "unhealthy": int((~ok).sum()),
                    "unhealthy_episodes": np.nonzero(~ok)[0].tolist(),
                    "wall_s": timing["wall_s"], "device": str(jax.devices()[0].device_kind)})
        return row

    return evaluate


# ------------------------------------------------------------------------------------ driver


def run(demo_dir: str, out_dir: str, cfg: PretrainScaleConfig = PretrainScaleConfig(), *,
        progress: bool = True, mesh=None) -> dict:
    """The whole study (host loop over variants and tasks); writes JSON + markdown into `out_dir`.
    `mesh`: every training batch and evaluation's worlds split over its devices."""
    policy_cfg = policy_config(cfg)
    encoder = get_encoder(cfg.encoder, dim=policy_cfg.lang_dim)
    os.makedirs(os.path.join(out_dir, "eval"), exist_ok=True)
    pre = {t: load_task_demos(demo_dir, t) for t in cfg.pretrain_tasks} if any(f > 0 for f in cfg.fractions) else {}
    down = {t: load_task_demos(demo_dir, t) for t in cfg.downstream_tasks}
    width, height = next(iter(down.values())).env_args["image_size"]
    pre_instructions = [pre[t].instruction for t in cfg.pretrain_tasks] if pre else []
    scores, runs, evaluators = {}, [], {}
    for fraction in cfg.fractions:
        v = variant_name(fraction)
        scores[v] = {}
        init_params = None
        if fraction > 0:
            episodes, task_ids = [], []
            for i, t in enumerate(cfg.pretrain_tasks):
                idx = subset_indices(len(pre[t].episodes), fraction, cfg.seed, i)
                episodes += [pre[t].episodes[j] for j in idx]
                task_ids += [i] * len(idx)
            steps = max(1, int(round(fraction * cfg.pretrain_steps)))
            if progress:
                print(f"{v}: pretraining on {len(episodes)} demos of {len(pre)} tasks, {steps} steps", flush=True)
            out = fit(os.path.join(out_dir, v, "pretrain"), squared_episodes(episodes, policy_cfg.image_size),
                      pre_instructions, task_ids, policy_cfg=policy_cfg, steps=steps, cfg=cfg, encoder=encoder,
                      progress=progress, mesh=mesh)
            init_params = out["params"]
            runs.append({"variant": v, "stage": "pretrain", "demos": len(episodes), "steps": steps,
                         "skipped": out["skipped"], "final_loss": out.get("final_loss")})
        for task in cfg.downstream_tasks:
            eval_path = os.path.join(out_dir, "eval", f"{v}__{task}.json")
            if os.path.exists(eval_path):
                with open(eval_path) as f:
                    scores[v][task] = json.load(f)["scores"]
                continue
            demos = down[task].episodes[: cfg.n_finetune_demos]
            if progress:
                print(f"{v}: fine-tuning on {len(demos)} demos of {task}, {cfg.finetune_steps} steps", flush=True)
            out = fit(os.path.join(out_dir, v, f"finetune_{task}"), squared_episodes(demos, policy_cfg.image_size),
                      [down[task].instruction], [0] * len(demos), policy_cfg=policy_cfg, steps=cfg.finetune_steps,
                      cfg=cfg, encoder=encoder, init_params=init_params, progress=progress, mesh=mesh)
            runs.append({"variant": v, "stage": f"finetune_{task}", "demos": len(demos),
                         "steps": cfg.finetune_steps, "skipped": out["skipped"], "final_loss": out.get("final_loss")})
            if task not in evaluators:
                evaluators[task] = make_evaluator(task, policy_cfg, encoder, cfg.eval_episodes, width=width,
                                                  height=height, backend=cfg.backend, mesh=mesh)
            row = evaluators[task](out["params"], out["stats"])
            row.update(variant=v, fraction=fraction)
            write_json(eval_path, row)
            scores[v][task] = row["scores"]
            if progress:
                print(f"{v} {task}: score {100 * row['mean']:.1f} % "
                      f"[{100 * row['ci_low']:.1f}, {100 * row['ci_high']:.1f}] over {row['episodes']} episodes",
                      flush=True)
    table = build_table(scores, cfg.fractions, cfg.downstream_tasks)
    result = {"config": dataclasses.asdict(cfg), "policy": dataclasses.asdict(policy_cfg),
              "ci_method": "normal approximation: mean +- 1.96 * std(ddof=1) / sqrt(n) of per-episode scores; "
                           "Average: mean of task means, se = sqrt(sum se_i^2) / n_tasks",
              "device": str(jax.devices()[0].device_kind), "rows": table["rows"], "runs": runs,
              "scores": scores, "markdown": table["markdown"]}
    write_json(os.path.join(out_dir, "pretrain_scale.json"), result)
    with atomic_write(os.path.join(out_dir, "pretrain_scale.md")) as tmp:
        with open(tmp, "w") as f:
            f.write("# Pretraining scale (HeteroMotion Table 1 layout)\n\n" + table["markdown"] + "\n")
    return result
