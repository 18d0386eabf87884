"""`arvla train` under jax.distributed (`runs.load_demos(local=True)`, `train.train`,
`multihost_data.share_batches`): two localhost processes, each holding half of one demo file,
train the tiny BC policy on a mesh over both; the processes end with the same loss and
parameters, each contributes its batch rows from its own share, and the checkpoint holds the
whole set's action statistics (those of one process holding every demo)."""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np

from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import normalize as norm_lib
from arvla_jax.demos import Episode, write_demos
from arvla_jax.train import params_digest

HERE = os.path.dirname(os.path.abspath(__file__))
N_DEMOS = 6


def _episode(demo_id: int, rng) -> Episode:
    T = 5 + demo_id % 2
    actions = rng.uniform(-0.9, 0.9, (T, 7)).astype(np.float32)
    actions[:, 0] = demo_id + 0.1 + 0.8 * rng.random(T)  # integer part: the demo's id
    actions[:, 6] = np.where(rng.random(T) < 0.5, -1.0, 1.0)
    return Episode(actions=actions, agentview_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
                   eye_in_hand_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
                   ee_pos=rng.normal(size=(T, 3)).astype(np.float32),
                   ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
                   gripper_states=np.full((T, 2), 0.02, np.float32), joint_states=np.zeros((T, 7), np.float32),
                   rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_train_on_their_own_shares(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [_episode(i, rng) for i in range(N_DEMOS)]
    demo_file = tmp_path / "demos.hdf5"
    write_demos(demo_file, episodes, instruction="push the block", problem_name="t", env_args={})
    base = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
            "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{_free_port()}", "JAX_NUM_PROCESSES": "2",
            "ARVLA_JAX_CACHE": jax.config.jax_compilation_cache_dir or "",
            "PYTHONPATH": os.pathsep.join([HERE, os.path.dirname(HERE), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, os.path.join(HERE, "multihost_train_case.py"), str(tmp_path), str(demo_file)]
    procs = [subprocess.Popen(cmd, env={**base, "JAX_PROCESS_ID": str(i)}, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for i in range(2)]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=240)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert all(p.returncode == 0 for p in procs), "\n".join(log[-3000:] for log in logs)
    got = []
    for i in range(2):
        with open(tmp_path / f"p{i}.json") as f:
            got.append(json.load(f))
    assert [(g["joined"], g["processes"]) for g in got] == [(True, 2)] * 2
    assert [g["ids"] for g in got] == [[0, 2, 4], [1, 3, 5]]  # demo i mod 2 (one file, two processes)
    assert np.isfinite(got[0]["loss"]) and got[0]["loss"] == got[1]["loss"]
    assert got[0]["params_digest"] == got[1]["params_digest"]
    for g in got:  # 4 of the 8 rows of the global batch, every one from this process's own demos
        assert g["batch_shape"] == [8, 7] and g["n_local_rows"] == 4
        assert g["batch_ids"] and set(g["batch_ids"]) <= set(g["ids"])
    # the checkpoint: the parameters both processes hold, the statistics and digest of all 6 demos
    _, params, _, _, extras = ckpt_lib.load_checkpoint(tmp_path / "run" / "checkpoints", with_opt_state=False)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params))
    assert params_digest(params) == got[0]["params_digest"]
    want = norm_lib.fit_action_stats(np.concatenate([ep.actions for ep in episodes]))
    stats = norm_lib.from_dict(extras["action_stats"])
    np.testing.assert_allclose(np.asarray(stats.p01), np.asarray(want.p01), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(stats.p99), np.asarray(want.p99), rtol=1e-6, atol=1e-7)
    assert (extras["demo_set"]["n_episodes"], extras["demo_set"]["processes"]) == (N_DEMOS, 2)
