"""Training: ONE host loop over a compiled step (`train_loop`), and behaviour cloning of the ARVLAT policy.

Every training path of the project is `train_loop` with its own step function, key schedule and
log: BC and SpinVLA (`train`), pretrain-scale pretraining and fine-tuning
(`experiments.pretrain_scale.fit`), the vmapped stack of ablation runs
(`experiments.ablation.train_stacked`) and LoRA fine-tuning (`experiments.ablation.fine_tune_lora`).

The whole dataset sits on the device as a `WindowedDataset`; each step samples its batch inside
the jitted function, so the host loop only launches steps. It is a Python loop on the host, by
design: it logs, checks the loss, checkpoints, and can be interrupted and resumed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import multihost_data
from arvla_jax import normalize as norm_lib
from arvla_jax import optim
from arvla_jax import policy as policy_lib
from arvla_jax import regularizers as reg_lib
from arvla_jax import sharding
from arvla_jax import spin_train
from arvla_jax import tb_log
from arvla_jax.data import demo_set_digest, make_windowed_dataset, sample_batch
from arvla_jax.rotations import ROT6D_ACTION_DIM, rot6d_episodes
from envs.errors import ArvlaError
from envs.fileio import atomic_write, write_json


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


# ------------------------------------------------------------------------------------ the loop


class TrainState(NamedTuple):
    step: int  # optimizer steps already taken
    params: Any
    opt_state: Any


@dataclasses.dataclass(frozen=True)
class CheckpointSpec:
    """Where `train_loop` saves (orbax steps under `directory`) and what each step carries."""

    directory: str
    config: dict  # saved with every step; a resume must agree with it (`restore`)
    extras: dict | Callable[[dict], dict] | None = None  # JSON extras, or a function of the step's host metrics
    every: int | None = None  # steps between saves; the last step is always saved
    resume_message: str = "resuming from step {step} in {directory}"
    resume_checks: tuple[str, ...] = ()  # keys of a dict `extras` a resume must find unchanged (demo set, stats)


@dataclasses.dataclass(frozen=True)
class LogSpec:
    """What `train_loop` does at a log point: every `every` steps and at the last step."""

    every: int  # steps between log points
    path: str | None = None  # JSONL file, appended one {"step", **metrics} line per log point; None: no file
    bar: str | None = "train"  # tqdm description; None: no progress bar
    on_log: Callable[[int, dict], None] | None = None  # called with (step, host metrics) at each log point
    name: str = "training"  # names the run in the divergence error
    tensorboard: bool = True  # with `path`: the same rows as TensorBoard scalars in tb_log.tb_dir_for(path)
    learning_rate: Callable[[int], Any] | None = None  # the schedule of step (0-based); logged as "learning_rate"


class LoopResult(NamedTuple):
    state: TrainState  # after the last step
    final: dict  # host metrics of the last step run ({} when there was nothing to do)
    compile_s: float  # ahead-of-time compile of the step (0.0 when there was nothing to do)
    wall_s: float  # the steps themselves, compile excluded, ended with block_until_ready
    n_steps: int  # steps this call ran

    def samples_per_s(self, samples_per_step: int) -> float | None:
        """Throughput of this call; None when it ran no step (a finished run resumed)."""
        return self.n_steps * samples_per_step / self.wall_s if self.n_steps else None


def host_metrics(metrics: dict) -> dict:
    """Device metrics -> JSON-ready Python values: floats, or nested lists for stacked runs."""
    return {k: np.asarray(v).tolist() for k, v in jax.device_get(metrics).items()}


def restore(ckpt: CheckpointSpec, params, opt_state) -> TrainState:
    """The latest complete checkpoint in `ckpt.directory`, or step 0 with the given (template)
    params and optimizer state. A checkpoint saved with another config, or whose extras named in
    `ckpt.resume_checks` (the demo set, its action statistics) differ from this run's, raises
    ArvlaError listing the differences before anything is written: the run is left as it was.
    Newer steps that do not read back are named in a `checkpoint.DamagedCheckpointWarning`, the
    run resumes from the newest step that does, and the damaged ones are set aside
    (`<step>.damaged`) so that the resumed run can save those steps again."""
    if ckpt_lib.latest_step(ckpt.directory) is None:
        return TrainState(0, params, opt_state)
    expected_extras = {key: ckpt.extras[key] for key in ckpt.resume_checks} if ckpt.resume_checks else None
    step, params, opt_state, _, _ = ckpt_lib.load_checkpoint(
        ckpt.directory, expected_config=ckpt.config, expected_extras=expected_extras, params_template=params,
        opt_state_template=opt_state)
    damaged = [s for s in ckpt_lib.all_steps(ckpt.directory) if s > step]
    for path in ckpt_lib.set_aside(ckpt.directory, damaged):
        print(f"set the unreadable checkpoint step aside as {path}")
    print(ckpt.resume_message.format(step=step, directory=ckpt.directory))
    return TrainState(step, params, opt_state)


def _drop_log_rows_after(path: str | None, step: int) -> None:
    """Removes the rows of a JSONL log past `step` (and a torn last line): a run killed after a log
    point but before its next checkpoint wrote them, and the resumed run logs those steps again."""
    if not path or not os.path.exists(path):
        return
    with open(path) as f:
        lines = f.readlines()
    keep = []
    for line in lines:
        try:
            row_step = json.loads(line)["step"]
        except (ValueError, KeyError, TypeError):
            continue
        if row_step <= step:
            keep.append(line if line.endswith("\n") else line + "\n")
    if keep != lines:
        with atomic_write(path) as tmp:
            with open(tmp, "w") as f:
                f.writelines(keep)


def train_loop(step_fn, state: TrainState, step_args: tuple, *, steps: int, key_for: Callable[[int], jax.Array],
               log: LogSpec, ckpt: CheckpointSpec | None = None, progress: bool = True, mesh=None,
               batch_for: Callable[[int], Any] | None = None) -> LoopResult:
    """Runs `step_fn` from `state.step` to `steps` (host loop; see the module doc).

    `step_fn(params, opt_state, *step_args, key) -> (params, opt_state, metrics)` is a `jax.jit`
    function, compiled here once, ahead of time, or a program already compiled from one
    (`jax.stages.Compiled`: a caller that runs the loop in rounds, e.g. DAgger, compiles once for
    all of them; `compile_s` is then 0.0); `metrics` holds at least "loss". `key_for(step)`
    is the key of optimizer step `step` (0-based), so a resumed run takes the same steps as an
    uninterrupted one. A non-finite loss at a log point raises FloatingPointError after the log
    line is written. With `ckpt`, the state is saved every `ckpt.every` steps and at the last.
    Log rows past `state.step` (left by a run killed before its next checkpoint) are dropped
    before the steps are redone, so every step appears in the log once. With `mesh`, the state and
    `step_args` are replicated over its devices first (a step built with that mesh splits its batch;
    on a mesh with an fsdp axis > 1 the parameters and optimizer state are split, `sharding.put_params`).
    With `batch_for`, the step's first argument after the optimizer state is `batch_for(step)`, a
    batch made on the host for each step (`multihost_data.share_batches`), before `step_args`.
    """
    if state.step >= steps:
        return LoopResult(state, {}, 0.0, 0.0, 0)
    if mesh is not None:
        params, opt_state = sharding.put_params(mesh, (state.params, state.opt_state))
        state = TrainState(state.step, params, opt_state)
        step_args = sharding.put_replicated(mesh, step_args)
    _drop_log_rows_after(log.path, state.step)
    args_of = (lambda s: (batch_for(s), *step_args)) if batch_for is not None else (lambda s: step_args)
    t0 = time.perf_counter()
    if isinstance(step_fn, jax.stages.Compiled):
        compiled = step_fn
    else:
        compiled = step_fn.lower(state.params, state.opt_state, *args_of(state.step), key_for(state.step)).compile()
    compile_s = time.perf_counter() - t0 if compiled is not step_fn else 0.0
    bar = tqdm(range(state.step, steps), desc=log.bar, unit="step", disable=not progress or log.bar is None,
               initial=state.step, total=steps, mininterval=2.0)
    tb = tb_log.ScalarLog(tb_log.tb_dir_for(log.path)) if log.path and log.tensorboard else None
    params, opt_state = state.params, state.opt_state
    t0 = time.perf_counter()
    with (open(log.path, "a") if log.path else contextlib.nullcontext()) as log_file:
        for step in bar:
            params, opt_state, metrics = compiled(params, opt_state, *args_of(step), key_for(step))
            done = step + 1
            if done % log.every == 0 or done == steps:
                _log_point(log, bar, log_file, tb, done, host_metrics(metrics))
            if ckpt is not None and (done == steps or (ckpt.every and done % ckpt.every == 0)):
                extras = ckpt.extras(host_metrics(metrics)) if callable(ckpt.extras) else ckpt.extras
                ckpt_lib.save_checkpoint(ckpt.directory, done, params=params, opt_state=opt_state,
                                         config=ckpt.config, extras=extras)
    jax.block_until_ready(params)
    wall = time.perf_counter() - t0
    bar.close()
    if tb is not None:
        tb.close()
    return LoopResult(TrainState(steps, params, opt_state), host_metrics(metrics), compile_s, wall,
                      steps - state.step)


def _log_point(log: LogSpec, bar, log_file, tb, step: int, m: dict) -> None:
    bar.set_postfix(loss=f"{float(np.mean(m['loss'])):.4f}")
    if log.learning_rate is not None:  # the rate of the step just taken
        m = {**m, "learning_rate": float(log.learning_rate(step - 1))}
    if log_file is not None:
        log_file.write(json.dumps({"step": step, **m}) + "\n")
        log_file.flush()
    if tb is not None:
        tb.write(step, m)
    if log.on_log is not None:
        log.on_log(step, m)
    if not np.all(np.isfinite(m["loss"])):
        raise FloatingPointError(f"{log.name} diverged at step {step}: loss {m['loss']}")


# ------------------------------------------------------------------------------------ behaviour cloning


def action_passthrough(policy_cfg) -> tuple[int, ...]:
    """Action dims left unnormalised: LIBERO's +-1 gripper command for 7-D actions, with rot6d
    also the 6-D orientation (rotation-matrix entries, already in [-1, 1]); none otherwise."""
    if policy_cfg.action_space == "rot6d":
        return tuple(range(3, ROT6D_ACTION_DIM))
    return norm_lib.LIBERO_PASSTHROUGH if policy_cfg.action_dim == policy_lib.ACTION_DIM else ()


def make_schedule(cfg: TrainConfig):
    """The learning rate of optimizer step k (0-based): linear warm-up, then cosine decay to the floor."""
    return optim.warmup_cosine_decay_schedule(
        init_value=0.0, peak_value=cfg.learning_rate, warmup_steps=cfg.warmup_steps,
        decay_steps=max(cfg.steps, cfg.warmup_steps + 1), end_value=cfg.learning_rate * cfg.end_lr_fraction)


def make_optimizer(cfg: TrainConfig) -> optim.GradientTransformation:
    return optim.chain(optim.clip_by_global_norm(cfg.clip_norm),
                       # subtrees under a "frozen" key (a pretrained tower) are not decayed: they stay as loaded
                       optim.adamw(make_schedule(cfg), weight_decay=cfg.weight_decay, mask=optim.decay_mask))


def prepare_dataset(episodes, policy_cfg, *, task_ids=None, proprio: str = "ee", stats=None,
                    symmetric: bool = False):
    """(WindowedDataset on the device with normalised actions, ActionStats). `stats` defaults to
    those fitted on every action of `episodes` (`action_passthrough` dims left as they are; with
    `symmetric`, their bounds made +-max(|p1|, |p99|), `normalize.symmetric`). A rot6d policy
    trains on the 10-D form of the episodes' 7-D LIBERO actions (`rot6d_episodes`)."""
    if policy_cfg.action_space == "rot6d":
        episodes = rot6d_episodes(episodes)
    ds = make_windowed_dataset(episodes, n_frames=policy_cfg.n_frames, task_ids=task_ids, proprio=proprio)
    if ds.actions.shape[1] != policy_cfg.action_dim:
        raise ArvlaError(f"the demos have {ds.actions.shape[1]}-wide actions but the policy outputs "
                         f"action_dim={policy_cfg.action_dim}; train a policy of their robot's action size")
    if stats is None:  # ds.actions: every action of `episodes`, in order
        stats = norm_lib.fit_action_stats(ds.actions, passthrough=action_passthrough(policy_cfg))
        stats = norm_lib.symmetric(stats) if symmetric else stats
    ds = ds._replace(actions=norm_lib.normalize(stats, jnp.asarray(ds.actions)))
    return jax.device_put(ds), stats


