"""SpinVLA's ablation (paper Table 2) and the LoRA adaptation experiment (paper §3.6), rerunnable.

`run_ablation` trains one policy per (row, seed) with SpinVLA's one-step objective, each row
with some lambdas at 0, and evaluates every checkpoint in distribution and under visual
perturbations; `ablation_table` prints mean +- std over seeds in Table 2's layout. Every row
computes all three terms (zero-weighted where ablated) with the same augmentations: only the
loss weights differ, as in the paper's ablation. That makes every run the same program with
different arguments, so all of them train together as one `vmap`ped step (`train_stacked`).

`run_adaptation` takes a trained policy, collects a few demonstrations under a perturbed look
and fine-tunes LoRA adapters on them, plainly and with spectral projection of the action-head
adapter's updates (`lora.spectral_projector` through the bank of the ORIGINAL demonstrations),
then evaluates both, and the unadapted policy, under the perturbation and in distribution.

Both are resumable: each run's training checkpoints, and each evaluation's JSON, are kept in its
directory and skipped when present.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import lora as lora_lib
from arvla_jax import normalize as norm_lib
from arvla_jax import optim
from arvla_jax import policy as policy_lib
from arvla_jax import spectral
from arvla_jax import spin_train
from arvla_jax import tb_log
from arvla_jax.data import demo_set_digest, sample_batch
from arvla_jax.evaluate import make_evaluator
from arvla_jax.train import (CheckpointSpec, LogSpec, TrainState, load_policy, make_optimizer, make_schedule,
                             prepare_dataset, restore, run_config, train_loop)
from envs.errors import ArvlaError
from envs.fileio import write_json

# (key, Table 2 label, lambdas set to 0)
ABLATION_ROWS = (
    ("full", "SpinVLA (full)", ()),
    ("no_infonce", "w/o InfoNCE (λ1 = 0)", ("lambda_infonce",)),
    ("no_consist", "w/o consistency (λ2 = 0)", ("lambda_consist",)),
    ("no_temporal", "w/o temporal (λ3 = 0)", ("lambda_temporal",)),
    ("no_reg", "w/o any regularization", ("lambda_infonce", "lambda_consist", "lambda_temporal")),
)
CONDITION_LABELS = {"none": "in distribution", "color": "colour shift", "light": "lighting shift",
                    "camera": "camera shift", "distractor": "distractors", "paraphrase": "paraphrased"}


def row_config(spin, zeroed) -> object:
    """The SpinTrainConfig of an ablation row: the given lambdas at 0, every term still computed."""
    reg = dataclasses.replace(spin.reg, use_infonce=True, use_consist=True, use_temporal=True,
                              **{name: 0.0 for name in zeroed})
    return dataclasses.replace(spin, reg=reg)


def _cached_eval(path, evaluate, params, stats, condition, seed, name):
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    row, _ = evaluate(params, stats, condition, seed, policy_name=name)
    write_json(path, row)
    return row


def train_stacked(run_dir: str, episodes, *, policy_cfg, train_cfg, spin, runs, instructions, task_name: str,
                  encoder, progress: bool = True, mesh=None) -> dict:
    """Train every run of `runs` ([(row key, seed, zeroed lambdas)]) at once: ONE jitted step
    `vmap`ped over the runs (their params, optimizer states, keys and lambdas), so a GPU trains
    all ablation rows and seeds in the time of a few; `mesh` splits every run's batch over its
    devices, the stacked state replicated (`train_loop`). The stacked state checkpoints under
    `run_dir/stacked/` (interrupt and rerun to resume; as in `train.train`, a resume with other
    demos or other action statistics is refused before anything is written); at the end every run
    is saved as an ordinary SpinVLA run directory `run_dir/<row>/seed<k>/` that `arvla eval` opens."""
    all_on = row_config(spin, ())
    ds, stats = prepare_dataset(episodes, policy_cfg)
    seeds = [seed for _, seed, _ in runs]
    init_keys = jnp.stack([jax.random.split(jax.random.PRNGKey(s), 3)[1] for s in seeds])  # as train() draws them
    step_keys = jnp.stack([jax.random.PRNGKey(1000 + 7919 * i + s) for i, s in enumerate(seeds)])  # [R, 2]
    optimizer = make_optimizer(train_cfg)
    params = jax.vmap(lambda k: spin_train.init_params(k, policy_cfg, all_on))(init_keys)
    config = {"runs": [[k, s] for k, s, _ in runs], "policy": dataclasses.asdict(policy_cfg),
              "spinvla": dataclasses.asdict(spin), "task": task_name}
    extras = {"action_stats": norm_lib.to_dict(stats), "instructions": list(instructions),
              "demo_set": demo_set_digest(episodes)}
    ckpt = CheckpointSpec(os.path.join(run_dir, "stacked"), config, extras, every=train_cfg.ckpt_every,
                          resume_message="resuming the stacked ablation runs from step {step}",
                          resume_checks=("demo_set", "action_stats"))
    state = restore(ckpt, params, jax.vmap(optimizer.init)(params))
    text_emb, reg, bank = spin_train.prepare_inputs(all_on, episodes, stats, instructions, encoder,
                                                    key=jax.random.PRNGKey(train_cfg.seed), cache_dir=run_dir)
    weights = jnp.asarray(np.stack([spin_train.weights_of(row_config(spin, z).reg) for _, _, z in runs]))  # [R, 3]
    step = spin_train.make_spin_train_step(policy_cfg, all_on, optimizer, train_cfg.batch_size, mesh)
    reg_axes = reg._replace(**{f: None for f in reg._fields if f != "weights"}, weights=0)
    vstep = jax.jit(jax.vmap(step, in_axes=(0, 0, None, None, reg_axes, 0)))
    log = LogSpec(train_cfg.log_every, os.path.join(run_dir, "stacked_train_log.jsonl"), bar=f"train {len(runs)} runs",
                  learning_rate=make_schedule(train_cfg))
    out = train_loop(vstep, state, (ds, text_emb, reg._replace(weights=weights)), steps=train_cfg.steps,
                     key_for=lambda s: jax.vmap(lambda k: jax.random.fold_in(k, s))(step_keys), log=log, ckpt=ckpt,
                     progress=progress, mesh=mesh)
    _export_runs(run_dir, out.state, runs, spin=spin, policy_cfg=policy_cfg, train_cfg=train_cfg,
                 task_name=task_name, encoder_name=encoder.name, extras=extras)
    return {"runs": len(runs), "runs_order": [[k, s] for k, s, _ in runs], "steps": train_cfg.steps,
            "compile_s": out.compile_s, "train_wall_s": out.wall_s,
            "samples_per_s": out.samples_per_s(train_cfg.batch_size * len(runs)),
            "bank_k_star": int(bank.k_star), "log": log.path}


def _export_runs(run_dir: str, state: TrainState, runs, *, spin, policy_cfg, train_cfg, task_name: str,
                 encoder_name: str, extras: dict) -> None:
    """Every stacked run as an ordinary SpinVLA run directory `run_dir/<row>/seed<k>/`."""
    for r, (key, seed, zeroed) in enumerate(runs):
        rdir = os.path.join(run_dir, key, f"seed{seed}")
        run_cfg = run_config(policy_cfg, [task_name], encoder_name, row_config(spin, zeroed))
        write_json(os.path.join(rdir, "run_config.json"),
                   {**run_cfg, "train": dataclasses.asdict(dataclasses.replace(train_cfg, seed=seed))})
        params, opt_state = jax.tree.map(lambda x: x[r], (state.params, state.opt_state))
        ckpt_lib.save_checkpoint(os.path.join(rdir, "checkpoints"), train_cfg.steps, params=params,
                                 opt_state=opt_state, config=run_cfg, extras=extras)


def run_ablation(run_dir: str, env, episodes, *, policy_cfg, train_cfg, spin, seeds=(0, 1, 2),
                 conditions=("none", "color", "light"), n_episodes: int = 50, encoder, rows=None,
                 eval_seed: int = 0, progress: bool = True, mesh=None) -> dict:
    """Train (all runs stacked, `train_stacked`) and evaluate every (row, seed); returns the
    results, the Table 2 markdown and timings. `mesh`: training batches and evaluation worlds
    split over its devices (the padding worlds never counted)."""
    rows = ABLATION_ROWS if rows is None else tuple(r for r in ABLATION_ROWS if r[0] in rows)
    if not rows:
        raise ArvlaError(f"no ablation rows selected; valid rows: {', '.join(r[0] for r in ABLATION_ROWS)}")
    instructions = [env.task.instruction]
    t0 = time.perf_counter()
    runs = [(key, seed, zeroed) for seed in seeds for key, _, zeroed in rows]
    todo = [r for r in runs
            if ckpt_lib.latest_step(os.path.join(run_dir, r[0], f"seed{r[1]}", "checkpoints")) != train_cfg.steps]
    train_summary = None
    if todo:
        print(f"-- ablation: training {len(todo)} runs together ({len(rows)} rows x seeds {list(seeds)})")
        train_summary = train_stacked(run_dir, episodes, policy_cfg=policy_cfg, train_cfg=train_cfg, spin=spin,
                                      runs=todo, instructions=instructions, task_name=env.task.name,
                                      encoder=encoder, progress=progress, mesh=mesh)
        write_json(os.path.join(run_dir, "train_summary.json"), train_summary)
    train_s = time.perf_counter() - t0
    evaluate = make_evaluator(env, policy_cfg, encoder, n_episodes, mesh=mesh)
    labels = {k: label for k, label, _ in ABLATION_ROWS}
    results = []
    for key, seed, _ in runs:  # seed-major: an interrupted evaluation already holds every row of the first seeds
        rdir = os.path.join(run_dir, key, f"seed{seed}")
        params, stats, _, _ = load_policy(rdir, policy_cfg)
        for condition in conditions:
            row = _cached_eval(os.path.join(rdir, f"eval_{condition}.json"), evaluate, params, stats,
                               condition, eval_seed, key)
            results.append({"row": key, "label": labels[key], "seed": seed, "condition": condition,
                            "success_rate": row["success_rate"], "episodes": row["episodes"],
                            "device": row["device"]})
            tb_log.log_scalars(run_dir, "eval", train_cfg.steps,
                               {f"success_rate/{key}/seed{seed}/{condition}": row["success_rate"]})
            print(f"   {labels[key]:<28} seed {seed} {CONDITION_LABELS.get(condition, condition):<16} "
                  f"{100 * row['success_rate']:5.1f}%")
    table = ablation_table(results, [r[0] for r in rows], list(conditions), task=env.task.name)
    out = {"task": env.task.name, "seeds": list(seeds), "conditions": list(conditions), "n_episodes": n_episodes,
           "train": dataclasses.asdict(train_cfg), "spinvla": dataclasses.asdict(spin),
           "policy": dataclasses.asdict(policy_cfg), "results": results, "table": table,
           "train_summary": train_summary, "train_s": train_s, "eval_s": time.perf_counter() - t0 - train_s,
           "device": str(jax.devices()[0].device_kind), "wall_s": time.perf_counter() - t0}
    write_json(os.path.join(run_dir, "ablation.json"), out)
    with open(os.path.join(run_dir, "ablation.md"), "w") as f:
        f.write(table + "\n")
    return out


def mean_std(values) -> str:
    """Success fractions as "mean ± sample std" in percent (std 0 for one value)."""
    v = 100 * np.asarray(values, np.float64)
    std = v.std(ddof=1) if v.size > 1 else 0.0
    return f"{v.mean():.1f} ± {std:.1f}"


def suites_table(results) -> str:
    """Markdown, Table 1's layout: configurations x tasks (LIBERO's suites in their order), one
    table per condition, success % as mean ± std over seeds."""
    suite_order = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")

    def order(task):
        suite = task.split("/")[0]
        return (suite_order.index(suite) if suite in suite_order else len(suite_order), task)

    tasks = sorted({r["task"] for r in results}, key=order)
    rows = [k for k, _, _ in ABLATION_ROWS if any(r["row"] == k for r in results)]
    labels = {k: label for k, label, _ in ABLATION_ROWS}
    lines = []
    for c in [c for c in CONDITION_LABELS if any(r["condition"] == c for r in results)]:
        lines += [f"**{CONDITION_LABELS[c]}**", "", "| Configuration | " + " | ".join(tasks) + " |",
                  "|" + "---|" * (len(tasks) + 1)]
        for key in rows:
            cells = [labels[key]]
            for t in tasks:
                vals = [r["success_rate"] for r in results if (r["row"], r["condition"], r["task"]) == (key, c, t)]
                cells.append(mean_std(vals) if vals else "–")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    seeds = sorted({r["seed"] for r in results})
    episodes = sorted({r["episodes"] for r in results})
    devices = sorted({r["device"] for r in results})
    lines.append(f"Success rate (%) over {'/'.join(map(str, episodes))} episodes per seed; mean ± sample std over "
                 f"seeds {seeds}. Device: {', '.join(devices)}.")
    return "\n".join(lines)


def ablation_table(results, row_keys, conditions, task: str) -> str:
    """Markdown, Table 2's layout: one row per configuration, success % as mean ± std over seeds."""
    labels = {k: label for k, label, _ in ABLATION_ROWS}
    head = ["Configuration"] + [f"{task} {CONDITION_LABELS.get(c, c)}" for c in conditions]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in row_keys:
        cells = [labels[key]]
        for c in conditions:
            vals = [r["success_rate"] for r in results if r["row"] == key and r["condition"] == c]
            cells.append(mean_std(vals) if vals else "–")
        lines.append("| " + " | ".join(cells) + " |")
    seeds = sorted({r["seed"] for r in results})
    n = results[0]["episodes"] if results else 0
    lines.append(f"\nSuccess rate (%) over {n} episodes per seed; mean ± sample std over seeds {seeds}.")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# LoRA adaptation


