"""Action chunks: the tanh heads widened to H x 7, chunk targets that stop at the episode's end,
the loss over the chunk, and the two ways a chunk is executed (receding horizon, ACT's
temporal ensembling), each against a NumPy statement of what it must do."""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import agents, dagger, optim, policy
from arvla_jax import normalize as norm_lib
from arvla_jax.data import Episode, make_windowed_dataset, sample_batch
from arvla_jax.train import make_train_step
from envs.errors import ArvlaError

CFG = dataclasses.replace(policy.ARVLATConfig.tiny(), image_size=16, conv_channels=(8,), vision_dim=8, d_model=16,
                          n_layers=1, n_heads=2, proprio_hidden=8, lang_dim=8)


def _episode(n: int, first_action: float) -> Episode:
    rng = np.random.default_rng(n)
    return Episode(
        agentview_rgb=rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8),
        eye_in_hand_rgb=rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8),
        actions=np.repeat((first_action + np.arange(n, dtype=np.float32))[:, None] / 100, 7, 1),
        ee_pos=np.zeros((n, 3), np.float32), ee_ori=np.zeros((n, 4), np.float32),
        gripper_states=np.zeros((n, 2), np.float32), joint_states=np.zeros((n, 7), np.float32),
        rewards=np.zeros(n, np.float32), dones=np.zeros(n, np.uint8), success=True)


def test_chunk_targets_are_the_next_actions_and_repeat_the_episodes_last():
    ds = make_windowed_dataset([_episode(5, 0.0), _episode(4, 50.0)], n_frames=2)
    np.testing.assert_array_equal(ds.episode_last, [4] * 5 + [8] * 4)
    batch = sample_batch(jax.device_put(ds), jax.random.PRNGKey(0), 256, horizon=3)
    frames = np.asarray(batch["frame"])
    want = np.minimum(frames[:, None] + np.arange(3), np.where(frames < 5, 4, 8)[:, None])
    np.testing.assert_array_equal(np.asarray(batch["actions"]), np.asarray(ds.actions)[want])
    assert set(frames.tolist()) == set(range(9))


def test_tanh_chunk_heads_and_their_loss():
    cfg = dataclasses.replace(CFG, action_horizon=3)
    params = policy.init(jax.random.PRNGKey(1), cfg)
    assert params["head_pos"]["w"].shape[-1] == 9 and params["head_grip"]["w"].shape[-1] == 3
    assert policy.init(jax.random.PRNGKey(1), CFG)["head_pos"]["w"].shape[-1] == 3  # H = 1 as before
    rng = np.random.default_rng(0)
    images = jnp.asarray(rng.integers(0, 255, (4, cfg.n_frames, 2, 16, 16, 3)), jnp.uint8)
    proprio = jnp.asarray(rng.normal(size=(4, cfg.n_frames, 8)), jnp.float32)
    lang = jnp.asarray(rng.normal(size=(4, 8)), jnp.float32)
    chunk = policy.apply_chunk(params, cfg, images, proprio, lang)
    assert chunk.shape == (4, 3, 7)
    np.testing.assert_allclose(policy.apply(params, cfg, images, proprio, lang), chunk[:, 0], atol=1e-6)
    target = jnp.asarray(rng.uniform(-1, 1, (4, 3, 7)), jnp.float32)
    loss, _ = policy.loss_fn(params, cfg, images, proprio, lang, target)
    err = (np.asarray(chunk, np.float64) - np.asarray(target, np.float64)) ** 2
    want = np.mean(err[..., :3].sum(-1)) + np.mean(err[..., 3:6].sum(-1)) + 0.5 * np.mean(err[..., 6])
    assert float(loss) == pytest.approx(want, rel=1e-5)
    with pytest.raises(ArvlaError, match=r"H=3"):
        policy.loss_fn(params, cfg, images, proprio, lang, target[:, 0])


def test_a_chunk_policy_trains_on_a_windowed_dataset():
    cfg = dataclasses.replace(CFG, action_horizon=4)
    ds = jax.device_put(make_windowed_dataset([_episode(6, 0.0), _episode(5, 10.0)], n_frames=cfg.n_frames))
    opt = optim.adamw(1e-3)
    step = jax.jit(make_train_step(cfg, opt, 8))
    params = policy.init(jax.random.PRNGKey(0), cfg)
    state = opt.init(params)
    lang = jnp.zeros((1, 8), jnp.float32)
    losses = []
    for i in range(30):
        params, state, m = step(params, state, ds, lang, jax.random.PRNGKey(i))
        losses.append(float(m["loss"]))
    assert np.isfinite(losses).all() and np.mean(losses[-5:]) < np.mean(losses[:5])


# ------------------------------------------------------------------------------------------------
# execution: a fake chunk predictor whose chunk made at step t is [100 t + j for j < H]


def _fake_policy(monkeypatch, cfg):
    def apply_chunk(params, c, images, proprio, lang):
        t = proprio[0, -1, 0]  # the frame pushed last carries its step
        return (100.0 * t + jnp.arange(c.action_horizon, dtype=jnp.float32))[None, :, None] * jnp.ones(7)

    monkeypatch.setattr(policy, "apply_chunk", apply_chunk)
    monkeypatch.setattr(policy, "encode_images", lambda params, c, images: jnp.zeros(images.shape[:2] + (16,)))
    ident = norm_lib.ActionStats(-jnp.ones(7), jnp.ones(7), jnp.zeros(7, bool))
    frame = lambda obs: (jnp.zeros((2, 16, 16, 3), jnp.uint8), jnp.full(8, obs["t"], jnp.float32))  # noqa: E731
    return agents.policy_agent(None, cfg, ident, jnp.zeros(8), frame)