def make_train_step(policy_cfg, optimizer: optim.GradientTransformation, batch_size: int, mesh=None):
    """`train_step(params, opt_state, dataset, lang_table [n_tasks, Dl], key) -> (params, opt_state, metrics)`.
    With `mesh`, the sampled batch is split over its `data` axis (`sharding.constrain_batch`)."""
    sharding.check_batch(batch_size, mesh)
    update = make_batch_train_step(policy_cfg, optimizer, mesh)

    def train_step(params, opt_state, dataset, lang_table, key):
        batch_key = jax.random.split(key)[0]
        batch = sample_batch(dataset, batch_key, batch_size, policy_cfg.action_horizon)
        return update(params, opt_state, batch, lang_table, key)

    return train_step


def make_batch_train_step(policy_cfg, optimizer: optim.GradientTransformation, mesh=None):
    """`step(params, opt_state, batch, lang_table [n_tasks, Dl], key) -> (params, opt_state, metrics)`:
    BC's update on a given batch (`data.sample_batch`'s images, proprio, actions and task_id), its
    loss key the second half of `key`. With `mesh`, the batch is split over its devices."""

    def train_step(params, opt_state, batch, lang_table, key):
        loss_key = jax.random.split(key)[1]
        batch = sharding.constrain_batch(batch, mesh)
        lang = lang_table[batch["task_id"]]

        def loss(p):  # loss_key: dropout, and the flow head's noise and tau
            return policy_lib.loss_fn(p, policy_cfg, batch["images"], batch["proprio"], lang, batch["actions"],
                                      key=loss_key)

        (value, metrics), grads = jax.value_and_grad(loss, has_aux=True)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params, opt_state = sharding.constrain_params((optim.apply_updates(params, updates), opt_state), mesh)
        metrics = dict(metrics, loss=value, grad_norm=optim.global_norm(grads))
        return params, opt_state, metrics

    return train_step


