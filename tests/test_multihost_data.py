"""Demonstrations in a multi-process run (`arvla_jax.multihost_data`): each process holds only its
share (by demo index or by file), the action statistics are the whole set's in every process,
each process's batch rows form one global array, and shares read apart are gathered into the whole
set in every process (what DAgger's replicated buffer loads); two `jax.distributed` processes on
localhost against one process holding everything."""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from arvla_jax import multihost_data
from arvla_jax import normalize as norm_lib
from arvla_jax.demos import Episode, read_demos, write_demos
from envs.errors import ArvlaError

HERE = os.path.dirname(os.path.abspath(__file__))


def _episode(demo_id: int, rng) -> Episode:
    T = 4 + demo_id % 3
    actions = rng.normal(size=(T, 7)).astype(np.float32) * 0.3
    actions[:, 0] = demo_id + 0.25 + 0.5 * rng.random(T)  # integer part: the demo's id
    actions[:, 6] = np.where(rng.random(T) < 0.5, -1.0, 1.0)
    image = rng.integers(0, 255, (T, 8, 8, 3), dtype=np.uint8)
    return Episode(actions=actions, agentview_rgb=image, eye_in_hand_rgb=image[:, ::-1],
                   ee_pos=rng.normal(size=(T, 3)).astype(np.float32),
                   ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
                   gripper_states=np.zeros((T, 2), np.float32), joint_states=np.zeros((T, 7), np.float32),
                   rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=demo_id % 4 != 3,
                   sim_qpos=np.full((T, 3), demo_id, np.float32))


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    """One file of 7 demos (ids 0..6) and three files of 2, 3 and 2 demos (ids 10..16)."""
    root = tmp_path_factory.mktemp("demos")
    rng = np.random.default_rng(0)
    one = root / "all.hdf5"
    write_demos(one, [_episode(i, rng) for i in range(7)], instruction="do it", problem_name="t", env_args={})
    files, first = [], 10
    for k, n in enumerate((2, 3, 2)):
        files.append(root / f"task{k}.hdf5")
        write_demos(files[-1], [_episode(first + i, rng) for i in range(n)], instruction="do it", problem_name="t", env_args={})
        first += n
    return one, files


def _ids(episodes):
    return [int(ep.actions[0, 0]) for ep in episodes]


def test_shares_by_index_and_by_file(demo_files):
    one, files = demo_files
    assert multihost_data.process_share(7, 1, 3).tolist() == [1, 4]
    assert [_ids(multihost_data.local_episodes([one], p, 2)) for p in range(2)] == [[0, 2, 4, 6], [1, 3, 5]]
    assert [_ids(multihost_data.local_episodes(files, p, 2)) for p in range(2)] == [[10, 11, 15, 16], [12, 13, 14]]
    assert _ids(multihost_data.local_episodes(files)) == list(range(10, 17))  # one process: everything
    with pytest.raises(ArvlaError, match="holds no demonstrations"):
        multihost_data.global_action_stats([])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_hold_their_shares_and_agree_on_the_statistics(tmp_path, demo_files):
    one, files = demo_files
    port = _free_port()
    base = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
            "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}", "JAX_NUM_PROCESSES": "2",
            "PYTHONPATH": os.pathsep.join([HERE, os.path.dirname(HERE), os.environ.get("PYTHONPATH", "")])}
    out = str(tmp_path / "out.json")
    cmd = [sys.executable, os.path.join(HERE, "multihost_data_case.py"), out, str(one), ",".join(map(str, files))]
    procs = [subprocess.Popen(cmd, env={**base, "JAX_PROCESS_ID": str(i)}, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for i in range(2)]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=120)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert all(p.returncode == 0 for p in procs), "\n".join(log[-3000:] for log in logs)
    with open(out) as f:
        got = json.load(f)
    assert (got["joined"], got["processes"]) == (True, 2)
    for name, paths, ids in (("by_index", [one], [[0, 2, 4, 6], [1, 3, 5]]),
                             ("by_file", files, [[10, 11, 15, 16], [12, 13, 14]])):
        case = got[name]
        assert case["ids"] == ids[0] + ids[1] and case["counts"] == [len(ids[0]), len(ids[1])]
        every = [ep for p in paths for ep in read_demos(p).episodes]
        want = norm_lib.fit_action_stats(np.concatenate([ep.actions for ep in every]))  # one process, all demos
        np.testing.assert_array_equal(np.asarray(case["p01"], np.float32), np.asarray(want.p01))
        np.testing.assert_array_equal(np.asarray(case["p99"], np.float32), np.asarray(want.p99))
        by_id = {_ids([ep])[0]: ep for ep in every}
        rows = np.stack([by_id[i].actions[0] for i in ids[0][:2] + ids[1][:2]]).astype(np.float64)
        assert case["batch_shape"] == [4, 7]
        np.testing.assert_allclose(case["batch_sum"], rows.sum(0), rtol=1e-6, atol=1e-6)
    # load_demos(gather=True): every process holds the whole set, in process order, every field intact
    from arvla_jax.data import demo_set_digest
    from arvla_jax.runs import load_demos
    for name, spec, ids, tasks in (("gathered_one", str(one), [0, 2, 4, 6, 1, 3, 5], [0] * 7),
                                   ("gathered_files", ",".join(map(str, files)), [10, 11, 15, 16, 12, 13, 14],
                                    [0, 0, 2, 2, 1, 1, 1])):
        case = got[name]
        assert case["ids"] == ids and case["task_ids"] == tasks
        alone = load_demos(spec, "t")  # one process: every demo, file order
        by_id = {_ids([ep])[0]: ep for ep in alone.episodes}
        want = demo_set_digest([by_id[i] for i in ids], tasks)["blake2b"]
        assert case["digests"] == [want, want]
        assert case["qpos_sums"] == [float(by_id[i].sim_qpos.sum()) for i in ids]
        assert case["success"] == [i % 4 != 3 for i in ids]
    # a process's share alone would give other statistics: the gathering matters
    alone = norm_lib.fit_action_stats(np.concatenate([ep.actions for ep in multihost_data.local_episodes([one], 0, 2)]))
    assert not np.allclose(np.asarray(alone.p99), np.asarray(got["by_index"]["p99"], np.float32))
