"""Demonstrations in a multi-process run: each process holds only its share, the statistics are
the whole set's.

`local_episodes(paths)` gives this process its share of the demos of one or more HDF5 files: whole
files, file i to process i mod P, when there are at least as many files as processes (a
directory of `arvla collect --suite`, one file per task), otherwise the demos of index
i mod P == process index in the files' concatenated order. `global_action_stats` fits the action
percentiles (`arvla_jax.normalize`) on every process's actions gathered with
`jax.experimental.multihost_utils`, so all processes agree and the statistics are those of one
process holding the whole set (percentiles do not depend on the order of the rows).
`global_batch` makes each process's rows of a training batch one global array split over the
mesh's devices (`sharding.ROWS`), the rows of process p after those of processes 0..p-1;
`share_batches` is `train.train_loop`'s per-step batch of `arvla train` under jax.distributed:
each process samples its B / P rows of the global batch from its own share. `gather_episodes` gives
every process the whole set read in shares, for a dataset replicated on every device (DAgger's). Each share is drawn
from uniformly, so a global batch weights the shares by their rows, not their windows: the
distribution of one process holding every demo when the shares are of equal size.

In one process every function is the plain single-process path (its share is everything).
"""

from __future__ import annotations

import hashlib
import os
from typing import Callable, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding

from arvla_jax import normalize as norm_lib
from arvla_jax import sharding
from arvla_jax.data import WindowedDataset, demo_set_digest, sample_batch
from arvla_jax.demos import Episode, read_demo_info, read_demos
from envs.errors import ArvlaError


def process_share(n_items: int, process_index: int | None = None, process_count: int | None = None) -> np.ndarray:
    """Indices i of 0..n_items-1 with i mod process_count == process_index (default: this process's)."""
    index = jax.process_index() if process_index is None else process_index
    count = jax.process_count() if process_count is None else process_count
    return np.arange(index, n_items, count)


def local_demo_indices(n_per_file: Sequence[int], process_index: int | None = None,
                       process_count: int | None = None) -> list[np.ndarray]:
    """For each file of `n_per_file[i]` demos, the indices of its demos this process holds (the
    module docstring's rule: whole files when there are at least as many files as processes)."""
    count = jax.process_count() if process_count is None else process_count
    if len(n_per_file) >= count:
        mine = set(process_share(len(n_per_file), process_index, count).tolist())
        return [np.arange(n) if i in mine else np.arange(0) for i, n in enumerate(n_per_file)]
    starts = np.cumsum([0, *n_per_file])
    keep = process_share(int(starts[-1]), process_index, count)
    return [keep[(keep >= a) & (keep < b)] - a for a, b in zip(starts[:-1], starts[1:])]


def local_episodes(paths: Sequence[str | os.PathLike], process_index: int | None = None,
                   process_count: int | None = None) -> list[Episode]:
    """This process's share of the demos in `paths` (`local_demo_indices`); a file it holds no demo
    of is never read past its attributes."""
    plan = local_demo_indices([read_demo_info(p).n_episodes for p in paths], process_index, process_count)
    episodes = []
    for path, keep in zip(paths, plan):
        if len(keep):
            every = read_demos(path).episodes
            episodes += [every[i] for i in keep]
    return episodes


def gather_rows(local: np.ndarray) -> np.ndarray:
    """Every process's rows `local [n_p, ...]` (n_p may differ) concatenated in process order; every
    process gets the same array."""
    local = np.asarray(local)
    if jax.process_count() == 1:
        return local
    counts = np.asarray(multihost_utils.process_allgather(np.asarray([local.shape[0]], np.int64))).reshape(-1)
    padded = np.zeros((int(counts.max()),) + local.shape[1:], local.dtype)
    padded[: local.shape[0]] = local
    every = np.asarray(multihost_utils.process_allgather(padded))  # [P, max n_p, ...]
    return np.concatenate([every[p, : counts[p]] for p in range(len(counts))])


EPISODE_ARRAYS = ("actions", "agentview_rgb", "eye_in_hand_rgb", "ee_pos", "ee_ori", "gripper_states", "joint_states",
                  "rewards", "dones")