@dataclasses.dataclass(frozen=True)
class AdaptConfig:
    steps: int = 500  # optimizer steps of LoRA fine-tuning
    batch_size: int = 32  # paper appendix A
    learning_rate: float = 5e-4  # paper appendix A
    weight_decay: float = 0.01
    clip_norm: float = 1.0
    traj_len: int = 32  # T of the bank whose action subspace spectral LoRA keeps the head in
    dtw_radius: int = 10

    @classmethod
    def tiny(cls) -> "AdaptConfig":
        return cls(steps=20, batch_size=8, traj_len=8)


def _adapt_optimizer(cfg: AdaptConfig, projector_fn=None) -> optim.GradientTransformation:
    parts = [optim.clip_by_global_norm(cfg.clip_norm)]
    if projector_fn is not None:
        parts.append(lora_lib.spectral_projection(projector_fn))
    parts.append(optim.adamw(cfg.learning_rate, weight_decay=cfg.weight_decay))
    if projector_fn is not None:  # after adamw too: Adam's per-coordinate scaling leaves the subspace
        parts.append(lora_lib.spectral_projection(projector_fn))
    return optim.chain(*parts)


def _lora_step(ds, base_params, lang_emb, *, policy_cfg, lora_cfg, optimizer, batch_size: int):
    """`step(lora_params, opt_state, key) -> (lora_params, opt_state, {"loss"})`, jitted; the frozen
    base, the dataset and the instruction embedding are closed over."""
    loss_fn = lora_lib.make_lora_loss(policy_lib.loss_fn, lora_cfg)

    @jax.jit
    def step(lora_params, opt_state, key):
        k_batch, k_drop = jax.random.split(key)
        batch = sample_batch(ds, k_batch, batch_size, policy_cfg.action_horizon)
        lang = jnp.broadcast_to(lang_emb, (batch_size, lang_emb.shape[-1]))

        def loss(lp):
            return loss_fn(lp, base_params, policy_cfg, batch["images"], batch["proprio"], lang, batch["actions"],
                           lora_key=k_drop)

        (value, _), grads = jax.value_and_grad(loss, has_aux=True)(lora_params)
        updates, opt_state = optimizer.update(grads, opt_state, lora_params)
        return optim.apply_updates(lora_params, updates), opt_state, {"loss": value}

    return step


