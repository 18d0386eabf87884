"""Demonstrations: the scripted expert rolled out in one batched, jitted sweep, saved as LIBERO HDF5.

`collect_demos` fills one file with the demos of one task. `collect_suite` collects whole suites
into a directory, one file per task (`<task.file_stem>_demo.hdf5`, like LIBERO's per-task
files) plus `manifest.json`: one compiled program per scene runs every (task, attempt) world of
that scene, in batches of a fixed world count. It resumes: a task whose file is already there
and complete is skipped, and a file collected with other settings is an error, not mixed in.
"""

from __future__ import annotations

import json
import math
import os
import time
import zlib
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax.data import Episode, read_demo_info, write_demos
from envs.errors import ArvlaError
from envs.fileio import atomic_write
from envs.libero.experts import expert_init, expert_step, task_expert

SUITE_BATCH_WORLDS = 100  # worlds per sweep of `collect_suite` (each holds both cameras' frames for every step)
MANIFEST = "manifest.json"


def make_collect_fn(env, max_steps: int, noise_std: float = 0.0):
    """`collect(init_indices [B], key, render_params=None, task_ids=None) -> trajectory dict of
    [B, T, ...]` (jit it at the call site). `key` is one PRNG key, split over the worlds, or one
    raw key per world [B, 2] (so a world's noise need not depend on its batch). `render_params`
    (batched `[B, ...]`, e.g. `envs.perturb.render_params_for`) renders each world with its own
    look; the expert never looks, so only the images change. `task_ids` [B] picks each world's
    task of a multi-task env (default: the first task).

    Every world runs the full `max_steps`; `first_success` [B] says where each demo ends.
    With `noise_std > 0` the executed motion (not the gripper) is perturbed by Gaussian noise
    while the recorded label stays the expert's clean action for the visited state (DART-style
    noise injection): the demonstrations then show how to recover from small deviations, which a
    behaviour-cloned policy needs once its own errors compound in closed loop.
    """
    expert_cfg, plans = task_expert(env)
    motion = jnp.array([1, 1, 1, 1, 1, 1, 0], jnp.float32)

    def one_world(init_index, key, render_params, task_id):
        state = env.reset_to(init_index, render_params, task_index=task_id)
        plan = jax.tree.map(lambda x: x[task_id], plans)

        def body(carry, step_key):
            state, est, first_success, t = carry
            action, est = expert_step(expert_cfg, plan, state.pipeline_state, est)
            record = {k: v for k, v in state.obs.items()}
            record["actions"] = action
            noise = noise_std * motion * jax.random.normal(step_key, (7,))
            state = env.step(state, jnp.clip(action + noise, -1.0, 1.0))
            success = state.info["success"]
            first_success = jnp.where((first_success < 0) & success, t, first_success)
            record["success"] = success
            return (state, est, first_success, t + 1), record

        carry0 = (state, expert_init(), jnp.int32(-1), jnp.int32(0))
        (state, _, first_success, _), traj = jax.lax.scan(body, carry0, jax.random.split(key, max_steps))
        traj["first_success"] = first_success
        return traj

    def collect(init_indices, key, render_params=None, task_ids=None):
        keys = key if jnp.ndim(key) == 2 else jax.random.split(key, init_indices.shape[0])
        if task_ids is None:
            task_ids = jnp.zeros(init_indices.shape[0], jnp.int32)
        if render_params is None:
            return jax.vmap(lambda i, k, t: one_world(i, k, None, t))(init_indices, keys, task_ids)
        return jax.vmap(one_world)(init_indices, keys, render_params, task_ids)

    return collect


def trajectories_to_episodes(traj: dict, *, keep_failures: bool = False) -> list[Episode]:
    """Host-side: cut each world's trajectory at its first success (LIBERO demos end there)."""
    traj = jax.device_get(traj)
    episodes = [_world_episode(traj, b, keep_failures) for b in range(traj["actions"].shape[0])]
    return [e for e in episodes if e is not None]


def _world_episode(traj: dict, b: int, keep_failures: bool = False) -> Episode | None:
    """World `b` of a host-side trajectory as an Episode cut at its first success (None if it
    never succeeded, unless `keep_failures`)."""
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
        rewards=rewards, dones=dones, success=t_succ >= 0)


