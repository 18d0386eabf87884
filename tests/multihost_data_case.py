"""One process of tests/test_multihost_data.py's two-process run (JAX_COORDINATOR_ADDRESS,
JAX_NUM_PROCESSES, JAX_PROCESS_ID set by the test):

    python tests/multihost_data_case.py OUT_JSON ONE_FILE FILE_A,FILE_B,FILE_C

For the demos of one file (shared by index) and of three files (shared by file): the demo ids
this process holds (each demo's first action's integer part), the action statistics every
process computes, and the column sums of a global batch made of each process's first two
demos' first actions; and for `runs.load_demos(gather=True)` (each process reads its share, every
process gets the whole set) the demo ids, task ids, success flags and `sim_qpos` sums it gives, with each
process's digest of the whole set. Process 0 writes them as JSON."""

import json
import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from arvla_jax import multihost_data, sharding  # noqa: E402
from arvla_jax.data import demo_set_digest  # noqa: E402
from arvla_jax.runs import load_demos  # noqa: E402


def case(paths, mesh) -> dict:
    episodes = multihost_data.local_episodes(paths)
    stats = multihost_data.global_action_stats(episodes)
    ids = [int(ep.actions[0, 0]) for ep in episodes]
    rows = np.stack([ep.actions[0] for ep in episodes[:2]]).astype(np.float32)  # [2, 7] of this process
    batch = multihost_data.global_batch(mesh, {"actions": rows})
    total = jax.jit(lambda b: b["actions"].sum(0), out_shardings=sharding.replicated(mesh))(batch)
    every_ids = multihost_data.gather_rows(np.asarray(ids, np.int64)).tolist()
    return {"ids": every_ids, "counts": multihost_data.gather_rows(np.asarray([len(ids)])).tolist(),
            "p01": np.asarray(stats.p01).tolist(), "p99": np.asarray(stats.p99).tolist(),
            "batch_shape": list(batch["actions"].shape), "batch_sum": np.asarray(total).tolist()}


def gathered(spec: str) -> dict:
    demos = load_demos(spec, "t", gather=True)
    digest = np.frombuffer(bytes.fromhex(demo_set_digest(demos.episodes, demos.task_ids)["blake2b"]), np.uint8)
    return {"ids": [int(ep.actions[0, 0]) for ep in demos.episodes], "task_ids": demos.task_ids,
            "qpos_sums": [float(ep.sim_qpos.sum()) for ep in demos.episodes],
            "success": [bool(ep.success) for ep in demos.episodes],
            "digests": [bytes(row).hex() for row in multihost_data.gather_rows(digest[None])]}


def main(out_path: str, one_file: str, files: str) -> None:
    joined = sharding.init_distributed()
    mesh = sharding.make_mesh()
    result = {"joined": joined, "processes": jax.process_count(),
              "by_index": case([one_file], mesh), "by_file": case(files.split(","), mesh),
              "gathered_one": gathered(one_file), "gathered_files": gathered(files)}
    if sharding.is_writer():
        with open(out_path, "w") as f:
            json.dump(result, f)


if __name__ == "__main__":
    main(*sys.argv[1:4])