class _State:
    def __init__(self, t):
        self.obs = {"t": jnp.float32(t)}


def _executed(agent, n):
    carry = agent.init(_State(0))
    out = []
    for t in range(n):
        action, carry, _ = agent.act(carry, _State(t), None)
        out.append(float(action[0]))
    return np.array(out)


def test_receding_horizon_executes_the_first_k_of_each_chunk(monkeypatch):
    cfg = dataclasses.replace(CFG, action_horizon=3, chunk_exec="receding", chunk_steps=2)
    np.testing.assert_array_equal(_executed(_fake_policy(monkeypatch, cfg), 6), [0, 1, 200, 201, 400, 401])
    cfg = dataclasses.replace(cfg, chunk_steps=0)  # 0: the whole chunk
    np.testing.assert_array_equal(_executed(_fake_policy(monkeypatch, cfg), 6), [0, 1, 2, 300, 301, 302])


def test_temporal_ensembling_is_acts_weighted_mean(monkeypatch):
    h, m = 3, 0.5
    cfg = dataclasses.replace(CFG, action_horizon=h, chunk_exec="ensemble", ensemble_m=m)
    got = _executed(_fake_policy(monkeypatch, cfg), 6)
    want = []
    for t in range(6):
        made = range(max(0, t - h + 1), t + 1)  # steps whose chunk covers t, oldest first
        preds = np.array([100.0 * s + (t - s) for s in made])
        w = np.exp(-m * np.arange(len(preds)))  # w_i = exp(-m i), i = 0 the oldest
        want.append(np.sum(w * preds) / np.sum(w))
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_chunk_settings_are_checked():
    with pytest.raises(ArvlaError, match="chunk execution"):
        dataclasses.replace(CFG, action_horizon=2, chunk_exec="nope")
    with pytest.raises(ArvlaError, match="chunk_steps"):
        dataclasses.replace(CFG, action_horizon=2, chunk_steps=3)


def test_dagger_buffer_chunks_stop_at_each_episodes_last_counted_step():
    frames = dagger.RoundFrames(images=jnp.zeros((8, 2, 2, 2, 3), jnp.uint8), proprio=jnp.zeros((8, 8)),
                                actions=jnp.arange(8, dtype=jnp.float32)[:, None] * jnp.ones(7),
                                task_id=jnp.zeros(8, jnp.int32),
                                valid=jnp.asarray([1, 1, 0, 0, 1, 1, 1, 0], bool))
    buf = dagger.append_round(dagger.empty_buffer(2, 8, (2, 2, 2, 3), 2), jnp.int32(1), frames, 4)
    np.testing.assert_array_equal(np.asarray(buf.episode_last[8:]), [9, 9, 9, 9, 14, 14, 14, 14])


class _ObsState(NamedTuple):  # a pytree, so `act` can be jitted
    obs: dict


def _frames(t):  # a different pair of camera images and proprio at every step
    rng = np.random.default_rng(t)
    return {"images": jnp.asarray(rng.integers(0, 255, (2, 16, 16, 3)), jnp.uint8),
            "proprio": jnp.asarray(rng.normal(size=8), jnp.float32)}


@pytest.mark.parametrize("horizon, exec_", [(1, "receding"), (3, "receding"), (3, "ensemble")])
def test_the_agent_keeps_encoded_frames_and_acts_as_on_the_image_window(horizon, exec_):
    """The agent's window holds each frame's features, encoded once as it enters; its actions equal
    the policy's chunks on the window of the last K frames' images (the first frame repeated before
    the episode), executed as `chunk_exec` says."""
    k, m = 3, 0.5
    cfg = dataclasses.replace(CFG, action_horizon=horizon, chunk_exec=exec_, n_frames=k, ensemble_m=m)
    params = policy.init(jax.random.PRNGKey(3), cfg)
    stats = norm_lib.ActionStats(-2 * jnp.ones(7), 3 * jnp.ones(7), jnp.zeros(7, bool))
    lang = jnp.linspace(-1, 1, 8)
    agent = agents.policy_agent(params, cfg, stats, lang, lambda obs: (obs["images"], obs["proprio"]))
    state = lambda t: _ObsState(_frames(t))  # noqa: E731
    carry, act = agent.init(state(0)), jax.jit(agent.act)
    window = carry if horizon == 1 else carry[0]
    assert window[0].shape == (k, 2 * cfg.vision_dim) and window[0].dtype == jnp.float32  # features, not images
    chunks = []  # the chunk the policy makes at step t on the images of frames t-K+1 .. t
    for t in range(6):
        action, carry, _ = act(carry, state(t), None)
        frames = [_frames(max(0, s)) for s in range(t - k + 1, t + 1)]
        chunks.append(np.asarray(agents.policy_chunk(params, cfg, stats, jnp.stack([f["images"] for f in frames]),
                                                     jnp.stack([f["proprio"] for f in frames]), lang)))
        if exec_ == "receding":
            want = chunks[t - t % horizon][t % horizon]
        else:
            made = range(max(0, t - horizon + 1), t + 1)  # oldest first, weight exp(-m i)
            w = np.exp(-m * np.arange(len(made)))
            want = sum(wi * chunks[s][t - s] for wi, s in zip(w, made)) / np.sum(w)
        np.testing.assert_allclose(action, want, rtol=1e-5, atol=1e-5)
