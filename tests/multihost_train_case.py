"""One process of tests/test_multihost_train.py's two-process run (JAX_COORDINATOR_ADDRESS,
JAX_NUM_PROCESSES, JAX_PROCESS_ID set by the test):

    python tests/multihost_train_case.py OUT_DIR DEMO_FILE

Loads this process's share of DEMO_FILE as `arvla train` does (`runs.load_demos(local=True)`),
trains the tiny BC policy of tests/sharding_cases.py for TRAIN.steps steps with `train.train` on
a mesh over every process's devices (checkpoint in OUT_DIR/run), and writes OUT_DIR/p<index>.json:
the demo ids it holds (each demo's first action's integer part), the final loss, the digest of
the parameters as this process holds them (`train.params_digest`), and the demo ids of the rows
it contributes to a global batch of `multihost_data.share_batches` over its unnormalised share."""

import json
import os
import sys

if __name__ == "__main__":  # before jax starts
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from arvla_jax import multihost_data, sharding  # noqa: E402
from arvla_jax.data import make_windowed_dataset  # noqa: E402
from arvla_jax.language import get_encoder  # noqa: E402
from arvla_jax.runs import load_demos  # noqa: E402
from arvla_jax.train import train  # noqa: E402
from sharding_cases import CFG, TRAIN  # noqa: E402


def demo_ids(episodes) -> list[int]:
    return [int(ep.actions[0, 0]) for ep in episodes]


def main(out_dir: str, demo_file: str) -> None:
    joined = sharding.init_distributed()
    mesh = sharding.make_mesh()
    demo_set = load_demos(demo_file, "t", action_dim=7, local=True)
    summary = train(os.path.join(out_dir, "run"), demo_set.episodes, policy_cfg=CFG, train_cfg=TRAIN,
                    instructions=demo_set.instructions, task_ids=demo_set.task_ids, task_names=demo_set.task_names,
                    encoder=get_encoder("hash", dim=CFG.lang_dim), progress=False, mesh=mesh)
    raw = jax.device_put(make_windowed_dataset(demo_set.episodes, n_frames=CFG.n_frames))
    batch_for = multihost_data.share_batches(mesh, raw, TRAIN.batch_size, 1, lambda s: jax.random.PRNGKey(s))
    batch = batch_for(0)
    mine = sorted({int(np.floor(a)) for shard in batch["actions"].addressable_shards
                   for a in np.asarray(shard.data)[:, 0]})
    result = {"joined": joined, "processes": jax.process_count(), "ids": demo_ids(demo_set.episodes),
              "loss": summary["final"]["loss"], "params_digest": summary["params_digest"],
              "batch_shape": list(batch["actions"].shape), "batch_ids": mine,
              "n_local_rows": int(sum(s.data.shape[0] for s in batch["actions"].addressable_shards))}
    with open(os.path.join(out_dir, f"p{jax.process_index()}.json"), "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    cache = os.environ.get("ARVLA_JAX_CACHE")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    main(sys.argv[1], sys.argv[2])
