"""`arvla arvlat-report`: the ARVLAT paper's configurations trained on one DROID-style dataset,
measured on its held-out windows, and written as the paper's Tables 3-7 (§5).

Configurations (`VARIANTS`): old (concatenation fusion, one pass: the paper's "Old Model"), new
(gated fusion, N_rec = 1), recursive (N_rec = 2), n_rec3 (N_rec = 3), and early exit at tau 0.95 /
0.99 (the n_rec3 weights, run with §4.3's exit; they need no training of their own). Each trains
with the one trainer (`train.train_loop` over `train.make_train_step`) from seed s; each finished
configuration x seed is its own JSON under `results/` (with its predictions as .npy), so an
interrupted report resumes where it stopped, and the training itself resumes from its checkpoints.
Inference time is measured for every configuration in one timing stage (`timing.json`): compile
timed apart, per window at each batch size, ended with `block_until_ready`, and the ratio to the
new model's time at the same batch. `report.json` and `report.md` hold the tables.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import arvlat_metrics as am
from arvla_jax import droid
from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax import train as train_lib
from arvla_jax.experiments.arvlat_tables import markdown
from arvla_jax.experiments.bench import device_name, program_memory
from arvla_jax.presets import policy_config
from envs.errors import ArvlaError
from envs.fileio import write_json


_init = jax.jit(policy_lib.init, static_argnums=1)  # one compile per config (an eager init compiles every op)


class Variant(NamedTuple):
    label: str  # column heading
    overrides: dict  # ARVLATConfig fields
    trained_as: str | None = None  # evaluate another variant's weights (early exit) instead of training


VARIANTS = {
    "old": Variant("Old Model", {"fusion": "concat", "n_rec": 1}),
    "new": Variant("New Model", {"n_rec": 1}),
    "recursive": Variant("Recursive (N = 2)", {"n_rec": 2}),
    "n_rec3": Variant("N = 3", {"n_rec": 3}),
    "exit_0.95": Variant("N = 3, exit tau 0.95", {"n_rec": 3, "early_exit_tau": 0.95}, "n_rec3"),
    "exit_0.99": Variant("N = 3, exit tau 0.99", {"n_rec": 3, "early_exit_tau": 0.99}, "n_rec3"),
}


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    policy: str = "tiny"  # presets.policy_config size: "tiny" | "default"
    policy_fields: tuple = ()  # (field, value) pairs over the preset's ARVLATConfig (CI sizes)
    train: train_lib.TrainConfig = train_lib.TrainConfig()  # steps, batch, schedule (its seed is replaced per seed)
    seeds: tuple[int, ...] = (0, 1, 2)  # one training run per seed and configuration
    variants: tuple[str, ...] = tuple(VARIANTS)  # which configurations, in the tables' column order
    max_eval_windows: int = 1500  # held-out windows measured (the paper's 1,500), a seeded subset
    timing_batches: tuple[int, ...] = (1, 256)  # batch sizes timed; the largest also runs the predictions
    timing_reps: int = 5  # timed calls per batch size (median reported), after 2 burn-in calls
    dataset_seed: int = 0  # seed of the hold-out split and of the evaluation subset


def read_json(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def _policy_cfg(cfg: ReportConfig, variant: str, lang_dim: int, image_size: int) -> policy_lib.ARVLATConfig:
    base = policy_config(cfg.policy, image_size, proprio_dim=len(droid.PROPRIO_NAMES),
                         action_dim=len(droid.ACTION_NAMES), action_space="rot6d", lang_dim=lang_dim)
    return dataclasses.replace(base, **{**dict(cfg.policy_fields), **VARIANTS[variant].overrides})


def _train(run_dir: str, cfg: ReportConfig, name: str, seed: int, ds, lang_table, extras, progress: bool):
    """(params, training summary) of `name` at `seed`, resumed from its checkpoints."""
    policy_cfg = _policy_cfg(cfg, name, lang_table.shape[1], ds.images.shape[2])
    train_cfg = dataclasses.replace(cfg.train, seed=seed)
    directory = os.path.join(run_dir, "runs", name, f"seed{seed}")
    os.makedirs(directory, exist_ok=True)
    optimizer = train_lib.make_optimizer(train_cfg)
    key, init_key = jax.random.split(jax.random.PRNGKey(seed))
    params = _init(init_key, policy_cfg)
    config = {"policy": dataclasses.asdict(policy_cfg), "train": dataclasses.asdict(train_cfg)}
    ckpt = train_lib.CheckpointSpec(os.path.join(directory, "checkpoints"), config, extras,
                                    every=train_cfg.ckpt_every, resume_checks=("dataset", "action_stats"))
    state = train_lib.restore(ckpt, params, jax.jit(optimizer.init)(params))
    step = jax.jit(train_lib.make_train_step(policy_cfg, optimizer, train_cfg.batch_size))
    t0 = time.perf_counter()  # compiled here, so its memory is known even when nothing is left to train
    step = step.lower(state.params, state.opt_state, ds, lang_table, key).compile()
    compile_s = time.perf_counter() - t0
    log = train_lib.LogSpec(train_cfg.log_every, os.path.join(directory, "train_log.jsonl"),
                            bar=f"{name} seed {seed}", tensorboard=False)
    out = train_lib.train_loop(step, state, (ds, lang_table), steps=train_cfg.steps,
                               key_for=lambda s: jax.random.fold_in(key, s), log=log, ckpt=ckpt, progress=progress)
    return out.state.params, {"steps": train_cfg.steps, "steps_run": out.n_steps, "compile_s": compile_s,
                              "train_wall_s": out.wall_s, "final": out.final, "memory": program_memory(step)}


def _compiled_predict(policy_cfg, params, batch: dict, lang_table, size: int, programs: dict | None = None):
    """(compiled predictor of `size` windows, its compile seconds, its arguments); `programs`
    (size -> (compiled, compile_s)) keeps the programs of one configuration across calls."""
    idx = np.arange(size) % batch["frame"].shape[0]
    args = (params, jnp.asarray(batch["images"][idx]), jnp.asarray(batch["proprio"][idx]),
            jnp.asarray(lang_table[batch["task_id"][idx]]))
    if programs is not None and size in programs:
        return (*programs[size], args)

    def predict(params, images, proprio, lang):
        return policy_lib.apply_with_depth(params, policy_cfg, images, proprio, lang)

    t0 = time.perf_counter()
    compiled = jax.jit(predict).lower(*args).compile()
    if programs is not None:
        programs[size] = (compiled, time.perf_counter() - t0)
    return compiled, time.perf_counter() - t0, args


def predict_all(policy_cfg, params, batch: dict, lang_table, size: int, programs: dict | None = None):
    """(actions [W, 10], depth [W]) over the held-out windows, `size` at a time (the last chunk padded)."""
    compiled, _, _ = _compiled_predict(policy_cfg, params, batch, lang_table, size, programs)
    n = batch["frame"].shape[0]
    actions, depths = [], []
    for lo in range(0, n, size):  # host loop over fixed-size chunks: one compiled program
        idx = np.minimum(np.arange(lo, lo + size), n - 1)
        a, d = compiled(params, jnp.asarray(batch["images"][idx]), jnp.asarray(batch["proprio"][idx]),
                        jnp.asarray(lang_table[batch["task_id"][idx]]))
        take = min(size, n - lo)
        actions.append(np.asarray(a)[:take])
        depths.append(np.asarray(d)[:take])
    return np.concatenate(actions), np.concatenate(depths)


def time_inference(policy_cfg, params, batch, lang_table, sizes, reps: int, programs: dict | None = None) -> dict:
    """{batch size: {"compile_s", "call_s" (median), "per_window_ms", "memory" (`program_memory`)}}."""
    out = {}
    for size in sizes:
        compiled, compile_s, args = _compiled_predict(policy_cfg, params, batch, lang_table, size, programs)
        for _ in range(2):
            jax.block_until_ready(compiled(*args))
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t0)
        call = float(np.median(times))
        out[str(size)] = {"compile_s": compile_s, "call_s": call, "per_window_ms": 1e3 * call / size,
                          "memory": program_memory(compiled)}
    return out


def _dataset(run_dir: str, demos: str | None, seed: int) -> droid.DroidData:
    path = os.path.join(run_dir, "dataset")
    if not os.path.isfile(os.path.join(path, "meta.json")):
        if demos is None:
            raise ArvlaError(f"{run_dir!r} holds no dataset yet: pass --demos (LIBERO-layout HDF5) to convert")
        droid.convert(demos, path, seed=seed)
    return droid.open_dataset(path)


def _trained(run_dir, cfg, name, seed, ds, lang_table, extras, progress, cache: dict):
    """`_train`'s (params, summary) of the weights `name` runs on, kept in `cache` for the timing stage."""
    trained = VARIANTS[name].trained_as or name
    if (trained, seed) not in cache:
        cache[(trained, seed)] = _train(run_dir, cfg, trained, seed, ds, lang_table, extras, progress)
    return cache[(trained, seed)]