def collect_demos(env, out_path: str, n_demos: int, *, max_steps: int | None = None, batch_size: int = 50,
                  seed: int = 0, noise_std: float = 0.05, progress: bool = True, perturbation: str = "none",
                  perturbation_seed: int = 0) -> dict:
    """Collects `n_demos` successful expert demonstrations from the task's fixed initial states.

    `perturbation` (a render perturbation of `envs.perturb`) records the demos under shifted looks,
    one draw per attempted episode from `perturbation_seed` (adaptation data for a shifted domain).

    Worlds are launched in batches over initial-state indices (cycling the table of 50); failed
    expert episodes are dropped and counted. Returns a summary (expert success rate etc.).
    """
    from tqdm import tqdm

    if n_demos < 1:
        raise ArvlaError(f"n_demos must be >= 1, got {n_demos}")
    if not env.cfg.render:
        raise ArvlaError("demonstrations need camera images: build the env with render=True")
    max_steps = max_steps or env.task.max_steps
    collect = jax.jit(make_collect_fn(env, max_steps, noise_std))
    key = jax.random.PRNGKey(seed)
    n_init = int(env.init_qpos.shape[0])
    episodes: list[Episode] = []
    attempts = successes = 0
    t0 = time.perf_counter()
    next_index = seed % n_init
    bar = tqdm(total=n_demos, desc="collect", unit="demo", disable=not progress, mininterval=2.0)
    while len(episodes) < n_demos:
        if attempts >= 4 * n_demos + batch_size:
            raise ArvlaError(f"the expert succeeded in only {successes} of {attempts} episodes; "
                             f"cannot collect {n_demos} demonstrations")
        idx = (next_index + np.arange(batch_size)) % n_init
        next_index = int(idx[-1] + 1) % n_init
        key, batch_key = jax.random.split(key)
        render_params = None
        if perturbation != "none":
            from envs.perturb import render_params_for

            draws = render_params_for(env, perturbation, attempts + batch_size, perturbation_seed)
            render_params = jax.tree.map(lambda x: x[attempts:], draws)
        traj = collect(jnp.asarray(idx, jnp.int32), batch_key, render_params)
        batch = trajectories_to_episodes(traj)
        attempts += batch_size
        successes += len(batch)
        take = batch[: n_demos - len(episodes)]
        episodes.extend(take)
        bar.update(len(take))
    bar.close()
    wall = time.perf_counter() - t0
    env_args = {"task": env.task.name, "backend": env.cfg.backend, "image_size": env.cfg.image_size,
                "expert_noise_std": noise_std, "perturbation": perturbation,
                "perturbation_seed": perturbation_seed,
                "timestep": env.cfg.timestep, "control_hz": env.cfg.control_hz}
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    write_demos(out_path, episodes, instruction=env.task.instruction, env_args=env_args,
                problem_name=env.task.name)
    lengths = [len(e.actions) for e in episodes]
    return {"path": out_path, "n_demos": len(episodes), "expert_attempts": attempts,
            "expert_successes": successes, "expert_success_rate": successes / attempts,
            "mean_length": float(np.mean(lengths)), "noise_std": noise_std, "wall_s": wall}


# ------------------------------------------------------------------------------------------------
# whole suites: one file per task, one compiled program per scene, resumable

# env_args a resumed file must agree with (image size and demo count are read from the file itself)
# -> the `arvla collect` flag that sets it. The backend is recorded but not compared: C and MJX
# step the same model, and a collection may well be resumed on another machine.
RESUME_SETTINGS = {"image_size": "--image-size", "n_demos": "--n-demos", "expert_noise_std": "--expert-noise",
                   "seed": "--seed", "perturbation": None, "timestep": None, "control_hz": None}


def suite_demo_path(out_dir: str | os.PathLike, task) -> Path:
    """Where `collect_suite` keeps the demos of `task` (a TaskSpec) in `out_dir`."""
    return Path(out_dir) / f"{task.file_stem}_demo.hdf5"


