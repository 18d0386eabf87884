"""Behaviour cloning of the ARVLAT policy: one jitted train step, a host loop with progress and checkpoints.

The whole dataset sits on the device as a `WindowedDataset`; each step samples its batch inside
the jitted function, so the host loop only launches steps (it is a Python loop on the host, by
design: it logs, checkpoints and can be interrupted and resumed).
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
from arvla_jax import normalize as norm_lib
from arvla_jax import optim
from arvla_jax import policy as policy_lib
from arvla_jax.data import make_windowed_dataset
from envs.fileio import write_json


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    steps: int = 10_000  # optimizer steps
    batch_size: int = 64  # windows per step
    learning_rate: float = 3e-4  # peak AdamW rate (paper 4.4)
    warmup_steps: int = 500  # linear warm-up
    end_lr_fraction: float = 0.05  # cosine floor as a fraction of the peak
    weight_decay: float = 1e-4  # decoupled (paper 4.4)
    clip_norm: float = 1.0  # global-norm clipping (paper 4.4)
    log_every: int = 100  # steps between loss-log lines
    ckpt_every: int = 2_000  # steps between checkpoints
    seed: int = 0

    @classmethod
    def tiny(cls) -> "TrainConfig":
        return cls(steps=600, batch_size=32, warmup_steps=50, log_every=50, ckpt_every=300)


def action_passthrough(policy_cfg) -> tuple[int, ...]:
    """Action dims left unnormalised: LIBERO's +-1 gripper command for 7-D actions, none otherwise."""
    return norm_lib.LIBERO_PASSTHROUGH if policy_cfg.action_dim == policy_lib.ACTION_DIM else ()


def make_optimizer(cfg: TrainConfig) -> optim.GradientTransformation:
    schedule = optim.warmup_cosine_decay_schedule(
        init_value=0.0, peak_value=cfg.learning_rate, warmup_steps=cfg.warmup_steps,
        decay_steps=max(cfg.steps, cfg.warmup_steps + 1), end_value=cfg.learning_rate * cfg.end_lr_fraction)
    return optim.chain(optim.clip_by_global_norm(cfg.clip_norm),
                       optim.adamw(schedule, weight_decay=cfg.weight_decay))


def make_train_step(policy_cfg, optimizer: optim.GradientTransformation, batch_size: int):
    """`train_step(params, opt_state, dataset, lang_table [n_tasks, Dl], key) -> (params, opt_state, metrics)`."""
    from arvla_jax.data import sample_batch

    def train_step(params, opt_state, dataset, lang_table, key):
        batch_key, loss_key = jax.random.split(key)
        batch = sample_batch(dataset, batch_key, batch_size)
        lang = lang_table[batch["task_id"]]

        def loss(p):  # loss_key: dropout, and the flow head's noise and tau
            return policy_lib.loss_fn(p, policy_cfg, batch["images"], batch["proprio"], lang, batch["actions"],
                                      key=loss_key)

        (value, metrics), grads = jax.value_and_grad(loss, has_aux=True)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optim.apply_updates(params, updates)
        metrics = dict(metrics, loss=value, grad_norm=optim.global_norm(grads))
        return params, opt_state, metrics

    return train_step


def run_config(policy_cfg, task_names, encoder_name: str, spin=None) -> dict:
    """What a checkpoint must agree with to be resumed or evaluated (the training schedule may
    change between resumes, e.g. to train longer, so it is logged but not compared). A SpinVLA
    run adds its regularizer config under "spinvla"."""
    config = {"policy": dataclasses.asdict(policy_cfg), "tasks": list(task_names), "encoder": encoder_name}
    if spin is not None:
        config["spinvla"] = dataclasses.asdict(spin)
    return config


def _spin_setup(spin, episodes, stats, instructions, encoder, run_dir, key):
    """SpinVLA's extra inputs: paraphrase texts embedded once, the spectral bank (cached in run_dir)."""
    from arvla_jax import augment
    from arvla_jax import spin_train

    texts, table, counts = augment.paraphrase_table(instructions)
    text_emb = jnp.asarray(encoder.encode(texts), jnp.float32)
    actions = [np.asarray(norm_lib.normalize(stats, jnp.asarray(e.actions, jnp.float32))) for e in episodes]
    reg, bank = spin_train.prepare(actions, table, counts, spin, key=key, cache_dir=run_dir)
    return text_emb, reg, bank


