"""DROID-style datasets from the simulator's demonstrations (ARVLAT paper §4.2 preprocessing, §5).

`convert` reads LIBERO-layout HDF5 shards (`arvla_jax.demos`) and writes one dataset directory:

    meta.json               layout, instructions, statistics, split, filter counts, the choices below
    images.npy   uint8   [N, 2, 128, 128, 3]   camera axis: CAMERAS
    proprio.npy  float32 [N, 7]   EE position 3 (m) + Euler xyz 3 (rad) + gripper aperture 1 (m)
    actions.npy  float32 [N, 10]  physical: dpos 3 + 6-D target orientation + gripper (-1 open, +1 close)
    episode_start.npy int64 [E + 1]   frame offsets of the kept episodes
    episode_task.npy  int32 [E]       index into meta["instructions"]
    heldout.npy       bool  [E]       the held-out trajectories

Plain `.npy` arrays, so `open_dataset` memory-maps them (`np.load(mmap_mode="r")`) and the
windowed readers (`training_dataset`, `heldout_windows`) read only the frames they need.

The paper's choices, and what the simulator changes:
- kept: 128x128 uint8 frames, bilinear resampling (demos recorded at another size are resized,
  and meta["resized_from"] says from what); 7-D proprio as DROID's `cartesian_position` (xyz +
  extrinsic xyz Euler angles, scipy's "xyz") plus gripper aperture; 10-D actions with the 6-D
  rotation (first two columns of the step's target rotation matrix, `rotations.actions_to_rot6d`);
  per-dimension 1st-99th percentile statistics fitted on the training split only, stored with the
  data; a trajectory-level 10 % hold-out (seeded permutation), so no held-out window shares a
  trajectory with training; a quality filter that drops failed (and unusable) episodes.
- changed: the second external camera. DROID records two fixed external cameras and a wrist
  camera; the LIBERO scenes hold one external camera (agentview) and the wrist camera, and a
  converter from recorded HDF5 cannot render a view that was not recorded. Adding a camera to the
  scene builder would change every compiled scene and its render cost, so the two views are
  agentview + eye_in_hand, as in LIBERO's own data.
- changed: the Euler roll is unwrapped along each trajectory (`np.unwrap`). The Franka's gripper
  points down, a rotation of pi about x, so raw Euler roll jumps between +pi and -pi from one step
  to the next; DROID's arm seldom sits at that singularity, this one always does.
- changed: the gripper command (already -1 / +1) bypasses normalisation, the option §4.4 names;
  percentile scaling of a two-valued signal is at best the identity.
- not applicable: CLIP's 224x224 resize and normalisation statistics (no pretrained CLIP weights
  here: the policy's own conv encoder reads the 128x128 frames), stratified sampling over task
  categories (a simulator suite is a handful of tasks; batches are uniform over windows).
"""

from __future__ import annotations

import json
import os
import shutil
from typing import NamedTuple

import numpy as np
from PIL import Image

from arvla_jax import normalize as norm_lib
from arvla_jax.data import Episode, WindowedDataset, read_demos, resolve_demo_paths
from arvla_jax.rotations import rot6d_episodes
from envs.errors import ArvlaError
from envs.fileio import write_json

FORMAT = "arvla-droid-1"
IMAGE_SIZE = 128  # pixels per side, as the paper stores frames
CAMERAS = ("agentview", "eye_in_hand")  # the image axis; DROID's second external view: see the docstring
PROPRIO_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper_aperture")
ACTION_NAMES = ("x", "y", "z", "r6d_0", "r6d_1", "r6d_2", "r6d_3", "r6d_4", "r6d_5", "gripper")
GRIPPER_PASSTHROUGH = (9,)  # the +-1 gripper command is not normalised
HELDOUT_FRACTION = 0.1  # trajectories held out (paper §4.4)
_ARRAYS = ("images", "proprio", "actions", "episode_start", "episode_task", "heldout")


