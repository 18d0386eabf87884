"""LoRA on the ARVLAT policy: targets, merge/unmerge against float64 NumPy, dropout semantics,
training LoRA only, and spectrally projected updates staying in the action subspace."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import lora, optim, policy
from envs.errors import ArvlaError

# smaller than ARVLATConfig.tiny() so the grad functions compile quickly on a shared CPU
CFG = dataclasses.replace(
    policy.ARVLATConfig.tiny(), image_size=16, conv_channels=(8,), vision_dim=16, lang_dim=16,
    proprio_hidden=16, d_model=32, n_heads=2, n_frames=2,
)
LCFG = lora.LoRAConfig.tiny()
B = 4
HORIZON = 4
_apply = jax.jit(policy.apply, static_argnames="cfg")


def _batch(seed=0):
    k_img, k_prop, k_lang, k_act = jax.random.split(jax.random.key(seed), 4)
    s = CFG.image_size
    images = jax.random.randint(k_img, (B, CFG.n_frames, CFG.n_cameras, s, s, 3), 0, 256).astype(jnp.uint8)
    proprio = jax.random.normal(k_prop, (B, CFG.n_frames, CFG.proprio_dim))
    lang = jax.random.normal(k_lang, (B, CFG.lang_dim))
    actions = jax.random.uniform(k_act, (B, policy.ACTION_DIM), minval=-0.5, maxval=0.5)
    return images, proprio, lang, actions


@pytest.fixture(scope="module")
def params():
    return jax.jit(policy.init, static_argnums=1)(jax.random.key(0), CFG)


@pytest.fixture(scope="module")
def batch():
    return _batch()


def _loss(p, images, proprio, lang, actions):
    return policy.loss_fn(p, CFG, images, proprio, lang, actions)


@functools.lru_cache(maxsize=None)
def _grad_fn(lora_cfg):
    return jax.jit(jax.grad(lora.make_lora_loss(_loss, lora_cfg), has_aux=True))


def _randomize_b(lora_params, seed=1):
    keys = jax.random.split(jax.random.key(seed), len(lora_params))
    return {
        name: {"A": f["A"], "B": 0.3 * jax.random.normal(k, f["B"].shape)}
        for k, (name, f) in zip(keys, lora_params.items())
    }


def _orthonormal(rng, n, k):
    q, _ = np.linalg.qr(rng.standard_normal((n, k)))
    return q


# ---------------------------------------------------------------------------------------------
# structure


def test_targets_shapes_and_identity_at_init(params, batch):
    expected = {
        f"encoder.layers.{i}.{name}.w"
        for i in range(CFG.n_layers)
        for name in ("attn.query", "attn.value", "ff.layers.0", "ff.layers.1")
    }
    lp = lora.lora_init(jax.random.key(1), params, LCFG)
    assert set(lp) == expected
    d, ff = CFG.d_model, CFG.ff_mult * CFG.d_model
    assert lp["encoder.layers.0.attn.query.w"]["A"].shape == (4, d)
    assert lp["encoder.layers.0.ff.layers.0.w"]["B"].shape == (ff, 4)
    assert lp["encoder.layers.1.ff.layers.1.w"]["A"].shape == (4, ff)
    assert all(float(jnp.abs(f["B"]).max()) == 0.0 and float(jnp.std(f["A"])) > 0.01 for f in lp.values())
    merged = lora.apply_lora(params, lp, LCFG)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(merged), jax.tree.leaves(params)))
    images, proprio, lang, _ = batch
    np.testing.assert_array_equal(
        np.asarray(_apply(merged, CFG, images, proprio, lang)),
        np.asarray(_apply(params, CFG, images, proprio, lang)),
    )
    # paper defaults: rank 32, alpha 64, dropout 0.1; the 7-wide action head is clamped to rank 7
    paper = lora.LoRAConfig(action_head=True)
    assert (paper.rank, paper.alpha, paper.dropout, paper.scale) == (32, 64.0, 0.1, 2.0)
    lp_paper = lora.lora_init(jax.random.key(1), params, paper)
    assert lp_paper[lora.ACTION_HEAD]["A"].shape == (7, d) and lp_paper[lora.ACTION_HEAD]["B"].shape == (7, 7)
    assert lp_paper["encoder.layers.0.attn.value.w"]["A"].shape == (32, d)
    head_only = lora.lora_init(jax.random.key(1), params, lora.LoRAConfig(targets=(), action_head=True))
    assert list(head_only) == [lora.ACTION_HEAD]


def test_bad_targets_and_entries_raise(params):
    with pytest.raises(ArvlaError, match="matches no weight matrix; matrices: .*encoder.layers.0.attn.key.w"):
        lora.lora_init(jax.random.key(0), params, lora.LoRAConfig(targets=(r"decoder\..*",)))
    with pytest.raises(ArvlaError, match="adapt it once"):
        lora.lora_init(jax.random.key(0), params, lora.LoRAConfig(targets=(r"head_pos\.w",), action_head=True))
    lp = lora.lora_init(jax.random.key(0), params, LCFG)
    with pytest.raises(ArvlaError, match="names no weight"):
        lora.merge(params, {"encoder.layers.9.attn.query.w": lp["encoder.layers.0.attn.query.w"]}, LCFG)
    bad = {"encoder.layers.0.attn.query.w": {"A": jnp.zeros((4, 5)), "B": jnp.zeros((32, 4))}}
    with pytest.raises(ArvlaError, match=r"A must be \[r, 32\]"):
        lora.merge(params, bad, LCFG)


# ---------------------------------------------------------------------------------------------
# merge / unmerge / dropout


def test_merge_matches_numpy_and_unmerge_round_trips(params):
    cfg = dataclasses.replace(LCFG, action_head=True)
    lp = _randomize_b(lora.lora_init(jax.random.key(2), params, cfg))
    merged = lora.merge(params, lp, cfg)
    for name, f in lp.items():
        delta = cfg.scale * (np.asarray(f["B"], np.float64) @ np.asarray(f["A"], np.float64)).T  # [in, out]
        members = name.split("+")
        w0 = np.concatenate([np.asarray(lora._get(params, m.split(".")), np.float64) for m in members], axis=1)
        w1 = np.concatenate([np.asarray(lora._get(merged, m.split(".")), np.float64) for m in members], axis=1)
        np.testing.assert_allclose(w1, w0 + delta, rtol=1e-5, atol=1e-6)
    untouched = "encoder.layers.0.attn.key.w".split(".")
    assert np.array_equal(lora._get(merged, untouched), lora._get(params, untouched))
    assert merged["head_pos"]["w"].shape == (CFG.d_model, 3) and merged["head_grip"]["w"].shape == (CFG.d_model, 1)
    restored = lora.unmerge(merged, lp, cfg)
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-6)


def test_dropout_drops_input_features_of_the_branch(params):
    cfg = dataclasses.replace(LCFG, dropout=0.25)
    lp = _randomize_b(lora.lora_init(jax.random.key(3), params, cfg))
    merged = lora.apply_lora(params, lp, cfg, key=jax.random.key(4), train=True)
    dropped = total = 0
    for name, f in lp.items():
        parts = name.split(".")
        delta = np.asarray(lora._get(merged, parts), np.float64) - np.asarray(lora._get(params, parts), np.float64)
        full = cfg.scale / (1 - cfg.dropout) * (np.asarray(f["B"], np.float64) @ np.asarray(f["A"], np.float64)).T
        kept = np.abs(delta).max(axis=1) > 1e-6  # [in]: rows of w are input features
        np.testing.assert_allclose(delta[kept], full[kept], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(delta[~kept], 0.0, atol=1e-6)
        # y = x W0 + s B A dropout(x), one mask per feature shared by every row x
        x = np.random.default_rng(0).standard_normal((3, delta.shape[0]))
        w0 = np.asarray(lora._get(params, parts), np.float64)
        a, b = np.asarray(f["A"], np.float64), np.asarray(f["B"], np.float64)
        branch = cfg.scale * (x * kept / (1 - cfg.dropout)) @ a.T @ b.T
        np.testing.assert_allclose(x @ (w0 + delta), x @ w0 + branch, rtol=1e-4, atol=1e-4)
        dropped += int((~kept).sum())
        total += kept.size
    assert total == 320 and abs(dropped / total - cfg.dropout) < 0.07  # 3 std of a binomial over 320 features
    other = lora.apply_lora(params, lp, cfg, key=jax.random.key(5), train=True)
    ff_out = "encoder.layers.0.ff.layers.1.w".split(".")
    assert not np.array_equal(lora._get(other, ff_out), lora._get(merged, ff_out))
    evaluated = lora.apply_lora(params, lp, cfg, key=jax.random.key(4), train=False)
    np.testing.assert_array_equal(evaluated["head_pos"]["w"], params["head_pos"]["w"])
    same = lora.merge(params, lp, cfg)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(evaluated), jax.tree.leaves(same)))
    with pytest.raises(ArvlaError, match="needs a PRNG key"):
        lora.apply_lora(params, lp, cfg, train=True)


# ---------------------------------------------------------------------------------------------
# training LoRA only


def test_only_lora_is_differentiated_and_trained(params, batch):
    lp = lora.lora_init(jax.random.key(6), params, LCFG)
    lora_loss = lora.make_lora_loss(_loss, LCFG)
    grad_fn = jax.grad(lora_loss, has_aux=True)
    grads, metrics = _grad_fn(LCFG)(lp, params, *batch, lora_key=jax.random.key(7))
    assert jax.tree.structure(grads) == jax.tree.structure(lp)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))
    assert float(jnp.abs(grads["encoder.layers.0.attn.query.w"]["B"]).max()) > 0.0  # B gets a gradient at B = 0
    # the frozen weights' backward pass is not even built: the vision convs appear only forward
    n_convs = CFG.n_cameras * len(CFG.conv_channels)
    forward = str(jax.make_jaxpr(lora_loss)(lp, params, *batch)).count("conv_general_dilated")
    backward = str(jax.make_jaxpr(grad_fn)(lp, params, *batch)).count("conv_general_dilated")
    full = str(jax.make_jaxpr(jax.grad(_loss, has_aux=True))(params, *batch)).count("conv_general_dilated")
    assert forward == backward == n_convs < full
    frozen_grads = jax.jit(jax.grad(lambda p: lora_loss(lp, p, *batch)[0]))(params)
    assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(frozen_grads))
    # an adamw step over the LoRA tree leaves the policy params untouched
    frozen_before = [np.array(leaf) for leaf in jax.tree.leaves(params)]
    tx = optim.adamw(1e-2)
    state = tx.init(lp)
    update = jax.jit(tx.update)
    losses = []
    for step in range(4):
        grads, metrics = _grad_fn(LCFG)(lp, params, *batch, lora_key=jax.random.key(10 + step))
        updates, state = update(grads, state, lp)
        lp = optim.apply_updates(lp, updates)
        losses.append(float(metrics["loss"]))
    assert all(np.array_equal(a, b) for a, b in zip(frozen_before, jax.tree.leaves(params)))
    assert losses[-1] < losses[0]
    assert float(jnp.abs(lp["encoder.layers.1.attn.value.w"]["B"]).max()) > 0.0


# ---------------------------------------------------------------------------------------------
# spectral LoRA


def _structured_basis(rng, n_action_dirs=2, n_profiles=3):
    """Trajectory basis [T*7, k] = span{p_j (x) v_l}: every step moves within span(V), V [7, 2]."""
    profiles = _orthonormal(rng, HORIZON, n_profiles)  # [T, 3]
    dirs = _orthonormal(rng, policy.ACTION_DIM, n_action_dirs)  # [7, 2]
    cols = [np.outer(profiles[:, j], dirs[:, l]).reshape(-1) for j in range(n_profiles) for l in range(n_action_dirs)]
    return np.stack(cols, axis=1), dirs  # [T*7, 6] orthonormal, [7, 2]


def test_action_subspace_recovers_the_per_step_directions():
    rng = np.random.default_rng(0)
    basis, dirs = _structured_basis(rng)
    np.testing.assert_allclose(basis.T @ basis, np.eye(basis.shape[1]), atol=1e-12)
    u = lora.action_subspace(basis, HORIZON, policy.ACTION_DIM)
    assert u.shape == (7, 2) and u.dtype == np.float32
    np.testing.assert_allclose(u @ u.T, dirs @ dirs.T, atol=1e-6)
    # a generic basis: energy picks k_d from the spectrum of sum_t Pi_tt; rank overrides
    generic = _orthonormal(rng, HORIZON * 7, 5)
    blocks = generic.reshape(HORIZON, 7, 5)
    sum_diag_blocks = np.einsum("tik,tjk->ij", blocks, blocks)
    eig = np.sort(np.linalg.eigvalsh(sum_diag_blocks))[::-1]
    want = int(np.searchsorted(np.cumsum(eig) / eig.sum(), 0.85) + 1)
    assert lora.action_subspace(generic, HORIZON, 7).shape == (7, want)
    u3 = lora.action_subspace(generic, HORIZON, 7, rank=3)
    np.testing.assert_allclose(u3.T @ u3, np.eye(3), atol=1e-6)
    top3 = np.linalg.eigh(sum_diag_blocks)[1][:, ::-1][:, :3]
    np.testing.assert_allclose(u3 @ u3.T, top3 @ top3.T, atol=1e-5)
    with pytest.raises(ArvlaError, match=r"basis must be \[T\*d=28, k\]"):
        lora.action_subspace(generic[:-1], HORIZON, 7)


def test_chunk_action_basis_projects_every_step_of_a_chunk_alone():
    rng = np.random.default_rng(4)
    u = _orthonormal(rng, 7, 2).astype(np.float32)
    H = 3
    c = lora.chunk_action_basis(u, H)
    assert c.shape == (7 * H, 2 * H)
    np.testing.assert_allclose(c.T @ c, np.eye(2 * H), atol=1e-6)
    np.testing.assert_array_equal(lora.chunk_action_basis(u, 1), u)

    def joint_head(chunk):  # [H, 7] -> the joint head's rows: pos, rot, grip, each step-major
        return np.concatenate([chunk[:, :3].reshape(-1), chunk[:, 3:6].reshape(-1), chunk[:, 6]])

    chunk = rng.standard_normal((H, 7))
    want = joint_head(chunk @ (u @ u.T).astype(np.float64))  # U U^T on each step's action
    np.testing.assert_allclose((c @ c.T) @ joint_head(chunk), want, atol=1e-6)
    with pytest.raises(ArvlaError, match=r"action_basis must be \[d=7, k_d\]"):
        lora.chunk_action_basis(u[:6], H)
    with pytest.raises(ArvlaError, match="horizon must be an int >= 1, got 0"):
        lora.chunk_action_basis(u, 0)


def _train(lora_cfg, params, batch, tx, steps=12):
    lp = lora.lora_init(jax.random.key(8), params, lora_cfg)
    state = tx.init(lp)
    update = jax.jit(tx.update)
    for _ in range(steps):
        grads, _ = _grad_fn(lora_cfg)(lp, params, *batch)
        updates, state = update(grads, state, lp)
        lp = optim.apply_updates(lp, updates)
    return lp


def _outside_fraction(change, u):
    """||(I - U U^T) change|| / ||change|| over rows of `change [n, 7]`."""
    change = np.asarray(change, np.float64)
    outside = change - change @ u @ u.T
    return np.linalg.norm(outside) / np.linalg.norm(change)


def test_spectral_lora_keeps_the_head_change_in_the_action_subspace(params, batch):
    basis, _ = _structured_basis(np.random.default_rng(1))
    u = lora.action_subspace(basis, HORIZON, policy.ACTION_DIM).astype(np.float64)
    project = lora.spectral_projector(u)
    cfg = dataclasses.replace(LCFG, action_head=True)
    features = np.random.default_rng(2).standard_normal((16, CFG.d_model))  # any final-step features h

    def head_change(lp):  # the adapter's change of the pre-tanh action, h [n, d] -> [n, 7]
        merged = lora.merge(params, lp, cfg)
        heads = ("head_pos", "head_rot", "head_grip")
        w0 = np.concatenate([np.asarray(params[h]["w"], np.float64) for h in heads], axis=1)
        w1 = np.concatenate([np.asarray(merged[h]["w"], np.float64) for h in heads], axis=1)
        return features @ (w1 - w0)

    after = _train(cfg, params, batch, optim.chain(optim.adamw(1e-2), lora.spectral_projection(project)))
    both = _train(
        cfg, params, batch,
        optim.chain(lora.spectral_projection(project), optim.adamw(1e-2), lora.spectral_projection(project)),
    )
    plain = _train(cfg, params, batch, optim.adamw(1e-2))
    before_only = _train(cfg, params, batch, optim.chain(lora.spectral_projection(project), optim.adamw(1e-2)))
    for lp in (after, both):
        change = head_change(lp)
        assert np.linalg.norm(change) > 1e-2  # the head did adapt
        assert _outside_fraction(change, u) < 1e-5
        # hidden adapters are not projected: they still train
        assert float(jnp.abs(lp["encoder.layers.0.attn.query.w"]["B"]).max()) > 0.0
    assert _outside_fraction(head_change(plain), u) > 0.3  # 5 of 7 directions are outside
    # projecting only before Adam is not enough: its per-coordinate scaling leaves the subspace
    assert _outside_fraction(head_change(before_only), u) > 1e-2


def test_head_only_spectral_lora_confines_the_policys_action_change(params, batch):
    basis, _ = _structured_basis(np.random.default_rng(3))
    u = lora.action_subspace(basis, HORIZON, policy.ACTION_DIM).astype(np.float64)
    cfg = lora.LoRAConfig(rank=4, alpha=8.0, targets=(), action_head=True)
    tx = optim.chain(optim.adamw(1e-2), lora.spectral_projection(lora.spectral_projector(u)))
    lp = _train(cfg, params, batch, tx, steps=10)
    images, proprio, lang, _ = batch
    before = np.arctanh(np.asarray(_apply(params, CFG, images, proprio, lang), np.float64))
    after = np.arctanh(np.asarray(_apply(lora.merge(params, lp, cfg), CFG, images, proprio, lang), np.float64))
    assert np.linalg.norm(after - before) > 1e-2
    assert _outside_fraction(after - before, u) < 1e-4  # pre-tanh actions move only within span(U)
    with pytest.raises(ArvlaError, match="action_head=True"):
        lora.spectral_projector(u)(lora.lora_init(jax.random.key(0), params, LCFG))
