"""Batching helpers: scan carries that are batched from the start under `jax.vmap`, and a row
gather that stays a plain gather under it (`take_rows`).

A `lax.scan` inside a vmapped function whose initial carry holds constants (a zero clock, a
`False` flag, a fresh `mjx.make_data`) has those leaves unbatched on entry; once the body makes
them per-world, JAX's scan batching rule batches the whole body again with the wider carry, and a
scan nested inside (the physics substeps inside the control loop) pays that inside every pass of
the outer one. Tying every leaf of the initial carry to one per-world value makes the carry
batched on entry, so each body is batched once. On LIBERO-Goal's scene program (MJX physics,
default ARVLAT, both cameras) that cut the trace from 34-43 s to 26 s of CPU time.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def batched_like(tree, ref):
    """`tree` with every leaf tied to `ref` (an array or pytree of the same world): under
    `jax.vmap` each leaf is then batched whenever any leaf of `ref` is; outside vmap, or with
    `ref` unbatched, the values are unchanged. The tie is a `select` whose branches are the leaf
    itself (XLA folds it away), on a flag from the first element of each of `ref`'s leaves."""
    firsts = [jnp.ravel(jnp.asarray(x))[0].astype(jnp.float32) for x in jax.tree.leaves(ref) if jnp.size(x)]
    if not firsts:
        return tree
    flag = jnp.any(jnp.isnan(jnp.stack(firsts)))

    def tie(x):
        x = jnp.asarray(x)
        return jax.lax.select(jnp.broadcast_to(flag, x.shape), x, x)

    return jax.tree.map(tie, tree)


@jax.custom_batching.custom_vmap
def take_rows(table, idx):
    """`table[idx]`: rows of `table` [G, ...] at the int indices `idx` (any shape), in bounds.

    Under `jax.vmap` with a per-world table, JAX's gather would carry the world index with every
    element (an XLA gather with batching dims, which XLA:CPU runs as a generic indexed loop: about
    17 ms for the shading gathers of 16 worlds x 2 cameras x 128x128). This rule folds the worlds
    into the table's rows instead ([B, G, ...] -> [B * G, ...], indices offset by b * G), so XLA
    sees one plain row gather; the values are the same, since a gather only copies them."""
    return table[idx]


@take_rows.def_vmap
def _take_rows_vmap(axis_size, in_batched, table, idx):
    table_batched, idx_batched = in_batched
    if not table_batched:   # one table for every world: the plain gather batches well
        idx = idx if idx_batched else jnp.broadcast_to(idx, (axis_size, *idx.shape))
        return take_rows(table, idx), True
    n_rows = table.shape[1]
    flat = table.reshape(axis_size * n_rows, *table.shape[2:])
    if not idx_batched:
        idx = jnp.broadcast_to(idx, (axis_size, *idx.shape))
    offset = (jnp.arange(axis_size, dtype=idx.dtype) * n_rows).reshape((axis_size,) + (1,) * (idx.ndim - 1))
    return take_rows(flat, idx + offset), True
