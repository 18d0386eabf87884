"""`arvla dagger`: DAgger rounds on LIBERO tasks, resumable between rounds (see arvla_jax.dagger).

Per round r: every scene's round rollout (one compiled program per scene, for all rounds), the
labelled frames appended to the on-device buffer, then `DaggerConfig.train_steps` steps of the
one training loop, checkpointed at the round's end. What a run directory holds:

  checkpoints/            orbax steps, one per round (step (r + 1) * train_steps), as `arvla train`'s
  run_config.json         as `arvla train` writes it, plus "dagger": the round settings
  train_log.jsonl         the loss log of every training step range
  dagger_log.jsonl        one row per finished round: beta, success of the round's rollout, frames
  dagger/round_NNN.npz    each round's labelled frames, written before its training starts
  dagger/state.json       the action statistics (fitted on round 0's labels) and the rounds appended

The action statistics are fitted once, on the demonstrations or else on round 0's labels, and by
default made symmetric (`DaggerConfig.action_bounds`): the expert's corrections at the policy's
states often point against the demos' direction of motion (on libero_spatial/0, 21 % of round 0's
x labels lay below the demos' 1st percentile, and 77 % of round 1's), and percentile bounds clip
every such label to that percentile, so the policy could not move back at a useful speed.

With demonstrations (`run_dagger`'s `demos`, e.g. `arvla collect` output), they are DAgger's
first dataset: pinned at the front of the buffer (never evicted), their actions fitting the
action statistics, and `DaggerConfig.init_steps` steps of behaviour cloning on them run before
round 0, so the first policy-driven round starts from the BC policy.

A killed run resumes from its last finished round: the buffer is rebuilt from the last
`buffer_rounds` round files (so nothing is collected twice), the policy from the checkpoint; a
round whose frames were written but whose training did not finish trains again on them. `arvla
eval --run-dir` opens the run like any other.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax import sharding
from arvla_jax import tb_log
from arvla_jax.checkpoint import latest_step
from arvla_jax.dagger import (IDENTITY_STATS, DaggerConfig, RoundFrames, append_round, empty_buffer,
                              make_round_rollout, prefix_frames, round_frames)
from arvla_jax.data import demo_set_digest
from arvla_jax.evaluate import compile_rollout
from arvla_jax.presets import Preset, policy_config
from arvla_jax.train import (CheckpointSpec, LogSpec, TrainConfig, TrainState, action_passthrough, load_policy,
                             make_optimizer, make_schedule, make_train_step, params_digest, prepare_dataset, restore,
                             run_config, train_loop)
from envs.errors import ArvlaError
from envs.fileio import atomic_write, write_json
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.tasks import get_task
from envs.rollout import StepBar


def _scene_worlds(tasks, cfg: DaggerConfig) -> list[tuple[list[int], np.ndarray]]:
    """[(the scene's task indices into `tasks`, its worlds' indices into the round's worlds)] per
    scene, in first-appearance order. World w runs task w mod len(tasks)."""
    if cfg.worlds < len(tasks):
        raise ArvlaError(f"--worlds {cfg.worlds} is fewer than the {len(tasks)} tasks: give each task a world")
    world_task = np.arange(cfg.worlds) % len(tasks)
    scenes: dict[str, list[int]] = {}
    for i, t in enumerate(tasks):
        scenes.setdefault(t.scene, []).append(i)
    return [(idx, np.flatnonzero(np.isin(world_task, idx))) for idx in scenes.values()]


def _init_indices(tasks, cfg: DaggerConfig, n_init: int, round_index: int) -> np.ndarray:
    """Initial state of each world in round r: each task walks through its stored initial states."""
    w = np.arange(cfg.worlds)
    per_task = -(-cfg.worlds // len(tasks))
    return ((round_index * per_task + w // len(tasks)) % n_init).astype(np.int32)


class _Scene:
    """One scene's env and compiled round rollout."""

    def __init__(self, tasks, task_idx, worlds, *, backend, image_size, policy_cfg, horizon, cfg: DaggerConfig,
                 progress: bool, mesh=None):
        self.task_idx, self.worlds = np.asarray(task_idx), worlds
        self.env = LiberoEnv(EnvConfig(tasks=tuple(tasks[i].name for i in task_idx), backend=backend,
                                       image_size=image_size, render=True))
        bar = StepBar.terminal(f"rollout ({tasks[task_idx[0]].scene}, {len(worlds)} worlds)", horizon) \
            if progress and mesh is None else None
        # with a mesh the worlds split over devices; params, stats, instructions, beta, noise go whole
        rollout = make_round_rollout(self.env, policy_cfg, horizon, labels=cfg.labels, mixing=cfg.mixing,
                                     takeover=cfg.takeover, takeover_steps=cfg.takeover_steps, on_step=bar)
        self.run = compile_rollout(rollout, mesh=mesh, n_shared=(0, 1, 2, 5, 6))

    def rollout(self, params, stats, lang_table, world_task, init_idx, beta, noise, keys) -> dict:
        local = np.searchsorted(self.task_idx, world_task[self.worlds]).astype(np.int32)
        out, _ = self.run(params, stats, lang_table[jnp.asarray(self.task_idx)], jnp.asarray(local),
                          jnp.asarray(init_idx[self.worlds]), jnp.float32(beta), jnp.float32(noise),
                          keys[self.worlds])
        return jax.device_get(out)


def _round_dir(run_dir: str) -> str:
    return os.path.join(run_dir, "dagger")


def _round_path(run_dir: str, r: int) -> str:
    return os.path.join(_round_dir(run_dir), f"round_{r:03d}.npz")


def _save_round(run_dir: str, r: int, frames: RoundFrames, stats, rounds_appended: int) -> None:
    with atomic_write(_round_path(run_dir, r), suffix=".npz") as tmp:
        np.savez(tmp, **{k: np.asarray(v) for k, v in frames._asdict().items()})
    write_json(os.path.join(_round_dir(run_dir), "state.json"),
               {"rounds_appended": rounds_appended, "action_stats": norm_lib.to_dict(stats)})


def _load_round(run_dir: str, r: int) -> RoundFrames:
    path = _round_path(run_dir, r)
    try:
        with np.load(path) as z:
            return RoundFrames(**{k: jnp.asarray(z[k]) for k in RoundFrames._fields})
    except (OSError, KeyError, ValueError) as e:
        raise ArvlaError(f"DAgger round file {path} does not read back ({type(e).__name__}: {e}); "
                         "delete the run directory's dagger/ and checkpoints/ to start over") from e


def _read_state(run_dir: str) -> tuple[int, norm_lib.ActionStats | None]:
    path = os.path.join(_round_dir(run_dir), "state.json")
    if not os.path.exists(path):
        return 0, None
    with open(path) as f:
        state = json.load(f)
    return int(state["rounds_appended"]), norm_lib.from_dict(state["action_stats"])


def _append_log(path: str, row: dict, keep_below: int) -> None:
    """Appends `row` to the JSONL round log after dropping rows of rounds >= `keep_below` (left
    by a run killed after logging them but before the round's checkpoint)."""
    rows = []
    if os.path.exists(path):
        with open(path) as f:
            rows = [json.loads(line) for line in f if line.strip()]
    rows = [x for x in rows if x["round"] < keep_below] + [row]
    with atomic_write(path) as tmp:
        with open(tmp, "w") as f:
            f.writelines(json.dumps(x) + "\n" for x in rows)


def _round_row(r: int, beta: float, outs: list[dict], frames: RoundFrames, buffer, wall: float) -> dict:
    success = np.concatenate([o["success"] for o in outs])
    healthy = np.concatenate([o["healthy"] for o in outs])
    # over the steps each healthy world ran (with the gate only the expert's are counted frames)
    ran = [(np.arange(o["valid"].shape[1]) < o["length"][:, None]) & o["healthy"][:, None] for o in outs]
    drove = np.concatenate([o["expert_drove"][m] for o, m in zip(outs, ran)])
    return {"round": r, "beta": beta, "worlds": int(success.size),
            "success_rate": float(success[healthy].mean()) if healthy.any() else None,
            "unhealthy": int((~healthy).sum()), "expert_step_fraction": float(drove.mean()) if drove.size else None,
            "frames_appended": int(np.asarray(frames.valid).sum()), "buffer_frames": int(np.asarray(buffer.valid).sum()),
            "rollout_wall_s": wall}


@dataclasses.dataclass
class _Run:
    """What every round of one `run_dagger` call shares."""

    run_dir: str
    cfg: DaggerConfig
    tasks: tuple
    scenes: list
    horizon: int
    n_init: int
    key: jax.Array
    lang_table: jax.Array
    pre_steps: int = 0  # behaviour-cloning steps on the demonstrations before round 0
    learning_rate: object = None  # the optimizer's schedule of step, logged at each log point (train.LogSpec)


def _collect_round(run: _Run, r: int, params, stats) -> tuple[list[dict], float]:
    cfg = run.cfg
    world_task = np.arange(cfg.worlds) % len(run.tasks)
    init_idx = _init_indices(run.tasks, cfg, run.n_init, r)
    keys = jax.vmap(lambda w: jax.random.fold_in(jax.random.fold_in(run.key, r), w))(jnp.arange(cfg.worlds))
    t0 = time.perf_counter()
    outs = [s.rollout(params, stats, run.lang_table, world_task, init_idx, cfg.beta(r), cfg.motion_noise, keys)
            for s in run.scenes]
    return outs, time.perf_counter() - t0


def _frames_of(run: _Run, outs: list[dict], stats) -> RoundFrames:
    world_task = np.arange(run.cfg.worlds) % len(run.tasks)
    parts = [round_frames(o, jnp.asarray(world_task[s.worlds]), stats) for o, s in zip(outs, run.scenes)]
    return RoundFrames(*(jnp.concatenate(x) for x in zip(*parts)))


def _fit_stats(outs: list[dict], policy_cfg, cfg: DaggerConfig) -> norm_lib.ActionStats:
    labels = np.concatenate([o["label"][o["valid"]] for o in outs])
    if not labels.size:
        raise ArvlaError("DAgger round 0 gave no counted step to fit the action statistics on (every world "
                         "unhealthy?)")
    stats = norm_lib.fit_action_stats(labels, passthrough=action_passthrough(policy_cfg))
    return norm_lib.symmetric(stats) if cfg.action_bounds == "symmetric" else stats


def _demo_prefix(demos, tasks, policy_cfg, cfg: DaggerConfig, stats=None):
    """(the demonstrations as a WindowedDataset with normalised actions, their ActionStats with
    `cfg.action_bounds` (or `stats` where given), their digest), or (None, `stats`, None) without
    demonstrations."""
    if demos is None:
        return None, stats, None
    names = [t.name for t in tasks]
    unknown = sorted(set(demos.task_names) - set(names))
    if unknown:
        raise ArvlaError(f"the demonstrations hold task(s) {', '.join(unknown)}, which this DAgger run does not "
                         f"train on; its tasks: {', '.join(names)}")
    task_ids = [names.index(demos.task_names[i]) for i in demos.task_ids]
    ds, stats = prepare_dataset(demos.episodes, policy_cfg, task_ids=task_ids, stats=stats,
                                symmetric=cfg.action_bounds == "symmetric")
    return ds, stats, demo_set_digest(demos.episodes, task_ids)


def run_dagger(run_dir: str, task_names, *, backend: str, preset: Preset, cfg: DaggerConfig, encoder,
               batch_size: int | None = None, image_size: int | None = None, policy_cfg=None, seed: int = 0,
               progress: bool = True, demos=None, init_from: str | None = None, mesh=None) -> dict:
    """DAgger on `task_names` (LIBERO tasks, any scenes) into `run_dir` (module docstring); `image_size`,
    `batch_size`, `policy_cfg` (an ARVLATConfig) override the preset's; `demos` (a `runs.DemoSet` of
    these tasks) seeds the dataset, `cfg.init_steps` pre-train on it; `init_from` (a trained run's
    directory, e.g. `arvla train`'s, of the same policy, tasks and encoder) gives the first policy and
    its action statistics instead; `mesh` splits worlds and batches."""
    _check_start(cfg, demos, init_from)
    tasks = tuple(get_task(n) for n in task_names)
    image_size = policy_cfg.image_size if policy_cfg is not None else image_size or preset.image_size
    policy_cfg = policy_cfg or policy_config(preset.policy, image_size)
    instructions = [t.instruction for t in tasks]
    config = run_config(policy_cfg, [t.name for t in tasks], encoder.name)
    start_params, start_stats, origin = _start_from(init_from, policy_cfg, config)
    prefix, demo_stats, digest = _demo_prefix(demos, tasks, policy_cfg, cfg, start_stats)
    pre = cfg.init_steps
    train_cfg = _train_config(preset, cfg, seed, batch_size)
    horizon = cfg.horizon or max(t.max_steps for t in tasks)
    scenes = [_Scene(tasks, idx, worlds, backend=backend, image_size=image_size, policy_cfg=policy_cfg,
                     horizon=horizon, cfg=cfg, progress=progress, mesh=mesh)
              for idx, worlds in _scene_worlds(tasks, cfg)]
    key, init_key, rollout_key = jax.random.split(jax.random.PRNGKey(seed), 3)
    run = _Run(run_dir, cfg, tasks, scenes, horizon, int(scenes[0].env.init_qpos.shape[0]), rollout_key,
               jnp.asarray(encoder.encode(instructions), jnp.float32), pre, make_schedule(train_cfg))
    optimizer = make_optimizer(train_cfg)
    params = policy_lib.init(init_key, policy_cfg) if start_params is None else start_params
    appended, stats = _read_state(run_dir)
    stats = demo_stats if stats is None else stats
    # what a resume must keep (more rounds may be asked for, as `arvla train` may train longer)
    settings = {**{k: v for k, v in dataclasses.asdict(cfg).items() if k != "rounds"}, "seed": seed,
                "horizon": horizon, "backend": backend, "demo_set": digest, "init_from": origin}

    def ckpt_spec(stats):
        extras = {"action_stats": norm_lib.to_dict(stats), "instructions": instructions, "dagger": settings}
        # saved at the end of each round's (and the pre-training's) steps only, where a resume starts
        return CheckpointSpec(os.path.join(run_dir, "checkpoints"), config, extras, every=None,
                              resume_checks=("dagger", "action_stats"),
                              resume_message="resuming DAgger from step {step} in {directory}")

    state = restore(ckpt_spec(stats if stats is not None else IDENTITY_STATS), params, optimizer.init(params))
    start = max(state.step - pre, 0) // cfg.train_steps
    if (state.step > pre and (state.step - pre) % cfg.train_steps) or appended not in (start, start + 1):
        raise ArvlaError(f"{run_dir}: the checkpoint (step {state.step}) and the DAgger rounds written "
                         f"({appended}) do not belong together; delete dagger/ and checkpoints/ to start over")
    write_json(os.path.join(run_dir, "run_config.json"),
               {**config, "train": dataclasses.asdict(train_cfg), "dagger": {**settings, "rounds": cfg.rounds}})
    frame_shape = (2, image_size, image_size, 3)
    buffer = empty_buffer(cfg.buffer_rounds, cfg.worlds * horizon, frame_shape, policy_cfg.n_frames, prefix=prefix)
    offset = prefix_frames(prefix)
    append = jax.jit(append_round, static_argnums=(3, 4))
    for r in range(max(0, appended - cfg.buffer_rounds), appended):
        buffer = append(buffer, jnp.int32(r % cfg.buffer_rounds), _load_round(run_dir, r), horizon, offset)
    step_fn = jax.jit(make_train_step(policy_cfg, optimizer, train_cfg.batch_size, mesh))
    state, buffer, run = _replicate(mesh, state, buffer, run)
    compiled = step_fn.lower(state.params, state.opt_state, buffer, run.lang_table, key).compile()
    if state.step < pre:  # behaviour cloning on the demonstrations (only they are valid yet)
        state = _train_steps(run, compiled, state, buffer, key, ckpt_spec(stats), pre, "BC on the demonstrations",
                             "DAgger pre-training").state
    rows = []
    for r in range(start, cfg.rounds):
        row = {"round": r, "beta": cfg.beta(r)}
        if r == appended:  # collect round r
            outs, wall = _collect_round(run, r, state.params, stats if stats is not None else IDENTITY_STATS)
            stats = _fit_stats(outs, policy_cfg, cfg) if stats is None else stats
            frames = _frames_of(run, outs, stats)
            _save_round(run_dir, r, frames, stats, r + 1)
            appended = r + 1
            buffer = append(buffer, jnp.int32(r % cfg.buffer_rounds), frames, horizon, offset)
            buffer = _replicate(mesh, state, buffer, run)[1]
            row = _round_row(r, cfg.beta(r), outs, frames, buffer, wall)
        state, row = _train_round(run, r, compiled, state, buffer, key, ckpt_spec(stats), row)
        _append_log(os.path.join(run_dir, "dagger_log.jsonl"), row, keep_below=r)
        tb_log.log_scalars(run_dir, "dagger", row["step"], {k: row.get(k) for k in ("success_rate", "beta", "loss")})
        rows.append(row)
        _print_round(row, cfg.rounds)
    return {"run_dir": run_dir, "rounds": rows, "steps": state.step, "start_round": start,
            "checkpoint_dir": os.path.join(run_dir, "checkpoints"), "action_stats": norm_lib.to_dict(stats)}


def _check_start(cfg: DaggerConfig, demos, init_from: str | None) -> None:
    cfg.check()
    if cfg.init_steps and demos is None:
        raise ArvlaError(f"init_steps={cfg.init_steps} behaviour-cloning steps need demonstrations (--demos)")
    if cfg.init_steps and init_from is not None:
        raise ArvlaError(f"init_steps={cfg.init_steps} and init_from={init_from!r}: start from a trained run or "
                         "pre-train on the demonstrations, not both")


def _train_config(preset: Preset, cfg: DaggerConfig, seed: int, batch_size: int | None) -> TrainConfig:
    """The preset's training settings over the pre-training and every round's steps, checkpointed
    at each round's end."""
    base = TrainConfig.tiny() if preset.train == "tiny" else TrainConfig()
    return dataclasses.replace(base, steps=cfg.init_steps + cfg.rounds * cfg.train_steps, seed=seed,
                               batch_size=batch_size or base.batch_size,
                               log_every=min(base.log_every, cfg.train_steps), ckpt_every=cfg.train_steps)


def _start_from(init_from: str | None, policy_cfg, config: dict):
    """(params, ActionStats, {"step", "params": their digest}) of the trained run `init_from`'s latest
    checkpoint, checked against this run's policy, tasks and encoder; (None, None, None) without."""
    if init_from is None:
        return None, None, None
    if not os.path.isdir(os.path.join(init_from, "checkpoints")):
        raise ArvlaError(f"--init-from {init_from!r}: no checkpoints/ there; give the directory of a trained run")
    params, stats, _, _ = load_policy(init_from, policy_cfg, expected_config=config)
    step = latest_step(os.path.join(init_from, "checkpoints"))
    print(f"DAgger's first policy: {init_from} (step {step})", flush=True)
    return params, stats, {"step": step, "params": params_digest(params)}


def _replicate(mesh, state, buffer, run: _Run):
    """(state, buffer, run) with the buffer and instruction table replicated over `mesh`, the
    parameters and optimizer state placed by `sharding.put_params` (replicated, or split over an
    fsdp axis > 1): the placement the compiled step takes and returns; unchanged without a mesh."""
    if mesh is None:
        return state, buffer, run
    params, opt_state = sharding.put_params(mesh, (state.params, state.opt_state))
    buffer, lang_table = sharding.put_replicated(mesh, (buffer, run.lang_table))
    return TrainState(state.step, params, opt_state), buffer, dataclasses.replace(run, lang_table=lang_table)


def _train_steps(run: _Run, compiled, state, buffer, key, ckpt: CheckpointSpec, steps: int, bar: str, name: str):
    log = LogSpec(min(50, run.cfg.train_steps), os.path.join(run.run_dir, "train_log.jsonl"), bar=bar, name=name,
                  learning_rate=run.learning_rate)
    return train_loop(compiled, state, (buffer, run.lang_table), steps=steps,
                      key_for=lambda s: jax.random.fold_in(key, s), log=log, ckpt=ckpt)


def _train_round(run: _Run, r: int, compiled, state, buffer, key, ckpt: CheckpointSpec, row: dict):
    cfg = run.cfg
    out = _train_steps(run, compiled, state, buffer, key, ckpt, run.pre_steps + (r + 1) * cfg.train_steps,
                       f"round {r + 1}/{cfg.rounds} train", f"DAgger round {r}")
    return out.state, {**row, "loss": out.final.get("loss"), "train_wall_s": out.wall_s, "step": out.state.step}


def _print_round(row: dict, rounds: int) -> None:
    rate = row.get("success_rate")
    done = "-" if rate is None else f"{100 * rate:.1f}%"
    extra = f", {row['frames_appended']} frames appended, {row['buffer_frames']} in the buffer" \
        if "frames_appended" in row else " (its frames were collected before the resume)"
    print(f"round {row['round'] + 1}/{rounds}: beta {row['beta']:.3f}, rollout success {done}{extra}, "
          f"loss {row['loss']:.4f}", flush=True)
