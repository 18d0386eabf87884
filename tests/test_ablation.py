"""Ablation and LoRA adaptation: row configs, Table 2 numbers, spectral LoRA keeps the head in its subspace."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import cli
from arvla_jax import lora as lora_lib, spin_train
from arvla_jax import normalize as norm_lib
from arvla_jax.experiments import ablation
from arvla_jax import policy as policy_lib
from arvla_jax.policy import ARVLATConfig
from envs.errors import ArvlaError
from tests.test_spin_train import _episodes as _spin_episodes

CFG = dataclasses.replace(ARVLATConfig.tiny(), image_size=16, conv_channels=(8, 8), vision_dim=16, d_model=32,
                          n_heads=2, n_layers=1, n_frames=2, vision_pool="spatial_softmax")


def test_rows_zero_exactly_their_lambdas_and_share_the_graph():
    spin = spin_train.SpinTrainConfig.tiny()
    for key, _, zeroed in ablation.ABLATION_ROWS:
        cfg = ablation.row_config(spin, zeroed).reg
        assert cfg.use_infonce and cfg.use_consist and cfg.use_temporal  # same compiled step for every row
        w = spin_train.weights_of(cfg)
        want = [0.0 if n in zeroed else getattr(spin.reg, n)
                for n in ("lambda_infonce", "lambda_consist", "lambda_temporal")]
        np.testing.assert_allclose(w, want, rtol=1e-7, err_msg=key)
    assert spin_train.weights_of(ablation.row_config(spin, ablation.ABLATION_ROWS[0][2]).reg).tolist() == \
        pytest.approx([0.2, 0.1, 0.07])


def test_table_is_mean_and_sample_std_over_seeds():
    rates = {("full", "none"): [0.5, 0.6, 0.7], ("full", "color"): [0.2, 0.2, 0.5],
             ("no_reg", "none"): [0.4, 0.4, 0.4], ("no_reg", "color"): [0.0, 0.1, 0.2]}
    results = [{"row": r, "condition": c, "seed": s, "success_rate": v, "episodes": 50}
               for (r, c), vals in rates.items() for s, v in enumerate(vals)]
    table = ablation.ablation_table(results, ["full", "no_reg"], ["none", "color"], task="libero_spatial/0")
    lines = table.splitlines()
    assert lines[0] == "| Configuration | libero_spatial/0 in distribution | libero_spatial/0 colour shift |"
    for (r, c), vals in rates.items():
        v = 100 * np.array(vals)
        assert f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" in table
    assert lines[2].startswith("| SpinVLA (full) | 60.0 ± 10.0 | 30.0 ± 17.3 |")
    assert lines[3].startswith("| w/o any regularization | 40.0 ± 0.0 | 10.0 ± 10.0 |")


def _episodes(n=3, T=10, seed=0):
    return _spin_episodes(n, seed)


def test_spectral_lora_keeps_the_head_update_in_the_action_subspace():
    eps = _episodes()
    base = policy_lib.init(jax.random.PRNGKey(0), CFG)
    stats = norm_lib.fit_action_stats(np.concatenate([e.actions for e in eps]))
    lang = jnp.zeros(CFG.lang_dim)
    lora_cfg = dataclasses.replace(lora_lib.LoRAConfig.tiny(), action_head=True)
    adapt = ablation.AdaptConfig(steps=6, batch_size=8, traj_len=8)
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(7, 2)))[0].astype(np.float32)  # a 2-D action subspace
    projector = lora_lib.spectral_projector(basis)
    spectral, losses = ablation.fine_tune_lora(base, stats, eps, lang, policy_cfg=CFG, lora_cfg=lora_cfg,
                                               adapt_cfg=adapt, projector_fn=projector)
    plain, _ = ablation.fine_tune_lora(base, stats, eps, lang, policy_cfg=CFG, lora_cfg=lora_cfg, adapt_cfg=adapt)
    assert losses and all(np.isfinite(losses))
    outside = np.eye(7) - basis @ basis.T

    def head_delta(lora_params):
        merged = lora_lib.merge(base, lora_params, lora_cfg)
        w = np.concatenate([np.asarray(merged[h]["w"]) - np.asarray(base[h]["w"])
                            for h in ("head_pos", "head_rot", "head_grip")], axis=1)  # [d_model, 7]
        return w

    d_spec, d_plain = head_delta(spectral), head_delta(plain)
    assert np.abs(d_spec).max() > 1e-6  # it did learn
    np.testing.assert_allclose(d_spec @ outside, 0.0, atol=1e-6 * max(1.0, np.abs(d_spec).max()))
    assert np.abs(d_plain @ outside).max() > 100 * np.abs(d_spec @ outside).max()


def test_spectral_lora_on_a_chunked_policy_keeps_every_step_in_the_subspace():
    eps = _episodes()
    cfg = dataclasses.replace(CFG, action_horizon=2, chunk_exec="ensemble")
    base = policy_lib.init(jax.random.PRNGKey(0), cfg)
    stats = norm_lib.fit_action_stats(np.concatenate([e.actions for e in eps]))
    lora_cfg = dataclasses.replace(lora_lib.LoRAConfig.tiny(), action_head=True)
    basis = np.linalg.qr(np.random.default_rng(1).normal(size=(7, 2)))[0].astype(np.float32)
    spectral, losses = ablation.fine_tune_lora(
        base, stats, eps, jnp.zeros(cfg.lang_dim), policy_cfg=cfg, lora_cfg=lora_cfg,
        adapt_cfg=ablation.AdaptConfig(steps=6, batch_size=8, traj_len=8),
        projector_fn=lora_lib.spectral_projector(ablation.chunk_basis(basis, cfg)))
    assert losses and all(np.isfinite(losses))
    merged = lora_lib.merge(base, spectral, lora_cfg)
    delta = {h: np.asarray(merged[h]["w"]) - np.asarray(base[h]["w"]) for h in ("head_pos", "head_rot", "head_grip")}
    per_step = np.concatenate([delta["head_pos"].reshape(-1, 2, 3), delta["head_rot"].reshape(-1, 2, 3),
                               delta["head_grip"].reshape(-1, 2, 1)], axis=2)  # [d_model, H, 7]
    assert np.abs(per_step).max() > 1e-6
    outside = per_step @ (np.eye(7) - basis @ basis.T)
    np.testing.assert_allclose(outside, 0.0, atol=1e-6 * max(1.0, np.abs(per_step).max()))
    with pytest.raises(ArvlaError, match="action_dim=6"):
        ablation.chunk_basis(basis, dataclasses.replace(CFG, action_dim=6))


def test_report_tabulates_runs_copied_from_several_machines(tmp_path):
    for row, seed, cond, rate in [("full", 0, "none", 0.5), ("full", 1, "none", 0.7), ("no_reg", 0, "none", 0.3),
                                  ("full", 0, "color", 0.1)]:
        d = tmp_path / row / f"seed{seed}"
        d.mkdir(parents=True, exist_ok=True)
        (d / f"eval_{cond}.json").write_text(json.dumps(
            {"condition": cond, "success_rate": rate, "episodes": 50, "device": "NVIDIA H200"}))
    table = ablation.report(str(tmp_path), "libero_spatial/0")
    assert "| SpinVLA (full) | 60.0 ± 14.1 | 10.0 ± 0.0 |" in table
    assert "| w/o any regularization | 30.0 ± 0.0 | – |" in table and "Device: NVIDIA H200." in table
    with pytest.raises(ArvlaError, match="no ablation evaluations"):
        ablation.report(str(tmp_path / "empty"), "t")


def test_report_of_one_directory_per_task_is_table_1(tmp_path):
    cells = [("libero_goal/0", "full", 0, "none", 0.5), ("libero_goal/0", "full", 1, "none", 0.7),
             ("libero_spatial/0", "no_reg", 0, "none", 0.28), ("libero_spatial/0", "no_reg", 0, "distractor", 0.08),
             ("libero_10/0", "full", 0, "none", 0.0)]
    for task, row, seed, cond, rate in cells:
        d = tmp_path / task.replace("/", "_") / row / f"seed{seed}"
        d.mkdir(parents=True, exist_ok=True)
        (d / f"eval_{cond}.json").write_text(json.dumps(
            {"task": task, "condition": cond, "success_rate": rate, "episodes": 50, "device": "cpu"}))
    lines = ablation.report(str(tmp_path), "ignored").splitlines()
    assert lines[0] == "**in distribution**"
    assert lines[2] == "| Configuration | libero_spatial/0 | libero_goal/0 | libero_10/0 |"  # LIBERO's suite order
    assert lines[4] == "| SpinVLA (full) | – | 60.0 ± 14.1 | 0.0 ± 0.0 |"
    assert lines[5] == "| w/o any regularization | 28.0 ± 0.0 | – | – |"
    assert lines[7] == "**distractors**"
    assert "| w/o any regularization | 8.0 ± 0.0 | – | – |" in lines
    assert lines[-1] == "Success rate (%) over 50 episodes per seed; mean ± sample std over seeds [0, 1]. Device: cpu."


def test_ablation_and_adapt_commands_end_to_end(tmp_path, capsys):
    """The two commands as a user runs them, CPU-sized: demos, 2 rows x 1 seed, 2 conditions, LoRA
    (32x32 images and batches of 4, which cost less to run than the preset's sizes; compiling
    dominates what is left)."""
    run = str(tmp_path)
    cli.main(["ablation", "--preset", "tiny", "--run-dir", run, "--n-demos", "2", "--steps", "2", "--episodes", "2",
              "--encoder", "hash", "--seeds", "0", "--rows", "full,no_reg", "--conditions", "none,color",
              "--image-size", "32", "--batch-size", "4"])
    out = json.load(open(tmp_path / "ablation.json"))
    assert {(r["row"], r["condition"]) for r in out["results"]} == {
        ("full", "none"), ("full", "color"), ("no_reg", "none"), ("no_reg", "color")}
    assert all(r["episodes"] == 2 and 0.0 <= r["success_rate"] <= 1.0 for r in out["results"])
    assert "| SpinVLA (full) |" in capsys.readouterr().out
    log = [json.loads(line) for line in open(tmp_path / "stacked_train_log.jsonl")]
    assert {"infonce_loss", "consist_loss", "temporal_loss"} <= set(log[-1])
    assert len(log[-1]["loss"]) == 2  # both runs in one vmapped step
    # the no-regularization run's loss is its BC term alone; the full run's is not
    runs = [k for k, _ in json.load(open(tmp_path / "train_summary.json")).get("runs_order", [])] or ["full", "no_reg"]
    full, no_reg = runs.index("full"), runs.index("no_reg")
    assert log[-1]["loss"][no_reg] == pytest.approx(log[-1]["bc_loss"][no_reg], rel=1e-6)
    assert log[-1]["loss"][full] > log[-1]["bc_loss"][full]
    cli.main(["adapt", "--preset", "tiny", "--run-dir", run, "--n-target-demos", "2", "--adapt-steps", "2",
              "--episodes", "2", "--seeds", "0", "--image-size", "32"])
    res = json.load(open(tmp_path / "adapt_color" / "adaptation.json"))
    assert {(r["variant"], r["condition"]) for r in res["results"]} == {
        (v, c) for v in ("base", "lora", "spectral_lora") for c in ("color", "none")}
    assert res["n_target_demos"] == 2
