"""Demonstrations on disk: LIBERO's HDF5 layout, its validated writer and reader.

On disk, one shard file holds the demos of one task::

    data/                      attrs: problem_info (JSON), env_args (JSON), total, instruction,
                                      arvla_format_version, arvla_crc32
      demo_0/                  attrs: num_samples, success, arvla_crc32
        actions                float32 [T, A]   A = 7 for LIBERO's Franka (other robots: their own width)
        rewards                float32 [T]
        dones                  uint8   [T]
        obs/agentview_rgb      uint8   [T, H, W, 3]   gzip, one chunk per frame
        obs/eye_in_hand_rgb    uint8   [T, H, W, 3]
        obs/ee_pos             float32 [T, 3]
        obs/ee_ori             float32 [T, 4]         quaternion (x, y, z, w)
        obs/gripper_states     float32 [T, 2]
        obs/joint_states       float32 [T, J]   J = 7 for the Franka
        sim_qpos               float32 [T, nq]  optional: the scene model's MuJoCo qpos (arvla collect writes it)
      demo_1/ ...

LIBERO's own files store `obs/ee_ori` as axis-angle [T, 3] and their low-dim arrays as float64;
`read_demos` accepts both and converts to the layout above. Every array but `rewards` and `dones`
is float and finite.

`arvla_crc32` is a CRC-32 of what the reader returns: on `data`, of its attributes and the list of
demos; on a demo, of its attributes and its arrays (as read, float32 / uint8). HDF5 checks none of
this itself, so without it a flipped byte in an array or a string attribute reads as other data.
A file without them (LIBERO's own, or older ones of this module) is read without the check.

On the device they become a windowed dataset: `arvla_jax.data`.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import zlib
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from envs.errors import ArvlaError
from envs.fileio import atomic_write

FORMAT_VERSION = 1
# Measured on 50 demos x 200 steps of two 128x128 cameras from envs.render (984 MB raw): level 1
# 56 MB in 1.9 s, level 4 50 MB in 3.8 s, level 9 41 MB in 31 s. Sensor-like pixel noise would
# defeat gzip at any level (1.5x on noisy synthetic frames).
IMAGE_GZIP_LEVEL = 4

# key in a demo group -> (trailing shape, None = image of any H, W; dtype kind check)
_DEMO_KEYS = {
    "actions": (-1,),  # 7 for LIBERO's Franka; any width for other robots (e.g. 6 SO-101 joint targets)
    "rewards": (),
    "dones": (),
    "obs/agentview_rgb": None,
    "obs/eye_in_hand_rgb": None,
    "obs/ee_pos": (3,),
    "obs/ee_ori": (4,),
    "obs/gripper_states": (2,),
    "obs/joint_states": (-1,),  # the robot's joint count
}
_EXPECTED = ", ".join(_DEMO_KEYS)
# optional: this project's own simulator state (LIBERO's `states` are robosuite's and are not read)
_OPTIONAL_KEYS = {"sim_qpos": (-1,)}
_COUNT_KEYS = ("rewards", "dones")  # LIBERO stores both as uint8; every other array is float
_DATA_CRC_ATTRS = ("instruction", "problem_info", "env_args", "arvla_format_version", "total")
_DEMO_CRC_ATTRS = ("num_samples", "success")


@dataclasses.dataclass
class Episode:
    """One demonstration of T steps; obs[t] is what the policy saw when it chose actions[t]."""

    actions: np.ndarray  # float32 [T, 7]  LIBERO action: dpos 3, axis-angle 3, gripper (-1 open, +1 close)
    agentview_rgb: np.ndarray  # uint8 [T, H, W, 3]
    eye_in_hand_rgb: np.ndarray  # uint8 [T, H, W, 3]
    ee_pos: np.ndarray  # float32 [T, 3]  m, world frame
    ee_ori: np.ndarray  # float32 [T, 4]  quaternion (x, y, z, w), as robosuite's robot0_eef_quat
    gripper_states: np.ndarray  # float32 [T, 2]  finger joint positions, m
    joint_states: np.ndarray  # float32 [T, 7]  arm joint positions, rad
    rewards: np.ndarray  # float32 [T]
    dones: np.ndarray  # uint8 [T]
    success: bool
    sim_qpos: np.ndarray | None = None  # float32 [T, nq] MuJoCo qpos of the scene model per frame (optional)

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])


@dataclasses.dataclass
class DemoFile:
    """The contents of one shard file."""

    path: Path
    episodes: list[Episode]
    instruction: str
    env_args: dict
    problem_info: dict
    format_version: int | None  # None for files not written by this module (e.g. LIBERO's own)


# ---------------------------------------------------------------------------------------------
# Validation shared by writer and reader


def _check_array(arr, key: str, where: str, length: int | None) -> np.ndarray:
    """`arr` as float32 / uint8 with the shape `_DEMO_KEYS[key]` prescribes, else ArvlaError."""
    arr = np.asarray(arr)
    trailing = {**_DEMO_KEYS, **_OPTIONAL_KEYS}[key]
    want = "[T, H, W, 3]" if trailing is None else "[T" + "".join(f", {'D' if n == -1 else n}" for n in trailing) + "]"
    if trailing is None:  # image
        if arr.dtype != np.uint8:
            raise ArvlaError(f"{where}: '{key}' has dtype {arr.dtype}; expected uint8 {want}")
        if arr.ndim != 4 or arr.shape[-1] != 3:
            raise ArvlaError(f"{where}: '{key}' has shape {arr.shape}; expected uint8 {want}")
    else:
        if arr.dtype.kind not in ("fiub" if key in _COUNT_KEYS else "f"):
            what = "a numeric" if key in _COUNT_KEYS else "a float"
            raise ArvlaError(f"{where}: '{key}' has dtype {arr.dtype}; expected {what} array {want}")
        if arr.ndim != 1 + len(trailing) or any(n != t and not (t == -1 and n > 0)
                                                  for n, t in zip(arr.shape[1:], trailing)):
            raise ArvlaError(f"{where}: '{key}' has shape {arr.shape}; expected {want}")
        arr = arr.astype(np.uint8 if key == "dones" else np.float32, copy=False)
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            step = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise ArvlaError(f"{where}: '{key}' holds a non-finite value ({arr[step]}) at step {step}")
    if length is not None and arr.shape[0] != length:
        raise ArvlaError(
            f"{where}: '{key}' has {arr.shape[0]} steps but 'actions' has {length}; "
            f"all of {_EXPECTED} must have the same length"
        )
    return arr


def _episode_arrays(ep: Episode) -> dict[str, np.ndarray]:
    return {
        "actions": ep.actions,
        "rewards": ep.rewards,
        "dones": ep.dones,
        "obs/agentview_rgb": ep.agentview_rgb,
        "obs/eye_in_hand_rgb": ep.eye_in_hand_rgb,
        "obs/ee_pos": ep.ee_pos,
        "obs/ee_ori": ep.ee_ori,
        "obs/gripper_states": ep.gripper_states,
        "obs/joint_states": ep.joint_states,
        **({} if ep.sim_qpos is None else {"sim_qpos": ep.sim_qpos}),
    }


def _crc32(parts: Sequence) -> int:
    """CRC-32 of attribute values (Python scalars, strings, None for missing) and arrays (dtype,
    shape and bytes), in order."""
    crc = 0
    for part in parts:
        if isinstance(part, np.ndarray):
            crc = zlib.crc32(f"{part.dtype.str}{part.shape}".encode(), crc)
            crc = zlib.crc32(np.ascontiguousarray(part).reshape(-1).view(np.uint8), crc)
        else:
            crc = zlib.crc32(repr(part).encode(), crc)
    return crc


def _attr_value(attrs, name: str):
    """An attribute as a Python value (str for strings, None when missing), as `_crc32` hashes it."""
    if name not in attrs:
        return None
    value = attrs[name]
    if isinstance(value, (np.generic, np.ndarray)):
        value = value.tolist()
    return value.decode(errors="replace") if isinstance(value, bytes) else value


def _check_crc(attrs, parts: Sequence, where: str, what: str) -> None:
    """ArvlaError unless `attrs["arvla_crc32"]` (when there is one) is the CRC-32 of `parts`."""
    stored = _attr_value(attrs, "arvla_crc32")
    if stored is not None and stored != _crc32(parts):
        raise ArvlaError(f"{where}: {what} do not match the CRC-32 written with them (the file is corrupt)")


# ---------------------------------------------------------------------------------------------
# Writing


def remove_stale_writes(path: str | os.PathLike) -> list[Path]:
    """Removes the temporary files (`envs.fileio.atomic_write`'s `.<name>.*.tmp`) that writes of
    `path` killed mid-way left beside it; returns them. Call it only where no other process is
    writing `path`."""
    path = Path(path)
    stale = sorted(path.parent.glob(f".{glob.escape(path.name)}.*.tmp"))
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale


def write_demos(
    path: str | os.PathLike,
    episodes: Sequence[Episode],
    *,
    instruction: str,
    env_args: dict,
    problem_name: str,
    domain_name: str = "arvla",
) -> Path:
    """Write `episodes` to one HDF5 shard at `path`, atomically.

    The file is written to a temporary name in the same directory, fsynced and renamed over
    `path`, so a reader (or a crash) never sees a half-written shard. A process killed mid-write
    cannot remove its temporary file; the next write of `path` does. Returns the path.
    """
    path = Path(path)
    if not episodes:
        raise ArvlaError(f"write_demos({str(path)!r}): no episodes given; need at least one")
    checked = []
    for i, ep in enumerate(episodes):
        where = f"episode {i}"
        arrays = _episode_arrays(ep)
        length = _check_array(arrays["actions"], "actions", where, None).shape[0]
        checked.append({k: _check_array(v, k, where, length) for k, v in arrays.items()})
    problem_info = {"problem_name": problem_name, "domain_name": domain_name, "language_instruction": instruction}
    try:
        env_args_json = json.dumps(env_args)
    except TypeError as err:
        raise ArvlaError(f"write_demos: env_args must be JSON-serialisable: {err}") from None

    remove_stale_writes(path)
    with atomic_write(path) as tmp_name:
        with h5py.File(tmp_name, "w") as f:
            data = f.create_group("data")
            data.attrs["problem_info"] = json.dumps(problem_info)
            data.attrs["env_args"] = env_args_json
            data.attrs["instruction"] = instruction
            data.attrs["arvla_format_version"] = FORMAT_VERSION
            data.attrs["total"] = int(sum(a["actions"].shape[0] for a in checked))
            names = [f"demo_{i}" for i in range(len(checked))]
            data.attrs["arvla_crc32"] = _crc32([_attr_value(data.attrs, n) for n in _DATA_CRC_ATTRS] + [names])
            for name, ep, arrays in zip(names, episodes, checked):
                demo = data.create_group(name)
                demo.attrs["num_samples"] = int(arrays["actions"].shape[0])
                demo.attrs["success"] = bool(ep.success)
                demo.attrs["arvla_crc32"] = _crc32([_attr_value(demo.attrs, n) for n in _DEMO_CRC_ATTRS]
                                                   + list(arrays.values()))
                for key, arr in arrays.items():
                    if _DEMO_KEYS.get(key, ()) is None:
                        demo.create_dataset(
                            key, data=arr, chunks=(1, *arr.shape[1:]), compression="gzip",
                            compression_opts=IMAGE_GZIP_LEVEL,
                        )
                    else:
                        demo.create_dataset(key, data=arr)
            f.flush()
    return path


# ---------------------------------------------------------------------------------------------
# Reading


def _axis_angle_to_quat_xyzw(axis_angle: np.ndarray) -> np.ndarray:
    """[T, 3] axis-angle (LIBERO's stored ee_ori) -> [T, 4] quaternion (x, y, z, w)."""
    angle = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    safe = np.where(angle > 1e-12, angle, 1.0)
    axis = np.where(angle > 1e-12, axis_angle / safe, 0.0)
    return np.concatenate([axis * np.sin(angle / 2), np.cos(angle / 2)], axis=-1).astype(np.float32)


def _json_attr(group, name: str, where: str, default=None):
    if name not in group.attrs:
        if default is not None:
            return dict(default)
        raise ArvlaError(f"{where}: attribute '{name}' is missing from 'data'")
    raw = group.attrs[name]
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        return json.loads(raw)
    except (TypeError, ValueError) as err:
        raise ArvlaError(f"{where}: attribute 'data.{name}' is not valid JSON ({err})") from None


def _read_demo(demo, where: str) -> Episode:
    missing = [k for k in _DEMO_KEYS if k not in demo]
    if missing:
        raise ArvlaError(f"{where} is missing {', '.join(repr(k) for k in missing)}; expected keys: {_EXPECTED}")
    arrays = {}
    for key in (*_DEMO_KEYS, *(k for k in _OPTIONAL_KEYS if k in demo)):
        obj = demo[key]
        if not isinstance(obj, h5py.Dataset):
            raise ArvlaError(f"{where}: '{key}' is a group, expected a dataset; expected keys: {_EXPECTED}")
        try:
            arrays[key] = obj[()]
        except (OSError, RuntimeError) as err:
            raise ArvlaError(f"{where}: cannot read '{key}' (file truncated or corrupt?): {err}") from None
    ee_ori = arrays["obs/ee_ori"]
    if ee_ori.ndim == 2 and ee_ori.shape[1] == 3 and ee_ori.dtype.kind == "f":
        arrays["obs/ee_ori"] = _axis_angle_to_quat_xyzw(ee_ori)  # LIBERO's own files
    length = _check_array(arrays["actions"], "actions", where, None).shape[0]
    arrays = {k: _check_array(v, k, where, length) for k, v in arrays.items()}
    if "num_samples" in demo.attrs and int(demo.attrs["num_samples"]) != length:
        raise ArvlaError(f"{where}: attribute num_samples={int(demo.attrs['num_samples'])} but 'actions' has {length} steps")
    success = bool(demo.attrs["success"]) if "success" in demo.attrs else bool(arrays["dones"].any())
    return Episode(
        actions=arrays["actions"],
        agentview_rgb=arrays["obs/agentview_rgb"],
        eye_in_hand_rgb=arrays["obs/eye_in_hand_rgb"],
        ee_pos=arrays["obs/ee_pos"],
        ee_ori=arrays["obs/ee_ori"],
        gripper_states=arrays["obs/gripper_states"],
        joint_states=arrays["obs/joint_states"],
        rewards=arrays["rewards"],
        dones=arrays["dones"],
        success=success,
        sim_qpos=arrays.get("sim_qpos"),
    )


def _demo_index(name: str) -> int:
    return int(name.split("_", 1)[1])


def _open_demo_file(path: Path) -> h5py.File:
    """The HDF5 file at `path`, open for reading; ArvlaError naming it if missing or not HDF5."""
    if not path.is_file():
        raise ArvlaError(f"demo file {str(path)!r} does not exist")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise ArvlaError(f"demo file {str(path)!r} is not a readable HDF5 file (corrupt or truncated?): {err}") from None


def read_demos(path: str | os.PathLike) -> DemoFile:
    """Read every `data/demo_*` of one shard, in numeric order (demo_2 before demo_10).

    Raises ArvlaError naming the file, the demo and the missing or malformed key when the file
    is not HDF5, is truncated, or does not follow the layout in this module's docstring.
    """
    path = Path(path)
    with _open_demo_file(path) as f:
        try:
            return _read_file(f, path)
        except (OSError, RuntimeError) as err:
            raise ArvlaError(f"demo file {str(path)!r} is corrupt or truncated: {err}") from None


def _read_file(f: h5py.File, path: Path) -> DemoFile:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise ArvlaError(
            f"demo file {str(path)!r} has no 'data' group (top-level keys: {sorted(f.keys())}); "
            f"expected data/demo_0 ... data/demo_N-1, each with keys: {_EXPECTED}"
        )
    data = f["data"]
    names = [n for n in data.keys() if n.startswith("demo_") and n[5:].isdigit()]
    if not names:
        raise ArvlaError(
            f"demo file {str(path)!r}: 'data' holds no demo_<i> groups (found: {sorted(data.keys())}); "
            f"expected data/demo_0 ... data/demo_N-1"
        )
    names.sort(key=_demo_index)
    where_file = f"demo file {str(path)!r}"
    _check_crc(data.attrs, [_attr_value(data.attrs, n) for n in _DATA_CRC_ATTRS] + [names], where_file,
               "the attributes of 'data' and its list of demos")
    problem_info = _json_attr(data, "problem_info", where_file, default={})
    env_args = _json_attr(data, "env_args", where_file, default={})
    instruction = data.attrs.get("instruction", problem_info.get("language_instruction"))
    if instruction is None:
        raise ArvlaError(
            f"{where_file}: no instruction: neither 'data.attrs[\"instruction\"]' nor "
            f"'language_instruction' in data.attrs['problem_info']"
        )
    if isinstance(instruction, bytes):
        instruction = instruction.decode()
    version = data.attrs.get("arvla_format_version")
    if version is not None and int(version) > FORMAT_VERSION:
        raise ArvlaError(f"{where_file}: format version {int(version)} is newer than this reader ({FORMAT_VERSION})")
    episodes = [_read_demo(data[n], f"{where_file}, data/{n}") for n in names]
    for name, ep in zip(names, episodes):  # one robot per file: the first demo sets the widths
        for key, first, this in (("actions", episodes[0].actions, ep.actions),
                                 ("obs/joint_states", episodes[0].joint_states, ep.joint_states)):
            if this.shape[1:] != first.shape[1:]:
                raise ArvlaError(f"{where_file}, data/{name}: '{key}' has shape {this.shape}; the file's first demo "
                                 f"data/{names[0]} has [T, {first.shape[1]}] (one robot per file)")
    for name, ep in zip(names, episodes):  # last: the checks above name the key where they can
        attrs = data[name].attrs
        _check_crc(attrs, [_attr_value(attrs, n) for n in _DEMO_CRC_ATTRS] + list(_episode_arrays(ep).values()),
                   f"{where_file}, data/{name}", "its attributes and arrays")
    return DemoFile(
        path=path,
        episodes=episodes,
        instruction=str(instruction),
        env_args=env_args,
        problem_info=problem_info,
        format_version=None if version is None else int(version),
    )


@dataclasses.dataclass
class DemoFileInfo:
    """What a shard holds, read from its attributes and dataset shapes without loading any frames."""

    path: Path
    n_episodes: int
    lengths: list[int]  # steps per demo, in demo order
    image_shape: tuple[int, int]  # (H, W) of the cameras (the first demo's agentview)
    instruction: str
    env_args: dict
    problem_info: dict
    action_dim: int  # width of the first demo's actions (7 for LIBERO's Franka, 6 for the SO-101)
    joint_dim: int  # width of the first demo's obs/joint_states


def read_demo_info(path: str | os.PathLike) -> DemoFileInfo:
    """The episode count, lengths, image size, action and joint widths, instruction and attributes
    of one shard, cheaply (for checking many large files before loading them, or before resuming a
    collection).

    Raises ArvlaError naming the file when it is missing, not HDF5, or has no demos; the arrays
    themselves are not read, so a file whose data is corrupt past its metadata still passes.
    """
    path = Path(path)
    where = f"demo file {str(path)!r}"
    with _open_demo_file(path) as f:
        try:
            if "data" not in f or not isinstance(f["data"], h5py.Group):
                raise ArvlaError(f"{where} has no 'data' group (top-level keys: {sorted(f.keys())})")
            data = f["data"]
            names = sorted((n for n in data.keys() if n.startswith("demo_") and n[5:].isdigit()), key=_demo_index)
            if not names:
                raise ArvlaError(f"{where}: 'data' holds no demo_<i> groups (found: {sorted(data.keys())})")
            problem_info = _json_attr(data, "problem_info", where, default={})
            env_args = _json_attr(data, "env_args", where, default={})
            instruction = data.attrs.get("instruction", problem_info.get("language_instruction", ""))
            if isinstance(instruction, bytes):
                instruction = instruction.decode()
            lengths = []
            for n in names:
                if any(k not in data[n] or not isinstance(data[n][k], h5py.Dataset)
                       for k in ("actions", "obs/agentview_rgb", "obs/joint_states")):
                    raise ArvlaError(f"{where}, data/{n} has no dataset 'actions', 'obs/agentview_rgb' or "
                                     f"'obs/joint_states'; expected keys: {_EXPECTED}")
                lengths.append(int(data[n]["actions"].shape[0]))
            image = data[names[0]]["obs/agentview_rgb"].shape
            widths = {key: data[names[0]][key].shape for key in ("actions", "obs/joint_states")}
        except (OSError, RuntimeError, KeyError, IndexError) as err:
            raise ArvlaError(f"{where} is corrupt or truncated: {err!r}") from None
    if len(image) != 4:
        raise ArvlaError(f"{where}, data/{names[0]}: 'obs/agentview_rgb' has shape {image}; expected [T, H, W, 3]")
    for key, shape in widths.items():
        if len(shape) != 2:
            raise ArvlaError(f"{where}, data/{names[0]}: '{key}' has shape {shape}; expected [T, D]")
    return DemoFileInfo(path=path, n_episodes=len(names), lengths=lengths, image_shape=(int(image[1]), int(image[2])),
                        instruction=str(instruction), env_args=env_args, problem_info=problem_info,
                        action_dim=int(widths["actions"][1]), joint_dim=int(widths["obs/joint_states"][1]))


def resolve_demo_paths(spec: str | os.PathLike) -> list[Path]:
    """Demo files named by `spec`: one file, a directory (its `*.hdf5` files, sorted by name) or a
    comma list of files and directories. Raises ArvlaError naming what is missing or empty."""
    paths: list[Path] = []
    for part in (p.strip() for p in str(spec).split(",")):
        if not part:
            continue
        p = Path(part)
        if p.is_dir():
            found = sorted(q for q in p.glob("*.hdf5") if q.is_file() and not q.name.startswith("."))
            if not found:
                raise ArvlaError(f"demo directory {part!r} holds no *.hdf5 files")
            paths.extend(found)
        elif p.is_file():
            paths.append(p)
        else:
            raise ArvlaError(f"demo file {part!r} does not exist (give a file, a directory of *.hdf5 files "
                             "or a comma list of them)")
    if not paths:
        raise ArvlaError(f"no demo files in {str(spec)!r}")
    seen, unique = set(), []
    for p in paths:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            unique.append(p)
    return unique
