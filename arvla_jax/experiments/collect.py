"""Demonstrations: the scripted expert rolled out in one batched, jitted sweep, saved as LIBERO HDF5.

`collect_demos` fills one file with the demos of one task. `collect_suite` collects whole suites
into a directory, one file per task (`<task.file_stem>_demo.hdf5`, like LIBERO's per-task
files) plus `manifest.json`: one compiled program per scene runs every (task, attempt) world of
that scene, in batches of a fixed world count. It resumes: a task whose file is already there
and complete is skipped, and a file collected with other settings is an error, not mixed in.
"""

from __future__ import annotations

import dataclasses
import os
import time
import zlib
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from arvla_jax.data import Episode, read_demos, remove_stale_writes, write_demos
from arvla_jax.experiments.demo_dir import (MANIFEST, RESUME_SETTINGS, open_manifest, resume_plan,  # noqa: F401
                                            suite_demo_path, write_manifest, write_task)
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.experts import expert_agent, task_expert
from envs.libero.suites import get_suite, suite_tasks
from envs.perturb import render_params_for
from envs.rollout import rollout, unit_clip, with_motion_noise

SUITE_BATCH_WORLDS = 100  # worlds per sweep of `collect_suite` (each holds both cameras' frames for every step)


def _record_demo(state, action, aux, next_state) -> dict:
    """A demo step: the observation the expert acted on, its clean action (the label), whether
    the goal held after the step, and the simulator qpos (for re-rendering, e.g. keypoints)."""
    return {**state.obs, "actions": aux["label"], "success": next_state.info["success"], "sim_qpos": state.pipeline_state.qpos}


def make_collect_fn(env, max_steps: int, noise_std: float = 0.0):
    """`collect(init_indices [B], key, render_params=None, task_ids=None) -> trajectory dict of
    [B, T, ...]` (jit it at the call site). `key` is one PRNG key, split over the worlds, or one
    raw key per world [B, 2] (so a world's noise need not depend on its batch). `render_params`
    (batched `[B, ...]`, e.g. `envs.perturb.render_params_for`) renders each world with its own
    look; the expert never looks, so only the images change. `task_ids` [B] picks each world's
    task of a multi-task env (default: the first task).

    Every world runs the full `max_steps`; `first_success` [B] says where each demo ends, and
    `healthy` [B] (`envs.rollout.Trajectory.healthy`) whether its world stayed healthy: an
    unhealthy world is never kept as a demonstration, whatever its success flag.
    With `noise_std > 0` the executed motion (not the gripper) is perturbed by Gaussian noise
    while the recorded label stays the expert's clean action for the visited state (DART-style
    noise injection): the demonstrations then show how to recover from small deviations, which a
    behaviour-cloned policy needs once its own errors compound in closed loop.
    """
    expert_cfg, plans = task_expert(env)
    motion = jnp.array([1, 1, 1, 1, 1, 1, 0], jnp.float32)

    def one_world(init_index, key, render_params, task_id):
        state = env.reset_to(init_index, render_params, task_index=task_id)
        agent = with_motion_noise(expert_agent(expert_cfg, jax.tree.map(lambda x: x[task_id], plans)),
                                  noise_std, motion)
        traj = rollout(env, agent, state, max_steps, key=key, sanitize=unit_clip, record=_record_demo)
        return {**traj.steps, "first_success": traj.first_success, "healthy": traj.healthy}

    def collect(init_indices, key, render_params=None, task_ids=None):
        keys = key if jnp.ndim(key) == 2 else jax.random.split(key, init_indices.shape[0])
        if task_ids is None:
            task_ids = jnp.zeros(init_indices.shape[0], jnp.int32)
        if render_params is None:
            return jax.vmap(lambda i, k, t: one_world(i, k, None, t))(init_indices, keys, task_ids)
        return jax.vmap(one_world)(init_indices, keys, render_params, task_ids)

    return collect


def trajectories_to_episodes(traj: dict, *, keep_failures: bool = False) -> list[Episode]:
    """Host-side: cut each healthy world's trajectory at its first success (LIBERO demos end
    there); unhealthy worlds are dropped (`unhealthy_worlds` counts them)."""
    traj = jax.device_get(traj)
    episodes = [_world_episode(traj, b, keep_failures) for b in range(traj["actions"].shape[0])]
    return [e for e in episodes if e is not None]