def chunk_basis(action_basis, policy_cfg) -> np.ndarray:
    """`lora.chunk_action_basis` for the policy's head layout (position, rotation, gripper)."""
    if policy_cfg.action_dim != 7 or policy_cfg.action_space != "axis_angle":
        raise ArvlaError("spectral LoRA's action subspace is for the 7-D axis-angle action; the policy has "
                         f"action_dim={policy_cfg.action_dim}, action_space={policy_cfg.action_space!r}")
    return lora_lib.chunk_action_basis(action_basis, policy_cfg.action_horizon, (3, 3, 1))


def fine_tune_lora(base_params, stats, episodes, lang_emb, *, policy_cfg, lora_cfg, adapt_cfg: AdaptConfig,
                   projector_fn=None, seed: int = 0):
    """LoRA on `episodes` (BC loss, base action normalisation), frozen base: -> (lora params, losses),
    the loss every 50 steps and at the last."""
    ds, _ = prepare_dataset(episodes, policy_cfg, stats=stats)
    key, init_key = jax.random.split(jax.random.PRNGKey(seed))
    lora_params = lora_lib.lora_init(init_key, base_params, lora_cfg)
    tx = _adapt_optimizer(adapt_cfg, projector_fn)
    step = _lora_step(ds, base_params, lang_emb, policy_cfg=policy_cfg, lora_cfg=lora_cfg, optimizer=tx,
                      batch_size=adapt_cfg.batch_size)
    losses = []
    log = LogSpec(50, bar="LoRA", on_log=lambda _, m: losses.append(m["loss"]), name="LoRA fine-tuning")
    out = train_loop(step, TrainState(0, lora_params, tx.init(lora_params)), (), steps=adapt_cfg.steps,
                     key_for=lambda i: jax.random.fold_in(key, i), log=log)
    return out.state.params, losses


