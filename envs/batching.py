"""Scan carries that are batched from the start under `jax.vmap`.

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
