"""`arvla ablation` / `arvla pretrain-scale` over a `data` mesh of 4 forced host CPU devices: the
batch constraint the SpinVLA step applies keeps a float64 gradient under the ablation's vmap over
runs; a batch the mesh cannot split is refused; the commands take `--mesh`. (The stacked SpinVLA
step itself, compiled for one device and for the mesh, took 7.6 min on the 2-core CPU under load:
no test.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import optim, sharding, spin_train
from arvla_jax.cli import build_parser
from test_spin_train import CFG, SPIN

def test_batch_constraint_under_the_runs_vmap_keeps_the_gradients():
    # the ablation vmaps its step over runs; the constraint splits each run's rows, the runs stay whole
    mesh = sharding.make_mesh(4)

    def grad(w, x, m):
        rows = sharding.constrain_batch({"x": x[:8]}, m)["x"]  # [8, 3] of each run
        return jax.grad(lambda w: jnp.sum(jnp.tanh(rows @ w) ** 2))(w)

    w = jax.random.normal(jax.random.PRNGKey(0), (2, 3, 2))  # [R, 3, 2]
    x = jax.random.normal(jax.random.PRNGKey(1), (2, 16, 3))  # [R, N, 3]
    sharded = jax.jit(jax.vmap(lambda w, x: grad(w, x, mesh)))
    text = sharded.lower(*sharding.put_replicated(mesh, (w, x))).as_text()
    assert "sharding" in text
    got = np.asarray(sharded(*sharding.put_replicated(mesh, (w, x))), np.float64)
    want = np.einsum("rnk,rnj->rkj", np.asarray(x[:, :8], np.float64),
                     2 * np.tanh(np.einsum("rnk,rkj->rnj", np.asarray(x[:, :8], np.float64), np.asarray(w, np.float64)))
                     * (1 - np.tanh(np.einsum("rnk,rkj->rnj", np.asarray(x[:, :8], np.float64),
                                              np.asarray(w, np.float64))) ** 2))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_spin_step_refuses_a_batch_the_mesh_cannot_split():
    with pytest.raises(Exception, match="multiple of the mesh's 4 devices"):
        spin_train.make_spin_train_step(CFG, SPIN, optim.adamw(1e-3), 6, sharding.make_mesh(4))


def test_mesh_flag_on_ablation_and_pretrain_scale():
    parser = build_parser()
    assert parser.parse_args(["ablation", "--mesh", "data=2"]).mesh == "data=2"
    assert parser.parse_args(["pretrain-scale", "--demos", "d", "--mesh", "data"]).mesh == "data"
    assert parser.parse_args(["ablation"]).mesh is None
