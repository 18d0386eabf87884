"""arvla_jax.optim against optax (the reference), in float32.

Tolerance: 300 steps of the full chain agree with optax to 1e-6 relative per parameter leaf
(max |ours - optax| / max |optax|), float32 throughout; the pieces agree to 1e-6 relative.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from arvla_jax import optim
from envs.errors import ArvlaError

RTOL = 1e-6


def _mlp_problem():
    key_w1, key_w2, key_x, key_noise = jax.random.split(jax.random.key(0), 4)
    params = {
        "hidden": {"w": jax.random.normal(key_w1, (4, 16)) * 0.5, "b": jnp.zeros(16)},
        "out": {"w": jax.random.normal(key_w2, (16, 2)) * 0.25, "b": jnp.zeros(2)},
    }
    inputs = jax.random.normal(key_x, (64, 4))  # [N, 4]
    targets = jnp.stack([jnp.sin(inputs[:, 0]) + inputs[:, 1] ** 2, inputs[:, 2] * inputs[:, 3]], -1)
    targets = targets + 0.01 * jax.random.normal(key_noise, targets.shape)  # [N, 2]

    def loss(params):
        hidden = jnp.tanh(inputs @ params["hidden"]["w"] + params["hidden"]["b"])  # [N, 16]
        pred = hidden @ params["out"]["w"] + params["out"]["b"]  # [N, 2]
        return jnp.mean(jnp.square(pred - targets))

    return params, loss


def _run(tx, params, loss, n_steps):
    def step(carry, _):
        params, state = carry
        value, grads = jax.value_and_grad(loss)(params)
        updates, state = tx.update(grads, state, params)
        return (optax.apply_updates(params, updates), state), value

    (params, _), losses = jax.jit(lambda p: jax.lax.scan(step, (p, tx.init(p)), None, length=n_steps))(params)
    return params, losses


def _assert_trees_close(ours, ref, rtol=RTOL):
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(ours), jax.tree.leaves(ref)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, path
        rel = np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30)
        assert rel <= rtol, f"{jax.tree_util.keystr(path)}: relative difference {rel:.2e} > {rtol:.0e}"


def test_full_chain_matches_optax_over_300_steps():
    params, loss = _mlp_problem()
    kw = dict(init_value=0.0, peak_value=1e-2, warmup_steps=30, decay_steps=300, end_value=1e-4)
    mask = lambda p: jax.tree.map(lambda x: x.ndim >= 2, p)  # noqa: E731
    ours = optim.chain(
        optim.clip_by_global_norm(1.0),
        optim.adamw(optim.warmup_cosine_decay_schedule(**kw), weight_decay=1e-4, mask=mask),
    )
    ref = optax.chain(
        optax.clip_by_global_norm(1.0),
        optax.adamw(optax.warmup_cosine_decay_schedule(**kw), weight_decay=1e-4, mask=mask),
    )
    p_ours, l_ours = _run(ours, params, loss, 300)
    p_ref, l_ref = _run(ref, params, loss, 300)
    assert p_ours["hidden"]["w"].dtype == jnp.float32
    assert float(l_ref[-1]) < 0.3 * float(l_ref[0])  # the problem is actually being optimised
    _assert_trees_close(p_ours, p_ref)
    np.testing.assert_allclose(l_ours, l_ref, rtol=1e-5)


def test_adamw_constant_lr_no_mask_matches_optax():
    params, loss = _mlp_problem()
    ours = optim.adamw(3e-3, b1=0.8, b2=0.99, eps=1e-7, weight_decay=1e-2)
    ref = optax.adamw(3e-3, b1=0.8, b2=0.99, eps=1e-7, weight_decay=1e-2)
    _assert_trees_close(_run(ours, params, loss, 100)[0], _run(ref, params, loss, 100)[0])


def test_scale_by_adam_matches_optax_one_update_at_a_time():
    params, loss = _mlp_problem()
    ours, ref = optim.scale_by_adam(), optax.scale_by_adam()
    s_ours, s_ref = ours.init(params), ref.init(params)
    # jitted, as in training: eager `b2 ** count` may round differently from the compiled one
    update_ours, update_ref = jax.jit(ours.update), jax.jit(ref.update)
    for i in range(5):
        grads = jax.grad(loss)(jax.tree.map(lambda p: p * (1 + 0.1 * i), params))
        u_ours, s_ours = update_ours(grads, s_ours)
        u_ref, s_ref = update_ref(grads, s_ref)
        _assert_trees_close(u_ours, u_ref)
    assert int(s_ours.count) == 5 and s_ours.count.dtype == jnp.int32


@pytest.mark.parametrize(
    "kw",
    [
        dict(init_value=0.0, peak_value=3e-4, warmup_steps=100, decay_steps=1000, end_value=3e-6),
        dict(init_value=1e-5, peak_value=1.0, warmup_steps=7, decay_steps=50, end_value=0.0),
        dict(init_value=0.5, peak_value=0.5, warmup_steps=0, decay_steps=10, end_value=0.1),
    ],
)
def test_warmup_cosine_schedule_matches_optax(kw):
    ours = optim.warmup_cosine_decay_schedule(**kw)
    ref = optax.warmup_cosine_decay_schedule(**kw)
    steps = np.concatenate([np.arange(0, kw["decay_steps"] + 20), [kw["decay_steps"] * 3, 10**6]])
    steps = jnp.asarray(steps, jnp.int32)
    # compiled, as the optimizer evaluates it (eager float32 op-by-op rounding differs slightly)
    got, want = np.asarray(jax.jit(ours)(steps)), np.asarray(jax.jit(ref)(steps))
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=1e-12)
    # and against the formula in float64
    t = np.asarray(steps, np.float64)
    warm = kw["init_value"] + (kw["peak_value"] - kw["init_value"]) * t / max(kw["warmup_steps"], 1)
    decay_t = np.minimum(t - kw["warmup_steps"], kw["decay_steps"] - kw["warmup_steps"])
    cosine = 0.5 * (1 + np.cos(np.pi * decay_t / (kw["decay_steps"] - kw["warmup_steps"])))
    formula = np.where(t < kw["warmup_steps"], warm, kw["end_value"] + (kw["peak_value"] - kw["end_value"]) * cosine)
    np.testing.assert_allclose(got, formula, rtol=1e-5, atol=1e-7 * kw["peak_value"])
    eager = np.array([float(ours(s)) for s in steps[:: max(1, len(steps) // 20)]])
    np.testing.assert_allclose(eager, got[:: max(1, len(steps) // 20)], rtol=1e-5)
    assert got[kw["warmup_steps"]] == pytest.approx(kw["peak_value"], rel=1e-6)
    assert got[-1] == pytest.approx(kw["end_value"], rel=1e-6, abs=1e-12)


def test_schedule_rejects_decay_not_after_warmup():
    with pytest.raises(ArvlaError, match="decay_steps"):
        optim.warmup_cosine_decay_schedule(0.0, 1.0, warmup_steps=10, decay_steps=10)


def test_scale_by_learning_rate_evaluates_schedule_on_its_own_count():
    tx = optim.scale_by_learning_rate(lambda count: 0.1 * (count + 1))
    params = {"w": jnp.ones(3)}
    state = tx.init(params)
    for step in range(3):
        updates, state = tx.update({"w": jnp.ones(3)}, state)
        np.testing.assert_allclose(updates["w"], -0.1 * (step + 1), rtol=1e-6)
    const = optim.scale_by_learning_rate(0.25)
    updates, _ = const.update({"w": jnp.ones(3)}, const.init(params))
    np.testing.assert_allclose(updates["w"], -0.25)
    assert float(optim.constant_schedule(0.25)(jnp.int32(123))) == 0.25


def test_clip_by_global_norm_clips_and_leaves_small_updates_alone():
    tx = optim.clip_by_global_norm(1.0)
    big = {"a": jnp.full((4,), 3.0), "b": {"c": jnp.full((2, 2), -4.0)}}  # norm = sqrt(36 + 64) = 10
    clipped, _ = tx.update(big, tx.init(big))
    assert float(optim.global_norm(big)) == pytest.approx(10.0, rel=1e-6)
    assert float(optim.global_norm(clipped)) == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(clipped["a"], 0.3, rtol=1e-6)  # direction kept
    small = jax.tree.map(lambda x: x * 0.05, big)  # norm 0.5
    same, _ = tx.update(small, tx.init(small))
    _assert_trees_close(same, small, rtol=0)
    ref, _ = optax.clip_by_global_norm(1.0).update(big, optax.clip_by_global_norm(1.0).init(big))
    _assert_trees_close(clipped, ref)


def test_add_decayed_weights_is_decoupled_and_masked():
    params = {"w": jnp.full((2, 2), 2.0), "b": jnp.full((2,), 2.0)}
    zeros = jax.tree.map(jnp.zeros_like, params)
    tx = optim.add_decayed_weights(0.1, mask=optim.weight_decay_mask)
    out, _ = tx.update(zeros, tx.init(params), params)
    np.testing.assert_allclose(out["w"], 0.2)
    np.testing.assert_allclose(out["b"], 0.0)
    out_tree_mask, _ = optim.add_decayed_weights(0.1, mask={"w": False, "b": True}).update(zeros, (), params)
    np.testing.assert_allclose(out_tree_mask["w"], 0.0)
    np.testing.assert_allclose(out_tree_mask["b"], 0.2)
    with pytest.raises(ArvlaError, match="params"):
        tx.update(zeros, tx.init(params))


def test_apply_updates_and_global_norm():
    params = {"w": jnp.ones(3, jnp.float32), "n": jnp.arange(2, dtype=jnp.bfloat16)}
    new = optim.apply_updates(params, {"w": jnp.full(3, 0.5), "n": jnp.ones(2, jnp.float32)})
    assert new["w"].dtype == jnp.float32 and new["n"].dtype == jnp.bfloat16
    np.testing.assert_allclose(new["w"], 1.5)
    tree = {"x": jnp.array([3.0, 4.0]), "y": [jnp.array([[12.0]])]}
    assert float(optim.global_norm(tree)) == pytest.approx(13.0)
    assert float(optim.global_norm(tree)) == pytest.approx(float(optax.tree.norm(tree)))


def test_state_can_be_donated():
    # mu and nu must be separate buffers, or donating the state fails at run time
    params, loss = _mlp_problem()
    tx = optim.chain(optim.clip_by_global_norm(1.0), optim.adamw(optim.warmup_cosine_decay_schedule(0, 1e-3, 2, 10)))

    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def step(params, state):
        updates, state = tx.update(jax.grad(loss)(params), state, params)
        return optim.apply_updates(params, updates), state

    params, state = jax.tree.map(jnp.copy, params), tx.init(params)
    for _ in range(3):
        params, state = step(params, state)
    assert int(state[1][0].count) == 3