def _global_stats(episodes, policy_cfg) -> norm_lib.ActionStats:
    """The action statistics over every process's share (`multihost_data`), as `prepare_dataset`
    fits them in one process: a rot6d policy's 10-D actions, `action_passthrough` dims as they are."""
    if policy_cfg.action_space == "rot6d":
        episodes = rot6d_episodes(episodes)
    return multihost_data.global_action_stats(episodes, passthrough=action_passthrough(policy_cfg))


def run_config(policy_cfg, task_names, encoder_name: str, spin=None) -> dict:
    """What a checkpoint must agree with to be resumed or evaluated (the training schedule may
    change between resumes, e.g. to train longer, so it is logged but not compared). A SpinVLA
    run adds its regularizer config under "spinvla"."""
    config = {"policy": dataclasses.asdict(policy_cfg), "tasks": list(task_names), "encoder": encoder_name}
    if spin is not None:
        config["spinvla"] = dataclasses.asdict(spin)
    return config


def _spin_step(spin, policy_cfg, train_cfg, optimizer, episodes, stats, instructions, encoder, run_dir, key):
    """SpinVLA's jitted step and its arguments (the spectral bank is cached in run_dir)."""
    text_emb, reg, bank = spin_train.prepare_inputs(spin, episodes, stats, instructions, encoder, key=key,
                                                    cache_dir=run_dir)
    print(f"spectral bank: k*={bank.k_star} of {int(bank.eigvals.shape[0])} demos, basis rank {bank.k}, "
          f"T={bank.T}; weights (infonce, consist, temporal) = {np.asarray(reg.weights).tolist()}")
    step = spin_train.make_spin_train_step(policy_cfg, spin, optimizer, train_cfg.batch_size)
    return jax.jit(step), (text_emb, reg)


