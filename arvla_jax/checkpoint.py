"""Training checkpoints: params + optimizer state (orbax, sharding-aware) with a JSON config and extras.

Layout, one directory per run::

    <directory>/<step>/params/        orbax PyTree (each process writes its own shards)
                      opt_state/
                      config/         JSON: the run's config, checked on load
                      extras/         JSON: action-normalisation stats, instruction list, ...
                      _CHECKPOINT_METADATA

orbax writes each step to `<step>.orbax-checkpoint-tmp-*` and renames it into place only once
everything is on disk, so a run killed mid-save leaves a temp directory, never a half-written
`<step>`. `latest_step` and `load_checkpoint` go further and only count step directories that
carry orbax's metadata file and all four items, so a partial copy (e.g. an interrupted rsync)
is skipped too. A finalised step whose files do not read back (a truncated array file, an emptied
`_METADATA`) is skipped by `load_checkpoint` with a warning naming it, and the next older step is
used; a resumed run sets such a step aside (`set_aside`) before it saves again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp
from orbax.checkpoint import metadata as ocp_metadata

from envs.errors import ArvlaError

ITEMS = ("params", "opt_state", "config", "extras")
_METADATA_FILE = "_CHECKPOINT_METADATA"
# orbax refuses a pytree with no leaves (e.g. a stateless optimizer's `()`); such a tree is
# stored as this one-leaf marker and comes back as its template (or `{}` without one).
_EMPTY_MARKER = "__arvla_empty_tree__"


@contextlib.contextmanager
def _quiet():
    """Hide orbax's absl INFO/WARNING chatter for the duration of one call."""
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _handlers() -> dict:
    return {
        "params": ocp.StandardCheckpointHandler(),
        "opt_state": ocp.StandardCheckpointHandler(),
        "config": ocp.JsonCheckpointHandler(),
        "extras": ocp.JsonCheckpointHandler(),
    }


def _manager(directory: Path, *, max_to_keep: int | None = None, read_only: bool = False) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep,
        create=not read_only,
        read_only=read_only,
        cleanup_tmp_directories=not read_only,  # sweep temp dirs a killed run left behind
        enable_async_checkpointing=False,  # save returns once the step is final on disk
    )
    return ocp.CheckpointManager(directory, options=options, item_handlers=_handlers())


def _json_default(obj):
    if isinstance(obj, (np.ndarray, jax.Array)):
        return np.asarray(obj).tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _to_json(value, what: str) -> dict:
    """`value` (dict or dataclass) as its JSON round trip, so tuples compare equal to lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if not isinstance(value, dict):
        raise ArvlaError(f"{what} must be a dict or a dataclass, got {type(value).__name__}")
    try:
        return json.loads(json.dumps(value, default=_json_default))
    except (TypeError, ValueError) as err:
        raise ArvlaError(f"{what} must be JSON-serialisable: {err}") from None


def _step_dirs(directory: Path) -> dict[int, Path]:
    """Finalised steps only: `<int>/` with orbax's metadata file and every item present."""
    steps = {}
    if not directory.is_dir():
        return steps
    for entry in os.scandir(directory):
        if not (entry.name.isdigit() and entry.is_dir()):
            continue  # includes orbax's `<step>.orbax-checkpoint-tmp-*`
        path = Path(entry.path)
        if (path / _METADATA_FILE).is_file() and all((path / item).is_dir() for item in ITEMS):
            steps[int(entry.name)] = path
    return steps


def _unfinished_step_dirs(directory: Path) -> list[str]:
    if not directory.is_dir():
        return []
    done = _step_dirs(directory)
    return sorted(e.name for e in os.scandir(directory) if e.name.isdigit() and e.is_dir() and int(e.name) not in done)


def all_steps(directory: str | os.PathLike) -> list[int]:
    """The finalised steps in `directory`, ascending ([] if it does not exist)."""
    return sorted(_step_dirs(Path(directory)))


