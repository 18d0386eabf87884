"""What brax's trainers need from jax that this jax no longer has: one function, put back only
where it is missing.

brax 0.14.2 (the newest brax release) replicates its training state with
`jax.device_put_replicated(tree, devices)` (training/agents/ppo/train.py, sac/train.py,
apg/train.py, training/pmap.py). jax deprecated that function in 0.8.1 and removed it by 0.10
(reading `jax.device_put_replicated` raises AttributeError on jax 0.10.2), so `ppo.train` fails
before its first iteration. No brax release fixes it yet, and going back to a jax that has it
is not open: the project pins jax >= 0.10 (pyproject.toml), which the installed flax 0.12.8,
brax's network library, requires too.

`install()` defines it again with `jax.device_put`, the replacement jax's deprecation message
names: each leaf stacked once per device along a new leading axis and placed with a
`NamedSharding` that splits that axis over the devices, one copy each: the layout `jax.pmap`
takes and brax's `_unpmap` reads back (`addressable_shards[0]`). Where jax
still provides the function, `install()` changes nothing. Call it before `ppo.train`; drop this
module once brax stops calling the function.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_AXIS = "replica"


def device_put_replicated(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """`tree` with every leaf [...] replaced by [len(devices), ...], copy i on `devices[i]`."""
    devices = list(devices)
    sharding = NamedSharding(Mesh(np.asarray(devices), (_AXIS,)), PartitionSpec(_AXIS))

    def replicate(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf, (len(devices), *leaf.shape)), sharding)

    return jax.tree.map(replicate, tree)


def install() -> bool:
    """Defines `jax.device_put_replicated` (`device_put_replicated` above) where jax lacks it.
    Returns True when it was missing and is now installed, False when jax has its own."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
