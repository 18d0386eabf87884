"""SpinVLA regularizers against float64 NumPy re-implementations of eq. 2, 4, 5 and 6."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import regularizers as reg
from envs.errors import ArvlaError

B, T, D_ACT, K = 5, 6, 3, 4
RTOL = 1e-5


def _orthonormal(rng, n, k):
    q, _ = np.linalg.qr(rng.standard_normal((n, k)))
    return q  # [n, k] float64


def _mask(rng):
    mask = np.ones((B, T), bool)
    mask[1, 4:] = False  # padded tail
    mask[3, 3:] = False
    mask[4, :] = False  # an all-padding row: left out of the mean
    return mask


# ---------------------------------------------------------------------------------------------
# eq. 4


def _np_consistency(pred, basis, mask=None):
    vec = pred.reshape(pred.shape[0], -1).astype(np.float64)
    losses = []
    for i in range(vec.shape[0]):
        rows = np.ones(vec.shape[1], bool) if mask is None else np.repeat(mask[i], pred.shape[2])
        if not rows.any():
            continue
        coef, *_ = np.linalg.lstsq(basis[rows], vec[i, rows], rcond=None)
        losses.append(np.sum((vec[i, rows] - basis[rows] @ coef) ** 2))
    return np.mean(losses)


def test_consistency_matches_eq4():
    rng = np.random.default_rng(0)
    pred = rng.standard_normal((B, T, D_ACT))
    basis = _orthonormal(rng, T * D_ACT, K)
    got = reg.consistency_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(basis, jnp.float32))
    # eq. 4 literally: ||v - U U^T v||^2
    vec = pred.reshape(B, -1)
    literal = np.mean(np.sum((vec - vec @ basis @ basis.T) ** 2, axis=1))
    np.testing.assert_allclose(float(got), literal, rtol=RTOL)
    np.testing.assert_allclose(float(got), _np_consistency(pred, basis), rtol=RTOL)


def test_consistency_masked_matches_least_squares_and_ignores_padding():
    rng = np.random.default_rng(1)
    pred = rng.standard_normal((B, T, D_ACT))
    basis = _orthonormal(rng, T * D_ACT, K)
    mask = _mask(rng)
    got = reg.consistency_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(basis, jnp.float32), jnp.asarray(mask))
    np.testing.assert_allclose(float(got), _np_consistency(pred, basis, mask), rtol=RTOL)
    # padded values do not matter
    scrambled = np.where(mask[..., None], pred, 1e3 * rng.standard_normal(pred.shape))
    again = reg.consistency_loss(
        jnp.asarray(scrambled, jnp.float32), jnp.asarray(basis, jnp.float32), jnp.asarray(mask)
    )
    np.testing.assert_allclose(float(again), float(got), rtol=RTOL)
    # an all-True mask is the unmasked loss
    full = reg.consistency_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(basis, jnp.float32), jnp.ones((B, T), bool))
    plain = reg.consistency_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(basis, jnp.float32))
    np.testing.assert_allclose(float(full), float(plain), rtol=RTOL)


def test_consistency_zero_in_subspace_and_gradient_points_out():
    rng = np.random.default_rng(2)
    basis = _orthonormal(rng, T * D_ACT, K)
    inside = (rng.standard_normal((B, K)) @ basis.T).reshape(B, T, D_ACT)
    assert float(reg.consistency_loss(jnp.asarray(inside, jnp.float32), jnp.asarray(basis, jnp.float32))) < 1e-9
    pred = jnp.asarray(rng.standard_normal((B, T, D_ACT)), jnp.float32)
    grad = jax.grad(reg.consistency_loss)(pred, jnp.asarray(basis, jnp.float32))
    vec = np.asarray(pred, np.float64).reshape(B, -1)
    expected = 2.0 / B * (vec - vec @ basis @ basis.T)  # d/dv mean ||(I - P) v||^2
    np.testing.assert_allclose(np.asarray(grad).reshape(B, -1), expected, rtol=1e-4, atol=1e-6)
    masked_grad = jax.grad(reg.consistency_loss)(pred, jnp.asarray(basis, jnp.float32), jnp.asarray(_mask(rng)))
    assert np.all(np.isfinite(np.asarray(masked_grad)))


def test_consistency_rejects_a_wrong_basis():
    with pytest.raises(ArvlaError, match=r"basis must be \[T\*d=18, k\]"):
        reg.consistency_loss(jnp.zeros((B, T, D_ACT)), jnp.zeros((17, K)))


# ---------------------------------------------------------------------------------------------
# eq. 5


def _np_mean_velocity(demos, masks):
    out = np.zeros((demos.shape[1] - 1, demos.shape[2]))
    for t in range(demos.shape[1] - 1):
        rows = [demos[n, t + 1] - demos[n, t] for n in range(demos.shape[0]) if masks[n, t] and masks[n, t + 1]]
        if rows:
            out[t] = np.mean(rows, axis=0)
    return out


def _np_temporal(pred, v_bar, mask):
    losses = []
    for i in range(pred.shape[0]):
        terms = [
            np.sum((pred[i, t + 1] - pred[i, t] - v_bar[t]) ** 2)
            for t in range(pred.shape[1] - 1)
            if mask[i, t] and mask[i, t + 1]
        ]
        if terms:
            losses.append(np.sum(terms))
    return np.mean(losses)


def test_mean_demo_velocity_matches_numpy():
    rng = np.random.default_rng(3)
    demos = rng.standard_normal((B, T, D_ACT))
    masks = _mask(rng)
    masks[:, -1] = False  # last step padded everywhere: v_bar there is 0
    got = reg.mean_demo_velocity(jnp.asarray(demos, jnp.float32), jnp.asarray(masks))
    np.testing.assert_allclose(np.asarray(got), _np_mean_velocity(demos, masks), rtol=RTOL, atol=1e-6)
    assert np.all(np.asarray(got)[-1] == 0.0)
    unmasked = reg.mean_demo_velocity(jnp.asarray(demos, jnp.float32))
    np.testing.assert_allclose(np.asarray(unmasked), np.mean(np.diff(demos, axis=1), axis=0), rtol=RTOL, atol=1e-6)


def test_temporal_matches_eq5():
    rng = np.random.default_rng(4)
    pred = rng.standard_normal((B, T, D_ACT))
    v_bar = rng.standard_normal((T - 1, D_ACT))
    ones = np.ones((B, T), bool)
    got = reg.temporal_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(v_bar, jnp.float32))
    np.testing.assert_allclose(float(got), _np_temporal(pred, v_bar, ones), rtol=RTOL)
    mask = _mask(rng)
    got_masked = reg.temporal_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(v_bar, jnp.float32), jnp.asarray(mask))
    np.testing.assert_allclose(float(got_masked), _np_temporal(pred, v_bar, mask), rtol=RTOL)
    # zero for a prediction that moves exactly with the demonstrations
    start = rng.standard_normal((B, 1, D_ACT))
    following = np.concatenate([start, start + np.cumsum(v_bar, axis=0)[None]], axis=1)
    assert float(reg.temporal_loss(jnp.asarray(following, jnp.float32), jnp.asarray(v_bar, jnp.float32))) < 1e-9
    grad = jax.grad(reg.temporal_loss)(
        jnp.asarray(pred, jnp.float32), jnp.asarray(v_bar, jnp.float32), jnp.asarray(mask)
    )
    assert np.all(np.isfinite(np.asarray(grad)))
    assert np.all(np.asarray(grad)[4] == 0.0)  # the all-padding row gets no gradient


# ---------------------------------------------------------------------------------------------
# eq. 2


def _np_info_nce(z_a, z_b, tau, symmetric=False):
    z_a = z_a / np.linalg.norm(z_a, axis=1, keepdims=True)
    z_b = z_b / np.linalg.norm(z_b, axis=1, keepdims=True)
    s = z_a @ z_b.T / tau
    a_to_b = -np.mean(np.log(np.exp(np.diag(s)) / np.sum(np.exp(s), axis=1)))
    b_to_a = -np.mean(np.log(np.exp(np.diag(s)) / np.sum(np.exp(s), axis=0)))
    return 0.5 * (a_to_b + b_to_a) if symmetric else a_to_b


def test_info_nce_matches_eq2():
    rng = np.random.default_rng(5)
    z_a = rng.standard_normal((8, 16))
    z_b = z_a + 0.5 * rng.standard_normal((8, 16))
    for tau, symmetric in [(0.07, False), (0.07, True), (0.5, False)]:
        got = reg.info_nce(jnp.asarray(z_a, jnp.float32), jnp.asarray(z_b, jnp.float32), tau, symmetric=symmetric)
        np.testing.assert_allclose(float(got), _np_info_nce(z_a, z_b, tau, symmetric), rtol=RTOL)


def test_info_nce_candidates_drop_same_demo_pairs():
    """Pairs marked False leave the denominators: a float64 loop over the kept entries."""
    rng = np.random.default_rng(6)
    z_a = rng.standard_normal((6, 8))
    z_b = z_a + 0.3 * rng.standard_normal((6, 8))
    demo = np.array([0, 0, 1, 2, 2, 2])
    cand = demo[:, None] != demo[None, :]  # the diagonal is False here; it must still count
    na = z_a / np.linalg.norm(z_a, axis=1, keepdims=True)
    nb = z_b / np.linalg.norm(z_b, axis=1, keepdims=True)
    s = na @ nb.T / 0.1
    keep = cand | np.eye(6, dtype=bool)
    want_ab = np.mean([-s[i, i] + np.log(np.sum(np.exp(s[i][keep[i]]))) for i in range(6)])
    want_ba = np.mean([-s[j, j] + np.log(np.sum(np.exp(s[:, j][keep[:, j]]))) for j in range(6)])
    got = reg.info_nce(jnp.asarray(z_a, jnp.float32), jnp.asarray(z_b, jnp.float32), 0.1,
                       candidates=jnp.asarray(cand))
    np.testing.assert_allclose(float(got), want_ab, rtol=RTOL, atol=1e-6)
    got_sym = reg.info_nce(jnp.asarray(z_a, jnp.float32), jnp.asarray(z_b, jnp.float32), 0.1,
                           symmetric=True, candidates=jnp.asarray(cand))
    np.testing.assert_allclose(float(got_sym), 0.5 * (want_ab + want_ba), rtol=RTOL, atol=1e-6)
    with pytest.raises(ArvlaError, match="candidates"):
        reg.info_nce(jnp.asarray(z_a), jnp.asarray(z_b), 0.1, candidates=jnp.ones((5, 5), bool))


def test_info_nce_minimal_for_matching_views_and_log_b_for_random():
    rng = np.random.default_rng(6)
    n = 16
    # orthogonal embeddings, identical views: every negative logit is 0, the positive 1 / tau
    z = np.eye(n, 32)
    matched = float(reg.info_nce(jnp.asarray(z, jnp.float32), jnp.asarray(z, jnp.float32), 0.07))
    np.testing.assert_allclose(matched, np.log1p((n - 1) * np.exp(-1 / 0.07)), atol=1e-6)
    assert matched < 1e-4
    shuffled = float(reg.info_nce(jnp.asarray(z, jnp.float32), jnp.asarray(z[::-1], jnp.float32), 0.07))
    assert shuffled > matched + 10.0
    # unrelated high-dimensional embeddings: about log(B)
    z_a, z_b = rng.standard_normal((2, n, 4096))
    random_loss = float(reg.info_nce(jnp.asarray(z_a, jnp.float32), jnp.asarray(z_b, jnp.float32), 0.07))
    np.testing.assert_allclose(random_loss, np.log(n), rtol=0.05)


def test_info_nce_is_stable_and_scale_free():
    rng = np.random.default_rng(7)
    z_a = jnp.asarray(rng.standard_normal((6, 8)), jnp.float32)
    z_b = jnp.asarray(rng.standard_normal((6, 8)), jnp.float32)
    small = reg.info_nce(z_a, z_b, 1e-3)  # logits up to 1e3: exp would overflow without logsumexp
    assert np.isfinite(float(small))
    np.testing.assert_allclose(float(reg.info_nce(1e4 * z_a, z_b)), float(reg.info_nce(z_a, z_b)), rtol=RTOL)
    grads = jax.grad(lambda a, b: reg.info_nce(a, b, symmetric=True), argnums=(0, 1))(z_a, z_b)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    with pytest.raises(ArvlaError, match="same shape"):
        reg.info_nce(z_a, z_b[:3])


def test_contrastive_head_shapes_and_training_signal():
    cfg = reg.SpinVLAConfig.tiny()
    params = reg.contrastive_head_init(jax.random.key(0), 10, cfg.head_hidden, cfg.head_dim)
    x = jax.random.normal(jax.random.key(1), (4, 10))
    out = reg.contrastive_head(params, x)
    assert out.shape == (4, cfg.head_dim) and bool(jnp.all(jnp.isfinite(out)))
    w0, w1 = params["layers"][0], params["layers"][1]
    expected = np.asarray(jax.nn.gelu(x @ w0["w"] + w0["b"]) @ w1["w"] + w1["b"])
    np.testing.assert_allclose(np.asarray(out), expected, rtol=RTOL, atol=1e-6)

    def loss(p):
        noisy = x + 0.1 * jax.random.normal(jax.random.key(2), x.shape)
        return reg.info_nce(reg.contrastive_head(p, x), reg.contrastive_head(p, noisy), cfg.temperature)

    grads = jax.grad(loss)(params)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))
    assert float(sum(jnp.sum(jnp.abs(g)) for g in jax.tree.leaves(grads))) > 0.0


# ---------------------------------------------------------------------------------------------
# eq. 6


def test_config_defaults_are_the_papers():
    cfg = reg.SpinVLAConfig()
    assert (cfg.lambda_infonce, cfg.lambda_consist, cfg.lambda_temporal, cfg.temperature) == (0.2, 0.1, 0.07, 0.07)
    with pytest.raises(ArvlaError, match="temperature"):
        reg.SpinVLAConfig(temperature=0.0)


def test_total_loss_weights_and_switches():
    cfg = reg.SpinVLAConfig()
    terms = {"infonce": jnp.float32(2.0), "consist": jnp.float32(3.0), "temporal": jnp.float32(5.0)}
    loss, metrics = reg.total_loss(jnp.float32(1.5), terms, cfg)
    np.testing.assert_allclose(float(loss), 1.5 + 0.2 * 2.0 + 0.1 * 3.0 + 0.07 * 5.0, rtol=RTOL)
    assert set(metrics) == {"loss", "bc_loss", "infonce_loss", "consist_loss", "temporal_loss"}
    assert float(metrics["consist_loss"]) == 3.0  # raw, unweighted
    for name, weight in [("infonce", 0.2), ("consist", 0.1), ("temporal", 0.07)]:
        off = dataclasses.replace(cfg, **{f"use_{name}": False})
        loss_off, _ = reg.total_loss(jnp.float32(1.5), terms, off)
        np.testing.assert_allclose(float(loss) - float(loss_off), weight * float(terms[name]), rtol=RTOL)
        # a switched-off term may be missing, or even NaN, without touching the loss
        poisoned = dict(terms, **{name: jnp.float32(jnp.nan)})
        assert np.isfinite(float(reg.total_loss(jnp.float32(1.5), poisoned, off)[0]))
        missing = {k: v for k, v in terms.items() if k != name}
        np.testing.assert_allclose(float(reg.total_loss(jnp.float32(1.5), missing, off)[0]), float(loss_off))
    none_on = reg.SpinVLAConfig(use_infonce=False, use_consist=False, use_temporal=False)
    assert float(reg.total_loss(jnp.float32(1.5), {}, none_on)[0]) == 1.5
    with pytest.raises(ArvlaError, match="use_temporal=True but terms has no 'temporal'"):
        reg.total_loss(jnp.float32(1.0), {"infonce": 1.0, "consist": 1.0}, cfg)
    with pytest.raises(ArvlaError, match="valid terms: infonce, consist, temporal"):
        reg.total_loss(jnp.float32(1.0), dict(terms, smooth=1.0), cfg)