def _world_keys(seed: int, task_names: Sequence[str], attempts: Sequence[int]) -> jax.Array:
    """One raw key [B, 2] per (task, attempt) world, from the seed, the task's name and the attempt
    number only: a task's demos do not depend on which other tasks share its batches."""
    root = jax.random.PRNGKey(seed)
    tags = np.asarray([zlib.crc32(name.encode()) for name in task_names], np.uint32)
    return jax.vmap(lambda t, a: jax.random.fold_in(jax.random.fold_in(root, t), a))(
        jnp.asarray(tags), jnp.asarray(np.asarray(attempts, np.uint32)))


def _existing_demos(path: Path, task, settings: dict) -> tuple[bool, str]:
    """(complete, note) for the file a task would be written to: complete when it is readable and
    holds `settings["n_demos"]` demos of this task collected with `settings`; an ArvlaError naming
    the file and the setting when it was collected differently (resuming would mix the two)."""
    if not path.exists():
        return False, ""
    try:
        info = read_demo_info(path)
    except ArvlaError as err:
        return False, f"{path} is not readable ({err}); collecting {task.name} again"
    name = info.env_args.get("task", info.problem_info.get("problem_name"))
    if name != task.name:
        raise ArvlaError(f"{path} holds demos of task {name!r}, not {task.name!r}; move it out of the directory")
    found = {"image_size": info.image_shape[0] if info.image_shape[0] == info.image_shape[1] else info.image_shape,
             "n_demos": info.n_episodes}
    found.update({k: info.env_args[k] for k in RESUME_SETTINGS if k not in found and k in info.env_args})
    mismatched = []
    for key, flag in RESUME_SETTINGS.items():
        if key not in found:
            continue
        have, want = found[key], settings[key]
        same = (math.isclose(float(have), float(want), rel_tol=1e-9, abs_tol=1e-12)
                if isinstance(have, (int, float)) and isinstance(want, (int, float)) else have == want)
        if not same:
            mismatched.append((key, flag, have, want))
    if mismatched:
        flags = " ".join(f"{flag} {have}" for _, flag, have, _ in mismatched if flag)
        how = f"pass {flags} to resume it" if flags else "collect with the file's settings to resume it"
        raise ArvlaError(f"{path} was collected with {', '.join(f'{k}={h!r}' for k, _, h, _ in mismatched)} but this "
                         f"run asks for {', '.join(f'{k}={w!r}' for k, _, _, w in mismatched)}; {how}, or move the "
                         f"file away to collect {task.name} again")
    if info.instruction != task.instruction:
        raise ArvlaError(f"{path} has the instruction {info.instruction!r} but task {task.name} now reads "
                         f"{task.instruction!r}; move the file away to collect it again")
    return True, ""


def _read_manifest(path: Path) -> dict:
    """The directory's manifest, or a fresh one when there is none or it is unreadable (it is a
    record of the files, which are the truth)."""
    try:
        with open(path) as f:
            manifest = json.load(f)
        if isinstance(manifest, dict) and isinstance(manifest.get("tasks"), dict):
            return manifest
    except (OSError, ValueError):
        pass
    return {"tasks": {}, "failed": {}, "runs": []}


