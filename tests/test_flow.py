"""Flow-matching action head: the loss against float64 NumPy, Euler sampling against closed forms,
toy distributions learned with the project's AdamW, and the ARVLAT policy with head="flow"."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import flow, optim, policy
from envs.errors import ArvlaError

CFG = flow.FlowHeadConfig.tiny()


def _perturbed(params, key, std=0.3):
    """`params` plus N(0, std^2) on every entry, so biases and the small output layer matter."""
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.random.split(key, len(leaves))
    return jax.tree.unflatten(treedef, [p + std * jax.random.normal(k, p.shape) for p, k in zip(leaves, keys)])


def _np_velocity(params, cfg, cond, noisy, tau):
    """float64 NumPy re-implementation of `flow.velocity` (the module docstring's recipe)."""
    batch = noisy.shape[0]
    fraction = np.linspace(0.0, 1.0, cfg.time_dim // 2)
    period = 4e-3 * (4.0 / 4e-3) ** fraction
    angle = tau[:, None] * (2 * np.pi / period)[None]
    x = np.concatenate([noisy.reshape(batch, -1), np.sin(angle), np.cos(angle), cond], axis=-1)
    layers = params["layers"]
    for i, layer in enumerate(layers):
        x = x @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(layers) - 1:
            x = x / (1.0 + np.exp(-x))  # SiLU
    return x.reshape(noisy.shape)


# ---------------------------------------------------------------------------------------------
# the loss, exactly


def test_loss_matches_float64_formula():
    cfg = dataclasses.replace(CFG, horizon=3)
    batch, cond_dim = 6, 5
    k_init, k_perturb, k_cond, k_act, k_noise, k_tau = jax.random.split(jax.random.key(0), 6)
    params = _perturbed(flow.init(k_init, cfg, cond_dim), k_perturb)
    cond = jax.random.normal(k_cond, (batch, cond_dim))
    actions = jax.random.uniform(k_act, (batch, 3, 7), minval=-1, maxval=1)
    noise = jax.random.normal(k_noise, (batch, 3, 7))
    tau = jnp.concatenate([jnp.array([0.0, 1.0]), jax.random.uniform(k_tau, (batch - 2,))])  # both ends too

    got, metrics = jax.jit(flow.loss, static_argnums=1)(params, cfg, cond, actions, None, noise=noise, tau=tau)

    a, eps, t, c = (np.asarray(v, np.float64) for v in (actions, noise, tau, cond))
    noisy = t[:, None, None] * a + (1 - t[:, None, None]) * eps  # noise at tau = 0, data at tau = 1
    v = _np_velocity(params, cfg, c, noisy, t)
    want = np.mean(np.sum((v - (a - eps)) ** 2, axis=(1, 2)))
    # measured: the loss agrees to ~3e-6, single velocity entries to ~3e-4 (float32 rounding of
    # the fastest time-embedding angle, 2 pi tau / 4e-3, up to ~1.6e3 rad)
    np.testing.assert_allclose(float(got), want, rtol=2e-5)
    np.testing.assert_allclose(float(metrics["velocity_mse"]), want / (3 * 7), rtol=2e-5)
    np.testing.assert_allclose(
        flow.velocity(params, cfg, cond, jnp.asarray(noisy, jnp.float32), tau), v, rtol=1e-3, atol=1e-3
    )

    # with a key, the noise and tau are those draw_noise_and_tau makes from it
    key = jax.random.key(7)
    drawn_noise, drawn_tau = flow.draw_noise_and_tau(key, cfg, batch)
    from_key, _ = flow.loss(params, cfg, cond, actions, key)
    explicit, _ = flow.loss(params, cfg, cond, actions, None, noise=drawn_noise, tau=drawn_tau)
    np.testing.assert_allclose(float(from_key), float(explicit), rtol=1e-6)


def test_tau_distributions():
    n = 20_000
    uniform = flow.TAU_DISTRIBUTIONS["uniform"](jax.random.key(0), n)
    beta = flow.TAU_DISTRIBUTIONS["beta"](jax.random.key(1), n)
    assert uniform.shape == beta.shape == (n,) and uniform.dtype == beta.dtype == jnp.float32
    assert float(uniform.min()) >= 0.0 and float(uniform.max()) < 1.0
    assert float(beta.min()) >= 0.0 and float(beta.max()) <= 0.999
    # E[U] = 1/2; tau = 0.999 (1 - x), x ~ Beta(1.5, 1), E[x] = 0.6: E[tau] = 0.3996 (5 sigma ~ 0.01)
    np.testing.assert_allclose(float(uniform.mean()), 0.5, atol=0.01)
    np.testing.assert_allclose(float(beta.mean()), 0.999 * 0.4, atol=0.01)
    assert float(jnp.mean(beta < 0.5)) > 0.6  # the noisy end gets more weight (exactly 0.646)


# ---------------------------------------------------------------------------------------------
# Euler sampling


def test_euler_matches_closed_forms():
    n = 10
    x0 = jax.random.normal(jax.random.key(0), (64, 3))
    mu = jnp.array([0.5, -0.25, 0.1])
    integrate = jax.jit(flow.euler_integrate, static_argnums=(0, 2))

    # dx/dtau = -x: each step multiplies by (1 - 1/n)
    np.testing.assert_allclose(integrate(lambda x, t: -x, x0, n), (1 - 1 / n) ** n * x0, rtol=1e-5)
    # dx/dtau = 2 tau: a left Riemann sum, sum_k 2 (k/n) / n = (n - 1) / n; tau is [B]
    np.testing.assert_allclose(integrate(lambda x, t: 2 * t[:, None] * jnp.ones_like(x), x0, n), x0 + (n - 1) / n,
                               rtol=1e-5, atol=1e-6)
    # the flow to a single data point: its straight path is followed exactly, landing on mu
    to_point = lambda x, t: (mu - x) / (1 - t[:, None])  # noqa: E731
    np.testing.assert_allclose(integrate(to_point, x0, n), jnp.broadcast_to(mu, x0.shape), atol=2e-6)
    np.testing.assert_allclose(integrate(to_point, x0, 1), jnp.broadcast_to(mu, x0.shape), atol=2e-6)


def _gaussian_field(mean, std):
    """The exact marginal velocity of A_tau = tau A + (1 - tau) eps for A ~ N(mean, std^2), per dim:
    A_tau ~ N(tau mean, s^2(tau)), s^2 = tau^2 std^2 + (1 - tau)^2, v = mean + s'/s (x - tau mean)."""

    def velocity(x, tau):
        t = tau[:, None]
        var = t**2 * std**2 + (1 - t) ** 2
        return mean + (t * std**2 - (1 - t)) / var * (x - t * mean)

    return velocity


def _euler_std_ratio(std, n):
    """std(Euler_n sample) / std for the exact Gaussian field, in float64: a product of step gains."""
    gain = np.ones_like(std)
    for k in range(n):
        t = k / n
        gain *= 1 + (t * std**2 - (1 - t)) / (t**2 * std**2 + (1 - t) ** 2) / n
    return gain / std


def test_euler_with_the_exact_gaussian_field():
    mean = np.array([-0.5, 0.0, 0.3, 0.6])
    std = np.array([0.2, 0.35, 0.5, 1.0])
    x0 = jax.random.normal(jax.random.key(3), (200_000, 4))
    for n in (10, 400):
        x1 = np.asarray(flow.euler_integrate(_gaussian_field(jnp.asarray(mean), jnp.asarray(std)), x0, n))
        # the mean is exact under Euler for this field; sampling error of the mean < 0.01
        np.testing.assert_allclose(x1.mean(0), mean, atol=0.01)
        np.testing.assert_allclose(x1.std(0) / std, _euler_std_ratio(std, n) * np.asarray(x0.std(0)), rtol=1e-3)
    # 10 steps under-disperse by 12-23 % here; 400 steps land within 0.6 % of the target
    assert np.all(_euler_std_ratio(std, 10) < 0.88)
    np.testing.assert_allclose(x1.std(0), std, rtol=0.01)


def test_sample_is_euler_from_normal_noise():
    cond_dim, batch = 4, 5
    params = _perturbed(flow.init(jax.random.key(0), CFG, cond_dim), jax.random.key(1))
    cond = jax.random.normal(jax.random.key(2), (batch, cond_dim))
    key = jax.random.key(3)
    noise = jax.random.normal(key, (batch, CFG.horizon, CFG.action_dim))
    field = functools.partial(flow.velocity, params, CFG, cond)
    sample = jax.jit(flow.sample, static_argnums=(1, 4))
    got = sample(params, CFG, cond, key)  # n_steps = cfg.n_euler_steps = 10
    assert got.shape == (batch, 1, 7) and bool(jnp.all(jnp.isfinite(got)))
    np.testing.assert_allclose(got, flow.euler_integrate(field, noise, 10), rtol=1e-5, atol=1e-6)
    one_step = sample(params, CFG, cond, key, 1)
    np.testing.assert_allclose(one_step, noise + field(noise, jnp.zeros(batch)), rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(got - sample(params, CFG, cond, jax.random.key(4))))) > 1e-2


# ---------------------------------------------------------------------------------------------
# learning toy distributions (AdamW from arvla_jax.optim, a lax.scan over steps under one jit)


def _train(cfg, draw_batch, cond_dim, n_steps, lr=3e-3, seed=0):
    """Fit the head to `draw_batch(key) -> (cond [B, D], actions [B, H, A])`; returns the params."""
    k_init, k_steps = jax.random.split(jax.random.key(seed))
    params = flow.init(k_init, cfg, cond_dim)
    tx = optim.chain(
        optim.clip_by_global_norm(1.0),
        optim.adamw(optim.warmup_cosine_decay_schedule(0.0, lr, 50, n_steps, 0.05 * lr), weight_decay=1e-4),
    )
    grad_fn = jax.value_and_grad(flow.loss, has_aux=True)

    def step(carry, key):
        params, opt_state = carry
        k_data, k_loss = jax.random.split(key)
        cond, actions = draw_batch(k_data)
        (loss, _), grads = grad_fn(params, cfg, cond, actions, k_loss)
        updates, opt_state = tx.update(grads, opt_state, params)
        return (optim.apply_updates(params, updates), opt_state), loss

    @jax.jit
    def train(params):
        (params, _), losses = jax.lax.scan(step, (params, tx.init(params)), jax.random.split(k_steps, n_steps))
        return params, losses

    params, losses = train(params)
    assert bool(jnp.all(jnp.isfinite(losses)))
    assert float(jnp.mean(losses[-50:])) < float(jnp.mean(losses[:50]))
    return params


N_SAMPLES = 4096
BATCH = 256


def test_learns_a_7d_gaussian():
    cfg = dataclasses.replace(CFG, hidden=128, action_dim=7)
    mean = jnp.linspace(-0.5, 0.5, 7)
    std = jnp.linspace(0.2, 0.5, 7)
    draw = lambda k: (jnp.ones((BATCH, 1)), (mean + std * jax.random.normal(k, (BATCH, 7)))[:, None])  # noqa: E731
    params = _train(cfg, draw, 1, 1500)
    sample = jax.jit(flow.sample, static_argnums=(1, 4))
    cond = jnp.ones((N_SAMPLES, 1))
    mean, std = np.asarray(mean), np.asarray(std)

    x10 = np.asarray(sample(params, cfg, cond, jax.random.key(1)))[:, 0]  # the default 10 steps
    # sampling error of a mean: std / 64 < 0.008
    np.testing.assert_allclose(x10.mean(0), mean, atol=0.03)
    # 10 Euler steps shrink the spread even along the exact field (by _euler_std_ratio: 14-23 %
    # here); the learned field, smoother near tau = 1, lands within 0.07 of that ratio
    np.testing.assert_allclose(x10.std(0) / std, _euler_std_ratio(std, 10), atol=0.07)
    # with a fine step the learned distribution itself shows: variance within 20 % (std 10 %)
    x100 = np.asarray(sample(params, cfg, cond, jax.random.key(1), 100))[:, 0]
    np.testing.assert_allclose(x100.mean(0), mean, atol=0.03)
    np.testing.assert_allclose(x100.var(0) / std**2, 1.0, atol=0.2)


def test_learns_both_modes_of_a_bimodal_mixture():
    cfg = dataclasses.replace(CFG, hidden=128, action_dim=2)
    centre, spread = 0.6, 0.1

    def draw(key):
        k_mode, k_noise = jax.random.split(key)
        sign = jnp.where(jax.random.bernoulli(k_mode, 0.5, (BATCH, 1)), 1.0, -1.0)
        modes = sign * jnp.array([centre, 0.0])
        return jnp.ones((BATCH, 1)), (modes + spread * jax.random.normal(k_noise, (BATCH, 2)))[:, None]

    params = _train(cfg, draw, 1, 1500)
    x = np.asarray(flow.sample(params, cfg, jnp.ones((N_SAMPLES, 1)), jax.random.key(1)))[:, 0]
    upper, lower = x[x[:, 0] > 0, 0], x[x[:, 0] <= 0, 0]
    # each mode holds half the mass (binomial sd 0.008); a regression head would put it all at 0
    assert 0.4 < len(upper) / N_SAMPLES < 0.6
    # mode locations by median (the mean is pulled inwards by the few samples between the modes)
    np.testing.assert_allclose([np.median(upper), np.median(lower)], [centre, -centre], atol=0.1)
    # the data has 0.3 % of its mass in |x| < 0.3 (3 sigma from both modes); allow some leakage
    assert float(np.mean(np.abs(x[:, 0]) < 0.3)) < 0.15
    # the other axis: N(0, 0.1^2), which 10 Euler steps shrink (ratio 0.62 along the exact field)
    assert abs(x[:, 1].mean()) < 0.03 and 0.04 < x[:, 1].std() < 0.12


def test_learns_a_conditional_chunk():
    # two conditions, two different target chunks (H = 2): cond picks which one
    cfg = dataclasses.replace(CFG, hidden=128, horizon=2, action_dim=3)
    cond_table = jax.random.normal(jax.random.key(5), (2, 8))  # a fixed embedding per condition
    chunk_means = jnp.array([[[0.5, -0.5, 0.0], [0.4, -0.4, 0.1]], [[-0.5, 0.3, 0.6], [-0.6, 0.2, 0.5]]])

    def draw(key):
        k_which, k_noise = jax.random.split(key)
        which = jax.random.bernoulli(k_which, 0.5, (BATCH,)).astype(jnp.int32)
        return cond_table[which], chunk_means[which] + 0.05 * jax.random.normal(k_noise, (BATCH, 2, 3))

    params = _train(cfg, draw, 8, 1000)
    for which in (0, 1):
        cond = jnp.broadcast_to(cond_table[which], (1024, 8))
        x = np.asarray(flow.sample(params, cfg, cond, jax.random.key(10 + which)))
        np.testing.assert_allclose(x.mean(0), chunk_means[which], atol=0.05)
        assert float(x.std(0).max()) < 0.1


# ---------------------------------------------------------------------------------------------
# errors


@pytest.mark.parametrize(
    "which, shape, expected",
    [
        ("cond", (4, 3), "cond must be float32 [B, D=5]"),
        ("cond", (4,), "cond must be float32 [B, D=5]"),
        ("noisy", (4, 2, 7), "noisy_actions must be float32 [B=4, H=1, A=7]"),
        ("noisy", (3, 1, 7), "noisy_actions must be float32 [B=4, H=1, A=7]"),
        ("tau", (4, 1), "tau must be float32 [B=4]"),
        ("actions", (4, 7), "actions must be float32 [B=4, H=1, A=7]"),
    ],
)
def test_bad_shapes_raise(which, shape, expected):
    params = flow.init(jax.random.key(0), CFG, 5)
    args = {"cond": jnp.zeros((4, 5)), "noisy": jnp.zeros((4, 1, 7)), "tau": jnp.zeros(4)}
    args["actions"] = jnp.zeros((4, 1, 7))
    args[which] = jnp.zeros(shape)
    match = expected.replace("[", r"\[")
    with pytest.raises(ArvlaError, match=match):
        if which == "actions":
            flow.loss(params, CFG, args["cond"], args["actions"], jax.random.key(0))
        else:
            jax.jit(flow.velocity, static_argnums=1)(params, CFG, args["cond"], args["noisy"], args["tau"])


def test_config_and_argument_errors():
    with pytest.raises(ArvlaError, match="beta, uniform"):
        flow.FlowHeadConfig(tau_dist="logit_normal")
    with pytest.raises(ArvlaError, match="time_dim"):
        flow.FlowHeadConfig(time_dim=7)
    with pytest.raises(ArvlaError, match="horizon"):
        flow.FlowHeadConfig(horizon=0)
    params = flow.init(jax.random.key(0), CFG, 2)
    with pytest.raises(ArvlaError, match="PRNG key"):
        flow.loss(params, CFG, jnp.zeros((3, 2)), jnp.zeros((3, 1, 7)), None)
    with pytest.raises(ArvlaError, match="n_steps"):
        flow.sample(params, CFG, jnp.zeros((3, 2)), jax.random.key(0), n_steps=0)
    with pytest.raises(ArvlaError, match="H\\*A=14"):  # params from another config
        flow.sample(params, dataclasses.replace(CFG, horizon=2), jnp.zeros((3, 2)), jax.random.key(0))


# ---------------------------------------------------------------------------------------------
# the ARVLAT policy with head="flow"

PCFG = dataclasses.replace(policy.ARVLATConfig.tiny(), head="flow", action_horizon=3)
B = 4


def _policy_batch(cfg, batch, seed=0):
    k_img, k_prop, k_lang, k_act = jax.random.split(jax.random.key(seed), 4)
    s = cfg.image_size
    images = jax.random.randint(k_img, (batch, cfg.n_frames, cfg.n_cameras, s, s, 3), 0, 256).astype(jnp.uint8)
    proprio = jax.random.normal(k_prop, (batch, cfg.n_frames, cfg.proprio_dim))
    lang = jax.random.normal(k_lang, (batch, cfg.lang_dim))
    actions = jax.random.uniform(k_act, (batch, cfg.action_horizon, 7), minval=-0.8, maxval=0.8)
    return images, proprio, lang / jnp.linalg.norm(lang, axis=-1, keepdims=True), actions


@pytest.fixture(scope="module")
def flow_params():
    return policy.init(jax.random.key(0), PCFG)


def test_policy_flow_head_loss_grad_and_apply(flow_params):
    images, proprio, lang, target = _policy_batch(PCFG, B)
    assert "head_flow" in flow_params and "head_pos" not in flow_params
    assert "head_flow" not in policy.init(jax.random.key(0), policy.ARVLATConfig.tiny())
    grad_fn = jax.jit(jax.value_and_grad(policy.loss_fn, has_aux=True), static_argnames="cfg")
    (loss, metrics), grads = grad_fn(flow_params, PCFG, images, proprio, lang, target, key=jax.random.key(1))
    assert loss.shape == () and np.isfinite(float(loss)) and set(metrics) == {"loss", "velocity_mse"}
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    # the flow loss trains the trunk too, through h
    assert float(optim.global_norm(grads["encoder"])) > 0 and float(optim.global_norm(grads["head_flow"])) > 0

    # loss_fn = flow_loss on the feature apply returns (no dropout in the tiny config)
    _, h = policy.apply(flow_params, PCFG, images, proprio, lang, train=True, return_features=True)
    _, flow_key = jax.random.split(jax.random.key(1))
    np.testing.assert_allclose(float(policy.flow_loss(flow_params, PCFG, h, target, flow_key)[0]), float(loss),
                               rtol=1e-5)

    apply = jax.jit(policy.apply, static_argnames=("cfg", "n_rec", "train", "return_features"))
    chunk = jax.jit(policy.apply_chunk, static_argnames=("cfg", "n_rec"))
    key = jax.random.key(2)
    actions = apply(flow_params, PCFG, images, proprio, lang, key=key)
    chunk_actions = chunk(flow_params, PCFG, images, proprio, lang, key=key)
    assert actions.shape == (B, 7) and chunk_actions.shape == (B, 3, 7)
    assert bool(jnp.all(jnp.isfinite(chunk_actions))) and bool(jnp.all(jnp.abs(chunk_actions) <= 1.0))
    np.testing.assert_allclose(chunk_actions[:, 0], actions, rtol=1e-5, atol=1e-6)
    # no key: a fixed seed, the same actions every call; different keys give different samples
    no_key = apply(flow_params, PCFG, images, proprio, lang)
    np.testing.assert_array_equal(no_key, apply(flow_params, PCFG, images, proprio, lang))
    assert float(jnp.max(jnp.abs(actions - no_key))) > 1e-3
    with_h, h_eval = apply(flow_params, PCFG, images, proprio, lang, key=key, return_features=True)
    np.testing.assert_allclose(with_h, actions, rtol=1e-5, atol=1e-6)
    assert h_eval.shape == (B, PCFG.d_model)
    # early exit reaches the flow head too: tau = -1 stops every sample after one pass
    exit_cfg = dataclasses.replace(PCFG, early_exit_tau=-1.0)
    np.testing.assert_allclose(apply(flow_params, exit_cfg, images, proprio, lang, key=key),
                               apply(flow_params, PCFG, images, proprio, lang, key=key, n_rec=1), rtol=1e-5, atol=1e-6)


def test_policy_flow_horizon_one_takes_flat_targets():
    cfg = dataclasses.replace(PCFG, action_horizon=1)
    params = policy.init(jax.random.key(0), cfg)
    images, proprio, lang, target = _policy_batch(cfg, B)
    key = jax.random.key(3)
    chunked, _ = policy.loss_fn(params, cfg, images, proprio, lang, target, key=key)  # [B, 1, 7]
    flat, _ = policy.loss_fn(params, cfg, images, proprio, lang, target[:, 0], key=key)  # [B, 7]
    assert float(chunked) == float(flat)
    assert policy.apply(params, cfg, images, proprio, lang).shape == (B, 7)
    assert policy.apply_chunk(params, cfg, images, proprio, lang).shape == (B, 1, 7)


def test_policy_flow_errors(flow_params):
    images, proprio, lang, target = _policy_batch(PCFG, B)
    with pytest.raises(ArvlaError, match="key"):
        policy.loss_fn(flow_params, PCFG, images, proprio, lang, target)
    with pytest.raises(ArvlaError, match=r"\[B=4, H=3, 7\]"):
        policy.loss_fn(flow_params, PCFG, images, proprio, lang, target[:, 0], key=jax.random.key(0))
    with pytest.raises(ArvlaError, match="flow, tanh"):
        dataclasses.replace(PCFG, head="diffusion")
    tanh_chunk = dataclasses.replace(PCFG, head="tanh")  # action_horizon=3: the tanh heads' chunk
    assert policy.apply_chunk(policy.init(jax.random.key(0), tanh_chunk), tanh_chunk, images, proprio,
                              lang).shape == (B, 3, 7)
    with pytest.raises(ArvlaError, match="beta, uniform"):
        dataclasses.replace(PCFG, flow_tau_dist="cosine")
    tanh_cfg = policy.ARVLATConfig.tiny()
    assert policy.apply_chunk(policy.init(jax.random.key(0), tanh_cfg), tanh_cfg, images, proprio, lang).shape == (
        B, 1, 7)


def test_policy_flow_learns_two_conditions():
    # two instructions, two different target chunks: the head must tell them apart through h.
    # The trunk stays at its init (training it through conv gradients is slow on CPU); the head is
    # fitted with policy.flow_loss on the features apply returns, then sampled end to end.
    cfg = dataclasses.replace(PCFG, action_horizon=2)
    images, proprio, lang, _ = _policy_batch(cfg, 2, seed=1)
    images, proprio = jnp.repeat(images[:1], 2, 0), jnp.repeat(proprio[:1], 2, 0)  # only lang differs
    chunk_means = jnp.array([[[0.5] * 7, [0.4] * 7], [[-0.5] * 7, [-0.4] * 7]])  # [2, H, 7]
    params = policy.init(jax.random.key(0), cfg)
    _, h = policy.apply(params, cfg, images, proprio, lang, return_features=True)  # [2, d]

    n_steps = 800
    tx = optim.adamw(optim.warmup_cosine_decay_schedule(0.0, 3e-3, 50, n_steps, 1e-4), weight_decay=1e-4)

    def step(carry, key):
        head, opt_state = carry
        k_which, k_noise, k_loss = jax.random.split(key, 3)
        which = jax.random.bernoulli(k_which, 0.5, (BATCH,)).astype(jnp.int32)
        target = chunk_means[which] + 0.05 * jax.random.normal(k_noise, (BATCH, 2, 7))

        def loss_of(head):
            return policy.flow_loss({**params, "head_flow": head}, cfg, h[which], target, k_loss)[0]

        loss, grads = jax.value_and_grad(loss_of)(head)
        updates, opt_state = tx.update(grads, opt_state, head)
        return (optim.apply_updates(head, updates), opt_state), loss

    @jax.jit
    def train(head):
        (head, _), losses = jax.lax.scan(step, (head, tx.init(head)), jax.random.split(jax.random.key(1), n_steps))
        return head, losses

    head, losses = train(params["head_flow"])
    assert float(jnp.mean(losses[-50:])) < 0.5 * float(jnp.mean(losses[:50]))
    trained = {**params, "head_flow": head}
    reps = 64  # samples per condition, through the whole policy
    many = [jnp.tile(x, (reps,) + (1,) * (x.ndim - 1)) for x in (images, proprio, lang)]
    chunks = jax.jit(policy.apply_chunk, static_argnames="cfg")(trained, cfg, *many, key=jax.random.key(2))
    chunks = np.asarray(chunks).reshape(reps, 2, 2, 7)  # [rep, condition, H, 7]
    np.testing.assert_allclose(chunks.mean(0), chunk_means, atol=0.1)
    assert float(chunks.std(0).max()) < 0.15