def _variant_result(run_dir, cfg, name, seed, ds, held, lang_table, extras, progress, cache) -> dict:
    """The JSON of one configuration x seed, computed and written unless it exists."""
    path = os.path.join(run_dir, "results", f"{name}_seed{seed}.json")
    policy_cfg = _policy_cfg(cfg, name, lang_table.shape[1], ds.images.shape[2])
    if os.path.exists(path):
        done = read_json(path)
        if done["policy"] != json.loads(json.dumps(dataclasses.asdict(policy_cfg))) or done["train"]["steps"] != cfg.train.steps:
            raise ArvlaError(f"{path} was measured with another configuration; use a new --run-dir")
        return done
    params, summary = _trained(run_dir, cfg, name, seed, ds, lang_table, extras, progress, cache)
    programs = cache.setdefault(("programs", name, seed), {})
    pred, depth = predict_all(policy_cfg, params, held, lang_table, max(cfg.timing_batches), programs)
    np.save(os.path.join(run_dir, "results", f"{name}_seed{seed}_pred.npy"), pred)
    result = {"variant": name, "seed": seed, "policy": dataclasses.asdict(policy_cfg), "train": summary,
              "params": policy_lib.param_count(params), "mean_depth": float(depth.mean()),
              "metrics": am.metrics(pred, held["actions"])}
    write_json(path, result)
    return result


