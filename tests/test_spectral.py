"""Spectral bank: banded DTW against a float64 NumPy DP and peer libraries, the eq. 3 affinity and
normalised Laplacian against float64 formulas, k* on demos of known cluster structure, and the
projection's residuals, algebra and file round trip.

Tolerances: float32 DTW agrees with the float64 reference to 1e-4 relative (a path sums up to a
few hundred frame costs); W and L to 1e-5 absolute (entries are in [0, 1]); the projection's
idempotence and symmetry to 1e-5 relative to the trajectory's norm.
"""

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from arvla_jax import dtw as dtw_lib
from arvla_jax import spectral as sp
from arvla_jax import spectral_bank as bank_lib
from envs.errors import ArvlaError

DTW_STATIC = ("radius", "cost", "method", "max_len_diff")
dtw = jax.jit(dtw_lib.dtw_distance, static_argnames=DTW_STATIC)  # one compile per shape and band, not per op


def _frame_cost64(a, b, cost):
    diff = a - b
    if cost == "euclidean":
        return np.sqrt(diff @ diff)
    if cost == "sqeuclidean_sqrt":
        return diff @ diff
    return np.abs(diff).sum()


def dtw_reference(x, y, radius, cost="euclidean"):
    """O(n m) float64 DP over the band -(r + max(0, n-m)) <= j - i <= r + max(0, m-n)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    n, m = len(x), len(y)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            if -(radius + max(0, n - m)) <= j - i <= radius + max(0, m - n):
                step = min(acc[i, j], acc[i, j + 1], acc[i + 1, j])
                acc[i + 1, j + 1] = _frame_cost64(x[i], y[j], cost) + step
    return np.sqrt(acc[n, m]) if cost == "sqeuclidean_sqrt" else acc[n, m]


def _padded_set(lengths, d, t_max, seed):
    rng = np.random.default_rng(seed)
    trajs = rng.normal(size=(len(lengths), t_max, d)).astype(np.float32)
    masks = np.arange(t_max)[None, :] < np.asarray(lengths)[:, None]
    trajs[~masks] = 1e3  # padding must not matter
    return trajs, masks


def families(n_families, per_family, scale=1.0, noise=0.05, warp=0.01, d=7, lengths=(40, 60), family_seed=0, seed=1):
    """Demos from `n_families` smooth 7-D motions (sinusoids plus a linear drift), each demo with
    its own length, a mild time warp and Gaussian noise. Same family_seed, same motions."""
    frng = np.random.default_rng(family_seed)
    freqs = frng.uniform(0.5, 3.0, (n_families, d))
    phases = frng.uniform(0.0, 2 * np.pi, (n_families, d))
    slopes = frng.normal(0.0, 1.0, (n_families, d))
    rng = np.random.default_rng(seed)
    demos, labels = [], []
    for fam in range(n_families):
        for _ in range(per_family):
            t = np.linspace(0.0, 1.0, rng.integers(lengths[0], lengths[1] + 1))[:, None]
            t = t + warp * np.sin(2 * np.pi * t * rng.uniform(0.5, 1.5))
            x = np.sin(2 * np.pi * freqs[fam] * t + phases[fam]) + slopes[fam] * t
            demos.append((scale * (x + noise * rng.normal(size=x.shape))).astype(np.float32))
            labels.append(fam)
    return demos, np.array(labels)


def _rel_residual(bank, tau):
    tau = np.asarray(tau, np.float64)
    res = np.asarray(bank_lib.residual(bank, tau.astype(np.float32)), np.float64)
    return np.linalg.norm(res.reshape(len(tau), -1), axis=1) / np.linalg.norm(tau.reshape(len(tau), -1), axis=1)


# ----------------------------------------------------------------------------- DTW


@pytest.mark.parametrize("method", dtw_lib.DTW_METHODS)
def test_dtw_matches_float64_reference(method):
    rng = np.random.default_rng(0)
    # (n, m, d, radius): equal and unequal lengths, a narrow band, radius >= length (unconstrained)
    cases = [(25, 25, 7, 3, dtw_lib.DTW_COSTS), (30, 18, 3, 2, dtw_lib.DTW_COSTS), (18, 30, 3, 0, ("euclidean",)),
             (12, 7, 2, 40, ("sqeuclidean_sqrt",)), (1, 9, 4, 0, ("cityblock",))]
    for n, m, d, radius, costs in cases:
        x, y = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        for cost in costs:
            want = dtw_reference(x, y, radius, cost)
            got = float(dtw(x, y, radius=radius, cost=cost, method=method))
            np.testing.assert_allclose(got, want, rtol=1e-4, err_msg=f"{(n, m, d, radius, cost)}")
        swapped = float(dtw(y, x, radius=radius, cost=costs[0], method=method))
        assert swapped == pytest.approx(dtw_reference(x, y, radius, costs[0]), rel=1e-4)  # the band is symmetric


@pytest.mark.parametrize("method", dtw_lib.DTW_METHODS)
def test_pairwise_variable_lengths_match_reference(method):
    lengths = [20, 33, 27, 20, 9, 33]
    trajs, masks = _padded_set(lengths, d=5, t_max=36, seed=1)
    for radius in (1, 6, 40):
        got = np.asarray(dtw_lib.pairwise_dtw(trajs, masks, radius, method=method, max_len_diff=24))
        assert np.all(np.diag(got) == 0.0) and np.array_equal(got, got.T)
        for a in range(len(lengths)):
            for b in range(a + 1, len(lengths)):
                want = dtw_reference(trajs[a, : lengths[a]], trajs[b, : lengths[b]], radius)
                np.testing.assert_allclose(got[a, b], want, rtol=1e-4, err_msg=f"pair {a, b}, radius {radius}")
    # the default storage bound (max_len_diff None = padded length - 1) and chunked pairs agree
    np.testing.assert_allclose(dtw_lib.pairwise_dtw(trajs, masks, 6, method=method), dtw_lib.pairwise_dtw(
        trajs, masks, 6, method=method, max_len_diff=24, batch_size=4), rtol=1e-6)


def test_masks_drop_padding_wherever_it_sits():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(15, 3)), rng.normal(size=(11, 3))
    keep = rng.random(15) < 0.6
    keep[0] = True
    want = dtw_reference(x[keep], y, 2)
    x_bad = np.where(keep[:, None], x, np.nan)  # NaN padding frames must not leak
    assert float(dtw(x_bad, y, keep, None, radius=2)) == pytest.approx(want, rel=1e-4)
    assert np.isnan(float(dtw(x, y, np.zeros(15, bool), None, radius=2)))  # empty: undefined


def test_band_edges_radius_zero_and_monotone():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(40, 7)), rng.normal(size=(40, 7))
    # radius 0 on equal lengths is the lock-step sum of frame distances
    lockstep = np.linalg.norm(x - y, axis=1).sum()
    assert float(dtw(x, y, radius=0)) == pytest.approx(lockstep, rel=1e-5)
    values = [float(dtw(x, y, radius=r)) for r in (0, 3, 10, 39, 100)]
    assert all(a >= b - 1e-4 for a, b in zip(values, values[1:]))  # a wider band never costs more
    assert values[-2] == pytest.approx(values[-1], rel=1e-6)  # radius >= length - 1: unconstrained
    # a length difference beyond the static storage bound is reported, not silently wrong
    m = np.arange(40) < 25
    assert np.isnan(float(dtw(x, y, m, None, radius=2, max_len_diff=10)))
    assert float(dtw(x, y, m, None, radius=2, max_len_diff=15)) == pytest.approx(
        dtw_reference(x[:25], y, 2), rel=1e-4)


def test_dtw_matches_dtaidistance():
    from dtaidistance import dtw_ndim
    rng = np.random.default_rng(4)
    for n, m, radius in [(50, 50, 10), (50, 37, 3), (37, 50, 3), (30, 30, 0), (20, 26, 30)]:
        x, y = rng.normal(size=(n, 7)), rng.normal(size=(m, 7))
        window = radius + 1  # dtaidistance's window=1 is the diagonal alone
        ours_sq = float(dtw(x, y, radius=radius, cost="sqeuclidean_sqrt"))
        ours_eu = float(dtw(x, y, radius=radius, cost="euclidean"))
        assert ours_sq == pytest.approx(dtw_ndim.distance(x, y, window=window), rel=1e-5)
        assert ours_eu == pytest.approx(dtw_ndim.distance(x, y, window=window, inner_dist="euclidean"), rel=1e-5)
        assert ours_sq == pytest.approx(dtw_ndim.distance_fast(x, y, window=window), rel=1e-5)  # the C code


def test_fastdtw_is_an_upper_bound_on_unconstrained_dtw():
    import fastdtw
    from scipy.spatial.distance import euclidean

    rng = np.random.default_rng(5)
    x = np.cumsum(rng.normal(size=(60, 7)), axis=0)
    y = np.cumsum(rng.normal(size=(45, 7)), axis=0)
    full = float(dtw(x, y, radius=100))
    assert full == pytest.approx(fastdtw.dtw(x, y, dist=euclidean)[0], rel=1e-5)  # exact DTW, same cost
    assert float(dtw(x, y, radius=100, cost="cityblock")) == pytest.approx(
        fastdtw.dtw(x, y)[0], rel=1e-5)  # fastdtw's default for multivariate input is the L1 cost
    approx = fastdtw.fastdtw(x, y, radius=10, dist=euclidean)[0]
    banded = float(dtw(x, y, radius=10))
    assert approx >= full * (1 - 1e-6) and banded >= full * (1 - 1e-6)


def test_dtw_argument_errors():
    x = np.zeros((5, 3))
    for kwargs, word in [({"radius": -1}, "radius"), ({"radius": 2.5}, "radius"), ({"cost": "l3"}, "euclidean"),
                         ({"method": "fast"}, "wavefront"), ({"max_len_diff": -2}, "max_len_diff")]:
        with pytest.raises(ArvlaError, match=word):
            dtw(x, x, **kwargs)
    with pytest.raises(ArvlaError, match="same frame size"):
        dtw(x, np.zeros((5, 4)))
    with pytest.raises(ArvlaError, match=r"\[T, d\]"):
        dtw(np.zeros(5), x)
    with pytest.raises(ArvlaError, match="masks"):
        dtw_lib.pairwise_dtw(np.zeros((3, 5, 2)), np.ones((3, 4), bool))


def test_pairwise_jit_no_recompile():
    trajs, masks = _padded_set([12, 10, 12, 7], d=3, t_max=12, seed=6)
    fn = jax.jit(lambda t, mk: dtw_lib.pairwise_dtw(t, mk, 2, max_len_diff=5))
    first = fn(trajs, masks)
    second = fn(trajs + 1.0, masks)  # a shift of every frame leaves DTW unchanged
    assert fn._cache_size() == 1
    np.testing.assert_allclose(first, second, rtol=1e-5)
    assert bool(jnp.all(jnp.isfinite(first)))


# ----------------------------------------------------------------------------- affinity, spectrum


def test_affinity_and_laplacian_match_float64_formulas():
    rng = np.random.default_rng(7)
    pts = rng.normal(size=(9, 2))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    dist[2, 5] = dist[5, 2] = 0.0  # a zero distance is left out of the median
    success = np.array([1, 1, 0, 1, 1, 1, 1, 0, 1], bool)
    iu = np.triu_indices(9, 1)
    pool = dist[iu][success[iu[0]] & success[iu[1]] & (dist[iu] > 0)]
    sigma = np.median(pool)
    assert float(sp.median_bandwidth(dist, success)) == pytest.approx(sigma, rel=1e-6)
    s = success.astype(np.float64)
    for kernel, power in (("paper", 1), ("squared", 2)):
        want_w = s[:, None] * s[None] * np.exp(-(dist**power) / (2 * sigma**2)) + 1e-6 * np.eye(9)
        got_w = jax.jit(sp.affinity, static_argnames="kernel")(dist, success, kernel=kernel)
        np.testing.assert_allclose(got_w, want_w, atol=1e-5)
        inv = 1.0 / np.sqrt(want_w.sum(1))
        want_l = np.eye(9) - inv[:, None] * want_w * inv[None]
        np.testing.assert_allclose(jax.jit(sp.normalized_laplacian)(got_w), want_l, atol=1e-5)
    w = np.asarray(sp.affinity(dist, success))
    assert np.all(w[2] == np.eye(9, dtype=np.float32)[2] * np.float32(1e-6))  # a failed demo: eps only
    with pytest.raises(ArvlaError, match="squared"):
        sp.affinity(dist, success, kernel="gauss")


def test_select_trajectories():
    success = np.zeros(50, bool)
    success[::3] = True  # 17 successes
    fn = jax.jit(sp.select_trajectories, static_argnames="max_n")
    idx, valid = fn(jax.random.key(0), success, max_n=10)
    idx, valid = np.asarray(idx), np.asarray(valid)
    assert idx.shape == (10,) and valid.all() and np.all(success[idx])
    assert np.all(np.diff(idx) > 0)  # distinct, increasing
    other, _ = fn(jax.random.key(1), success, max_n=10)
    assert not np.array_equal(idx, np.asarray(other))
    np.testing.assert_array_equal(fn(jax.random.key(0), success, max_n=10)[0], idx)
    idx, valid = (np.asarray(a) for a in fn(jax.random.key(0), success, max_n=30))
    assert valid.sum() == 17 and np.array_equal(idx[:17], np.flatnonzero(success)) and not valid[17:].any()


def _k_variance64(lam, share=0.85):
    mu = np.maximum(1.0 - np.asarray(lam, np.float64), 0.0)
    return int(np.argmax(np.cumsum(mu) / mu.sum() >= share)) + 1


def test_choose_k_dual_criterion():
    choose = jax.jit(sp.choose_k)
    # gap decides: 85% of the eigen-mass by k = 2, the largest gap from lambda_3 on is after lambda_5
    lam = np.concatenate([[0.0, 0.05, 0.9, 0.91, 0.92], np.linspace(0.999, 1.0, 25)])
    choice = choose(lam)
    assert _k_variance64(lam) == int(choice.k_variance) == 2
    assert int(choice.k_gap) == 5 and int(choice.k) == 5
    # variance decides: the gap after lambda_3 is the largest, but 85% needs 6 components
    lam = np.concatenate([[0.0, 0.01, 0.02, 0.5, 0.55, 0.6], np.linspace(0.95, 1.0, 24)])
    choice = choose(lam)
    assert int(choice.k_gap) == 3 and _k_variance64(lam) == int(choice.k_variance) == 6 == int(choice.k)
    # the gap is looked for only up to a third of the spectrum (k <= 10 of 30)
    lam = np.concatenate([[0.0], np.linspace(0.9, 0.91, 14), np.linspace(0.999, 1.0, 15)])
    choice = choose(lam)
    assert int(choice.k_gap) <= 10 and int(choice.k) == max(int(choice.k_gap), _k_variance64(lam))
    # at least min_k, at most N; fewer demos than min_k gives k = N
    assert int(sp.choose_k(np.array([0.0, 0.99, 0.995, 0.999, 1.0, 1.0, 1.0, 1.0, 1.0])).k) == 3
    assert int(sp.choose_k(np.array([0.0, 1.0])).k) == 2
    assert int(sp.choose_k(lam, max_k=3).k) == 3
    with pytest.raises(ArvlaError, match="max_k"):
        sp.choose_k(lam, max_k=31)


@pytest.mark.parametrize("n_families, kernel, scale", [(3, "paper", 1.0), (4, "paper", 1.0), (5, "squared", 1.0),
                                                       (4, "paper", 0.003), (4, "squared", 100.0)])
def test_k_star_recovers_cluster_count(n_families, kernel, scale):
    demos, _ = families(n_families, 8, scale=scale)
    padded, masks = sp._prepare_demos(demos, None)
    decompose = jax.jit(sp.spectral_decomposition, static_argnames=("radius", "cfg", "max_len_diff"))
    _, _, _, _, choice = decompose(padded, masks, radius=10, cfg=sp.SpectralConfig(kernel=kernel), max_len_diff=20)
    assert int(choice.k) == n_families


# ----------------------------------------------------------------------------- projection bank


def test_resample_is_linear_interpolation():
    trajs, masks = _padded_set([9, 16, 2], d=3, t_max=16, seed=9)
    got = np.asarray(sp.resample(trajs, masks, 11))
    for i, n in enumerate([9, 16, 2]):
        grid = np.linspace(0.0, n - 1, 11)
        want = np.stack([np.interp(grid, np.arange(n), trajs[i, :n, c].astype(np.float64)) for c in range(3)], 1)
        np.testing.assert_allclose(got[i], want, atol=1e-5)


@pytest.fixture(scope="module")
def four_family_bank():
    demos, labels = families(4, 10)
    return sp.build_bank(demos, None, T=50, radius=10), demos, labels


def test_bank_residuals_separate_demos_from_random(four_family_bank):
    bank, demos, _ = four_family_bank
    assert bank.k_star == 4 and bank.basis.shape == (50 * 7, bank.k) and bank.k in (4, 5)
    basis = np.asarray(bank.basis, np.float64)
    np.testing.assert_allclose(basis.T @ basis, np.eye(bank.k), atol=1e-5)
    seen = np.asarray(sp.resample(*sp._prepare_demos(demos, None), 50))
    held_out, _ = families(4, 5, seed=2)  # new demos of the same four motions
    unseen = np.asarray(sp.resample(*sp._prepare_demos(held_out, None), 50))
    rms = np.sqrt(np.mean(seen**2))
    noise = rms * np.random.default_rng(10).normal(size=(100, 50, 7))  # white noise at the demos' RMS
    other, _ = families(3, 5, family_seed=7)  # smooth demos of three other motions
    others = np.asarray(sp.resample(*sp._prepare_demos(other, None), 50))
    r_seen, r_unseen = _rel_residual(bank, seen), _rel_residual(bank, unseen)
    r_noise, r_other = _rel_residual(bank, noise), _rel_residual(bank, others)
    # measured: seen demos 0.04-0.09, held-out 0.05-0.09, white noise 0.97-1.00, other motions 0.80-0.95
    assert r_seen.max() < 0.2 and r_unseen.max() < 0.2
    assert r_noise.min() > 0.9
    assert r_other.min() > 0.6


def test_projection_is_idempotent_symmetric_and_jittable(four_family_bank):
    bank = four_family_bank[0]
    rng = np.random.default_rng(11)
    a, b = rng.normal(size=(2, 3, 50, 7)).astype(np.float32)
    proj = jax.jit(bank_lib.project)
    pa = np.asarray(proj(bank, a), np.float64)
    np.testing.assert_allclose(proj(bank, pa.astype(np.float32)), pa, atol=1e-5 * np.abs(pa).max())
    lhs = np.sum(pa * b, axis=(1, 2))
    rhs = np.sum(a * np.asarray(proj(bank, b), np.float64), axis=(1, 2))
    np.testing.assert_allclose(lhs, rhs, atol=1e-5 * np.linalg.norm(a) * np.linalg.norm(b))
    np.testing.assert_allclose(np.asarray(bank_lib.residual(bank, a)) + pa, a, atol=1e-5)
    coeff = bank_lib.coefficients(bank, a)
    assert coeff.shape == (3, bank.k)
    np.testing.assert_allclose(np.linalg.norm(coeff, axis=1), np.linalg.norm(pa.reshape(3, -1), axis=1), rtol=1e-5)
    with pytest.raises(ArvlaError, match="T \\* d = 350"):
        bank_lib.project(bank, np.zeros((2, 49, 7)))


def test_bank_files_round_trip_and_refuse_bad_files(four_family_bank, tmp_path):
    bank = four_family_bank[0]
    path = tmp_path / "bank.npz"
    bank_lib.save_bank(path, bank)
    back = bank_lib.load_bank(path, T=50, d=7)
    np.testing.assert_array_equal(back.basis, bank.basis)
    assert (back.k_star, back.k, back.T, back.d, back.radius) == (bank.k_star, bank.k, 50, 7, 10)
    assert [p.name for p in tmp_path.iterdir()] == ["bank.npz"]  # no temporary left behind
    with pytest.raises(ArvlaError, match="T=50, but T=64"):
        bank_lib.load_bank(path, T=64)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ArvlaError, match="not a readable"):
        bank_lib.load_bank(tmp_path / "junk.npz")
    with pytest.raises(ArvlaError, match="does not exist"):
        bank_lib.load_bank(tmp_path / "missing.npz")
    fields = dict(np.load(path))
    np.savez(tmp_path / "other.npz", **{**fields, "format": np.array('{"format": "x", "version": 1}')})
    with pytest.raises(ArvlaError, match="header"):
        bank_lib.load_bank(tmp_path / "other.npz")
    np.savez(tmp_path / "skew.npz", **{**fields, "basis": fields["basis"] * 2.0})
    with pytest.raises(ArvlaError, match="orthonormal"):
        bank_lib.load_bank(tmp_path / "skew.npz")
    np.savez(tmp_path / "short.npz", **{k: v for k, v in fields.items() if k != "eigvals"})
    with pytest.raises(ArvlaError, match="lacks eigvals"):
        bank_lib.load_bank(tmp_path / "short.npz")


def test_build_bank_cache_subsample_and_errors(tmp_path):
    demos, _ = families(3, 6, lengths=(30, 36))
    cfg = sp.SpectralConfig(max_n=12)
    success = np.ones(len(demos), bool)
    success[:2] = False
    key = jax.random.key(3)
    bank = sp.build_bank(demos, None, T=20, radius=5, key=key, success=success, cfg=cfg, cache_dir=tmp_path)
    idx = np.asarray(bank.indices)
    assert len(idx) == 12 and np.all(success[idx]) and len(list(tmp_path.glob("spectral_bank_*.npz"))) == 1
    again = sp.build_bank(demos, None, T=20, radius=5, key=key, success=success, cfg=cfg, cache_dir=tmp_path)
    np.testing.assert_array_equal(again.basis, bank.basis)
    other = sp.build_bank(demos, None, T=20, radius=5, key=jax.random.key(4), success=success, cfg=cfg,
                          cache_dir=tmp_path)
    assert len(list(tmp_path.glob("spectral_bank_*.npz"))) == 2 and not np.array_equal(other.indices, idx)
    with pytest.raises(ArvlaError, match="PRNG key"):
        sp.build_bank(demos, None, T=20, radius=5, success=success, cfg=cfg)
    with pytest.raises(ArvlaError, match="at least 2 successful"):
        sp.build_bank(demos[:1], None, T=20)
    with pytest.raises(ArvlaError, match="non-finite"):
        sp.build_bank([demos[0], np.full((5, 7), np.nan)], None, T=20)
    with pytest.raises(ArvlaError, match="same d"):
        sp.build_bank([demos[0], np.zeros((5, 6))], None, T=20)
    with pytest.raises(ArvlaError, match="sigma"):
        sp.build_bank([demos[0], demos[0]], None, T=20)