def train(run_dir: str, episodes, *, policy_cfg, train_cfg: TrainConfig, instructions: list[str],
          task_ids, task_names, encoder, progress: bool = True, spin=None, proprio: str = "ee") -> dict:
    """Trains on `episodes` (list of data.Episode), resuming from `run_dir`'s latest checkpoint.

    `spin` (a `spin_train.SpinTrainConfig`) adds SpinVLA's regularizers to the same jitted step.
    `proprio` ("ee" or "joints", see `data.make_windowed_dataset`) must match `policy_cfg.proprio_dim`.
    Returns a summary with the final loss and samples/s. The loss log is `run_dir/train_log.jsonl`.
    """
    from tqdm import tqdm

    os.makedirs(run_dir, exist_ok=True)
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    config = run_config(policy_cfg, task_names, encoder.name, spin)
    write_json(os.path.join(run_dir, "run_config.json"), {**config, "train": dataclasses.asdict(train_cfg)})
    all_actions = np.concatenate([e.actions for e in episodes], 0)
    stats = norm_lib.fit_action_stats(all_actions, passthrough=action_passthrough(policy_cfg))
    ds = make_windowed_dataset(episodes, n_frames=policy_cfg.n_frames, task_ids=task_ids, proprio=proprio)
    ds = ds._replace(actions=norm_lib.normalize(stats, jnp.asarray(ds.actions)))
    ds = jax.device_put(ds)
    lang_table = jnp.asarray(encoder.encode(instructions), jnp.float32)

    optimizer = make_optimizer(train_cfg)
    key = jax.random.PRNGKey(train_cfg.seed)
    key, init_key, bank_key = jax.random.split(key, 3)
    if spin is None:
        params = policy_lib.init(init_key, policy_cfg)
        step_fn = jax.jit(make_train_step(policy_cfg, optimizer, train_cfg.batch_size))
        step_args = (ds, lang_table)
    else:
        from arvla_jax import spin_train

        text_emb, reg, bank = _spin_setup(spin, episodes, stats, instructions, encoder, run_dir, bank_key)
        print(f"spectral bank: k*={bank.k_star} of {int(bank.eigvals.shape[0])} demos, basis rank {bank.k}, "
              f"T={bank.T}; weights (infonce, consist, temporal) = {np.asarray(reg.weights).tolist()}")
        params = spin_train.init_params(init_key, policy_cfg, spin)
        step = spin_train.make_spin_train_step(policy_cfg, spin, optimizer, train_cfg.batch_size)
        step_fn = jax.jit(lambda p, o, d, t, r, k: step(p, o, d, t, r, k))
        step_args = (ds, text_emb, reg)
    opt_state = optimizer.init(params)
    start = 0
    if ckpt_lib.latest_step(ckpt_dir) is not None:
        start, params, opt_state, _, _ = ckpt_lib.load_checkpoint(
            ckpt_dir, expected_config=config, params_template=params, opt_state_template=opt_state)
        print(f"resuming from step {start} in {ckpt_dir}")

    t_compile = time.perf_counter()
    compiled = step_fn.lower(params, opt_state, *step_args, key).compile()
    compile_s = time.perf_counter() - t_compile

    extras = {"action_stats": norm_lib.to_dict(stats),
              "instructions": instructions}
    log_path = os.path.join(run_dir, "train_log.jsonl")
    bar = tqdm(range(start, train_cfg.steps), desc="train", unit="step", disable=not progress,
               initial=start, total=train_cfg.steps, mininterval=2.0)
    metrics = None
    t0, n_timed = time.perf_counter(), 0
    with open(log_path, "a") as log:
        for step in bar:
            step_key = jax.random.fold_in(key, step)
            params, opt_state, metrics = compiled(params, opt_state, *step_args, step_key)
            n_timed += 1
            if (step + 1) % train_cfg.log_every == 0 or step + 1 == train_cfg.steps:
                m = {k: float(v) for k, v in jax.device_get(metrics).items()}
                bar.set_postfix(loss=f"{m['loss']:.4f}")
                log.write(json.dumps({"step": step + 1, **m}) + "\n")
                log.flush()
                if not np.isfinite(m["loss"]):
                    raise FloatingPointError(f"training diverged at step {step + 1}: loss {m['loss']}")
            if (step + 1) % train_cfg.ckpt_every == 0 or step + 1 == train_cfg.steps:
                ckpt_lib.save_checkpoint(ckpt_dir, step + 1, params=params, opt_state=opt_state,
                                         config=config, extras=extras)
    jax.block_until_ready(params)
    wall = time.perf_counter() - t0
    bar.close()
    final = {k: float(v) for k, v in jax.device_get(metrics).items()} if metrics is not None else {}
    return {"run_dir": run_dir, "checkpoint_dir": ckpt_dir, "steps": train_cfg.steps, "final": final,
            "compile_s": compile_s, "train_wall_s": wall,
            "samples_per_s": n_timed * train_cfg.batch_size / wall if n_timed else None,
            "n_windows": int(ds.window_idx.shape[0]), "log": log_path}


def load_policy(run_dir: str, policy_cfg, *, expected_config: dict | None = None):
    """(params, ActionStats, extras, config) from a run's latest checkpoint."""
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    template = policy_lib.init(jax.random.PRNGKey(0), policy_cfg)
    spin_reg = _spin_reg_config(run_dir)
    if spin_reg is not None:
        # SpinVLA checkpoints also hold the training-only contrastive head; the policy is its own subtree
        from arvla_jax.regularizers import contrastive_head_init

        head = contrastive_head_init(jax.random.PRNGKey(0), policy_cfg.d_model, spin_reg["head_hidden"],
                                     spin_reg["head_dim"])
        template = {"policy": template, "contrastive": head}
    step, params, _, config, extras = ckpt_lib.load_checkpoint(
        ckpt_dir, expected_config=expected_config, params_template=template)
    if "spinvla" in config:
        params = params["policy"]
    stats = norm_lib.from_dict(extras["action_stats"])
    return params, stats, extras, config


def _spin_reg_config(run_dir: str) -> dict | None:
    """The SpinVLAConfig (as a dict) of a SpinVLA run in `run_dir`, else None."""
    path = os.path.join(run_dir, "run_config.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        spin = json.load(f).get("spinvla")
    return None if spin is None else spin["reg"]
