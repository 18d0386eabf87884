"""The stacked ablation runs resume only on the demos they started with (as `train.train` does)."""

import dataclasses
import os

import jax.numpy as jnp
import pytest

from arvla_jax import spin_train
from arvla_jax.experiments import ablation
from arvla_jax.language import get_encoder
from arvla_jax.policy import ARVLATConfig
from arvla_jax.train import TrainConfig
from envs.errors import ArvlaError
from tests.test_spin_train import _episodes

CFG = dataclasses.replace(ARVLATConfig.tiny(), image_size=16, conv_channels=(8, 8), vision_dim=16, d_model=32,
                          n_heads=2, n_layers=1, n_frames=2, vision_pool="spatial_softmax")
TRAIN = TrainConfig(steps=1, batch_size=4, warmup_steps=0, log_every=1, ckpt_every=1)


def _train(run_dir, episodes):
    return ablation.train_stacked(str(run_dir), episodes, policy_cfg=CFG, train_cfg=TRAIN,
                                  spin=spin_train.SpinTrainConfig.tiny(), runs=[("full", 0, ())],
                                  instructions=["pick it"], task_name="libero_spatial/0", encoder=get_encoder("hash"),
                                  progress=False)


def _stand_in_step(policy_cfg, spin, optimizer, batch_size, mesh=None):
    """A step that changes nothing: only the checkpoint and its resume check are under test, and
    the real SpinVLA step takes long to compile."""
    def step(params, opt_state, ds, text_emb, reg, key):
        return params, opt_state, {"loss": jnp.float32(0.0)}

    return step


def test_a_resume_on_other_demos_is_refused_naming_the_demo_set(tmp_path, monkeypatch):
    monkeypatch.setattr(spin_train, "make_spin_train_step", _stand_in_step)
    _train(tmp_path, _episodes(4, seed=0))
    before = sorted(os.listdir(tmp_path / "stacked"))
    with pytest.raises(ArvlaError, match=r"trained on other data(.|\n)*demo_set\.blake2b"):
        _train(tmp_path, _episodes(4, seed=1))
    assert sorted(os.listdir(tmp_path / "stacked")) == before  # the refused resume wrote nothing
