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
mesh's devices (`sharding.ROWS`), the rows of process p after those of processes 0..p-1.

In one process every function is the plain single-process path (its share is everything).
"""

from __future__ import annotations

import os
from typing import Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding

from arvla_jax import normalize as norm_lib
from arvla_jax import sharding
from arvla_jax.demos import Episode, read_demos
from envs.errors import ArvlaError


def process_share(n_items: int, process_index: int | None = None, process_count: int | None = None) -> np.ndarray:
    """Indices i of 0..n_items-1 with i mod process_count == process_index (default: this process's)."""
    index = jax.process_index() if process_index is None else process_index
    count = jax.process_count() if process_count is None else process_count
    return np.arange(index, n_items, count)


def local_episodes(paths: Sequence[str | os.PathLike], process_index: int | None = None,
                   process_count: int | None = None) -> list[Episode]:
    """This process's share of the demos in `paths` (module docstring): whole files when there are
    at least as many files as processes (the other files are never opened), else every P-th demo."""
    count = jax.process_count() if process_count is None else process_count
    if len(paths) >= count:
        mine = process_share(len(paths), process_index, count)
        return [ep for i in mine for ep in read_demos(paths[i]).episodes]
    every = [ep for p in paths for ep in read_demos(p).episodes]
    return [every[i] for i in process_share(len(every), process_index, count)]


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
