"""SpinVLA's one jitted train step: eq. 6 as weighted, traced terms; switches; train/load/resume."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import augment, optim
from arvla_jax import policy as policy_lib
from arvla_jax import spin_train
from arvla_jax.data import Episode, make_windowed_dataset
from envs.errors import ArvlaError
from arvla_jax.language import get_encoder
from arvla_jax.policy import ARVLATConfig
from arvla_jax.train import TrainConfig, load_policy, train

CFG = dataclasses.replace(ARVLATConfig.tiny(), image_size=16, conv_channels=(8, 8), vision_dim=16, d_model=32,
                          n_heads=2, n_layers=1, n_frames=2, vision_pool="spatial_softmax")
SPIN = dataclasses.replace(spin_train.SpinTrainConfig.tiny(), traj_batch=2, traj_len=6)


def _episodes(n=4, seed=0):
    """Demos of different lengths whose actions follow one smooth pattern plus noise."""
    rng = np.random.default_rng(seed)
    eps = []
    for i in range(n):
        T = 10 + 2 * i
        t = np.linspace(0, 1, T)[:, None]
        actions = np.tanh(np.sin(2 * np.pi * t + np.arange(7)) + 0.1 * rng.normal(size=(T, 7))).astype(np.float32)
        eps.append(Episode(
            actions=actions,
            agentview_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
            eye_in_hand_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
            ee_pos=rng.normal(size=(T, 3)).astype(np.float32),
            ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
            gripper_states=np.full((T, 2), 0.02, np.float32), joint_states=np.zeros((T, 7), np.float32),
            rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True))
    return eps


@pytest.fixture(scope="module")
def setup():
    eps = _episodes()
    ds = jax.device_put(make_windowed_dataset(eps, n_frames=CFG.n_frames))
    texts, table, counts = augment.paraphrase_table(["do it"], {"do it": ["please do it", "go do it"]})
    text_emb = jnp.asarray(get_encoder("hash").encode(texts), jnp.float32)
    reg, bank = spin_train.prepare([e.actions for e in eps], table, counts, SPIN)
    params = spin_train.init_params(jax.random.PRNGKey(0), CFG, SPIN)
    sgd = optim.scale_by_learning_rate(0.1)
    step = jax.jit(spin_train.make_spin_train_step(CFG, SPIN, sgd, batch_size=8))
    return dict(eps=eps, ds=ds, text_emb=text_emb, reg=reg, bank=bank, params=params, opt=sgd, step=step)


def test_loss_is_eq6_with_traced_weights_and_one_compile(setup):
    s = setup
    opt_state = s["opt"].init(s["params"])
    key = jax.random.PRNGKey(3)
    w = np.array([0.2, 0.1, 0.07], np.float32)
    _, _, m = s["step"](s["params"], opt_state, s["ds"], s["text_emb"], s["reg"]._replace(weights=jnp.asarray(w)), key)
    m = {k: float(v) for k, v in m.items()}
    assert all(np.isfinite(v) for v in m.values()), m
    want = m["bc_loss"] + w[0] * m["infonce_loss"] + w[1] * m["consist_loss"] + w[2] * m["temporal_loss"]
    np.testing.assert_allclose(m["loss"], want, rtol=1e-5)
    assert m["infonce_loss"] > 0 and m["consist_loss"] > 0 and m["temporal_loss"] > 0
    # The same batch (same key) with every lambda at 0: the loss is exactly the BC term.
    _, _, m0 = s["step"](s["params"], opt_state, s["ds"], s["text_emb"], s["reg"]._replace(weights=jnp.zeros(3)), key)
    assert float(m0["loss"]) == pytest.approx(float(m0["bc_loss"]), rel=1e-6)
    assert float(m0["bc_loss"]) == pytest.approx(m["bc_loss"], rel=1e-6)
    assert s["step"]._cache_size() == 1  # the lambdas are arguments: one compiled step serves every ablation row


def test_contrastive_head_learns_only_through_infonce(setup):
    s = setup
    opt_state = s["opt"].init(s["params"])
    key = jax.random.PRNGKey(4)
    head0 = s["params"]["contrastive"]
    off, _, _ = s["step"](s["params"], opt_state, s["ds"], s["text_emb"],
                          s["reg"]._replace(weights=jnp.asarray([0.0, 0.1, 0.07])), key)
    on, _, _ = s["step"](s["params"], opt_state, s["ds"], s["text_emb"],
                         s["reg"]._replace(weights=jnp.asarray([0.2, 0.1, 0.07])), key)
    same = jax.tree.map(lambda a, b: bool(jnp.all(a == b)), head0, off["contrastive"])
    assert all(jax.tree.leaves(same))  # plain SGD, zero gradient: untouched
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), head0, on["contrastive"])
    assert max(jax.tree.leaves(moved)) > 1e-6
    # the consistency/temporal terms reach the policy: its update differs when they are on
    no_reg, _, _ = s["step"](s["params"], opt_state, s["ds"], s["text_emb"], s["reg"]._replace(weights=jnp.zeros(3)),
                             key)
    diff = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), no_reg["policy"], off["policy"])
    assert max(jax.tree.leaves(diff)) > 1e-7


def test_static_switch_removes_a_term(setup):
    s = setup
    cfg = dataclasses.replace(SPIN, reg=dataclasses.replace(SPIN.reg, use_infonce=False, use_temporal=False))
    step = jax.jit(spin_train.make_spin_train_step(CFG, cfg, s["opt"], batch_size=8))
    reg = s["reg"]._replace(weights=jnp.asarray(spin_train.weights_of(cfg.reg)))
    _, _, m = step(s["params"], s["opt"].init(s["params"]), s["ds"], s["text_emb"], reg, jax.random.PRNGKey(5))
    assert "infonce_loss" not in m and "temporal_loss" not in m
    np.testing.assert_allclose(float(m["loss"]), float(m["bc_loss"]) + 0.1 * float(m["consist_loss"]), rtol=1e-5)
    assert spin_train.weights_of(cfg.reg).tolist() == pytest.approx([0.0, 0.1, 0.0])


def test_action_chunks_train_every_step_of_the_chunk(setup):
    """With action_horizon H > 1 the BC term covers the whole chunk (as `arvla train`'s), so the
    heads' outputs for later steps of the chunk learn too; the regularizers still read first actions."""
    s = setup
    cfg = dataclasses.replace(CFG, action_horizon=4, chunk_exec="ensemble")
    params = spin_train.init_params(jax.random.PRNGKey(0), cfg, SPIN)
    step = jax.jit(spin_train.make_spin_train_step(cfg, SPIN, s["opt"], batch_size=8))
    w = jnp.asarray([0.2, 0.1, 0.07])
    new, _, m = step(params, s["opt"].init(params), s["ds"], s["text_emb"], s["reg"]._replace(weights=w),
                     jax.random.PRNGKey(6))
    assert all(np.isfinite(float(v)) for v in m.values()), m
    assert m["consist_loss"] > 0 and m["temporal_loss"] > 0
    moved = np.abs(np.asarray(new["policy"]["head_grip"]["b"]) - np.asarray(params["policy"]["head_grip"]["b"]))
    assert moved.shape == (4,) and np.all(moved[1:] > 1e-7), moved  # one gripper output per chunk step


def test_trajectory_frames_span_each_demo(setup):
    reg = setup["reg"]
    frames = np.asarray(spin_train.trajectory_frames(reg, jax.random.PRNGKey(0), 16, SPIN.traj_len))
    starts, lens = np.asarray(reg.ep_start), np.asarray(reg.ep_len)
    ep = np.asarray(reg.frame_episode)[frames[:, 0]]
    np.testing.assert_array_equal(frames[:, 0], starts[ep])
    np.testing.assert_array_equal(frames[:, -1], starts[ep] + lens[ep] - 1)
    assert np.all(np.diff(frames, axis=1) >= 0)
    assert np.all(np.asarray(reg.frame_episode)[frames] == ep[:, None])  # never crosses into another demo
    # the mean velocity is that of the demos resampled to the bank's grid
    assert tuple(reg.mean_velocity.shape) == (SPIN.traj_len - 1, 7)
    assert tuple(reg.basis.shape)[0] == SPIN.traj_len * 7


def _train(run_dir, steps, spin=SPIN):
    tcfg = TrainConfig(steps=steps, batch_size=8, warmup_steps=2, log_every=2, ckpt_every=4)
    return train(str(run_dir), _episodes(), policy_cfg=CFG, train_cfg=tcfg, instructions=["do it"],
                 task_ids=[0] * 4, task_names=["t"], encoder=get_encoder("hash"), progress=False, spin=spin)


def test_train_with_spinvla_checkpoints_loads_and_refuses_another_config(tmp_path):
    summary = _train(tmp_path, 4)
    final = summary["final"]
    assert {"bc_loss", "infonce_loss", "consist_loss", "temporal_loss"} <= set(final)
    assert all(np.isfinite(v) for v in final.values())
    params, stats, extras, config = load_policy(str(tmp_path), CFG, expected_config=None)
    assert "spinvla" in config and set(params) == set(policy_lib.init(jax.random.PRNGKey(0), CFG))
    ep = _episodes(1)[0]
    images = jnp.stack([ep.agentview_rgb[:2], ep.eye_in_hand_rgb[:2]], 1)[None]  # [1, K, C, H, W, 3]
    out = policy_lib.apply(params, CFG, images, jnp.zeros((1, 2, 8)), jnp.zeros((1, CFG.lang_dim)))
    assert out.shape == (1, 7) and bool(jnp.all(jnp.isfinite(out)))
    other = dataclasses.replace(SPIN, reg=dataclasses.replace(SPIN.reg, lambda_consist=0.5))
    run_config = (tmp_path / "run_config.json").read_text()
    banks = sorted(p.name for p in tmp_path.glob("spectral_bank_*.npz"))
    with pytest.raises(ArvlaError, match="lambda_consist"):
        _train(tmp_path, 8, spin=other)
    # refused before anything is written: the run's config and its bank cache are as they were
    assert (tmp_path / "run_config.json").read_text() == run_config
    assert sorted(p.name for p in tmp_path.glob("spectral_bank_*.npz")) == banks
