"""What a training run reads and leaves behind: its demonstration files and its run directory.

`load_demos` turns a `--demos` spec (one HDF5, a directory of them, or a comma list) into the
episodes, instructions and task ids `train.train` takes; `load_run` reads a trained run
directory back (its run_config.json and latest checkpoint) for evaluation or adaptation.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

from arvla_jax.data import read_demo_info, read_demos, resolve_demo_paths
from arvla_jax.multihost_data import gather_episodes, local_demo_indices
from arvla_jax.language import CachedEncoder, get_encoder
from arvla_jax.policy import ARVLATConfig
from arvla_jax.train import load_policy
from envs.errors import ArvlaError
from envs.libero.tasks import TASKS


class DemoSet(NamedTuple):
    episodes: list  # every demo of every file, file by file
    instructions: list[str]  # one per task
    task_ids: list[int]  # one per episode: index into instructions / task_names
    task_names: list[str]  # one per task; these go into the run's compared config


class TrainedRun(NamedTuple):
    params: dict
    stats: object  # normalize.ActionStats of the training actions
    extras: dict  # the checkpoint's extras (action_stats, instructions)
    policy_cfg: ARVLATConfig
    run_cfg: dict  # run_config.json


# env_args the files of one demo set must agree on (what `arvla collect` records; LIBERO's own
# files record none of them) -> the `arvla collect` flag that sets it, where there is one
RECORDING_SETTINGS = {"backend": "--backend", "timestep": None, "control_hz": None, "expert_noise_std": "--expert-noise"}


def load_demos(spec: str, fallback_task: str, *, action_dim: int | None = None, local: bool = False,
               gather: bool = False) -> DemoSet:
    """The demos `spec` names. One file is one task, named by its problem_info's problem_name
    (else `fallback_task`); a directory or a comma list goes through `load_demo_files`. With
    `action_dim`, files of another action width are refused by name (`check_demo_set`). With
    `local`, only this process's share of the demos in a multi-process run
    (`multihost_data.local_demo_indices`; the tasks are every file's). With `gather`, each process
    reads only its share and every process gets all of them, in process order
    (`multihost_data.gather_episodes`): the whole set for a dataset replicated on every device."""
    if gather:
        share = load_demos(spec, fallback_task, action_dim=action_dim, local=True)
        return share._replace(**dict(zip(("episodes", "task_ids"), gather_episodes(share.episodes, share.task_ids))))
    if "," in spec or os.path.isdir(spec):
        return load_demo_files(spec, action_dim=action_dim, local=local)
    info = read_demo_info(spec)
    check_demo_set([info], action_dim=action_dim)
    demos = read_demos(spec)
    name = demos.problem_info.get("problem_name", fallback_task) if demos.problem_info else fallback_task
    episodes = [demos.episodes[i] for i in local_demo_indices([info.n_episodes])[0]] if local else demos.episodes
    return DemoSet(episodes, [demos.instruction], [0] * len(episodes), [name])


def _check_image_sizes(infos) -> None:
    for info in infos[1:]:
        if info.image_shape != infos[0].image_shape:
            raise ArvlaError(f"demo file {str(info.path)!r} has {info.image_shape[0]}x{info.image_shape[1]} images but "
                             f"{str(infos[0].path)!r} has {infos[0].image_shape[0]}x{infos[0].image_shape[1]}; "
                             "one policy trains on one image size")


def _by_value(infos, value_of) -> dict[str, list[str]]:
    """{shown value: [file, ...]} in file order; a setting the file does not record shows as such."""
    groups: dict[str, list[str]] = {}
    for info in infos:
        value = value_of(info)
        groups.setdefault("not recorded" if value is None else repr(value), []).append(str(info.path))
    return groups


def check_demo_set(infos, *, action_dim: int | None = None) -> None:
    """ArvlaError naming the files and the setting when the files of one demo set (`DemoFileInfo`s)
    were recorded differently: image size, action or joint width, or one of `RECORDING_SETTINGS`;
    with `action_dim`, also when their actions are not that wide (the policy's action size)."""
    _check_image_sizes(infos)
    checks = [("action width", lambda i: i.action_dim, None), ("joint width", lambda i: i.joint_dim, None)]
    checks += [(key, lambda i, key=key: i.env_args.get(key), flag) for key, flag in RECORDING_SETTINGS.items()]
    for what, value_of, flag in checks:
        groups = _by_value(infos, value_of)
        if len(groups) > 1:
            rows = "; ".join(f"{value} in {', '.join(files)}" for value, files in groups.items())
            how = f" (`arvla collect {flag}`)" if flag else ""
            raise ArvlaError(f"the demo files differ in {what}{how}: {rows}; one demo set is recorded with one "
                             f"setting: move the odd files out or collect them again")
    if action_dim is not None and infos[0].action_dim != action_dim:
        raise ArvlaError(f"demo file(s) {', '.join(str(i.path) for i in infos)} hold {infos[0].action_dim}-wide "
                         f"actions but this policy outputs {action_dim}-wide ones (another robot's demos?)")


def _task_name(path, info) -> str:
    name = info.env_args.get("task")
    if not name:
        name = info.problem_info.get("problem_name")
        name = name if name in TASKS else Path(path).stem
    return name


def load_demo_files(spec: str, *, action_dim: int | None = None, local: bool = False) -> DemoSet:
    """The demo files `spec` names (a directory, a comma list; `data.resolve_demo_paths`). A
    file's task is its env_args "task" (what `arvla collect` writes), else its problem_name when
    that is a registered task, else its file stem (LIBERO's own files all share one problem_name
    per scene); files of the same task share its id. The files must be recorded alike
    (`check_demo_set`: image size, action and joint widths, `RECORDING_SETTINGS`). With `local`,
    as `load_demos`: a file this process holds no demo of is read for its attributes only."""
    paths = resolve_demo_paths(spec)
    infos = [read_demo_info(p) for p in paths]  # cheap checks before loading every frame
    check_demo_set(infos, action_dim=action_dim)
    keep = local_demo_indices([info.n_episodes for info in infos]) if local else [None] * len(paths)
    episodes, instructions, task_ids, task_names, first_file = [], [], [], [], []
    for path, info, mine in zip(paths, infos, keep):
        name = _task_name(path, info)
        demos = read_demos(path) if mine is None or len(mine) else None
        instruction = info.instruction if demos is None else demos.instruction
        if name in task_names:
            k = task_names.index(name)
            if instructions[k] != instruction:
                raise ArvlaError(f"demo files {str(first_file[k])!r} and {str(path)!r} are both task {name!r} but "
                                 f"their instructions differ ({instructions[k]!r} vs {instruction!r})")
        else:
            k = len(task_names)
            task_names.append(name)
            instructions.append(instruction)
            first_file.append(path)
        if demos is not None:
            mine_eps = demos.episodes if mine is None else [demos.episodes[i] for i in mine]
            episodes += mine_eps
            task_ids += [k] * len(mine_eps)
    share = " (this process's share)" if local else ""
    print(f"training on {len(episodes)} demos{share} of {len(task_names)} task(s) from {len(paths)} file(s): "
          f"{', '.join(task_names)}")
    return DemoSet(episodes, instructions, task_ids, task_names)


def load_run(run_dir: str) -> TrainedRun:
    """The trained run in `run_dir`; its checkpoint must match the run_config.json beside it. Its
    newest checkpoint step that reads back is used (`train.load_policy`)."""
    cfg_path = os.path.join(run_dir, "run_config.json")
    if not os.path.exists(cfg_path):
        raise ArvlaError(f"{run_dir} has no run_config.json: train there first (`arvla train --run-dir ...`)")
    with open(cfg_path) as f:
        run_cfg = json.load(f)
    policy_cfg = ARVLATConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in run_cfg["policy"].items()})
    expected = {k: run_cfg[k] for k in ("policy", "tasks", "encoder", "spinvla") if k in run_cfg}
    params, stats, extras, _ = load_policy(run_dir, policy_cfg, expected_config=expected)  # parameters only
    return TrainedRun(params, stats, extras, policy_cfg, run_cfg)


def run_encoder(run: TrainedRun, requested: str | None = None):
    """The instruction encoder named in the run's config ("hash" when it names none: runs from
    before the config recorded it), serving the embeddings training kept (`CachedEncoder`).
    `requested` (a command's --encoder) must be that one or None: a policy sees instructions only
    through the embeddings it was trained on."""
    trained = run.run_cfg.get("encoder", "hash")
    if requested is not None and requested != trained:
        raise ArvlaError(f"this run was trained with the instruction encoder {trained!r}, so it cannot be evaluated "
                         f"with {requested!r}: drop --encoder or pass --encoder {trained}")
    table = run.extras.get("instruction_embeddings")  # what training embedded (runs since it was kept)
    if table is not None and table.get("encoder") == trained:
        return CachedEncoder(trained, run.extras["instructions"], table["rows"])
    return get_encoder(trained)