def run_adaptation(run_dir: str, env, base_run: str, base_episodes, target_episodes, *, policy_cfg,
                   adapt_cfg: AdaptConfig, lora_cfg, encoder, condition: str, seeds=(0, 1, 2),
                   n_episodes: int = 50, eval_seed: int = 0) -> dict:
    """Plain vs spectral LoRA from `base_run`'s policy on demos under `condition`; see the module doc."""
    base_params, stats, _, _ = load_policy(base_run, policy_cfg)
    lora_cfg = dataclasses.replace(lora_cfg, action_head=True)  # both variants adapt the head; one projects it
    base_actions = [np.asarray(norm_lib.normalize(stats, jnp.asarray(e.actions, jnp.float32))) for e in base_episodes]
    bank = spectral.build_bank(base_actions, T=adapt_cfg.traj_len, radius=adapt_cfg.dtw_radius,
                               key=jax.random.PRNGKey(0), cache_dir=run_dir)
    action_basis = lora_lib.action_subspace(bank.basis, adapt_cfg.traj_len, 7)
    # a chunked head predicts H actions: every step's 7 outputs are held to the same subspace
    projector = lora_lib.spectral_projector(chunk_basis(action_basis, policy_cfg))
    lang = jnp.asarray(encoder.encode([env.task.instruction])[0], jnp.float32)
    evaluate = make_evaluator(env, policy_cfg, encoder, n_episodes)
    conditions = (condition, "none")
    results = []
    for c in conditions:
        row = _cached_eval(os.path.join(run_dir, f"base_eval_{c}.json"), evaluate, base_params, stats, c,
                           eval_seed, "base")
        results.append({"variant": "base", "seed": None, "condition": c, "success_rate": row["success_rate"],
                        "episodes": row["episodes"], "device": row["device"]})
    for variant, proj in (("lora", None), ("spectral_lora", projector)):
        for seed in seeds:
            vdir = os.path.join(run_dir, variant, f"seed{seed}")
            os.makedirs(vdir, exist_ok=True)
            merged_path = os.path.join(vdir, "done.json")
            if all(os.path.exists(os.path.join(vdir, f"eval_{c}.json")) for c in conditions):
                params = None
            else:
                print(f"-- adaptation: {variant}, seed {seed}")
                lora_params, losses = fine_tune_lora(base_params, stats, target_episodes, lang, policy_cfg=policy_cfg,
                                                     lora_cfg=lora_cfg, adapt_cfg=adapt_cfg, projector_fn=proj,
                                                     seed=seed)
                params = lora_lib.merge(base_params, lora_params, lora_cfg)
                write_json(merged_path, {"losses": losses, "variant": variant, "seed": seed})
            for c in conditions:
                row = _cached_eval(os.path.join(vdir, f"eval_{c}.json"), evaluate, params, stats, c, eval_seed,
                                   variant)
                results.append({"variant": variant, "seed": seed, "condition": c, "success_rate": row["success_rate"],
                                "episodes": row["episodes"], "device": row["device"]})
                print(f"   {variant:<14} seed {seed} {CONDITION_LABELS.get(c, c):<16} {100 * row['success_rate']:5.1f}%")
    table = adaptation_table(results, conditions, env.task.name, len(target_episodes))
    out = {"task": env.task.name, "condition": condition, "n_target_demos": len(target_episodes),
           "adapt": dataclasses.asdict(adapt_cfg), "lora": dataclasses.asdict(lora_cfg),
           "action_subspace_rank": int(action_basis.shape[1]), "bank_k": int(bank.k), "results": results,
           "table": table, "device": str(jax.devices()[0].device_kind)}
    write_json(os.path.join(run_dir, "adaptation.json"), out)
    with open(os.path.join(run_dir, "adaptation.md"), "w") as f:
        f.write(table + "\n")
    return out