class DroidData(NamedTuple):
    """An opened dataset: memory-mapped arrays (see the module doc for shapes) and its meta."""

    images: np.ndarray
    proprio: np.ndarray
    actions: np.ndarray
    episode_start: np.ndarray
    episode_task: np.ndarray
    heldout: np.ndarray
    meta: dict

    def stats(self) -> norm_lib.ActionStats:
        return norm_lib.from_dict(self.meta["action_stats"])


def quat_xyzw_to_euler_xyz(quat: np.ndarray) -> np.ndarray:
    """Quaternions `[..., 4]` (x, y, z, w) -> extrinsic xyz Euler angles `[..., 3]` (rad), float64:
    R = Rz(yaw) Ry(pitch) Rx(roll), as scipy's `Rotation.as_euler("xyz")`."""
    q = np.asarray(quat, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r00, r10 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    roll = np.arctan2(r21, r22)
    pitch = np.arcsin(np.clip(-r20, -1.0, 1.0))
    yaw = np.arctan2(r10, r00)
    return np.stack([roll, pitch, yaw], axis=-1)


def droid_proprio(ep: Episode) -> np.ndarray:
    """`[T, 7]` float32: EE position, Euler xyz unwrapped along the episode, gripper aperture
    (the two finger joints' sum, m)."""
    euler = np.unwrap(quat_xyzw_to_euler_xyz(ep.ee_ori), axis=0)  # [T, 3]
    aperture = np.sum(np.asarray(ep.gripper_states, np.float64), axis=-1, keepdims=True)  # [T, 1]
    return np.concatenate([np.asarray(ep.ee_pos, np.float64), euler, aperture], axis=-1).astype(np.float32)


def resize_frames(frames: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    """uint8 `[T, H, W, 3]` -> `[T, size, size, 3]`, bilinear (PIL); unchanged when already that size."""
    if frames.shape[1:3] == (size, size):
        return np.asarray(frames, np.uint8)
    return np.stack([np.asarray(Image.fromarray(f).resize((size, size), Image.BILINEAR)) for f in frames])


def _quality(ep: Episode, n_frames: int) -> str | None:
    """Why an episode is dropped, or None to keep it."""
    if not ep.success:
        return "failed"
    if ep.num_steps < n_frames:
        return "short"
    arrays = (ep.actions, ep.ee_pos, ep.ee_ori, ep.gripper_states)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return "non_finite"
    return None


def _split(n_episodes: int, seed: int, fraction: float) -> np.ndarray:
    """bool [E]: a seeded random `fraction` of the trajectories (at least one when E >= 2)."""
    heldout = np.zeros(n_episodes, bool)
    if n_episodes >= 2:
        n_held = min(n_episodes - 1, max(1, int(round(fraction * n_episodes))))
        heldout[np.random.default_rng(seed).permutation(n_episodes)[:n_held]] = True
    return heldout


def _read_kept(paths, min_frames: int) -> tuple[list, list, list, dict]:
    """(episodes, task ids, instructions, drop counts) of the shards at `paths`."""
    episodes, tasks, instructions = [], [], []
    dropped = {"failed": 0, "short": 0, "non_finite": 0}
    for path in paths:
        demo_file = read_demos(path)
        if demo_file.instruction not in instructions:
            instructions.append(demo_file.instruction)
        task = instructions.index(demo_file.instruction)
        for ep in demo_file.episodes:
            why = _quality(ep, min_frames)
            if why is None:
                episodes.append(ep)
                tasks.append(task)
            else:
                dropped[why] += 1
    return episodes, tasks, instructions, dropped


def convert(demos: str, out_dir: str, *, seed: int = 0, heldout_fraction: float = HELDOUT_FRACTION,
            min_frames: int = 4, image_size: int = IMAGE_SIZE) -> dict:
    """Writes the dataset of the HDF5 demos named by `demos` (a file, directory or comma list) to
    `out_dir` (replaced whole, written beside it first and renamed); returns its meta.

    Episodes with `success` False, fewer than `min_frames` steps or a non-finite array are dropped
    (counted in meta["filter"]); the statistics are fitted on the training trajectories only.
    `image_size` other than the paper's 128 is for tests (smaller programs to compile).
    """
    paths = resolve_demo_paths(demos)
    episodes, tasks, instructions, dropped = _read_kept(paths, min_frames)
    if len(episodes) < 2:
        raise ArvlaError(f"{demos!r}: {len(episodes)} usable episodes after the quality filter {dropped}; "
                         "a hold-out split needs at least 2")
    heldout = _split(len(episodes), seed, heldout_fraction)
    sizes = sorted({tuple(ep.agentview_rgb.shape[1:3]) for ep in episodes})
    actions = np.concatenate([np.asarray(ep.actions, np.float32) for ep in rot6d_episodes(episodes)])
    lengths = np.array([ep.num_steps for ep in episodes], np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)])
    train_rows = np.concatenate([np.arange(starts[i], starts[i + 1]) for i in np.flatnonzero(~heldout)])
    stats = norm_lib.fit_action_stats(actions[train_rows], passthrough=GRIPPER_PASSTHROUGH)
    tmp = out_dir.rstrip("/") + ".partial"
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    images = np.lib.format.open_memmap(os.path.join(tmp, "images.npy"), "w+", np.uint8,
                                       (int(starts[-1]), len(CAMERAS), image_size, image_size, 3))
    for i, ep in enumerate(episodes):  # host loop over episodes: conversion, not a measured path
        images[starts[i]:starts[i + 1]] = np.stack(
            [resize_frames(ep.agentview_rgb, image_size), resize_frames(ep.eye_in_hand_rgb, image_size)], axis=1)
    images.flush()
    del images
    np.save(os.path.join(tmp, "proprio.npy"), np.concatenate([droid_proprio(ep) for ep in episodes]))
    np.save(os.path.join(tmp, "actions.npy"), actions)
    np.save(os.path.join(tmp, "episode_start.npy"), starts)
    np.save(os.path.join(tmp, "episode_task.npy"), np.asarray(tasks, np.int32))
    np.save(os.path.join(tmp, "heldout.npy"), heldout)
    meta = {"format": FORMAT, "sources": [str(p) for p in paths], "instructions": instructions,
            "cameras": list(CAMERAS), "image_size": image_size,
            "resized_from": [list(s) for s in sizes if s != (image_size, image_size)],
            "proprio": list(PROPRIO_NAMES), "actions": list(ACTION_NAMES),
            "action_stats": norm_lib.to_dict(stats), "split": {"seed": seed, "heldout_fraction": heldout_fraction,
                                                               "n_train": int((~heldout).sum()),
                                                               "n_heldout": int(heldout.sum())},
            "filter": {"n_read": len(episodes) + sum(dropped.values()), "n_kept": len(episodes),
                       "dropped": dropped, "min_frames": min_frames},
            "n_frames": int(starts[-1])}
    write_json(os.path.join(tmp, "meta.json"), meta)
    shutil.rmtree(out_dir, ignore_errors=True)
    os.replace(tmp, out_dir)
    return meta


