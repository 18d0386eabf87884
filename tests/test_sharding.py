"""Scale-out on 4 forced host CPU devices (tests/conftest.py): worlds and batches sharded over a
`data` mesh give what one device gives, a checkpoint moves between mesh shapes, and two
`jax.distributed` processes on localhost agree with one process."""

import json
import os
import socket
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import NamedSharding, PartitionSpec

import sharding_cases as cases
from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import sharding
from arvla_jax.cli import build_parser
from envs.errors import ArvlaError

HERE = os.path.dirname(os.path.abspath(__file__))
# AdamW moves a parameter whose gradient is ~0 by lr times the sign of float noise: parameters
# agree to well under the learning rate (3e-4), not to the bit
ATOL = 1e-5


@pytest.fixture(scope="module")
def mesh():
    assert len(jax.devices()) == 4
    return sharding.make_mesh(4)


@pytest.fixture(scope="module")
def env():
    return cases.eval_env()


@pytest.fixture(scope="module")
def one_device_eval(env):
    return cases.run_eval(env, None)


@pytest.fixture(scope="module")
def one_device_params():
    return cases.run_train(None).params


def test_mesh_flag_parsing_and_refusals():
    assert sharding.parse_mesh("data=2") == {"data": 2}
    assert sharding.parse_mesh("data") == {"data": None}
    assert sharding.make_mesh().size == 4 and sharding.mesh_from_flag("data=2").size == 2
    for bad, word in (("model=2", "valid axes: data"), ("data=0", ">= 1"), ("data=x", "'x'"), ("data=8", "1..4")):
        with pytest.raises(ArvlaError, match=word):
            sharding.mesh_from_flag(bad)
    with pytest.raises(ArvlaError, match="multiple of the mesh's 4 devices"):
        sharding.check_batch(6, sharding.make_mesh(4))
    assert sharding.padded_size(3, sharding.make_mesh(4)) == 4 and sharding.padded_size(8, sharding.make_mesh(4)) == 8


def test_distributed_settings_from_the_environment():
    assert sharding.distributed_settings({}) is None
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    assert sharding.distributed_settings(env) == {"coordinator_address": "10.0.0.1:1234", "num_processes": 2,
                                                  "process_id": 1}
    assert sharding.distributed_settings({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "4"}) == {}  # JAX detects SLURM
    assert sharding.distributed_settings({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "1"}) is None
    with pytest.raises(ArvlaError, match="JAX_PROCESS_ID"):
        sharding.distributed_settings({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2"})


def test_sharded_eval_gives_the_one_device_episodes(env, mesh, one_device_eval):
    # 3 worlds over 4 devices (one padding world, never returned), the C backend's callback per shard
    sharded = cases.run_eval(env, mesh)
    assert len(sharded["success"]) == cases.EVAL_WORLDS
    assert sharded == one_device_eval  # bit for bit, final joint states included
    assert all(one_device_eval["healthy"])
    finals = np.asarray(one_device_eval["qpos"])  # arm and objects
    assert len({tuple(row) for row in finals.round(4)}) == cases.EVAL_WORLDS  # the worlds did differ


def test_sharded_training_gives_the_one_device_parameters(mesh, one_device_params):
    state = cases.run_train(mesh)
    leaves = jax.tree.leaves(state.params)
    assert all(x.sharding.is_fully_replicated and len(x.sharding.device_set) == 4 for x in leaves)
    moved = [not np.allclose(a, b) for a, b in zip(leaves, jax.tree.leaves(cases.policy_lib.init(
        jax.random.PRNGKey(0), cases.CFG)))]
    assert sum(moved) > len(leaves) // 2  # the steps did change the parameters
    for a, b in zip(leaves, jax.tree.leaves(one_device_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=ATOL)


def test_checkpoint_moves_between_mesh_shapes(tmp_path, mesh):
    rows = jnp.arange(32, dtype=jnp.float32).reshape(8, 4)
    split = NamedSharding(mesh, PartitionSpec(sharding.DATA))
    params = {"w": jax.device_put(rows, split), "b": jax.device_put(jnp.ones(3), sharding.replicated(mesh))}
    ckpt_lib.save_checkpoint(tmp_path / "four", 1, params=params, opt_state=(), config={})
    one = jax.sharding.SingleDeviceSharding(jax.devices()[1])
    template = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=one), params)
    _, back, *_ = ckpt_lib.load_checkpoint(tmp_path / "four", params_template=template, with_opt_state=False)
    assert back["w"].sharding == one and np.array_equal(back["w"], rows) and np.array_equal(back["b"], np.ones(3))
    # and back: written from one device, restored split over four
    ckpt_lib.save_checkpoint(tmp_path / "one", 1, params=back, opt_state=(), config={})
    template = {"w": jax.ShapeDtypeStruct((8, 4), jnp.float32, sharding=split),
                "b": jax.ShapeDtypeStruct((3,), jnp.float32, sharding=sharding.replicated(mesh))}
    _, again, *_ = ckpt_lib.load_checkpoint(tmp_path / "one", params_template=template, with_opt_state=False)
    assert again["w"].sharding == split and len(again["w"].addressable_shards) == 4
    assert [s.data.shape for s in again["w"].addressable_shards] == [(2, 4)] * 4
    assert np.array_equal(again["w"], rows)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_agree_with_one(tmp_path, one_device_eval):
    port = _free_port()
    base = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
            "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}", "JAX_NUM_PROCESSES": "2",
            "ARVLA_JAX_CACHE": jax.config.jax_compilation_cache_dir or "",
            "PYTHONPATH": os.pathsep.join([HERE, os.path.dirname(HERE), os.environ.get("PYTHONPATH", "")])}
    out, ckpt = str(tmp_path / "out.json"), str(tmp_path / "ckpt")
    procs = [subprocess.Popen([sys.executable, os.path.join(HERE, "sharding_cases.py"), out, ckpt],
                              env={**base, "JAX_PROCESS_ID": str(i)}, stdout=subprocess.PIPE,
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
    assert (got["joined"], got["processes"], got["devices"]) == (True, 2, 4)
    assert got["eval"] == one_device_eval
    assert np.abs(got["params"]).max() > 0.1  # the steps moved the weights
    np.testing.assert_allclose(got["params"], np.asarray(cases.run_toy_train(None).params), rtol=1e-6, atol=1e-6)
    # the checkpoint both processes wrote reads back on one device of this process
    _, params, *_ = ckpt_lib.load_checkpoint(ckpt, with_opt_state=False)
    np.testing.assert_array_equal(np.asarray(params["w"]), np.asarray(got["params"], np.float32))


def test_mesh_flag_on_eval_and_train():
    parser = build_parser()
    assert parser.parse_args(["eval", "--mesh", "data=2"]).mesh == "data=2"
    assert parser.parse_args(["eval", "--suite", "libero_spatial"]).mesh is None
    assert parser.parse_args(["train", "--mesh", "data"]).mesh == "data"
    with pytest.raises(SystemExit):
        parser.parse_args(["eval", "--mesh", "model=2"])
    assert sharding.mesh_from_flag(None) is None  # host CPU devices: one device unless asked
    assert sharding.mesh_from_flag("data").size == 4