def latest_step(directory: str | os.PathLike) -> int | None:
    """The newest finalised step in `directory`, or None if there is none (or no directory)."""
    steps = all_steps(directory)
    return steps[-1] if steps else None


def _non_empty(tree):
    return tree if jax.tree.leaves(tree) else {_EMPTY_MARKER: np.zeros((), np.int8)}


def _is_empty_marker(saved_meta) -> bool:
    return isinstance(saved_meta, dict) and list(saved_meta) == [_EMPTY_MARKER]


def save_checkpoint(
    directory: str | os.PathLike,
    step: int,
    *,
    params: Any,
    opt_state: Any,
    config: dict,
    extras: dict | None = None,
    max_to_keep: int | None = 3,
) -> Path:
    """Save one step; returns its directory. Every process of a multi-host run must call this.

    `config` (dict or dataclass) and `extras` are stored as JSON (NumPy/JAX arrays in them become
    lists). Only the `max_to_keep` newest steps are kept (None keeps all). `step` must be newer
    than every step already in `directory`.
    """
    directory = Path(directory).absolute()
    step = int(step)
    config_json = _to_json(config, "config")
    extras_json = _to_json(extras or {}, "extras")
    stray = _unfinished_step_dirs(directory)
    if stray:
        raise ArvlaError(
            f"checkpoint directory {str(directory)!r} holds step directories that are not complete orbax "
            f"checkpoints: {', '.join(stray)} (no {_METADATA_FILE} or missing one of {', '.join(ITEMS)}); "
            f"remove them before saving"
        )
    newest = latest_step(directory)
    if newest is not None and step <= newest:
        raise ArvlaError(
            f"cannot save step {step} in {str(directory)!r}: step {newest} is already there and steps must "
            f"increase; use a new directory, or delete the steps after the one you resumed from"
        )
    with _quiet():
        manager = _manager(directory, max_to_keep=max_to_keep)
        try:
            saved = manager.save(
                step,
                args=ocp.args.Composite(
                    params=ocp.args.StandardSave(_non_empty(params)),
                    opt_state=ocp.args.StandardSave(_non_empty(opt_state)),
                    config=ocp.args.JsonSave(config_json),
                    extras=ocp.args.JsonSave(extras_json),
                ),
            )
            manager.wait_until_finished()
        finally:
            manager.close()
    if not saved:
        raise ArvlaError(f"orbax declined to save step {step} in {str(directory)!r}")
    return directory / str(step)


def _flat_diff(expected: Any, saved: Any, prefix: str = "") -> list[str]:
    """Human-readable differences between two JSON values, keyed by dotted path."""
    if isinstance(expected, dict) and isinstance(saved, dict):
        out = []
        for key in sorted(set(expected) | set(saved), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            if key not in saved:
                out.append(f"{name}: expected {expected[key]!r}, checkpoint has no such key")
            elif key not in expected:
                out.append(f"{name}: checkpoint has {saved[key]!r}, expected config has no such key")
            else:
                out.extend(_flat_diff(expected[key], saved[key], name))
        return out
    if expected != saved:
        return [f"{prefix or '(root)'}: expected {expected!r}, checkpoint has {saved!r}"]
    return []


def _path_str(path) -> str:
    parts = []
    for k in path:
        for attr in ("key", "name", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return "/".join(parts)


def _is_meta(x) -> bool:
    return isinstance(x, ocp_metadata.ArrayMetadata)


def _leaf_shapes(tree, is_leaf=None) -> dict[str, tuple]:
    leaves = jax.tree_util.tree_flatten_with_path(tree, is_leaf=is_leaf)[0]
    return {_path_str(p): tuple(np.shape(x)) if not hasattr(x, "shape") else tuple(x.shape) for p, x in leaves}


def _check_template(item: str, template, saved_meta, where: str) -> None:
    """ArvlaError naming the leaves where `template` and the checkpoint disagree."""
    want = _leaf_shapes(saved_meta, is_leaf=_is_meta)
    have = _leaf_shapes(template)
    problems = []
    missing = sorted(set(want) - set(have))
    extra = sorted(set(have) - set(want))
    if missing:
        problems.append(f"in checkpoint but not in template: {', '.join(missing)}")
    if extra:
        problems.append(f"in template but not in checkpoint: {', '.join(extra)}")
    for key in sorted(set(want) & set(have)):
        if want[key] != have[key]:
            problems.append(f"{key}: checkpoint shape {want[key]}, template shape {have[key]}")
    if problems:
        raise ArvlaError(f"{where}: {item}_template does not match the checkpoint: " + "; ".join(problems))


def _default_template(saved_meta):
    """Restore target when no template is given: every array on the default device.

    The shardings recorded in the checkpoint name devices of the machine that saved it, which
    need not exist here (a GPU pod's checkpoint opened on a laptop), so they are not reused.
    """
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])

    def leaf(meta):
        if isinstance(meta, ocp_metadata.ScalarMetadata):
            return np.dtype(meta.dtype).type(0).item()  # Python int/float, as saved
        if meta.sharding is None:  # saved from a NumPy array: restore as NumPy
            return np.zeros(meta.shape, meta.dtype)
        return jax.ShapeDtypeStruct(meta.shape, meta.dtype, sharding=device)

    return jax.tree.map(leaf, saved_meta, is_leaf=_is_meta)


