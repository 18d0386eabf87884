"""Whole suites of demonstrations: one file per task, one compiled program per scene, resumable.

`collect_suite` collects whole suites into a directory, one file per task
(`<task.file_stem>_demo.hdf5`, like LIBERO's per-task files) plus `manifest.json`: one compiled
program per scene runs every (task, attempt) world of that scene, in batches of a fixed world
count, with `arvla_jax.experiments.collect`'s collect function (split over a mesh's devices with
`mesh`). It resumes: a task whose file is already there and complete is skipped, and a file
collected with other settings is an error, not mixed in.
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

from arvla_jax.experiments.collect import _world_episode, jit_collect, make_collect_fn, place_worlds
from arvla_jax.experiments.demo_dir import (MANIFEST, RESUME_SETTINGS, open_manifest, resume_plan,  # noqa: F401
                                            suite_demo_path, write_manifest, write_task)
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.suites import get_suite, suite_tasks

SUITE_BATCH_WORLDS = 100  # worlds per sweep of `collect_suite` (each holds both cameras' frames for every step)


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
                   max_attempts: int | None, mesh=None) -> list[_TaskProgress]:
    """Collects the tasks `todo` of one scene with ONE compiled program (host loop over rounds and
    batches of `n_worlds` worlds, each batch split over `mesh`'s devices when given); returns
    their bookkeeping."""
    n_demos, seed = run.n_demos, run.seed
    env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in todo), backend=backend, image_size=image_size,
                              render=True))
    steps = max_steps or max(t.max_steps for t in todo)
    n_init = int(env.task_init_qpos.shape[1])
    budget = max_attempts or 4 * n_demos + n_init
    n_worlds = min(batch_worlds, len(todo) * n_demos)
    collect = jit_collect(make_collect_fn(env, steps, noise_std), mesh)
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
            args = place_worlds(mesh, (init_idx, keys, None, task_ids))
            if compiled is None:
                t0 = time.perf_counter()
                compiled = collect.lower(*args).compile()
                run.record["compile_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            traj = jax.device_get(compiled(*args))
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
                  max_steps: int | None = None, max_attempts: int | None = None, progress: bool = True,
                  mesh=None) -> dict:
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
    `tasks` restricts the run to some of the suites' task names. `mesh` splits every batch's
    worlds over its devices (`jit_collect`; the same demos as one device, the padding worlds never
    booked); on a mesh over several processes every process gets every world back, and process 0
    alone writes the files and the manifest (`demo_dir.write_task`). Returns a summary dict.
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
              "batch_worlds": batch_worlds, "compile_s": 0.0, "wall_s": 0.0, "unhealthy": 0,
              "devices": 1 if mesh is None else mesh.size}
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
                              max_attempts=max_attempts, mesh=mesh)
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