def unhealthy_worlds(traj: dict, n_worlds: int | None = None) -> int:
    """How many of the first `n_worlds` (default all) worlds of a trajectory went unhealthy."""
    return int(np.sum(~np.asarray(jax.device_get(traj["healthy"]), bool)[:n_worlds]))


def _world_episode(traj: dict, b: int, keep_failures: bool = False) -> Episode | None:
    """World `b` of a host-side trajectory as an Episode cut at its first success (None if its
    world went unhealthy, or if it never succeeded unless `keep_failures`)."""
    if not bool(traj["healthy"][b]):
        return None
    t_succ = int(traj["first_success"][b])
    if t_succ < 0 and not keep_failures:
        return None
    length = t_succ + 1 if t_succ >= 0 else traj["actions"].shape[1]
    rewards = np.zeros(length, np.float32)
    dones = np.zeros(length, np.uint8)
    if t_succ >= 0:
        rewards[-1], dones[-1] = 1.0, 1
    return Episode(
        actions=np.asarray(traj["actions"][b, :length], np.float32),
        agentview_rgb=np.asarray(traj["agentview_rgb"][b, :length], np.uint8),
        eye_in_hand_rgb=np.asarray(traj["eye_in_hand_rgb"][b, :length], np.uint8),
        ee_pos=np.asarray(traj["ee_pos"][b, :length], np.float32),
        ee_ori=np.asarray(traj["ee_ori"][b, :length], np.float32),
        gripper_states=np.asarray(traj["gripper_states"][b, :length], np.float32),
        joint_states=np.asarray(traj["joint_states"][b, :length], np.float32),
        rewards=rewards, dones=dones, success=t_succ >= 0, sim_qpos=None if "sim_qpos" not in traj else
        np.asarray(traj["sim_qpos"][b, :length], np.float32))


def partial_path(out_path: str | os.PathLike) -> Path:
    """Where `collect_demos` keeps the demos of an unfinished call (not `*.hdf5`: no demo set
    picks it up)."""
    return Path(f"{out_path}.partial")


def _resume_partial(path: Path, settings: dict) -> tuple[list[Episode], int, int, int]:
    """(demos, attempts, expert successes, unhealthy worlds) an interrupted `collect_demos` left in
    `path`, or ([], 0, 0, 0) when there is none or it was collected with other `settings` (then it
    starts over)."""
    if not path.exists():
        return [], 0, 0, 0
    try:
        saved = read_demos(path)
    except ArvlaError as err:
        print(f"{path} is not readable ({err}); collecting from the start", flush=True)
        return [], 0, 0, 0
    other = {k: saved.env_args.get(k) for k in settings if saved.env_args.get(k) != settings[k]}
    if other:
        print(f"{path} was collected with {other}, not {({k: settings[k] for k in other})}; collecting from the "
              f"start", flush=True)
        return [], 0, 0, 0
    print(f"resuming from {path}: {len(saved.episodes)} demos in {saved.env_args['attempts']} attempts", flush=True)
    return (saved.episodes, int(saved.env_args["attempts"]), int(saved.env_args["successes"]),
            int(saved.env_args.get("unhealthy", 0)))