class DamagedCheckpointWarning(UserWarning):
    """A finalised step did not read back (truncated or emptied file) and an older step was used."""


class _Unreadable(Exception):
    """A step's files do not read back: what went wrong, for the message naming the step."""


def _read(what: str, fn):
    """`fn()`, with any failure other than our own ArvlaError reported as an unreadable `what`."""
    try:
        return fn()
    except ArvlaError:
        raise
    except Exception as err:  # orbax/TensorStore/JSON surface damage as many types
        first_line = str(err).splitlines()[0][:200] if str(err) else ""
        raise _Unreadable(f"{what}: {type(err).__name__}: {first_line}") from err


def _check_saved(where: str, expected_config, config, expected_extras, extras) -> None:
    if expected_config is not None:
        diffs = _flat_diff(_to_json(expected_config, "expected_config"), config)
        if diffs:
            raise ArvlaError(f"{where} was saved with a different config:\n  " + "\n  ".join(diffs))
    if expected_extras is not None:
        expected = {k: v for k, v in _to_json(expected_extras, "expected_extras").items() if k in extras}
        diffs = _flat_diff(expected, {k: extras[k] for k in expected})
        if diffs:
            raise ArvlaError(f"{where} was trained on other data than this run gives it (resume with the demos it "
                             f"started with, or train in a new run directory):\n  " + "\n  ".join(diffs))


def _restore_targets(item_trees: dict, templates: dict, where: str) -> tuple[dict, dict]:
    """(restore targets, items saved as the empty marker -> what to return for them)."""
    targets, empty = {}, {}
    for item, template in templates.items():
        saved_meta = item_trees[item]
        if _is_empty_marker(saved_meta):
            if template is not None and jax.tree.leaves(template):
                _check_template(item, template, {}, where)
            empty[item] = {} if template is None else template
            targets[item] = _default_template(saved_meta)
        elif template is None:
            targets[item] = _default_template(saved_meta)
        else:
            _check_template(item, template, saved_meta, where)
            targets[item] = template
    return targets, empty


def _load_step(manager, directory: Path, step: int, templates: dict, expected_config, expected_extras):
    """(step, params, opt_state or None, config, extras) of one step; `_Unreadable` if its files are damaged."""
    where = f"checkpoint {str(directory / str(step))!r}"
    head = _read("config/extras", lambda: manager.restore(
        step, args=ocp.args.Composite(config=ocp.args.JsonRestore(), extras=ocp.args.JsonRestore())))
    config, extras = head.config, head.extras
    if not isinstance(config, dict) or not isinstance(extras, dict):
        raise _Unreadable(f"config/extras: not JSON objects ({type(config).__name__}, {type(extras).__name__})")
    _check_saved(where, expected_config, config, expected_extras, extras)
    handlers = _handlers()  # per item, so that a damaged item not asked for is never read
    trees = {item: _read(f"{item} metadata",
                         lambda item=item: handlers[item].metadata(directory / str(step) / item).tree)
             for item in templates}
    targets, empty = _restore_targets(trees, templates, where)
    body = _read(", ".join(templates), lambda: manager.restore(
        step, args=ocp.args.Composite(**{item: ocp.args.StandardRestore(t) for item, t in targets.items()})))
    params = empty.get("params", body.params)
    opt_state = empty.get("opt_state", body.opt_state) if "opt_state" in templates else None
    return step, params, opt_state, config, extras


