"""A directory of per-task demonstration files (`collect_suite`'s output) and its manifest.

Where a task's file lives, whether a file already there completes the task or would mix other
settings into a resumed collection, the manifest (a record of the files, which are the truth), and
the atomic write of one task's demos.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from arvla_jax import sharding
from arvla_jax.data import Episode, read_demo_info, write_demos
from arvla_jax.runs import RECORDING_SETTINGS
from envs.errors import ArvlaError
from envs.fileio import atomic_write

MANIFEST = "manifest.json"

# env_args a resumed file must agree with (image size and demo count are read from the file itself)
# -> the `arvla collect` flag that sets it. Every setting a demo set must not mix
# (`runs.RECORDING_SETTINGS`: `arvla train` refuses such a directory) is one of them, the backend
# included: a resume on another backend would make a directory that cannot be trained on.
RESUME_SETTINGS = {"image_size": "--image-size", "n_demos": "--n-demos", "seed": "--seed", "perturbation": None,
                   **RECORDING_SETTINGS}


def suite_demo_path(out_dir: str | os.PathLike, task) -> Path:
    """Where `collect_suite` keeps the demos of `task` (a TaskSpec) in `out_dir`."""
    return Path(out_dir) / f"{task.file_stem}_demo.hdf5"


def existing_demos(path: Path, task, settings: dict) -> tuple[bool, str]:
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


def read_manifest(path: Path) -> dict:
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


def write_manifest(path: Path, manifest: dict) -> None:
    """Written by process 0 only: in a multi-process run every process holds the same manifest."""
    if not sharding.is_writer():
        return
    with atomic_write(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(manifest, f, indent=2)


def resume_plan(groups: list[tuple], out_dir: Path, settings: dict, progress: bool) -> tuple[list[tuple], list]:
    """(scene groups still to collect, tasks whose file is complete), after checking EVERY existing
    file (a file collected with other settings refuses the run before anything is written)."""
    todo_groups, skipped = [], []
    for suite, scene, scene_tasks in groups:
        todo = []
        for task in scene_tasks:
            complete, note = existing_demos(suite_demo_path(out_dir, task), task, settings)
            if note and progress:
                print(note, flush=True)
            (skipped if complete else todo).append(task)
        if todo:
            todo_groups.append((suite, scene, todo))
    return todo_groups, skipped


def open_manifest(out_dir: Path, suites: list[str], settings: dict, skipped: list, n_demos: int,
                   record: dict) -> dict:
    """The directory's manifest with this run's settings, suites, the complete files it skips and
    `record` appended to its runs; written before any collection."""
    manifest = read_manifest(out_dir / MANIFEST)
    manifest.setdefault("failed", {})
    manifest.setdefault("runs", [])
    manifest["settings"] = settings
    manifest["suites"] = sorted(set(manifest.get("suites", [])) | set(suites))
    for task in skipped:
        if task.name not in manifest["tasks"]:  # complete file from an interrupted or older run
            manifest["tasks"][task.name] = {"file": suite_demo_path(out_dir, task).name, "suite": task.suite,
                                            "scene": task.scene, "instruction": task.instruction,
                                            "n_demos": n_demos, "expert_attempts": None}
    manifest["runs"].append(record)
    write_manifest(out_dir / MANIFEST, manifest)
    return manifest


def write_task(out_dir: Path, env, task, episodes: list[Episode], settings: dict, *, suite: str, max_steps: int,
                attempts: int, successes: int, wall_s: float, device: str, unhealthy: int = 0) -> dict:
    """Writes one task's demos (atomically; process 0 only: under a mesh over several processes the
    collected worlds come back whole to every process) and returns its manifest row."""
    path = suite_demo_path(out_dir, task)
    env_args = {"task": task.name, "suite": suite, "scene": task.scene, "backend": env.cfg.backend,
                **settings, "perturbation_seed": 0, "max_steps": max_steps}
    if sharding.is_writer():
        write_demos(path, episodes, instruction=task.instruction, env_args=env_args, problem_name=task.name)
    lengths = [e.num_steps for e in episodes]
    return {"file": path.name, "suite": suite, "scene": task.scene, "instruction": task.instruction,
            "n_demos": len(episodes), "expert_attempts": attempts, "expert_successes": successes,
            "expert_success_rate": successes / attempts, "unhealthy": unhealthy,
            "mean_length": float(np.mean(lengths)),
            "wall_s": wall_s, "device": device, "backend": env.cfg.backend,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
