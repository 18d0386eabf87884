"""Scale-out over a `jax.sharding.Mesh`: worlds and training batches split over its `data` axis.

JAX itself is the distributed engine. A rollout over B worlds runs under `jax.shard_map`: every
device steps its own B / n worlds (the world arguments padded to a multiple of the device count
with copies of world 0, cut off again before anything is counted), so the MuJoCo C backend's
`jax.pure_callback` is called once per device on that device's worlds (its `vmap_method=
"broadcast_all"` hands each call the local batch; the stepper serialises calls from several
devices) and MJX steps each shard on its own accelerator. The per-world results come back
replicated on every device, so every process of a multi-host run reads the whole table.

Training keeps the parameters and optimizer state replicated and constrains the sampled batch
to be split over `data` (`constrain_batch`): XLA's SPMD partitioner then computes each shard's
gradients where its samples are and all-reduces them, the same update as one device to float
tolerance.

Several hosts join with `init_distributed` (the CLI calls it first): JAX's own coordinator,
from JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID, or auto-detected on SLURM.
`jax.devices()` then lists every process's devices and a mesh spans them all.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from arvla_jax.mesh_spec import DATA, MESH_AXES, parse_mesh  # noqa: F401 (re-exported)
from envs.errors import ArvlaError

COORDINATOR_ENV = "JAX_COORDINATOR_ADDRESS"  # host:port of process 0
PROCESSES_ENV = "JAX_NUM_PROCESSES"
PROCESS_ID_ENV = "JAX_PROCESS_ID"


def make_mesh(data: int | None = None) -> Mesh:
    """A 1-D mesh over the first `data` devices of `jax.devices()` (every process's; default all)."""
    devices = jax.devices()
    n = len(devices) if data is None else data
    if n > len(devices):
        raise ArvlaError(f"mesh data={n} needs {n} devices but {len(devices)} are visible "
                         f"({devices[0].platform}); valid: 1..{len(devices)}")
    if n % jax.process_count():
        raise ArvlaError(f"mesh data={n} must be a multiple of the {jax.process_count()} processes")
    return Mesh(np.asarray(devices[:n]), MESH_AXES)


def mesh_from_flag(text: str | None) -> Mesh | None:
    """The CLI's `--mesh` value -> a Mesh, or None for the one-device path. Not given: every
    device when there are several accelerators (forced host CPU devices share the same cores,
    so there the default stays one device; `--mesh data=4` still splits over them)."""
    if text is None:
        devices = jax.devices()
        return make_mesh() if len(devices) > 1 and devices[0].platform != "cpu" else None
    return make_mesh(parse_mesh(text)[DATA])


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def put_replicated(mesh: Mesh, tree):
    """Every array leaf of `tree` as a global array replicated over `mesh` (in a multi-process
    run every process passes the same values; one process copies device to device, and a leaf
    already placed so stays as it is)."""
    single = jax.process_count() == 1

    def put(x):
        return jax.device_put(x if single and isinstance(x, jax.Array) else np.asarray(x), replicated(mesh))

    return jax.tree.map(put, tree)


def padded_size(n: int, mesh: Mesh) -> int:
    """`n` rounded up to a multiple of the mesh's device count."""
    return -(-n // mesh.size) * mesh.size


def _pad_worlds(tree, n_pad: int):
    """Each leaf [B, ...] -> [B + n_pad, ...], the new rows copies of row 0."""
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], n_pad, 0)]) if n_pad else x, tree)


def shard_worlds(rollout, mesh: Mesh, n_shared: int | tuple[int, ...]):
    """`rollout(*args) -> dict` split over the mesh's `data` axis.

    The first `n_shared` arguments (params, statistics, instruction table), or those at the
    positions of a tuple `n_shared`, reach every device whole; the others are per world, leaves
    [B, ...], and every result leaf is [B, ...]. The
    returned function (to be jitted) pads the worlds to a multiple of the device count, runs the
    rollout on each device's slice inside `jax.shard_map`, and returns the first B rows.
    """

    def sharded(*args):
        shared = set(range(n_shared)) if isinstance(n_shared, int) else set(n_shared)
        worlds = [a for i, a in enumerate(args) if i not in shared]
        sizes = {int(x.shape[0]) for x in jax.tree.leaves(worlds)}
        if len(sizes) != 1:
            raise ArvlaError(f"the per-world arguments disagree on the number of worlds: {sorted(sizes)}")
        n = sizes.pop()
        args = [a if i in shared else _pad_worlds(a, padded_size(n, mesh) - n) for i, a in enumerate(args)]
        specs = tuple(PartitionSpec() if i in shared else PartitionSpec(DATA) for i in range(len(args)))
        run = jax.shard_map(rollout, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(DATA), check_vma=False)
        return jax.tree.map(lambda x: x[:n], run(*args))

    return sharded


def check_batch(batch_size: int, mesh: Mesh | None) -> None:
    if mesh is not None and batch_size % mesh.size:
        raise ArvlaError(f"batch size {batch_size} must be a multiple of the mesh's {mesh.size} devices; "
                         f"valid: {mesh.size}, {2 * mesh.size}, ...")


def constrain_batch(batch, mesh: Mesh | None):
    """Inside a jitted step: the batch's rows [N, ...] split over `data` (None: unchanged)."""
    if mesh is None:
        return batch
    return jax.lax.with_sharding_constraint(batch, NamedSharding(mesh, PartitionSpec(DATA)))


def distributed_settings(environ=None) -> dict | None:
    """`jax.distributed.initialize`'s arguments from the environment: {} to let JAX detect its
    cluster (SLURM with more than one task), the explicit coordinator, process count and id, or
    None for a single-process run."""
    environ = os.environ if environ is None else environ
    if environ.get(COORDINATOR_ENV):
        missing = [k for k in (PROCESSES_ENV, PROCESS_ID_ENV) if not environ.get(k, "").isdigit()]
        if missing:
            raise ArvlaError(f"{COORDINATOR_ENV} is set but {', '.join(missing)} is not a number; "
                             f"set {PROCESSES_ENV} (process count) and {PROCESS_ID_ENV} (0..count-1)")
        return {"coordinator_address": environ[COORDINATOR_ENV],
                "num_processes": int(environ[PROCESSES_ENV]), "process_id": int(environ[PROCESS_ID_ENV])}
    if environ.get("SLURM_JOB_ID") and int(environ.get("SLURM_NTASKS", "1") or 1) > 1:
        return {}
    return None


def init_distributed(environ=None) -> bool:
    """Joins a multi-process run when the environment describes one (`distributed_settings`);
    returns whether it did. Call before anything else touches a device."""
    settings = distributed_settings(environ)
    if settings is None or jax.distributed.is_initialized():
        return settings is not None
    if jax.config.jax_platforms in ("cpu",) or os.environ.get("JAX_PLATFORMS") == "cpu":
        jax.config.update("jax_cpu_collectives_implementation", "gloo")  # cross-process CPU collectives
    jax.distributed.initialize(**settings)
    return True


def is_writer() -> bool:
    """True in the process that writes tables, JSON and videos (process 0)."""
    return jax.process_index() == 0