def load_checkpoint(
    directory: str | os.PathLike,
    *,
    expected_config: dict | None = None,
    expected_extras: dict | None = None,
    step: int | None = None,
    params_template: Any = None,
    opt_state_template: Any = None,
    with_opt_state: bool = True,
):
    """Load `step` (default: the latest finalised one) -> (step, params, opt_state, config, extras).

    Templates (concrete arrays or `jax.ShapeDtypeStruct`s with shardings) fix the restored
    structure, dtypes and placement; pass them to get NamedTuple optimizer states back and to
    restore sharded. Without one, a pytree comes back as nested dicts with every array on the
    default device. If `expected_config` is given and differs from the saved config, ArvlaError
    lists each differing key with both values; so does `expected_extras` for the extras keys it
    names that the checkpoint holds. `with_opt_state=False` reads the parameters only (opt_state
    is then None), so evaluation does not depend on the optimizer state's files.

    Without `step`, a finalised step whose files do not read back (truncated, emptied metadata) is
    skipped with a `DamagedCheckpointWarning` naming it and the next older step is used; an
    ArvlaError lists every step when none reads back. A damaged `step` asked for by number is an
    ArvlaError naming it.
    """
    directory = Path(directory).absolute()
    if not directory.is_dir():
        raise ArvlaError(f"checkpoint directory {str(directory)!r} does not exist")
    steps = _step_dirs(directory)
    if not steps:
        raise ArvlaError(
            f"checkpoint directory {str(directory)!r} holds no complete checkpoint "
            f"(entries: {sorted(os.listdir(directory))[:20]})"
        )
    if step is not None and int(step) not in steps:
        raise ArvlaError(f"step {step} is not in {str(directory)!r}; saved steps: {sorted(steps)}")
    candidates = [int(step)] if step is not None else sorted(steps, reverse=True)
    templates = {"params": params_template}
    if with_opt_state:
        templates["opt_state"] = opt_state_template
    damaged, loaded = [], None
    with _quiet():
        manager = _manager(directory, read_only=True)
        try:
            for candidate in candidates:
                try:
                    loaded = _load_step(manager, directory, candidate, templates, expected_config, expected_extras)
                    break
                except _Unreadable as err:
                    damaged.append(f"step {candidate} ({err})")
        finally:
            manager.close()
    if loaded is None:
        raise ArvlaError(f"checkpoint directory {str(directory)!r}: no step could be read back (damaged or "
                         f"truncated files?): " + "; ".join(damaged))
    for note in damaged:
        warnings.warn(f"checkpoint directory {str(directory)!r}: {note} could not be read back (damaged or truncated "
                      f"files?); using step {loaded[0]}, the newest step that reads back", DamagedCheckpointWarning,
                      stacklevel=2)
    return loaded


def set_aside(directory: str | os.PathLike, steps) -> list[Path]:
    """Renames the step directories `steps` to `<step>.damaged` (then `<step>.damaged-1`, ...), which
    no step listing counts, so a resumed run can save those steps again; returns the new paths."""
    moved = []
    for step in steps:
        src = Path(directory) / str(int(step))
        dst, n = src.with_name(f"{src.name}.damaged"), 0
        while dst.exists():
            n += 1
            dst = src.with_name(f"{src.name}.damaged-{n}")
        os.replace(src, dst)
        moved.append(dst)
    return moved
