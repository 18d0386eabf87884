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
tolerance. A mesh with an `fsdp` axis of M > 1 devices (`--mesh data=N,fsdp=M`) splits every
parameter and optimizer-state array over those M devices along its largest dimension divisible
by M (`param_shardings`; arrays with none stay replicated), FSDP-style: XLA gathers a weight
where it is used and reduce-scatters its gradient, and the batch rows split over all N x M
devices. The mesh is always 2-D, (data, fsdp), fsdp of size 1 unless asked for.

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

from arvla_jax.mesh_spec import DATA, FSDP, MESH_AXES, parse_mesh  # noqa: F401 (re-exported)
from envs.errors import ArvlaError

COORDINATOR_ENV = "JAX_COORDINATOR_ADDRESS"  # host:port of process 0
PROCESSES_ENV = "JAX_NUM_PROCESSES"
PROCESS_ID_ENV = "JAX_PROCESS_ID"


ROWS = PartitionSpec((DATA, FSDP))  # worlds and batch rows: split over every device of the mesh


def make_mesh(data: int | None = None, fsdp: int = 1) -> Mesh:
    """A (data, fsdp) mesh over the first data x fsdp devices of `jax.devices()` (every process's;
    `data` None: all devices, divided by `fsdp`)."""
    devices = jax.devices()
    n = len(devices) // fsdp if data is None else data
    total = n * fsdp
    shape = f"data={n}" + (f", fsdp={fsdp}" if fsdp > 1 else "")
    if total > len(devices) or total < 1:
        raise ArvlaError(f"mesh {shape} needs {total} devices but {len(devices)} are visible "
                         f"({devices[0].platform}); valid: data x fsdp in 1..{len(devices)}")
    if total % jax.process_count():
        raise ArvlaError(f"mesh {shape} must span a multiple of the {jax.process_count()} processes")
    return Mesh(np.asarray(devices[:total]).reshape(n, fsdp), MESH_AXES)


def mesh_from_flag(text: str | None) -> Mesh | None:
    """The CLI's `--mesh` value -> a Mesh, or None for the one-device path. Not given: every
    device when there are several accelerators (forced host CPU devices share the same cores,
    so there the default stays one device; `--mesh data=4` still splits over them)."""
    if text is None:
        devices = jax.devices()
        return make_mesh() if len(devices) > 1 and devices[0].platform != "cpu" else None
    axes = parse_mesh(text)
    fsdp = axes.get(FSDP, 1)
    if fsdp is None:  # fsdp=all: every device not on the data axis
        fsdp = len(jax.devices()) // (axes.get(DATA) or 1)
    return make_mesh(axes.get(DATA), fsdp)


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
        specs = tuple(PartitionSpec() if i in shared else ROWS for i in range(len(args)))
        run = jax.shard_map(rollout, mesh=mesh, in_specs=specs, out_specs=ROWS, check_vma=False)
        return jax.tree.map(lambda x: x[:n], run(*args))

    return sharded


def check_batch(batch_size: int, mesh: Mesh | None) -> None:
    if mesh is not None and batch_size % mesh.size:
        raise ArvlaError(f"batch size {batch_size} must be a multiple of the mesh's {mesh.size} devices; "
                         f"valid: {mesh.size}, {2 * mesh.size}, ...")


def constrain_batch(batch, mesh: Mesh | None):
    """Inside a jitted step: the batch's rows [N, ...] split over every device (None: unchanged)."""
    if mesh is None:
        return batch
    return jax.lax.with_sharding_constraint(batch, NamedSharding(mesh, ROWS))


def fsdp_spec(shape: tuple[int, ...], n_fsdp: int) -> PartitionSpec:
    """An array's placement over the `fsdp` axis: its largest dimension divisible by `n_fsdp`
    split (the first such when several tie), replicated when none is or `n_fsdp` is 1."""
    dims = [d for d in range(len(shape)) if shape[d] % n_fsdp == 0 and shape[d] >= n_fsdp] if n_fsdp > 1 else []
    if not dims:
        return PartitionSpec()
    best = max(dims, key=lambda d: (shape[d], -d))
    return PartitionSpec(*[FSDP if d == best else None for d in range(len(shape))])


def param_shardings(mesh: Mesh, tree):
    """A NamedSharding per array leaf of `tree` (parameters or optimizer state; `fsdp_spec` of its
    shape, so an Adam moment is placed as its parameter)."""
    return jax.tree.map(lambda x: NamedSharding(mesh, fsdp_spec(tuple(x.shape), mesh.shape[FSDP])), tree)


def put_params(mesh: Mesh, tree):
    """`tree`'s leaves placed by `param_shardings` (replicated on a mesh whose fsdp axis is 1)."""
    if mesh.shape[FSDP] == 1:
        return put_replicated(mesh, tree)
    return jax.tree.map(lambda x, s: jax.device_put(np.asarray(x) if jax.process_count() > 1 else x, s),
                        tree, param_shardings(mesh, tree))


def constrain_params(tree, mesh: Mesh | None):
    """Inside a jitted step: parameters / optimizer state kept where `param_shardings` puts them
    (unchanged without a mesh or with fsdp 1)."""
    if mesh is None or mesh.shape[FSDP] == 1:
        return tree
    return jax.lax.with_sharding_constraint(tree, param_shardings(mesh, tree))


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