def gather_episodes(episodes: Sequence[Episode], task_ids: Sequence[int]) -> tuple[list[Episode], list[int]]:
    """Every process's `episodes` and their `task_ids` (this process's share passed here), in process
    order: the whole demo set in every process, read from disk in shares. What a dataset replicated
    on every device needs (DAgger's buffer), where each host need hold only its share of the files.
    `sim_qpos` comes along when every process's episodes have it. In one process: unchanged."""
    if jax.process_count() == 1:
        return list(episodes), list(task_ids)
    counts = gather_rows(np.asarray([len(episodes)], np.int64))
    if (counts == 0).any():  # every process raises, none waits in a gather the others left
        raise ArvlaError(f"process(es) {', '.join(str(p) for p in np.flatnonzero(counts == 0))} of "
                         f"{jax.process_count()} hold no demonstrations; give at least one demo (or file) per process")
    lengths = gather_rows(np.asarray([e.num_steps for e in episodes], np.int64))
    fields = {name: gather_rows(np.concatenate([getattr(e, name) for e in episodes])) for name in EPISODE_ARRAYS}
    with_qpos = bool(gather_rows(np.asarray([all(e.sim_qpos is not None for e in episodes)])).all())
    if with_qpos:
        fields["sim_qpos"] = gather_rows(np.concatenate([e.sim_qpos for e in episodes]))
    success = gather_rows(np.asarray([bool(e.success) for e in episodes]))
    every_task = gather_rows(np.asarray(task_ids, np.int64))
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    every = [Episode(**{name: v[a:b] for name, v in fields.items()}, success=bool(ok))
             for a, b, ok in zip(bounds[:-1], bounds[1:], success)]
    return every, [int(t) for t in every_task]


def global_action_stats(episodes: Sequence[Episode], passthrough=norm_lib.LIBERO_PASSTHROUGH) -> norm_lib.ActionStats:
    """Action statistics over every process's `episodes` (this process's share passed here)."""
    local = np.concatenate([np.asarray(e.actions, np.float64) for e in episodes]) if episodes else None
    if local is None:
        raise ArvlaError(f"process {jax.process_index()} of {jax.process_count()} holds no demonstrations; "
                         "give at least one demo (or file) per process")
    return norm_lib.fit_action_stats(gather_rows(local), passthrough=passthrough)


def global_batch(mesh: Mesh, local_batch):
    """Each process's batch rows (leaves [b, ...], the same b on every process) -> global arrays
    [b * P, ...] split over `data`."""
    split = NamedSharding(mesh, sharding.ROWS)
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(split, np.asarray(x)), local_batch)


def global_demo_digest(episodes: Sequence[Episode], task_ids: Sequence[int] | None = None) -> dict:
    """`data.demo_set_digest` of the whole demo set from every process's share (this process's
    passed here): the episode and frame counts summed, the hash over every share's hash in process
    order; the plain digest in one process. Every process gets the same dict."""
    local = demo_set_digest(episodes, task_ids)
    if jax.process_count() == 1:
        return local
    hashes = gather_rows(np.frombuffer(bytes.fromhex(local["blake2b"]), np.uint8)[None])  # [P, 16]
    counts = gather_rows(np.asarray([[local["n_episodes"], local["n_frames"]]], np.int64))  # [P, 2]
    h = hashlib.blake2b(hashes.tobytes(), digest_size=16)
    return {"n_episodes": int(counts[:, 0].sum()), "n_frames": int(counts[:, 1].sum()), "blake2b": h.hexdigest(),
            "processes": jax.process_count()}


BATCH_FIELDS = ("images", "proprio", "actions", "task_id")  # what a BC step reads of `data.sample_batch`


def share_batches(mesh: Mesh, local_ds: WindowedDataset, batch_size: int, horizon: int,
                  key_for: Callable[[int], jax.Array]) -> Callable[[int], dict]:
    """`batch_for(step)` for `train.train_loop`: the global batch of optimizer step `step`, leaves
    [batch_size, ...] split over the mesh, of which this process's batch_size / P rows are drawn
    from its own share `local_ds` (on a local device) by `data.sample_batch` with the batch half
    of `key_for(step)` (the step's loss takes the other half, as BC's sampling step does) folded
    with the process index. Host side, once per step."""
    sharding.check_batch(batch_size, mesh)
    rows = batch_size // jax.process_count()
    sample = jax.jit(lambda ds, key: {k: v for k, v in sample_batch(ds, key, rows, horizon).items() if k in BATCH_FIELDS})

    def batch_for(step: int) -> dict:
        batch_key = jax.random.split(key_for(step))[0]
        return global_batch(mesh, sample(local_ds, jax.random.fold_in(batch_key, jax.process_index())))

    return batch_for
