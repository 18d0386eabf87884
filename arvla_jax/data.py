"""Demonstrations on the device: windowed arrays for training.

`make_windowed_dataset` flattens all episodes into a few big arrays plus a table of K-frame
windows, and `sample_batch` gathers a random batch from them inside a jitted step. The episodes
come from disk through `arvla_jax.demos` (LIBERO's HDF5 layout); its reader and writer are
importable from here too.
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax.demos import (  # noqa: F401  (re-exported: the HDF5 side's public names)
    FORMAT_VERSION, IMAGE_GZIP_LEVEL, DemoFile, DemoFileInfo, Episode, read_demo_info, read_demos,
    remove_stale_writes, resolve_demo_paths, write_demos,
)
from envs.env import proprio_from_obs
from envs.errors import ArvlaError


class WindowedDataset(NamedTuple):
    """All frames of all episodes, flat, plus the K-frame window of every frame."""

    images: jax.Array  # uint8 [N_frames, C, H, W, 3]   C = 2: agentview, eye_in_hand
    proprio: jax.Array  # float32 [N_frames, 8]
    actions: jax.Array  # float32 [N_frames, 7]
    window_idx: jax.Array  # int32 [N_windows, K]  frame indices, oldest first; last = the frame whose action is the target
    task_id: jax.Array  # int32 [N_frames]
    valid: jax.Array | None = None  # bool [N_windows]: windows a batch may draw (None: all); e.g. arvla_jax.dagger's buffer
    episode_last: jax.Array | None = None  # int32 [N_frames]: the last frame of each frame's episode (action chunks)


PROPRIO = ("ee", "joints")  # what `make_windowed_dataset` feeds the policy as proprioception


def make_windowed_dataset(
    episodes: Sequence[Episode], n_frames: int = 4, task_ids: Sequence[int] | None = None, proprio: str = "ee"
) -> WindowedDataset:
    """Flatten `episodes` into a WindowedDataset of NumPy arrays (one window per frame).

    Window of frame t in an episode starting at frame s: [max(s, t-K+1), ..., t], so near an
    episode start the earliest slots repeat the episode's first frame and a window never crosses
    an episode boundary. `task_ids[i]` is episode i's index into the instruction list (default 0).
    `proprio`: "ee" (LIBERO's 8-D `proprio_from_obs`) or "joints" (the joint positions, e.g.
    LeRobot's `observation.state` for the SO-101). Move it to the device once (`jax.device_put(ds)`) and pass it as an argument to the jitted
    step; closing over it would bake the arrays into the program as constants.
    """
    if not episodes:
        raise ArvlaError("make_windowed_dataset: no episodes given; need at least one")
    if n_frames < 1:
        raise ArvlaError(f"make_windowed_dataset: n_frames={n_frames}; must be >= 1")
    if task_ids is None:
        task_ids = [0] * len(episodes)
    if len(task_ids) != len(episodes):
        raise ArvlaError(f"make_windowed_dataset: {len(task_ids)} task_ids for {len(episodes)} episodes; need one per episode")
    image_shape = episodes[0].agentview_rgb.shape[1:]
    if proprio not in PROPRIO:
        raise ArvlaError(f"make_windowed_dataset: unknown proprio {proprio!r}; valid: {', '.join(PROPRIO)}")
    widths = {(e.actions.shape[-1], e.joint_states.shape[-1]) for e in episodes}
    if len(widths) != 1:
        raise ArvlaError(f"make_windowed_dataset: episodes mix (action, joint) widths {sorted(widths)}; "
                         "one robot per dataset")
    images, proprio_parts, actions, windows, tasks, lasts = [], [], [], [], [], []
    start = 0
    for i, (ep, task) in enumerate(zip(episodes, task_ids)):
        n = ep.num_steps
        for name in ("agentview_rgb", "eye_in_hand_rgb"):
            shape = getattr(ep, name).shape
            if shape[1:] != image_shape or shape[0] != n:
                raise ArvlaError(
                    f"make_windowed_dataset: episode {i} {name} has shape {shape}; expected ({n}, *{image_shape}) "
                    f"like episode 0's agentview_rgb, with one frame per action"
                )
        images.append(np.stack([ep.agentview_rgb, ep.eye_in_hand_rgb], axis=1))  # [T, 2, H, W, 3]
        if proprio == "ee":
            proprio_parts.append(proprio_from_obs(ep.ee_pos, ep.ee_ori, ep.gripper_states))
        else:
            proprio_parts.append(np.asarray(ep.joint_states, np.float32))
        actions.append(np.asarray(ep.actions, np.float32))
        t = np.arange(n)[:, None] + np.arange(-n_frames + 1, 1)[None, :]  # [T, K]
        windows.append(start + np.maximum(t, 0))
        tasks.append(np.full(n, task, np.int32))
        lasts.append(np.full(n, start + n - 1, np.int32))
        start += n
    return WindowedDataset(
        images=np.concatenate(images).astype(np.uint8, copy=False),
        proprio=np.concatenate(proprio_parts).astype(np.float32, copy=False),
        actions=np.concatenate(actions),
        window_idx=np.concatenate(windows).astype(np.int32),
        task_id=np.concatenate(tasks),
        episode_last=np.concatenate(lasts),
    )


_DIGEST_FIELDS = ("actions", "agentview_rgb", "eye_in_hand_rgb", "ee_pos", "ee_ori", "gripper_states", "joint_states")


def demo_set_digest(episodes: Sequence[Episode], task_ids: Sequence[int] | None = None) -> dict:
    """What identifies the demos a run trains on: {"n_episodes", "n_frames", "blake2b"}, the hash
    over every episode's arrays (actions, both cameras, proprioception), shapes and task id, in
    order. A resumed run compares it with its checkpoint's (`train.CheckpointSpec.resume_checks`)."""
    if task_ids is None:
        task_ids = [0] * len(episodes)
    h = hashlib.blake2b(digest_size=16)
    for ep, task in zip(episodes, task_ids):
        h.update(np.int64(task).tobytes())
        for name in _DIGEST_FIELDS:
            arr = np.ascontiguousarray(getattr(ep, name))
            h.update(f"{name}{arr.shape}{arr.dtype}".encode())
            h.update(arr.tobytes())
    return {"n_episodes": len(episodes), "n_frames": int(sum(ep.num_steps for ep in episodes)),
            "blake2b": h.hexdigest()}


def sample_batch(ds: WindowedDataset, key: jax.Array, batch_size: int, horizon: int = 1) -> dict:
    """A uniformly random batch of windows (with replacement; only `ds.valid` ones when it is set);
    pure JAX, `batch_size` and `horizon` static.

    Returns {"images": uint8 [B, K, C, H, W, 3], "proprio": float32 [B, K, 8],
    "actions": float32 [B, 7] (the action at each window's last frame; with `horizon` > 1 the
    chunk [B, horizon, 7] of that action and the next ones, the episode's last action repeated
    past its end, as ACT pads), "task_id": int32 [B], "frame": int32 [B] (that last frame's index)}.
    """
    n_windows = ds.window_idx.shape[0]
    if ds.valid is None:
        w = jax.random.randint(key, (batch_size,), 0, n_windows)  # (B,)
    else:  # uniform over the valid windows (the caller makes sure there is one)
        p = ds.valid.astype(jnp.float32)
        w = jax.random.choice(key, n_windows, (batch_size,), p=p / jnp.maximum(p.sum(), 1.0))
    frames = jnp.take(jnp.asarray(ds.window_idx), w, axis=0)  # (B, K)
    last = frames[:, -1]  # (B,)
    acts = last
    if horizon > 1:
        if ds.episode_last is None:
            raise ArvlaError("action chunks need the dataset's episode_last (make_windowed_dataset sets it)")
        end = jnp.take(jnp.asarray(ds.episode_last), last, axis=0)  # (B,)
        acts = jnp.minimum(last[:, None] + jnp.arange(horizon, dtype=last.dtype)[None, :], end[:, None])  # (B, H)
    return {
        "images": jnp.take(jnp.asarray(ds.images), frames, axis=0),  # (B, K, C, H, W, 3)
        "proprio": jnp.take(jnp.asarray(ds.proprio), frames, axis=0),  # (B, K, 8)
        "actions": jnp.take(jnp.asarray(ds.actions), acts, axis=0),  # (B, 7) or (B, H, 7)
        "task_id": jnp.take(jnp.asarray(ds.task_id), last, axis=0),  # (B,)
        "frame": last,  # (B,) index of each window's last frame in the flattened dataset
    }