def _write_manifest(path: Path, manifest: dict) -> None:
    with atomic_write(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(manifest, f, indent=2)


def _suite_tasks(suites: Sequence[str], only: Sequence[str] | None) -> list[tuple]:
    """[(suite, scene, [TaskSpec...])] in LIBERO's order, restricted to the task names `only`."""
    from envs.libero.suites import get_suite, suite_tasks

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
    are the first `n_demos` successes in attempt order. A task that does not reach `n_demos` in
    `max_attempts` (default 4 * n_demos + 50) is an ArvlaError naming it, raised after the other
    tasks are collected.

    Each task's file is written atomically as soon as it is complete, and the manifest after it,
    so an interruption loses at most the unfinished tasks and never leaves a partial file. A
    rerun skips tasks whose file is complete; a file collected with other settings
    (`RESUME_SETTINGS`, the task or its instruction) is an ArvlaError naming it and the setting.
    `tasks` restricts the run to some of the suites' task names. Returns a summary dict.
    """
    from tqdm import tqdm

    from envs.libero.env import EnvConfig, LiberoEnv

    suites = [s.strip() for s in suites.split(",") if s.strip()] if isinstance(suites, str) else list(suites)
    suites = list(dict.fromkeys(suites))
    if not suites:
        raise ArvlaError("no suite given; name one or more of: libero_spatial, libero_object, libero_goal, libero_10")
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
                "seed": int(seed), "perturbation": "none", "timestep": defaults.timestep,
                "control_hz": defaults.control_hz}

    todo_groups, skipped = [], []
    for suite, scene, scene_tasks in groups:  # check every existing file before collecting anything
        todo = []
        for task in scene_tasks:
            complete, note = _existing_demos(suite_demo_path(out_dir, task), task, settings)
            if note and progress:
                print(note, flush=True)
            (skipped if complete else todo).append(task)
        if todo:
            todo_groups.append((suite, scene, todo))

    out_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = out_dir / MANIFEST
    manifest = _read_manifest(manifest_path)
    manifest.setdefault("failed", {})
    manifest.setdefault("runs", [])
    manifest["settings"] = settings
    manifest["suites"] = sorted(set(manifest.get("suites", [])) | set(suites))
    for task in skipped:
        if task.name not in manifest["tasks"]:  # complete file from an interrupted or older run
            manifest["tasks"][task.name] = {"file": suite_demo_path(out_dir, task).name, "suite": task.suite,
                                            "scene": task.scene, "instruction": task.instruction,
                                            "n_demos": n_demos, "expert_attempts": None}
    device = str(jax.devices()[0].device_kind)
    run = {"started": time.strftime("%Y-%m-%dT%H:%M:%S"), "suites": suites, "collected": [],
           "skipped": [t.name for t in skipped], "failed": [], "device": device, "backend": backend,
           "batch_worlds": batch_worlds, "compile_s": 0.0, "wall_s": 0.0}
    manifest["runs"].append(run)
    _write_manifest(manifest_path, manifest)
    if skipped and progress:
        print(f"already collected, skipped: {', '.join(t.name for t in skipped)}", flush=True)

    t_start = time.perf_counter()
    n_todo = sum(len(todo) for _, _, todo in todo_groups)
    bar = tqdm(total=n_todo * n_demos, desc="collect", unit="demo", disable=not progress or not n_todo,
               mininterval=2.0)
    attempts_total = successes_total = 0
    failed: list[str] = []
    for suite, scene, todo in todo_groups:
        bar.set_postfix_str(scene)
        env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in todo), backend=backend, image_size=image_size,
                                  render=True))
        steps = max_steps or max(t.max_steps for t in todo)
        n_init = int(env.task_init_qpos.shape[1])
        budget = max_attempts or 4 * n_demos + n_init
        n_worlds = min(batch_worlds, len(todo) * n_demos)
        collect = jax.jit(make_collect_fn(env, steps, noise_std))
        compiled = None
        names = [t.name for t in todo]
        episodes = [[] for _ in todo]
        next_attempt, attempts, successes, wall = [0] * len(todo), [0] * len(todo), [0] * len(todo), [0.0] * len(todo)
        state = ["active"] * len(todo)  # -> "done" | "failed"
        while "active" in state:
            active = [k for k, s in enumerate(state) if s == "active"]
            worlds = []
            for k in active:  # task-major, attempts in order: a task completes as early as it can
                m = min(n_demos - len(episodes[k]), budget - next_attempt[k])
                worlds += [(k, next_attempt[k] + j) for j in range(m)]
                next_attempt[k] += m
            spare = -len(worlds) % n_worlds
            while spare:  # the last batch's spare worlds: further attempts, round robin
                takers = [k for k in active if next_attempt[k] < budget][:spare]
                if not takers:
                    break
                worlds += [(k, next_attempt[k]) for k in takers]
                for k in takers:
                    next_attempt[k] += 1
                spare -= len(takers)
            for start in range(0, len(worlds), n_worlds):
                chunk = worlds[start:start + n_worlds]
                padded = chunk + [chunk[-1]] * (n_worlds - len(chunk))
                task_ids = jnp.asarray([k for k, _ in padded], jnp.int32)
                init_idx = jnp.asarray([(seed + a) % n_init for _, a in padded], jnp.int32)
                keys = _world_keys(seed, [names[k] for k, _ in padded], [a for _, a in padded])
                if compiled is None:
                    t0 = time.perf_counter()
                    compiled = collect.lower(init_idx, keys, None, task_ids).compile()
                    run["compile_s"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                traj = jax.device_get(compiled(init_idx, keys, None, task_ids))
                share = (time.perf_counter() - t0) / len(chunk)
                kept = 0
                for b, (k, _) in enumerate(chunk):
                    ep = _world_episode(traj, b)
                    attempts[k] += 1
                    wall[k] += share
                    if ep is None:
                        continue
                    successes[k] += 1
                    if state[k] == "active" and len(episodes[k]) < n_demos:
                        episodes[k].append(ep)
                        kept += 1
                del traj
                bar.update(kept)
                for k in {k for k, _ in chunk}:
                    if state[k] == "active" and len(episodes[k]) == n_demos:
                        state[k] = "done"
                        row = _write_task(out_dir, env, todo[k], episodes[k], settings, suite=suite,
                                          max_steps=steps, attempts=attempts[k], successes=successes[k],
                                          wall_s=wall[k], device=device)
                        episodes[k] = []
                        manifest["tasks"][todo[k].name] = row
                        manifest["failed"].pop(todo[k].name, None)
                        run["collected"].append(todo[k].name)
                        run["wall_s"] = time.perf_counter() - t_start
                        _write_manifest(manifest_path, manifest)
                        if progress:
                            bar.write(f"{todo[k].name}: {n_demos} demos (expert {successes[k]}/{attempts[k]}, "
                                      f"mean {row['mean_length']:.0f} steps) -> {row['file']}")
            for k in active:
                if state[k] == "active" and next_attempt[k] >= budget:
                    state[k] = "failed"
                    failed.append(todo[k].name)
                    episodes[k] = []
                    manifest["failed"][todo[k].name] = {"suite": suite, "scene": scene, "demos": n_demos,
                                                        "expert_attempts": attempts[k],
                                                        "expert_successes": successes[k]}
                    run["failed"].append(todo[k].name)
                    _write_manifest(manifest_path, manifest)
        attempts_total += sum(attempts)
        successes_total += sum(successes)
    bar.close()
    run["wall_s"] = time.perf_counter() - t_start
    _write_manifest(manifest_path, manifest)
    summary = {"out_dir": str(out_dir), "manifest": str(manifest_path), "suites": suites,
               "collected": run["collected"], "skipped": run["skipped"], "failed": failed,
               "n_demos": n_demos, "demos_collected": n_demos * len(run["collected"]),
               "expert_attempts": attempts_total, "expert_successes": successes_total,
               "expert_success_rate": successes_total / attempts_total if attempts_total else None,
               "wall_s": run["wall_s"], "compile_s": run["compile_s"], "device": device, "backend": backend}
    if failed:
        rows = "; ".join(f"{name}: {manifest['failed'][name]['expert_successes']} successes in "
                         f"{manifest['failed'][name]['expert_attempts']} attempts" for name in failed)
        raise ArvlaError(f"the expert could not reach {n_demos} demos for {len(failed)} task(s): {rows} "
                         f"(the other tasks' files are written; see {manifest_path})")
    return summary


def _write_task(out_dir: Path, env, task, episodes: list[Episode], settings: dict, *, suite: str, max_steps: int,
                attempts: int, successes: int, wall_s: float, device: str) -> dict:
    """Writes one task's demos (atomically) and returns its manifest row."""
    path = suite_demo_path(out_dir, task)
    env_args = {"task": task.name, "suite": suite, "scene": task.scene, "backend": env.cfg.backend,
                **settings, "perturbation_seed": 0, "max_steps": max_steps}
    write_demos(path, episodes, instruction=task.instruction, env_args=env_args, problem_name=task.name)
    lengths = [e.num_steps for e in episodes]
    return {"file": path.name, "suite": suite, "scene": task.scene, "instruction": task.instruction,
            "n_demos": len(episodes), "expert_attempts": attempts, "expert_successes": successes,
            "expert_success_rate": successes / attempts, "mean_length": float(np.mean(lengths)),
            "wall_s": wall_s, "device": device, "backend": env.cfg.backend,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