def _timing(run_dir, cfg, held, lang_table, extras, ds, cache) -> dict:
    """Every configuration timed in this one process (seed `cfg.seeds[0]`'s weights)."""
    path = os.path.join(run_dir, "timing.json")
    if os.path.exists(path) and read_json(path).get("variants") == list(cfg.variants):
        return read_json(path)
    rows = {}
    for name in cfg.variants:  # host loop over configurations
        params, _ = _trained(run_dir, cfg, name, cfg.seeds[0], ds, lang_table, extras, False, cache)
        policy_cfg = _policy_cfg(cfg, name, lang_table.shape[1], ds.images.shape[2])
        rows[name] = time_inference(policy_cfg, params, held, lang_table, cfg.timing_batches, cfg.timing_reps,
                                    cache.setdefault(("programs", name, cfg.seeds[0]), {}))
    if "new" in rows:
        for name, row in rows.items():
            for size, t in row.items():
                t["ratio_to_new"] = t["per_window_ms"] / rows["new"][size]["per_window_ms"]
    out = {"variants": list(cfg.variants), "device": device_name(), "batches": rows}
    write_json(path, out)
    return out


def run(run_dir: str, cfg: ReportConfig, encoder, demos: str | None = None, progress: bool = True) -> dict:
    """Trains and measures every configuration x seed of `cfg`, writes report.json / report.md."""
    for name in cfg.variants:
        if name not in VARIANTS:
            raise ArvlaError(f"unknown configuration {name!r}; valid: {', '.join(VARIANTS)}")
    data = _dataset(run_dir, demos, cfg.dataset_seed)
    os.makedirs(os.path.join(run_dir, "results"), exist_ok=True)
    n_frames = _policy_cfg(cfg, cfg.variants[0], encoder.dim, data.meta["image_size"]).n_frames
    held = droid.heldout_windows(data, n_frames, cfg.max_eval_windows, seed=cfg.dataset_seed)
    np.save(os.path.join(run_dir, "results", "heldout_targets.npy"), held["actions"])
    ds = jax.device_put(droid.training_dataset(data, n_frames))
    lang_table = np.asarray(encoder.encode(data.meta["instructions"]), np.float32)
    extras = {"action_stats": norm_lib.to_dict(data.stats()), "instructions": data.meta["instructions"],
              "dataset": {"n_frames": data.meta["n_frames"], "split": data.meta["split"], "encoder": encoder.name}}
    cache = {}  # (trained variant, seed) -> (params, summary)
    results = {name: [_variant_result(run_dir, cfg, name, seed, ds, held, lang_table, extras, progress, cache)
                      for seed in cfg.seeds] for name in cfg.variants}
    timing = _timing(run_dir, cfg, held, lang_table, extras, ds, cache)
    report = summarize(run_dir, cfg, results, held["actions"], timing, data.meta)
    write_json(os.path.join(run_dir, "report.json"), report)
    with open(os.path.join(run_dir, "report.md"), "w") as f:
        f.write(markdown(report))
    return report


def summarize(run_dir: str, cfg: ReportConfig, results: dict, targets, timing: dict, meta: dict) -> dict:
    """The report: per configuration the seed-mean and -std of every scalar, Table 7, the t-tests
    (each window's MSE averaged over the seeds first), parameters and timing."""
    def seed_mse(name):
        preds = [np.load(os.path.join(run_dir, "results", f"{name}_seed{s}_pred.npy")) for s in cfg.seeds]
        return np.mean([am.window_mse(p, targets) for p in preds], axis=0)

    per_variant = {}
    for name, rows in results.items():
        mean = jax.tree.map(lambda *v: float(np.mean(v)), *[r["metrics"] for r in rows])
        std = jax.tree.map(lambda *v: float(np.std(v)), *[r["metrics"] for r in rows])
        per_variant[name] = {"label": VARIANTS[name].label, "mean": mean, "std": std, "params": rows[0]["params"],
                             "mean_depth": float(np.mean([r["mean_depth"] for r in rows])),
                             "criteria": am.criteria(mean), "seeds": [r["seed"] for r in rows],
                             "train_memory": rows[0]["train"].get("memory")}
    tests = {}
    for a, b in (("new", "recursive"), ("old", "recursive")):
        if a in results and b in results:
            tests[f"{a}_vs_{b}"] = am.paired_ttest(seed_mse(a), seed_mse(b))
    return {"device": timing["device"], "variants": per_variant, "order": list(cfg.variants), "ttests": tests,
            "timing": timing["batches"], "seeds": list(cfg.seeds), "train": dataclasses.asdict(cfg.train),
            "n_eval_windows": int(np.shape(targets)[0]), "dataset": {k: meta[k] for k in ("split", "filter",
                                                                                          "n_frames", "resized_from")}}