def collect_demos(env, out_path: str, n_demos: int, *, max_steps: int | None = None, batch_size: int = 50,
                  seed: int = 0, noise_std: float = 0.05, progress: bool = True, perturbation: str = "none",
                  perturbation_seed: int = 0) -> dict:
    """Collects `n_demos` successful expert demonstrations from the task's fixed initial states.

    `perturbation` (a render perturbation of `envs.perturb`) records the demos under shifted looks,
    one draw per attempted episode from `perturbation_seed` (adaptation data for a shifted domain).

    Worlds are launched in batches over initial-state indices (cycling the table of 50); failed
    expert episodes are dropped and counted, and so are unhealthy ones (`envs.rollout`'s world
    health), successful or not: attempts, never demos. Returns a summary (success rate, "unhealthy").

    The file is written once, atomically, when every demo is in. Until then the demos of the
    batches run so far are kept beside it (`partial_path`, rewritten after each batch that adds
    some): an interrupted call is resumed by the next one with the same settings, which replays the
    same keys and initial states from the next batch on (the demos are those of an uninterrupted
    call), and temporary files of a killed write are removed.
    """
    if n_demos < 1:
        raise ArvlaError(f"n_demos must be >= 1, got {n_demos}")
    if not env.cfg.render:
        raise ArvlaError("demonstrations need camera images: build the env with render=True")
    max_steps = max_steps or env.task.max_steps
    env_args = {"task": env.task.name, "backend": env.cfg.backend, "image_size": env.cfg.image_size,
                "expert_noise_std": noise_std, "perturbation": perturbation,
                "perturbation_seed": perturbation_seed,
                "timestep": env.cfg.timestep, "control_hz": env.cfg.control_hz}
    partial = partial_path(out_path)
    for stale in remove_stale_writes(out_path) + remove_stale_writes(partial):
        print(f"removed {stale}, left by an interrupted write", flush=True)
    settings = {**env_args, "seed": seed, "batch_size": batch_size, "max_steps": max_steps}
    episodes, attempts, successes, unhealthy = _resume_partial(partial, settings)
    collect = jax.jit(make_collect_fn(env, max_steps, noise_std))
    key = jax.random.PRNGKey(seed)
    for _ in range(attempts // batch_size):  # the keys the interrupted call used
        key, _ = jax.random.split(key)
    n_init = int(env.init_qpos.shape[0])
    t0 = time.perf_counter()
    bar = tqdm(total=n_demos, initial=min(len(episodes), n_demos), desc="collect", unit="demo",
               disable=not progress, mininterval=2.0)
    while len(episodes) < n_demos:
        if attempts >= 4 * n_demos + batch_size:
            raise ArvlaError(f"the expert succeeded in only {successes} of {attempts} episodes; "
                             f"cannot collect {n_demos} demonstrations")
        idx = (seed + attempts + np.arange(batch_size)) % n_init
        key, batch_key = jax.random.split(key)
        render_params = None
        if perturbation != "none":
            draws = render_params_for(env, perturbation, attempts + batch_size, perturbation_seed)
            render_params = jax.tree.map(lambda x: x[attempts:], draws)
        traj = jax.device_get(collect(jnp.asarray(idx, jnp.int32), batch_key, render_params))
        batch = trajectories_to_episodes(traj)
        attempts += batch_size
        successes += len(batch)
        unhealthy += unhealthy_worlds(traj)
        take = batch[: n_demos - len(episodes)]
        episodes.extend(take)
        bar.update(len(take))
        if take and len(episodes) < n_demos:
            write_demos(partial, episodes, instruction=env.task.instruction, problem_name=env.task.name,
                        env_args={**settings, "attempts": attempts, "successes": successes,
                                  "unhealthy": unhealthy})
    bar.close()
    wall = time.perf_counter() - t0
    episodes = episodes[:n_demos]
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    write_demos(out_path, episodes, instruction=env.task.instruction, env_args=env_args,
                problem_name=env.task.name)
    partial.unlink(missing_ok=True)
    lengths = [len(e.actions) for e in episodes]
    if unhealthy:
        print(f"{unhealthy} of {attempts} expert episodes went unhealthy (non-finite action or broken physics), "
              "none kept as a demo", flush=True)
    return {"path": out_path, "n_demos": len(episodes), "expert_attempts": attempts,
            "expert_successes": successes, "expert_success_rate": successes / attempts, "unhealthy": unhealthy,
            "mean_length": float(np.mean(lengths)), "noise_std": noise_std, "wall_s": wall}


# ------------------------------------------------------------------------------------------------
# whole suites: one file per task, one compiled program per scene, resumable


def _world_keys(seed: int, task_names: Sequence[str], attempts: Sequence[int]) -> jax.Array:
    """One raw key [B, 2] per (task, attempt) world, from the seed, the task's name and the attempt
    number only: a task's demos do not depend on which other tasks share its batches."""
    root = jax.random.PRNGKey(seed)
    tags = np.asarray([zlib.crc32(name.encode()) for name in task_names], np.uint32)
    return jax.vmap(lambda t, a: jax.random.fold_in(jax.random.fold_in(root, t), a))(
        jnp.asarray(tags), jnp.asarray(np.asarray(attempts, np.uint32)))


def _suite_tasks(suites: Sequence[str], only: Sequence[str] | None) -> list[tuple]:
    """[(suite, scene, [TaskSpec...])] in LIBERO's order, restricted to the task names `only`."""
    groups, every = [], []
    for suite in suites:
        for scene in get_suite(suite).scenes:
            tasks = list(suite_tasks(suite, scene.name))
            every += [t.name for t in tasks]
            groups.append((suite, scene.name, tasks))
    if only is not None:
        unknown = [name for name in only if name not in every]
        if unknown:
            raise ArvlaError(f"task(s) {', '.join(map(repr, unknown))} are not in suite(s) {', '.join(suites)}; "
                             f"valid tasks: {', '.join(every)}")
        groups = [(su, sc, [t for t in tasks if t.name in only]) for su, sc, tasks in groups]
    return [g for g in groups if g[2]]


@dataclasses.dataclass
class _TaskProgress:
    """Host-side bookkeeping of one task during `collect_suite`."""

    task: Any  # the TaskSpec
    episodes: list = dataclasses.field(default_factory=list)  # its successful demos so far, in attempt order
    next_attempt: int = 0  # attempts handed out to worlds
    attempts: int = 0  # attempts run
    successes: int = 0  # healthy successful attempts
    unhealthy: int = 0  # attempts whose world went unhealthy (never kept, successful or not)
    wall_s: float = 0.0  # its share of the batches' wall time
    state: str = "active"  # -> "done" | "failed"


@dataclasses.dataclass
class _SuiteRun:
    """What one `collect_suite` call shares across its scenes: the settings, the manifest and this
    run's record in it (`manifest["runs"][-1]`), the progress bar."""

    out_dir: Path
    n_demos: int
    seed: int
    settings: dict
    manifest: dict
    record: dict
    device: str
    bar: Any
    progress: bool
    t_start: float = dataclasses.field(default_factory=time.perf_counter)

    @property
    def manifest_path(self) -> Path:
        return self.out_dir / MANIFEST

    def save_manifest(self) -> None:
        write_manifest(self.manifest_path, self.manifest)


def _parse_suites(suites: str | Sequence[str]) -> list[str]:
    """A suite name, a comma list or a sequence -> the distinct names, in order."""
    suites = [s.strip() for s in suites.split(",") if s.strip()] if isinstance(suites, str) else list(suites)
    suites = list(dict.fromkeys(suites))
    if not suites:
        raise ArvlaError("no suite given; name one or more of: libero_spatial, libero_object, libero_goal, libero_10")
    return suites


def _round_worlds(progress: list[_TaskProgress], n_demos: int, budget: int, n_worlds: int) -> list[tuple[int, int]]:
    """The (task index, attempt) worlds of one round: each active task one attempt per missing
    demo, task-major and attempts in order (a task completes as early as it can); the last batch's
    spare worlds go to further attempts of the active tasks, round robin, within their budget."""
    active = [k for k, t in enumerate(progress) if t.state == "active"]
    worlds = []
    for k in active:
        t = progress[k]
        m = min(n_demos - len(t.episodes), budget - t.next_attempt)
        worlds += [(k, t.next_attempt + j) for j in range(m)]
        t.next_attempt += m
    spare = -len(worlds) % n_worlds
    while spare:
        takers = [k for k in active if progress[k].next_attempt < budget][:spare]
        if not takers:
            break
        worlds += [(k, progress[k].next_attempt) for k in takers]
        for k in takers:
            progress[k].next_attempt += 1
        spare -= len(takers)
    return worlds


def _take_batch(traj: dict, chunk: list[tuple[int, int]], progress: list[_TaskProgress], n_demos: int,
                share_s: float) -> int:
    """Books a batch's worlds (host-side trajectory `traj`, world b = `chunk[b]`) into `progress`;
    returns how many demos were kept. An unhealthy world is an attempt, never a demo."""
    kept = 0
    for b, (k, _) in enumerate(chunk):
        ep = _world_episode(traj, b)
        t = progress[k]
        t.attempts += 1
        t.wall_s += share_s
        t.unhealthy += int(not bool(traj["healthy"][b]))
        if ep is None:
            continue
        t.successes += 1
        if t.state == "active" and len(t.episodes) < n_demos:
            t.episodes.append(ep)
            kept += 1
    return kept


def _finish_task(run: _SuiteRun, env, t: _TaskProgress, *, suite: str, max_steps: int) -> None:
    """Writes a task's complete file, then the manifest."""
    t.state = "done"
    row = write_task(run.out_dir, env, t.task, t.episodes, run.settings, suite=suite, max_steps=max_steps,
                      attempts=t.attempts, successes=t.successes, unhealthy=t.unhealthy, wall_s=t.wall_s,
                      device=run.device)
    t.episodes = []
    run.manifest["tasks"][t.task.name] = row
    run.manifest["failed"].pop(t.task.name, None)
    run.record["collected"].append(t.task.name)
    run.record["wall_s"] = time.perf_counter() - run.t_start
    run.save_manifest()
    if run.progress:
        run.bar.write(f"{t.task.name}: {run.n_demos} demos (expert {t.successes}/{t.attempts}, "
                      f"mean {row['mean_length']:.0f} steps) -> {row['file']}")
    if t.unhealthy:
        run.bar.write(f"{t.task.name}: {t.unhealthy} of {t.attempts} expert episodes went unhealthy (non-finite "
                      f"action or broken physics); none of them is kept as a demonstration")


def _fail_task(run: _SuiteRun, t: _TaskProgress, *, suite: str, scene: str) -> None:
    t.state = "failed"
    t.episodes = []
    run.manifest["failed"][t.task.name] = {"suite": suite, "scene": scene, "demos": run.n_demos,
                                           "expert_attempts": t.attempts, "expert_successes": t.successes,
                                           "unhealthy": t.unhealthy}
    run.record["failed"].append(t.task.name)
    run.save_manifest()


def _collect_scene(run: _SuiteRun, suite: str, scene: str, todo: list, *, backend: str, image_size: int,
                   batch_worlds: int, noise_std: float, max_steps: int | None,
                   max_attempts: int | None) -> list[_TaskProgress]:
    """Collects the tasks `todo` of one scene with ONE compiled program (host loop over rounds and
    batches of `n_worlds` worlds); returns their bookkeeping."""
    n_demos, seed = run.n_demos, run.seed
    env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in todo), backend=backend, image_size=image_size,
                              render=True))
    steps = max_steps or max(t.max_steps for t in todo)
    n_init = int(env.task_init_qpos.shape[1])
    budget = max_attempts or 4 * n_demos + n_init
    n_worlds = min(batch_worlds, len(todo) * n_demos)
    collect = jax.jit(make_collect_fn(env, steps, noise_std))
    compiled = None
    progress = [_TaskProgress(task) for task in todo]
    while any(t.state == "active" for t in progress):
        worlds = _round_worlds(progress, n_demos, budget, n_worlds)
        for start in range(0, len(worlds), n_worlds):
            chunk = worlds[start:start + n_worlds]
            padded = chunk + [chunk[-1]] * (n_worlds - len(chunk))
            task_ids = jnp.asarray([k for k, _ in padded], jnp.int32)
            init_idx = jnp.asarray([(seed + a) % n_init for _, a in padded], jnp.int32)
            keys = _world_keys(seed, [todo[k].name for k, _ in padded], [a for _, a in padded])
            if compiled is None:
                t0 = time.perf_counter()
                compiled = collect.lower(init_idx, keys, None, task_ids).compile()
                run.record["compile_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            traj = jax.device_get(compiled(init_idx, keys, None, task_ids))
            run.bar.update(_take_batch(traj, chunk, progress, n_demos, (time.perf_counter() - t0) / len(chunk)))
            del traj
            for k in {k for k, _ in chunk}:
                if progress[k].state == "active" and len(progress[k].episodes) == n_demos:
                    _finish_task(run, env, progress[k], suite=suite, max_steps=steps)
        for t in progress:
            if t.state == "active" and t.next_attempt >= budget:
                _fail_task(run, t, suite=suite, scene=scene)
    return progress


def collect_suite(suites: str | Sequence[str], out_dir: str | os.PathLike, n_demos: int = 50, *,
                  backend: str = "c", image_size: int = 128, batch_worlds: int = SUITE_BATCH_WORLDS,
                  noise_std: float = 0.02, seed: int = 0, tasks: Sequence[str] | None = None,
                  max_steps: int | None = None, max_attempts: int | None = None, progress: bool = True) -> dict:
    """Collects `n_demos` successful expert demos of every task of `suites` (a name, a comma list
    or a sequence) into `out_dir`: one HDF5 per task (`suite_demo_path`) and `manifest.json`.

    Per scene, ONE jitted program runs `batch_worlds` worlds at a time (fewer when the whole
    scene needs fewer); world (task, attempt a) starts from the task's initial state
    (seed + a) mod 50 with noise keyed by (seed, task, a), so a task's demos are the same
    whichever tasks it is collected with. The first round gives each task `n_demos` attempts;
    failed expert episodes are dropped, and later rounds give each task one attempt per missing
    demo. Spare worlds of a round's last batch go to further attempts of the round's tasks (their
    successes count toward the expert's success rate; demos beyond `n_demos` are dropped), and
    only when no task may take one more is the batch padded by repeating worlds. A task's demos
    are the first `n_demos` successes in attempt order; an unhealthy world is an attempt, never a
    demo ("unhealthy" in the manifest and the summary). A task that does not reach `n_demos` in
    `max_attempts` (default 4 * n_demos + 50) is an ArvlaError naming it, raised after the other
    tasks are collected.

    Each task's file is written atomically as soon as it is complete, and the manifest after it,
    so an interruption loses at most the unfinished tasks and never leaves a partial file. A
    rerun skips tasks whose file is complete; a file collected with other settings
    (`RESUME_SETTINGS`, the task or its instruction) is an ArvlaError naming it and the setting.
    `tasks` restricts the run to some of the suites' task names. Returns a summary dict.
    """
    suites = _parse_suites(suites)
    if n_demos < 1:
        raise ArvlaError(f"n_demos must be >= 1, got {n_demos}")
    if batch_worlds < 1:
        raise ArvlaError(f"batch_worlds must be >= 1, got {batch_worlds}")
    if max_attempts is not None and max_attempts < n_demos:
        raise ArvlaError(f"max_attempts={max_attempts} cannot give n_demos={n_demos} demonstrations")
    groups = _suite_tasks(suites, tasks)
    out_dir = Path(out_dir)
    defaults = EnvConfig()
    settings = {"image_size": int(image_size), "n_demos": int(n_demos), "expert_noise_std": float(noise_std),
                "seed": int(seed), "perturbation": "none", "backend": backend, "timestep": defaults.timestep,
                "control_hz": defaults.control_hz}
    todo_groups, skipped = resume_plan(groups, out_dir, settings, progress)

    out_dir.mkdir(parents=True, exist_ok=True)
    device = str(jax.devices()[0].device_kind)
    record = {"started": time.strftime("%Y-%m-%dT%H:%M:%S"), "suites": suites, "collected": [],
              "skipped": [t.name for t in skipped], "failed": [], "device": device, "backend": backend,
              "batch_worlds": batch_worlds, "compile_s": 0.0, "wall_s": 0.0, "unhealthy": 0}
    manifest = open_manifest(out_dir, suites, settings, skipped, n_demos, record)
    if skipped and progress:
        print(f"already collected, skipped: {', '.join(t.name for t in skipped)}", flush=True)

    n_todo = sum(len(todo) for _, _, todo in todo_groups)
    bar = tqdm(total=n_todo * n_demos, desc="collect", unit="demo", disable=not progress or not n_todo,
               mininterval=2.0)
    run = _SuiteRun(out_dir, n_demos, seed, settings, manifest, record, device, bar, progress)
    attempts_total = successes_total = unhealthy_total = 0
    failed: list[str] = []
    for suite, scene, todo in todo_groups:  # host loop: one compiled program per scene
        bar.set_postfix_str(scene)
        done = _collect_scene(run, suite, scene, todo, backend=backend, image_size=image_size,
                              batch_worlds=batch_worlds, noise_std=noise_std, max_steps=max_steps,
                              max_attempts=max_attempts)
        failed += [t.task.name for t in done if t.state == "failed"]
        attempts_total += sum(t.attempts for t in done)
        successes_total += sum(t.successes for t in done)
        unhealthy_total += sum(t.unhealthy for t in done)
    bar.close()
    record["wall_s"] = time.perf_counter() - run.t_start
    record["unhealthy"] = unhealthy_total
    run.save_manifest()
    return _suite_summary(run, suites, failed, attempts_total, successes_total, backend)


def _suite_summary(run: _SuiteRun, suites: list[str], failed: list[str], attempts: int, successes: int,
                   backend: str) -> dict:
    """`collect_suite`'s return value; an ArvlaError naming the tasks the expert could not finish."""
    record, manifest = run.record, run.manifest
    summary = {"out_dir": str(run.out_dir), "manifest": str(run.manifest_path), "suites": suites,
               "collected": record["collected"], "skipped": record["skipped"], "failed": failed,
               "n_demos": run.n_demos, "demos_collected": run.n_demos * len(record["collected"]),
               "expert_attempts": attempts, "expert_successes": successes,
               "expert_success_rate": successes / attempts if attempts else None, "unhealthy": record["unhealthy"],
               "wall_s": record["wall_s"], "compile_s": record["compile_s"], "device": run.device, "backend": backend}
    if failed:
        rows = "; ".join(f"{name}: {manifest['failed'][name]['expert_successes']} successes in "
                         f"{manifest['failed'][name]['expert_attempts']} attempts" for name in failed)
        raise ArvlaError(f"the expert could not reach {run.n_demos} demos for {len(failed)} task(s): {rows} "
                         f"(the other tasks' files are written; see {run.manifest_path})")
    return summary
