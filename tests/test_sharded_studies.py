"""`arvla ablation` / `arvla pretrain-scale` over a `data` mesh of 4 forced host CPU devices: the
batch constraint the SpinVLA step applies keeps a float64 gradient under the ablation's vmap over
runs; the ablation's stacked SpinVLA step (two rows vmapped, test_spin_train's small policy) gives
on the mesh what it gives on one device; a batch the mesh cannot split is refused; the commands
take `--mesh`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import augment, optim, sharding, spin_train
from arvla_jax.cli import build_parser
from arvla_jax.data import make_windowed_dataset
from arvla_jax.experiments.ablation import ABLATION_ROWS, row_config
from arvla_jax.language import get_encoder
from test_spin_train import CFG, SPIN, _episodes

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


def _stacked_steps(mesh, n_steps=2):
    """`n_steps` of the ablation's step (`ablation.train_stacked`'s vmap over runs) for the rows
    full and w/o any regularization; SGD, so parameters compare to float tolerance (Adam's step on a
    near-zero gradient is the sign of float noise)."""
    eps = _episodes()
    ds = make_windowed_dataset(eps, n_frames=CFG.n_frames)
    texts, table, counts = augment.paraphrase_table(["do it"], {"do it": ["please do it", "go do it"]})
    text_emb = jnp.asarray(get_encoder("hash").encode(texts), jnp.float32)
    all_on = row_config(SPIN, ())
    reg, _ = spin_train.prepare([e.actions for e in eps], table, counts, all_on)
    rows = [r for r in ABLATION_ROWS if r[0] in ("full", "no_reg")]
    reg = reg._replace(weights=jnp.asarray(np.stack([spin_train.weights_of(row_config(SPIN, z).reg)
                                                     for _, _, z in rows])))
    opt = optim.scale_by_learning_rate(0.05)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(len(rows))])
    params = jax.vmap(lambda k: spin_train.init_params(k, CFG, all_on))(keys)
    opt_state = jax.vmap(opt.init)(params)
    step = spin_train.make_spin_train_step(CFG, all_on, opt, 8, mesh)
    reg_axes = reg._replace(**{f: None for f in reg._fields if f != "weights"}, weights=0)
    vstep = jax.jit(jax.vmap(step, in_axes=(0, 0, None, None, reg_axes, 0)))
    args = (ds, text_emb, reg)
    if mesh is not None:
        params, opt_state = sharding.put_params(mesh, (params, opt_state))
        args = sharding.put_replicated(mesh, args)
    for s in range(n_steps):
        params, opt_state, metrics = vstep(params, opt_state, *args,
                                           jax.vmap(lambda k: jax.random.fold_in(k, s))(keys))
    return jax.tree.map(np.asarray, params), jax.tree.map(np.asarray, metrics)


def test_stacked_ablation_step_on_a_mesh_gives_the_one_device_runs():
    one_params, one_metrics = _stacked_steps(None)
    mesh_params, mesh_metrics = _stacked_steps(sharding.make_mesh(4))
    assert one_metrics["loss"].shape == (2,)
    # the no-regularization row's loss is its BC term; the full row's is not
    assert one_metrics["loss"][1] == pytest.approx(one_metrics["bc_loss"][1], rel=1e-6)
    assert one_metrics["loss"][0] > one_metrics["bc_loss"][0]
    for name, value in one_metrics.items():
        np.testing.assert_allclose(mesh_metrics[name], value, rtol=2e-5, err_msg=name)
    moved = max(float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(one_params),
                                                         jax.tree.leaves(_stacked_init())))
    assert moved > 1e-3  # the steps moved the weights
    for a, b in zip(jax.tree.leaves(one_params), jax.tree.leaves(mesh_params)):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5)


def _stacked_init():
    all_on = row_config(SPIN, ())
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(2)])
    return jax.tree.map(np.asarray, jax.vmap(lambda k: spin_train.init_params(k, CFG, all_on))(keys))


def test_spin_step_refuses_a_batch_the_mesh_cannot_split():
    with pytest.raises(Exception, match="multiple of the mesh's 4 devices"):
        spin_train.make_spin_train_step(CFG, SPIN, optim.adamw(1e-3), 6, sharding.make_mesh(4))


def test_mesh_flag_on_ablation_and_pretrain_scale():
    parser = build_parser()
    assert parser.parse_args(["ablation", "--mesh", "data=2"]).mesh == "data=2"
    assert parser.parse_args(["pretrain-scale", "--demos", "d", "--mesh", "data"]).mesh == "data"
    assert parser.parse_args(["ablation"]).mesh is None
