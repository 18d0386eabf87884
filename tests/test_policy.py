"""ARVLAT policy on CPU with the tiny config: shapes, weight tying, loss, overfitting, early exit."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import optim, policy
from envs.errors import ArvlaError

CFG = policy.ARVLATConfig.tiny()
B = 4


def _batch(cfg, batch, seed=0):
    k_img, k_prop, k_lang, k_act = jax.random.split(jax.random.key(seed), 4)
    s = cfg.image_size
    images = jax.random.randint(k_img, (batch, cfg.n_frames, cfg.n_cameras, s, s, 3), 0, 256).astype(jnp.uint8)
    proprio = jax.random.normal(k_prop, (batch, cfg.n_frames, cfg.proprio_dim))
    lang = jax.random.normal(k_lang, (batch, cfg.lang_dim))
    lang = lang / jnp.linalg.norm(lang, axis=-1, keepdims=True)
    actions = jax.random.uniform(k_act, (batch, policy.ACTION_DIM), minval=-0.8, maxval=0.8)
    return images, proprio, lang, actions


@pytest.fixture(scope="module")
def params():
    return policy.init(jax.random.key(42), CFG)


@pytest.fixture(scope="module")
def batch():
    return _batch(CFG, B)


@pytest.fixture(scope="module")
def jit_apply():
    return jax.jit(policy.apply, static_argnames=("cfg", "n_rec", "train"))


def test_output_shape_range_and_finite(params, batch, jit_apply):
    images, proprio, lang, _ = batch
    actions = jit_apply(params, CFG, images, proprio, lang)
    assert actions.shape == (B, 7) and actions.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(actions)))
    assert bool(jnp.all(jnp.abs(actions) <= 1.0))
    assert float(jnp.std(actions)) > 1e-3  # not a constant output
    features = policy.encode_images(params, CFG, images)
    assert features.shape == (B, CFG.n_frames, CFG.n_cameras * CFG.vision_dim)


def test_weight_tying_depth_changes_output_not_params(params, batch, jit_apply):
    counts = {
        n: policy.param_count(policy.init(jax.random.key(0), dataclasses.replace(CFG, n_rec=n))) for n in (1, 2, 5)
    }
    assert len(set(counts.values())) == 1, counts
    assert policy.param_count(params) == counts[1]
    images, proprio, lang, _ = batch
    one = jit_apply(params, CFG, images, proprio, lang, n_rec=1)
    two = jit_apply(params, CFG, images, proprio, lang, n_rec=2)
    assert float(jnp.max(jnp.abs(one - two))) > 1e-3
    # two passes of the shared encoder by hand == n_rec=2
    x = policy.fuse(params, CFG, images, proprio, lang)
    for _ in range(2):
        x = policy._encoder_pass(params, CFG, x)
    np.testing.assert_allclose(policy._heads(params, x[:, -1], 1)[:, 0], two, rtol=1e-5, atol=1e-6)


def test_loss_matches_numpy_weighted_mse(params, batch):
    cfg = dataclasses.replace(CFG, lambda_pos=1.0, lambda_rot=2.0, lambda_grip=0.5)
    images, proprio, lang, target = batch
    loss, metrics = jax.jit(policy.loss_fn, static_argnames="cfg")(params, cfg, images, proprio, lang, target)
    pred = np.asarray(policy.apply(params, cfg, images, proprio, lang, train=True), np.float64)
    err = pred - np.asarray(target, np.float64)
    pos, rot, grip = (np.mean(np.sum(err[:, s] ** 2, axis=1)) for s in (slice(0, 3), slice(3, 6), slice(6, 7)))
    np.testing.assert_allclose(float(metrics["pos_sq_err"]), pos, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["rot_sq_err"]), rot, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["grip_sq_err"]), grip, rtol=1e-5)
    np.testing.assert_allclose(float(loss), 1.0 * pos + 2.0 * rot + 0.5 * grip, rtol=1e-5)
    assert float(metrics["loss"]) == float(loss)


def test_adamw_overfits_a_tiny_batch(params):
    images, proprio, lang, target = _batch(CFG, 8, seed=3)
    n_steps = 150
    tx = optim.chain(
        optim.clip_by_global_norm(1.0),
        optim.adamw(optim.warmup_cosine_decay_schedule(0.0, 2e-3, 10, n_steps, 1e-5), weight_decay=1e-4),
    )
    grad_fn = jax.value_and_grad(functools.partial(policy.loss_fn, cfg=CFG), has_aux=True)

    @jax.jit
    def train_step(params, opt_state):
        (loss, _), grads = grad_fn(params, images=images, proprio=proprio, lang_emb=lang, target_actions=target)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optim.apply_updates(params, updates), opt_state, loss

    # Host loop over one jitted step, not lax.scan: on XLA:CPU the conv weight gradients inside a
    # while-loop body miss the fast convolution path (about 20x slower per step here).
    trained, opt_state, losses = params, tx.init(params), []
    for _ in range(n_steps):
        trained, opt_state, loss = train_step(trained, opt_state)
        losses.append(loss)
    losses = jnp.stack(losses)
    final, _ = policy.loss_fn(trained, CFG, images, proprio, lang, target)
    assert bool(jnp.all(jnp.isfinite(losses)))
    assert float(final) < 0.05 * float(losses[0]), (float(losses[0]), float(final))


def test_jit_traces_once_for_repeated_calls(params, batch):
    traces = []

    def counted(params, images, proprio, lang):
        traces.append(1)
        return policy.apply(params, CFG, images, proprio, lang)

    f = jax.jit(counted)
    images, proprio, lang, _ = batch
    first = f(params, images, proprio, lang)
    second = f(params, images, proprio + 0.5, lang)
    f(params, images, proprio, lang).block_until_ready()
    assert len(traces) == 1
    assert float(jnp.max(jnp.abs(first - second))) > 0  # it really recomputed


def test_early_exit_depth(params, batch, jit_apply):
    images, proprio, lang, _ = batch
    with_depth = jax.jit(policy.apply_with_depth, static_argnames=("cfg", "n_rec", "tau"))
    always, depth = with_depth(params, CFG, images, proprio, lang, n_rec=3, tau=-1.0)
    np.testing.assert_array_equal(depth, np.ones(B))
    np.testing.assert_allclose(always, jit_apply(params, CFG, images, proprio, lang, n_rec=1), rtol=1e-5, atol=1e-6)
    never, depth = with_depth(params, CFG, images, proprio, lang, n_rec=3, tau=2.0)
    np.testing.assert_array_equal(depth, np.full(B, 3))
    np.testing.assert_allclose(never, jit_apply(params, CFG, images, proprio, lang, n_rec=3), rtol=1e-5, atol=1e-6)
    _, depth = with_depth(params, CFG, images, proprio, lang, n_rec=6, tau=0.9)
    assert depth.dtype == jnp.int32 and bool(jnp.all((depth >= 1) & (depth <= 6)))
    # a config with tau set exits early in eval, runs every pass in training
    cfg_exit = dataclasses.replace(CFG, early_exit_tau=-1.0)
    np.testing.assert_allclose(jit_apply(params, cfg_exit, images, proprio, lang), always, rtol=1e-5, atol=1e-6)
    full = jit_apply(params, cfg_exit, images, proprio, lang, train=True)
    np.testing.assert_allclose(full, jit_apply(params, CFG, images, proprio, lang), rtol=1e-5, atol=1e-6)
    _, no_tau_depth = policy.apply_with_depth(params, CFG, images, proprio, lang)
    np.testing.assert_array_equal(no_tau_depth, np.full(B, CFG.n_rec))


@pytest.mark.parametrize(
    "which, bad, expected",
    [
        ("images", lambda x: x[:, :, :, :32, :32], "[B, K=4, C=2, H=64, W=64, 3]"),
        ("images", lambda x: x[:, :3], "[B, K=4, C=2, H=64, W=64, 3]"),
        ("images", lambda x: x.astype(jnp.float32), "uint8"),
        ("proprio", lambda x: x[..., :7], "[B=4, K=4, P=8]"),
        ("proprio", lambda x: x[:3], "[B=4, K=4, P=8]"),
        ("lang", lambda x: x[:, :100], "[B=4, Dl=384]"),
        ("target", lambda x: x[:, :6], "[B=4, 7]"),
    ],
)
def test_bad_shapes_raise_arvla_error_with_expected_shape(params, batch, which, bad, expected):
    images, proprio, lang, target = batch
    args = dict(images=images, proprio=proprio, lang=lang, target=target)
    args[which] = bad(args[which])
    loss = jax.jit(policy.loss_fn, static_argnames="cfg")
    with pytest.raises(ArvlaError, match=expected.replace("[", r"\[")):  # raised at trace time
        loss(params, CFG, args["images"], args["proprio"], args["lang"], args["target"])
    if which != "target":
        with pytest.raises(ArvlaError, match=expected.replace("[", r"\[")):
            policy.apply(params, CFG, args["images"], args["proprio"], args["lang"])


def test_config_errors_list_valid_choices():
    with pytest.raises(ArvlaError, match="conv"):
        dataclasses.replace(CFG, vision_backbone="resnet")
    with pytest.raises(ArvlaError, match="spatial_softmax"):
        dataclasses.replace(CFG, vision_pool="max")
    with pytest.raises(ArvlaError, match="divisible"):
        dataclasses.replace(CFG, n_heads=5)
    with pytest.raises(ArvlaError, match="n_rec"):
        dataclasses.replace(CFG, n_rec=0)


def test_dropout_needs_key_and_spatial_softmax_pool(batch):
    images, proprio, lang, _ = batch
    cfg = dataclasses.replace(CFG, dropout=0.2, vision_pool="spatial_softmax")
    p = policy.init(jax.random.key(1), cfg)
    with pytest.raises(ArvlaError, match="key"):
        policy.apply(p, cfg, images, proprio, lang, train=True)
    f = jax.jit(policy.apply, static_argnames=("cfg", "train"))
    train_out = f(p, cfg, images, proprio, lang, train=True, key=jax.random.key(5))
    eval_out = f(p, cfg, images, proprio, lang)
    assert train_out.shape == eval_out.shape == (B, 7)
    assert float(jnp.max(jnp.abs(train_out - eval_out))) > 0  # dropout was active in training only
    np.testing.assert_array_equal(eval_out, f(p, cfg, images, proprio, lang))


def test_other_action_sizes_use_one_head_and_plain_squared_error():
    """E.g. the SO-101's six joint targets: one tanh head, loss = batch mean of the summed squares."""
    cfg = dataclasses.replace(policy.ARVLATConfig.tiny(), image_size=16, conv_channels=(8,), vision_dim=8, d_model=16,
                              n_heads=2, n_layers=1, n_frames=2, action_dim=6, proprio_dim=6)
    params = policy.init(jax.random.PRNGKey(0), cfg)
    assert "head_act" in params and "head_pos" not in params
    rng = np.random.default_rng(0)
    images = jnp.asarray(rng.integers(0, 255, (3, 2, 2, 16, 16, 3), dtype=np.uint8))
    proprio = jnp.asarray(rng.normal(size=(3, 2, 6)), jnp.float32)
    lang = jnp.zeros((3, cfg.lang_dim))
    target = jnp.asarray(rng.uniform(-1, 1, (3, 6)), jnp.float32)
    pred = policy.apply(params, cfg, images, proprio, lang)
    assert pred.shape == (3, 6) and bool(jnp.all(jnp.abs(pred) < 1))
    loss, metrics = policy.loss_fn(params, cfg, images, proprio, lang, target)
    want = np.mean(np.sum((np.asarray(pred, np.float64) - np.asarray(target, np.float64)) ** 2, axis=1))
    np.testing.assert_allclose(float(loss), want, rtol=1e-5)
    with pytest.raises(ArvlaError, match=r"\[B=3, 6\]"):
        policy.loss_fn(params, cfg, images, proprio, lang, jnp.zeros((3, 7)))
    with pytest.raises(ArvlaError, match="action_dim"):
        dataclasses.replace(cfg, action_dim=0)


def test_encoded_frames_stand_in_for_the_images(params, batch):
    """The frames' features computed ahead (`EncodedFrames`) give the same actions, chunks and
    early-exit depths as the images; a wrong feature shape names the one expected."""
    images, proprio, lang, _ = batch
    encoded = policy.EncodedFrames(policy.encode_images(params, CFG, images))
    for fn, kw in ((policy.apply, {}), (policy.apply_chunk, {}), (policy.apply_with_depth, {"tau": 0.5, "n_rec": 4})):
        got, want = fn(params, CFG, encoded, proprio, lang, **kw), fn(params, CFG, images, proprio, lang, **kw)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)
    with pytest.raises(ArvlaError, match=r"\[B, K=4, C\*vision_dim=128\]"):
        policy.apply(params, CFG, policy.EncodedFrames(encoded.features[:, :3]), proprio, lang)
