"""Training: the one loop resumes bit-for-bit, the jitted step learns, checkpoints resume where
they stopped, a changed config is refused and leaves the run as it was."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import optim
from arvla_jax.data import Episode
from envs.errors import ArvlaError
from arvla_jax.language import get_encoder
from arvla_jax.policy import ARVLATConfig
from arvla_jax import policy as policy_lib
from arvla_jax.runs import load_run
from arvla_jax.train import (CheckpointSpec, LogSpec, TrainConfig, load_policy, restore, run_config, train,
                             train_loop)

CFG = dataclasses.replace(ARVLATConfig.tiny(), image_size=16, conv_channels=(8, 8), vision_dim=16, d_model=32,
                          n_heads=2, n_layers=1, vision_pool="spatial_softmax")


def _toy_step(optimizer):
    """A pure-JAX step (no env, compiles in well under a second): noisy regression of w on a target."""

    @jax.jit
    def step(params, opt_state, target, key):
        noise = jax.random.normal(key, target.shape)

        def loss(p):
            return jnp.mean((p["w"] - target - 0.1 * noise) ** 2)

        value, grads = jax.value_and_grad(loss)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optim.apply_updates(params, updates), opt_state, {"loss": value, "grad_norm": optim.global_norm(grads)}

    return step


def _toy_run(directory, steps, config=None, target=(0.0, 1.0, 2.0)):
    os.makedirs(directory, exist_ok=True)
    optimizer = optim.adamw(0.1, weight_decay=0.01)
    params = {"w": jnp.zeros(3)}
    ckpt = CheckpointSpec(os.path.join(directory, "ckpt"), config or {"toy": 1}, {"note": "toy"}, every=2)
    log = LogSpec(2, os.path.join(directory, "log.jsonl"), bar=None)
    key = jax.random.PRNGKey(7)
    state = restore(ckpt, params, optimizer.init(params))
    return train_loop(_toy_step(optimizer), state, (jnp.asarray(target, jnp.float32),), steps=steps,
                      key_for=lambda s: jax.random.fold_in(key, s), log=log, ckpt=ckpt, progress=False)


def _log_lines(directory):
    return [json.loads(line) for line in open(os.path.join(directory, "log.jsonl"))]


def _same_bits(a, b):
    return all(jax.tree.leaves(jax.tree.map(lambda x, y: np.asarray(x).tobytes() == np.asarray(y).tobytes(), a, b)))


def test_resumed_loop_equals_an_uninterrupted_one_bit_for_bit(tmp_path):
    whole_dir, split_dir = str(tmp_path / "whole"), str(tmp_path / "split")
    whole = _toy_run(whole_dir, 6)
    assert whole.n_steps == 6 and whole.state.step == 6 and whole.compile_s > 0
    first = _toy_run(split_dir, 3)
    assert first.n_steps == 3 and ckpt_lib.latest_step(os.path.join(split_dir, "ckpt")) == 3  # the last step is saved
    second = _toy_run(split_dir, 6)
    assert second.n_steps == 3 and second.state.step == 6
    assert _same_bits(whole.state.params, second.state.params)
    assert _same_bits(whole.state.opt_state, second.state.opt_state)
    assert whole.final == second.final and set(whole.final) == {"loss", "grad_norm"}
    assert [r["step"] for r in _log_lines(whole_dir)] == [2, 4, 6]
    assert [r["step"] for r in _log_lines(split_dir)] == [2, 3, 4, 6]
    assert _log_lines(whole_dir)[1:] == [r for r in _log_lines(split_dir) if r["step"] in (4, 6)]
    _, params, _, config, extras = ckpt_lib.load_checkpoint(os.path.join(split_dir, "ckpt"))
    assert config == {"toy": 1} and extras == {"note": "toy"} and _same_bits(params, whole.state.params)
    # Nothing left to do: no compile, no step, no file touched.
    done = _toy_run(split_dir, 6)
    assert (done.n_steps, done.final, done.compile_s, done.wall_s) == (0, {}, 0.0, 0.0)
    assert done.samples_per_s(8) is None and _same_bits(done.state.params, whole.state.params)
    assert [r["step"] for r in _log_lines(split_dir)] == [2, 3, 4, 6]


def _empty_metadata(step_dir, item="params"):
    (step_dir / item / "_METADATA").write_text("")  # what a bad disk or a partial copy leaves


def test_resume_past_a_damaged_step_logs_each_step_once(tmp_path):
    whole = _toy_run(str(tmp_path / "whole"), 6)
    run = tmp_path / "split"
    _toy_run(str(run), 4)
    _empty_metadata(run / "ckpt" / "4")
    with open(run / "log.jsonl", "a") as f:
        f.write('{"step": 5, "lo')  # a kill mid-write
    with pytest.warns(ckpt_lib.DamagedCheckpointWarning, match=r"step 4 .*could not be read back.*using step 2"):
        resumed = _toy_run(str(run), 6)
    assert resumed.n_steps == 4 and _same_bits(resumed.state.params, whole.state.params)
    assert ckpt_lib.all_steps(run / "ckpt") == [2, 4, 6] and (run / "ckpt" / "4.damaged").is_dir()
    # steps 3-4 were redone: their rows replace the first run's, one row per step
    assert _log_lines(str(run)) == _log_lines(str(tmp_path / "whole"))


def test_loop_refuses_another_config_before_writing(tmp_path):
    run = str(tmp_path)
    _toy_run(run, 4)
    steps, log = ckpt_lib.all_steps(os.path.join(run, "ckpt")), open(os.path.join(run, "log.jsonl")).read()
    with pytest.raises(ArvlaError, match="toy"):
        _toy_run(run, 8, config={"toy": 2})
    assert ckpt_lib.all_steps(os.path.join(run, "ckpt")) == steps
    assert open(os.path.join(run, "log.jsonl")).read() == log


def test_loop_stops_on_a_non_finite_loss_after_logging_it(tmp_path):
    run = str(tmp_path)
    with pytest.raises(FloatingPointError, match="training diverged at step 2"):
        _toy_run(run, 6, target=(0.0, float("nan"), 2.0))
    assert [r["step"] for r in _log_lines(run)] == [2] and not np.isfinite(_log_lines(run)[0]["loss"])
    assert ckpt_lib.latest_step(os.path.join(run, "ckpt")) is None  # a diverged state is never saved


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


def _train(run_dir, steps, policy_cfg=CFG, episodes=None):
    episodes = _episodes() if episodes is None else episodes
    tcfg = TrainConfig(steps=steps, batch_size=8, warmup_steps=5, log_every=5, ckpt_every=10)
    return train(str(run_dir), episodes, policy_cfg=policy_cfg, train_cfg=tcfg, instructions=["do it"],
                 task_ids=[0] * len(episodes), task_names=["t"], encoder=get_encoder("hash"), progress=False)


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
    assert (first["start_step"], first["steps_run"], second["start_step"], second["steps_run"]) == (0, 10, 10, 10)
    assert np.isfinite(second["final"]["loss"]) and second["samples_per_s"] > 0
    # A finished run returns at once: no step, no compile, samples_per_s None.
    third = _train(tmp_path, 20)
    assert third["final"] == {} and third["samples_per_s"] is None and third["compile_s"] == 0.0
    assert (third["start_step"], third["steps_run"]) == (20, 0)
    assert [json.loads(line)["step"] for line in open(third["log"])] == [5, 10, 15, 20]


def test_resuming_with_another_policy_config_or_demo_set_is_refused(tmp_path):
    _train(tmp_path, 10)
    before = {name: open(tmp_path / name).read() for name in ("run_config.json", "train_log.jsonl")}
    steps = ckpt_lib.all_steps(tmp_path / "checkpoints")
    with pytest.raises(ArvlaError, match="d_model"):
        _train(tmp_path, 20, dataclasses.replace(CFG, d_model=64))
    # Other demos (here: one episode fewer, so other action statistics) are refused too, naming both.
    with pytest.raises(ArvlaError, match="trained on other data") as err:
        _train(tmp_path, 20, episodes=_episodes()[:2])
    msg = str(err.value)
    assert "action_stats.p01: expected [" in msg and "action_stats.passthrough" not in msg
    assert "demo_set.n_episodes: expected 2, checkpoint has 3" in msg and "demo_set.blake2b" in msg
    # The refused runs left everything as it was: its config file, its log, its checkpoints.
    assert {name: open(tmp_path / name).read() for name in before} == before
    assert ckpt_lib.all_steps(tmp_path / "checkpoints") == steps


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


def _saved_policy_run(run_dir):
    """A run directory with checkpoints at steps 1 and 2 (no training: saved from the initial params)."""
    from_init = policy_lib.init(jax.random.PRNGKey(0), CFG)
    config = run_config(CFG, ["t"], "hash")
    stats = {"p01": [-1.0] * 7, "p99": [1.0] * 7, "passthrough": [6]}
    for step in (1, 2):
        params = jax.tree.map(lambda x: x + step, from_init)
        ckpt_lib.save_checkpoint(run_dir / "checkpoints", step, params=params, opt_state={"mu": params}, config=config,
                                 extras={"action_stats": stats, "instructions": ["do it"]})
    with open(run_dir / "run_config.json", "w") as f:
        json.dump(config, f)
    return from_init


def test_eval_reads_params_only_and_falls_back_past_damaged_params(tmp_path):
    from_init = _saved_policy_run(tmp_path)

    def offset(params):  # which step's parameters these are: the initial ones plus the step
        return float(np.mean(np.asarray(jax.tree.leaves(params)[0]) - np.asarray(jax.tree.leaves(from_init)[0])))

    _empty_metadata(tmp_path / "checkpoints" / "2", "opt_state")
    run = load_run(str(tmp_path))  # the optimizer state is not read
    assert run.extras["instructions"] == ["do it"] and offset(run.params) == pytest.approx(2.0)
    _empty_metadata(tmp_path / "checkpoints" / "2", "params")
    with pytest.warns(ckpt_lib.DamagedCheckpointWarning, match=r"step 2 .*using step 1"):
        params, _, _, _ = load_policy(str(tmp_path), CFG)
    assert offset(params) == pytest.approx(1.0)
