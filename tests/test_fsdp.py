"""FSDP-style parameter sharding (`--mesh data=N,fsdp=M`, `arvla_jax.sharding.param_shardings`) on
4 forced host CPU devices: BC's training step with the parameters and AdamW state split over the
fsdp axis gives the one-device parameters to float tolerance, the split is real, and its orbax
checkpoint restores onto one device and onto another mesh shape."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec

import sharding_cases as cases
from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import sharding
from arvla_jax.cli import build_parser
from envs.errors import ArvlaError

ATOL = 1e-5  # as tests/test_sharding.py: AdamW's sign of float noise on ~0 gradients, well under lr


@pytest.fixture(scope="module")
def one_device_params():
    return cases.run_train(None).params


def test_fsdp_spec_splits_the_largest_divisible_dimension():
    assert sharding.fsdp_spec((32, 64), 4) == PartitionSpec(None, sharding.FSDP)
    assert sharding.fsdp_spec((8, 6), 4) == PartitionSpec(sharding.FSDP, None)
    assert sharding.fsdp_spec((3, 5), 4) == PartitionSpec()  # nothing divisible: replicated
    assert sharding.fsdp_spec((), 4) == PartitionSpec()  # AdamW's step count
    assert sharding.fsdp_spec((32, 64), 1) == PartitionSpec()
    mesh = sharding.mesh_from_flag("data=2,fsdp=2")
    assert dict(mesh.shape) == {"data": 2, "fsdp": 2}
    assert dict(sharding.mesh_from_flag("fsdp=4").shape) == {"data": 1, "fsdp": 4}
    with pytest.raises(ArvlaError, match="needs 8 devices"):
        sharding.mesh_from_flag("data=4,fsdp=2")
    assert build_parser().parse_args(["train", "--mesh", "data=2,fsdp=2"]).mesh == "data=2,fsdp=2"


def test_fsdp_training_gives_the_one_device_parameters_and_restores_elsewhere(tmp_path, one_device_params):
    mesh = sharding.make_mesh(2, 2)
    state = cases.run_train(mesh, ckpt_dir=tmp_path / "fsdp")
    leaves = jax.tree.leaves(state.params)
    split = [x for x in leaves if not x.sharding.is_fully_replicated]
    assert len(split) > len(leaves) // 2  # most weights are split over fsdp
    for x in split:
        assert x.sharding.is_equivalent_to(jax.sharding.NamedSharding(mesh, sharding.fsdp_spec(x.shape, 2)), x.ndim)
        assert x.addressable_shards[0].data.size * 2 == x.size  # each device holds half
    moments = [x for x in jax.tree.leaves(state.opt_state) if x.ndim and not x.sharding.is_fully_replicated]
    assert len(moments) >= 2 * len(split)  # AdamW's mu and nu split as their parameters
    for a, b in zip(leaves, jax.tree.leaves(one_device_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=ATOL)
    # the checkpoint written from the (2, 2) mesh, restored on one device and split over fsdp=4
    one = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    four = sharding.make_mesh(1, 4)
    for target in (lambda x: one, lambda x: sharding.param_shardings(four, x)):
        template = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=target(x)), state.params)
        _, back, *_ = ckpt_lib.load_checkpoint(tmp_path / "fsdp", params_template=template, with_opt_state=False)
        for a, b in zip(jax.tree.leaves(back), leaves):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert all(a.sharding.is_equivalent_to(t.sharding, a.ndim)
                   for a, t in zip(jax.tree.leaves(back), jax.tree.leaves(template)))