def open_dataset(path: str) -> DroidData:
    """The dataset at `path`, its arrays memory-mapped read-only."""
    meta_path = os.path.join(path, "meta.json")
    if not os.path.isfile(meta_path):
        raise ArvlaError(f"{path!r} is not a DROID-style dataset (no meta.json); write one with droid.convert")
    with open(meta_path) as f:
        meta = json.load(f)
    if meta.get("format") != FORMAT:
        raise ArvlaError(f"{path!r} has format {meta.get('format')!r}; this reader reads {FORMAT!r}")
    arrays = {name: np.load(os.path.join(path, f"{name}.npy"), mmap_mode="r") for name in _ARRAYS}
    return DroidData(**arrays, meta=meta)


def split_windows(data: DroidData, heldout: bool, n_frames: int) -> np.ndarray:
    """int64 `[N_w, K]`: every window (one per frame, oldest first, clamped to the episode start as
    `data.make_windowed_dataset` does) of the held-out or the training trajectories, global frame indices."""
    rows = []
    for e in np.flatnonzero(np.asarray(data.heldout) == heldout):
        start, end = int(data.episode_start[e]), int(data.episode_start[e + 1])
        t = np.arange(start, end)[:, None] + np.arange(-n_frames + 1, 1)[None, :]
        rows.append(np.maximum(t, start))
    if not rows:
        return np.zeros((0, n_frames), np.int64)
    return np.concatenate(rows)


