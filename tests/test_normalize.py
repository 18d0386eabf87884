"""Percentile action normalisation against a float64 NumPy formula; round trips; edge cases.

Tolerance: float32 results agree with the float64 formula to 1e-5 absolute (values are O(1)).
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import normalize as nz
from envs.errors import ArvlaError


def _libero_like_actions(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.normal(0.0, 0.3, (n, 3))
    rot = rng.standard_t(3, (n, 3)) * 0.05  # heavy tails: the percentiles should ignore outliers
    grip = np.where(rng.random((n, 1)) < 0.3, 1.0, -1.0)
    return np.concatenate([pos, rot, grip], axis=1)


def _reference(actions, query, lower=1.0, upper=99.0, passthrough=(6,)):
    p01, p99 = np.percentile(np.asarray(actions, np.float64), [lower, upper], axis=0)
    out = np.clip(2.0 * (query - p01) / (p99 - p01) - 1.0, -1.0, 1.0)
    out[..., list(passthrough)] = query[..., list(passthrough)]
    return out


def test_fit_and_normalize_match_float64_formula():
    actions = _libero_like_actions()
    stats = nz.fit_action_stats(actions)
    p01, p99 = np.percentile(actions, [1, 99], axis=0)
    np.testing.assert_allclose(stats.p01, p01, rtol=1e-6)
    np.testing.assert_allclose(stats.p99, p99, rtol=1e-6)
    np.testing.assert_array_equal(stats.passthrough, [False] * 6 + [True])
    query = _libero_like_actions(500, seed=1)
    got = jax.jit(nz.normalize)(stats, query)
    np.testing.assert_allclose(got, _reference(actions, query), atol=1e-5)
    assert float(jnp.min(got)) >= -1.0 and float(jnp.max(got)) <= 1.0
    assert float(jnp.mean(jnp.abs(got[:, :6]) == 1.0)) < 0.05  # only the tails clip


def test_round_trip_inside_range_and_clipped_outside():
    actions = _libero_like_actions()
    stats = nz.fit_action_stats(actions)
    inside = np.clip(actions, stats.p01, stats.p99)
    back = jax.jit(nz.denormalize)(stats, jax.jit(nz.normalize)(stats, inside))
    np.testing.assert_allclose(back, inside, atol=1e-5)
    # outliers come back clipped to the percentile box; pass-through dims exactly as given
    back_all = nz.denormalize(stats, nz.normalize(stats, actions))
    np.testing.assert_allclose(back_all[:, :6], np.clip(actions, stats.p01, stats.p99)[:, :6], atol=1e-5)
    np.testing.assert_array_equal(back_all[:, 6], actions[:, 6].astype(np.float32))
    # normalised -> physical -> normalised is the identity on [-1, 1]
    a_n = np.random.default_rng(3).uniform(-1, 1, (100, 7)).astype(np.float32)
    np.testing.assert_allclose(nz.normalize(stats, nz.denormalize(stats, a_n)), a_n, atol=1e-5)
    np.testing.assert_allclose(nz.denormalize(stats, -np.ones(7))[:6], stats.p01[:6], atol=1e-6)
    np.testing.assert_allclose(nz.denormalize(stats, np.ones(7))[:6], stats.p99[:6], atol=1e-6)


def test_passthrough_is_exact_and_unclipped():
    actions = _libero_like_actions()
    stats = nz.fit_action_stats(actions, passthrough=(2, 6))
    query = np.array([[0.1, 0.2, 5.0, 0.0, 0.0, 0.0, 0.123456789]])
    got = np.asarray(nz.normalize(stats, query))
    assert got[0, 2] == np.float32(5.0) and got[0, 6] == np.float32(0.123456789)
    assert np.asarray(nz.denormalize(stats, got))[0, 6] == np.float32(0.123456789)
    none = nz.fit_action_stats(actions, passthrough=())
    np.testing.assert_allclose(nz.normalize(none, query), _reference(actions, query, passthrough=()), atol=1e-5)


def test_constant_dimension_maps_to_zero_and_back_to_its_value():
    actions = _libero_like_actions()
    actions[:, 4] = 0.25  # e.g. a rotation axis the demos never use
    stats = nz.fit_action_stats(actions)
    assert float(stats.p01[4]) == float(stats.p99[4]) == 0.25
    normed = nz.normalize(stats, actions)
    assert bool(jnp.all(jnp.isfinite(normed)))
    np.testing.assert_array_equal(normed[:, 4], 0.0)
    np.testing.assert_allclose(nz.denormalize(stats, normed)[:, 4], 0.25)
    grads = jax.grad(lambda a: jnp.sum(nz.normalize(stats, a)))(jnp.asarray(actions[:3], jnp.float32))
    assert bool(jnp.all(jnp.isfinite(grads)))


def test_batched_leading_axes_and_shape_errors():
    stats = nz.fit_action_stats(_libero_like_actions())
    a = np.zeros((2, 5, 7), np.float32)
    assert nz.normalize(stats, a).shape == (2, 5, 7)
    with pytest.raises(ArvlaError, match=r"D=7"):
        nz.normalize(stats, np.zeros((3, 6)))
    with pytest.raises(ArvlaError, match=r"D=7"):
        nz.denormalize(stats, np.zeros((3, 10)))
    with pytest.raises(ArvlaError, match=r"0\.\.5"):
        nz.fit_action_stats(np.zeros((10, 6)))  # the LIBERO default (6,) does not exist in 6-D
    with pytest.raises(ArvlaError, match="non-finite"):
        bad = _libero_like_actions(10)
        bad[3, 1] = np.nan
        nz.fit_action_stats(bad)
    with pytest.raises(ArvlaError, match=r"\[N, D\]"):
        nz.fit_action_stats(np.zeros(7))


def test_to_dict_from_dict_round_trip_through_json():
    stats = nz.fit_action_stats(_libero_like_actions(), passthrough=(0, 6))
    loaded = nz.from_dict(json.loads(json.dumps(nz.to_dict(stats))))
    for a, b in zip(stats, loaded):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert nz.to_dict(stats)["passthrough"] == [0, 6]
    with pytest.raises(ArvlaError, match="p99"):
        nz.from_dict({"p01": [0.0, 1.0]})
    with pytest.raises(ArvlaError, match="equal length"):
        nz.from_dict({"p01": [0.0, 1.0], "p99": [1.0]})


def test_symmetric_bounds_reach_both_ways():
    """DAgger's bounds: +-max(|p1|, |p99|) per dimension, the pass-through dims as they were; a
    correction against a one-sided demo motion is then kept, not clipped to the 1st percentile."""
    acts = _libero_like_actions()
    acts[:, 0] = np.abs(acts[:, 0])  # x: the demos only ever move forwards
    stats = nz.fit_action_stats(acts)
    sym = nz.symmetric(stats)
    p01, p99 = np.percentile(acts.astype(np.float64), [1.0, 99.0], axis=0)
    bound = np.maximum(np.abs(p01), np.abs(p99))
    np.testing.assert_allclose(np.asarray(sym.p01)[:6], -bound[:6], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(sym.p99)[:6], bound[:6], rtol=1e-6)
    assert np.asarray(sym.p01)[6] == np.asarray(stats.p01)[6] and np.asarray(sym.p99)[6] == np.asarray(stats.p99)[6]
    back = np.zeros((1, 7), np.float32)
    back[0, 0], back[0, 6] = -0.5 * bound[0], 1.0  # move back at half the demos' largest speed
    np.testing.assert_allclose(np.asarray(nz.normalize(sym, back))[0, 0], -0.5, atol=1e-5)
    assert np.asarray(nz.normalize(stats, back))[0, 0] == -1.0  # the percentile bounds clip it
    np.testing.assert_allclose(np.asarray(nz.denormalize(sym, nz.normalize(sym, back))), back, atol=1e-6)