def train(run_dir: str, episodes, *, policy_cfg, train_cfg: TrainConfig, instructions: list[str],
          task_ids, task_names, encoder, progress: bool = True, spin=None, proprio: str = "ee", mesh=None) -> dict:
    """Trains on `episodes` (list of data.Episode), resuming from `run_dir`'s latest checkpoint.

    `spin` (a `spin_train.SpinTrainConfig`) adds SpinVLA's regularizers to the same jitted step.
    `proprio` ("ee" or "joints", see `data.make_windowed_dataset`) must match `policy_cfg.proprio_dim`.
    `mesh`: BC's batch split over its devices, the parameters replicated (`sharding`).
    In a multi-process run (jax.distributed; BC only) `episodes` is this process's share
    (`multihost_data.local_episodes`): the statistics and the demo-set digest are the whole set's,
    and each step's global batch takes this process's rows from its share (`share_batches`).
    A resume with another `run_config`, other demos (`data.demo_set_digest`) or other action
    statistics is refused before anything in `run_dir` is written.
    Returns a summary with the final loss, samples/s and `steps_run` (the steps this call ran, from
    `start_step`) and `params_digest`; a run already at `train_cfg.steps` returns at once with `final` {}, `compile_s`
    and `train_wall_s` 0.0 and `samples_per_s` None. The loss log is `run_dir/train_log.jsonl`.
    """
    os.makedirs(run_dir, exist_ok=True)
    config = run_config(policy_cfg, task_names, encoder.name, spin)
    shared = jax.process_count() > 1 and spin is None  # every process holds only its share of the demos
    mesh = sharding.make_mesh() if shared and mesh is None else mesh
    stats = _global_stats(episodes, policy_cfg) if shared else None
    ds, stats = prepare_dataset(episodes, policy_cfg, task_ids=task_ids, proprio=proprio, stats=stats)
    optimizer = make_optimizer(train_cfg)
    key, init_key, bank_key = jax.random.split(jax.random.PRNGKey(train_cfg.seed), 3)
    if spin is None:
        params = policy_lib.init(init_key, policy_cfg)
    else:
        params = spin_train.init_params(init_key, policy_cfg, spin)
    lang_table = encoder.encode(instructions)  # [n_tasks, Dl], once per run; kept in the extras for eval
    extras = {"action_stats": norm_lib.to_dict(stats), "instructions": instructions,
              "demo_set": (multihost_data.global_demo_digest if shared else demo_set_digest)(episodes, task_ids),
              "instruction_embeddings": {"encoder": encoder.name, "rows": lang_table}}
    ckpt = CheckpointSpec(os.path.join(run_dir, "checkpoints"), config, extras, every=train_cfg.ckpt_every,
                          resume_checks=("demo_set", "action_stats"))
    state = restore(ckpt, params, optimizer.init(params))
    write_json(os.path.join(run_dir, "run_config.json"), {**config, "train": dataclasses.asdict(train_cfg)})

    def key_for(step: int) -> jax.Array:
        return jax.random.fold_in(key, step)

    batch_for = None
    if shared:  # the dataset stays on this process's device; its rows reach the step as a global batch
        step_fn = jax.jit(make_batch_train_step(policy_cfg, optimizer, mesh))
        step_args = (np.asarray(lang_table, np.float32),)
        batch_for = multihost_data.share_batches(mesh, ds, train_cfg.batch_size, policy_cfg.action_horizon, key_for)
    elif spin is None:
        step_fn = jax.jit(make_train_step(policy_cfg, optimizer, train_cfg.batch_size, mesh))
        step_args = (ds, jnp.asarray(lang_table, jnp.float32))
    else:
        step_fn, step_args = _spin_step(spin, policy_cfg, train_cfg, optimizer, episodes, stats, instructions,
                                        encoder, run_dir, bank_key)
        step_args = (ds, *step_args)
    log_path = os.path.join(run_dir, "train_log.jsonl") if sharding.is_writer() else None  # process 0 logs
    log = LogSpec(train_cfg.log_every, log_path, learning_rate=make_schedule(train_cfg))
    out = train_loop(step_fn, state, step_args, steps=train_cfg.steps, key_for=key_for, log=log, ckpt=ckpt,
                     progress=progress, mesh=mesh, batch_for=batch_for)
    return {"run_dir": run_dir, "checkpoint_dir": ckpt.directory, "steps": train_cfg.steps,
            "start_step": state.step, "steps_run": out.n_steps, "final": out.final,
            "compile_s": out.compile_s, "train_wall_s": out.wall_s,
            "samples_per_s": out.samples_per_s(train_cfg.batch_size),
            "n_windows": int(ds.window_idx.shape[0]), "log": log_path, "params_digest": params_digest(out.state.params)}