def _normalized(data: DroidData, rows) -> np.ndarray:
    """`normalize.normalize` of the actions at `rows`, in NumPy (no device round trip, nothing to compile)."""
    stats = data.meta["action_stats"]
    a = np.asarray(data.actions[rows], np.float32)
    p01, p99 = np.asarray(stats["p01"], np.float32), np.asarray(stats["p99"], np.float32)
    span = p99 - p01
    scaled = np.where(span > 0, np.clip(2.0 * (a - p01) / np.where(span > 0, span, 1.0) - 1.0, -1.0, 1.0), 0.0)
    keep = np.zeros(a.shape[-1], bool)
    keep[stats["passthrough"]] = True
    return np.where(keep, a, scaled).astype(np.float32)


def training_dataset(data: DroidData, n_frames: int) -> WindowedDataset:
    """The training trajectories as a NumPy `WindowedDataset` (frames copied out of the map,
    normalised actions, windows re-indexed), ready for `jax.device_put` and the trainer's step."""
    train = np.flatnonzero(~np.asarray(data.heldout))
    bounds = [(int(data.episode_start[e]), int(data.episode_start[e + 1])) for e in train]
    rows = np.concatenate([np.arange(s, t) for s, t in bounds])
    local = np.cumsum([0] + [t - s for s, t in bounds])
    windows, lasts, tasks = [], [], []
    for i, (s, t) in enumerate(bounds):
        n = t - s
        w = np.arange(n)[:, None] + np.arange(-n_frames + 1, 1)[None, :]
        windows.append(local[i] + np.maximum(w, 0))
        lasts.append(np.full(n, local[i] + n - 1, np.int32))
        tasks.append(np.full(n, data.episode_task[train[i]], np.int32))
    return WindowedDataset(images=np.asarray(data.images[rows]), proprio=np.asarray(data.proprio[rows]),
                           actions=_normalized(data, rows), window_idx=np.concatenate(windows).astype(np.int32),
                           task_id=np.concatenate(tasks), episode_last=np.concatenate(lasts))


def heldout_windows(data: DroidData, n_frames: int, max_windows: int | None = None, seed: int = 0) -> dict:
    """Held-out windows as batches: {"images" uint8 [W, K, 2, 128, 128, 3], "proprio" [W, K, 7],
    "actions" normalised [W, 10] (the last frame's), "task_id" int32 [W], "frame" int64 [W]}.
    With `max_windows`, a seeded random subset of that many (in frame order), as the paper's 1,500."""
    windows = split_windows(data, True, n_frames)
    if max_windows is not None and len(windows) > max_windows:
        pick = np.sort(np.random.default_rng(seed).choice(len(windows), max_windows, replace=False))
        windows = windows[pick]
    last = windows[:, -1]
    episode = np.searchsorted(np.asarray(data.episode_start), last, side="right") - 1
    return {"images": np.asarray(data.images[windows.reshape(-1)]).reshape(windows.shape + data.images.shape[1:]),
            "proprio": np.asarray(data.proprio[windows.reshape(-1)]).reshape(windows.shape + (-1,)),
            "actions": _normalized(data, last), "task_id": np.asarray(data.episode_task[episode], np.int32),
            "frame": last}