def adaptation_table(results, conditions, task: str, n_demos: int) -> str:
    names = {"base": "no adaptation", "lora": "LoRA", "spectral_lora": "spectral LoRA"}
    head = ["Policy"] + [f"{task} {CONDITION_LABELS.get(c, c)}" for c in conditions]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for variant in ("base", "lora", "spectral_lora"):
        cells = [names[variant]]
        for c in conditions:
            vals = [r["success_rate"] for r in results if r["variant"] == variant and r["condition"] == c]
            cells.append(mean_std(vals) if vals else "–")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append(f"\nLoRA fine-tuned on {n_demos} demonstrations recorded under the {conditions[0]} perturbation "
                 "(other draws than the evaluation's); success % as mean ± std over seeds.")
    return "\n".join(lines)


def results_in(run_dir: str) -> list[dict]:
    """Every finished (row, seed, condition) evaluation under `run_dir` (several machines' runs
    copied into one directory tabulate together)."""
    labels = {k: label for k, label, _ in ABLATION_ROWS}
    out = []
    for key in labels:
        row_dir = os.path.join(run_dir, key)
        if not os.path.isdir(row_dir):
            continue
        for seed_dir in sorted(os.listdir(row_dir)):
            if not seed_dir.startswith("seed"):
                continue
            for name in sorted(os.listdir(os.path.join(row_dir, seed_dir))):
                if name.startswith("eval_") and name.endswith(".json"):
                    with open(os.path.join(row_dir, seed_dir, name)) as f:
                        row = json.load(f)
                    out.append({"row": key, "label": labels[key], "seed": int(seed_dir[4:]), "task": row.get("task"),
                                "condition": row["condition"], "success_rate": row["success_rate"],
                                "episodes": row["episodes"], "device": row["device"]})
    return out


def report(run_dir: str, task: str) -> str:
    """Table 2 from whatever evaluations `run_dir` holds; Table 1's layout (configurations x tasks,
    one table per condition) when they are in one subdirectory per task instead."""
    results = results_in(run_dir)
    if not results:
        subdirs = sorted(d for d in os.listdir(run_dir) if os.path.isdir(os.path.join(run_dir, d))) \
            if os.path.isdir(run_dir) else []
        per_task = [r for d in subdirs for r in results_in(os.path.join(run_dir, d))]
        if per_task:
            return suites_table(per_task)
        raise ArvlaError(f"no ablation evaluations under {run_dir} (expected <row>/seed<k>/eval_<condition>.json, "
                         "or one such directory per task)")
    rows = [k for k, _, _ in ABLATION_ROWS if any(r["row"] == k for r in results)]
    conditions = [c for c in CONDITION_LABELS if any(r["condition"] == c for r in results)]
    devices = sorted({r["device"] for r in results})
    return ablation_table(results, rows, conditions, task) + f"\nDevice: {', '.join(devices)}."
