"""Training: the jitted step learns, checkpoints resume where they stopped, a changed config is refused."""

import dataclasses
import json

import numpy as np
import pytest

from arvla_jax.data import Episode
from envs.errors import ArvlaError
from arvla_jax.language import get_encoder
from arvla_jax.policy import ARVLATConfig
from arvla_jax.train import TrainConfig, load_policy, train

CFG = dataclasses.replace(ARVLATConfig.tiny(), image_size=16, conv_channels=(8, 8), vision_dim=16, d_model=32,
                          n_heads=2, n_layers=1, vision_pool="spatial_softmax")


def _episodes(n=3, T=12, seed=0):
    rng = np.random.default_rng(seed)
    eps = []
    for _ in range(n):
        eps.append(Episode(
            actions=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
            agentview_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
            eye_in_hand_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
            ee_pos=rng.normal(size=(T, 3)).astype(np.float32),
            ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
            gripper_states=np.full((T, 2), 0.02, np.float32), joint_states=np.zeros((T, 7), np.float32),
            rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True))
    return eps


def _train(run_dir, steps, policy_cfg=CFG):
    tcfg = TrainConfig(steps=steps, batch_size=8, warmup_steps=5, log_every=5, ckpt_every=10)
    return train(str(run_dir), _episodes(), policy_cfg=policy_cfg, train_cfg=tcfg, instructions=["do it"],
                 task_ids=[0, 0, 0], task_names=["t"], encoder=get_encoder("hash"), progress=False)


def test_train_logs_checkpoints_and_resumes(tmp_path):
    first = _train(tmp_path, 10)
    log = [json.loads(line) for line in open(first["log"])]
    assert [r["step"] for r in log] == [5, 10] and all(np.isfinite(r["loss"]) for r in log)
    params, stats, extras, config = load_policy(str(tmp_path), CFG)
    assert extras["instructions"] == ["do it"] and config["tasks"] == ["t"]
    # Training longer resumes from step 10 instead of starting over.
    second = _train(tmp_path, 20)
    log = [json.loads(line) for line in open(second["log"])]
    assert [r["step"] for r in log] == [5, 10, 15, 20]
    assert np.isfinite(second["final"]["loss"]) and second["samples_per_s"] > 0


def test_resuming_with_another_policy_config_is_refused(tmp_path):
    _train(tmp_path, 10)
    with pytest.raises(ArvlaError, match="d_model"):
        _train(tmp_path, 20, dataclasses.replace(CFG, d_model=64))


def test_six_joint_policy_trains_on_joint_proprio(tmp_path):
    """An SO-101-shaped run: 6-D absolute joint targets, joint proprio, no passthrough dimension."""
    eps = _episodes()
    rng = np.random.default_rng(1)
    for e in eps:
        e.actions = rng.uniform(-1.5, 1.5, (e.num_steps, 6)).astype(np.float32)
        e.joint_states = rng.uniform(-1.5, 1.5, (e.num_steps, 6)).astype(np.float32)
    cfg = dataclasses.replace(CFG, action_dim=6, proprio_dim=6)
    tcfg = TrainConfig(steps=4, batch_size=8, warmup_steps=2, log_every=2, ckpt_every=4)
    summary = train(str(tmp_path), eps, policy_cfg=cfg, train_cfg=tcfg, instructions=["stack"], task_ids=[0, 0, 0],
                    task_names=["so101/stack"], encoder=get_encoder("hash"), progress=False, proprio="joints")
    assert np.isfinite(summary["final"]["loss"])
    params, stats, _, _ = load_policy(str(tmp_path), cfg)
    assert params["head_act"]["w"].shape[-1] == 6 and not bool(np.any(np.asarray(stats.passthrough)))