def params_digest(params) -> str:
    """blake2b of this process's first local copy of every parameter (its shard where the
    parameters are split): the processes of a multi-process run print the same digest when they
    hold the same replicated parameters."""
    h = hashlib.blake2b(digest_size=16)
    for leaf in jax.tree.leaves(params):
        local = np.ascontiguousarray(leaf.addressable_data(0) if isinstance(leaf, jax.Array) else leaf)
        h.update(f"{local.shape}{local.dtype}".encode())
        h.update(local.tobytes())
    return h.hexdigest()


def load_policy(run_dir: str, policy_cfg, *, expected_config: dict | None = None):
    """(params, ActionStats, extras, config) from a run's latest checkpoint that reads back; only the
    parameters are restored (evaluation needs no optimizer state)."""
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    spin_reg = _spin_reg_config(run_dir)

    def build_template(key):
        template = policy_lib.init(key, policy_cfg)
        if spin_reg is not None:
            # SpinVLA checkpoints also hold the training-only contrastive head; the policy is its own subtree
            head = reg_lib.contrastive_head_init(key, policy_cfg.d_model, spin_reg["head_hidden"], spin_reg["head_dim"])
            template = {"policy": template, "contrastive": head}
        return template

    # shapes only (eval_shape computes and compiles nothing: an eager init compiles each of its
    # random ops, tens of seconds on a CPU), restored onto the default device
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    template = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=device),
                            jax.eval_shape(build_template, jax.random.PRNGKey(0)))
    step, params, _, config, extras = ckpt_lib.load_checkpoint(
        ckpt_dir, expected_config=expected_config, params_template=template, with_opt_state=False)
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
