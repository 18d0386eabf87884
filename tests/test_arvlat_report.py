"""`arvla arvlat-report` at CI size: two configurations, one seed, a few steps; every table's
numbers checked against a float64 NumPy recomputation from the saved predictions, the t-test
against scipy.stats.ttest_rel, and a rerun resumes from the per-configuration JSON."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from arvla_jax import demos, droid, fusion
from arvla_jax.experiments import arvlat_report
from arvla_jax.language import get_encoder
from arvla_jax.train import TrainConfig
from tests.test_droid import ENV_ARGS, _episode

POLICY = (("conv_channels", (4,)), ("vision_dim", 8), ("proprio_hidden", 8), ("d_model", 16), ("n_layers", 1),
          ("n_heads", 2), ("ff_mult", 1), ("n_frames", 2), ("vision_pool", "avg"))
CFG = arvlat_report.ReportConfig(policy="tiny", policy_fields=POLICY, variants=("new", "recursive"), seeds=(0,),
                                 train=TrainConfig(steps=4, batch_size=4, warmup_steps=1, log_every=2, ckpt_every=4),
                                 timing_batches=(8,), timing_reps=1)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    rng = np.random.default_rng(0)
    root = tmp_path_factory.mktemp("arvlat")
    episodes = [_episode(rng, 8, size=16) for _ in range(10)]
    demos.write_demos(root / "d.hdf5", episodes, instruction="pick up the bowl", env_args=ENV_ARGS, problem_name="p")
    run_dir = str(root / "run")
    droid.convert(str(root / "d.hdf5"), os.path.join(run_dir, "dataset"), image_size=8)  # CI size: 8x8 frames
    out = arvlat_report.run(run_dir, CFG, get_encoder("hash", dim=16), progress=False)
    return out, run_dir


def _recomputed(run_dir, name):
    pred = np.load(os.path.join(run_dir, "results", f"{name}_seed0_pred.npy")).astype(np.float64)
    target = np.load(os.path.join(run_dir, "results", "heldout_targets.npy")).astype(np.float64)
    return pred - target


def test_tables_match_numpy(report):
    out, run_dir = report
    assert out["n_eval_windows"] == 8  # one held-out trajectory of 8 frames
    for name in ("new", "recursive"):
        err = _recomputed(run_dir, name)
        m = out["variants"][name]["mean"]
        np.testing.assert_allclose(m["mse"], np.mean(err ** 2), rtol=1e-12)
        np.testing.assert_allclose(m["mae"], np.mean(np.abs(err)), rtol=1e-12)
        np.testing.assert_allclose(m["accuracy"], np.mean(np.abs(err) <= 0.1), rtol=1e-12)
        for t in (0.01, 0.05, 0.10, 0.20, 0.50):
            np.testing.assert_allclose(m["within"][f"{t:.2f}"], np.mean(np.abs(err) <= t), rtol=1e-12)
        norms = np.sqrt(np.sum(err ** 2, axis=1))
        for p in (50, 75, 90, 95, 99):
            np.testing.assert_allclose(m["percentiles"][f"P{p}"], np.percentile(norms, p), rtol=1e-12)
        np.testing.assert_allclose(m["per_dim"]["max"], np.abs(err).max(0), rtol=1e-12)
    a, b = (np.mean(_recomputed(run_dir, n) ** 2, axis=1) for n in ("new", "recursive"))
    ref = sps.ttest_rel(a, b)
    t = out["ttests"]["new_vs_recursive"]
    np.testing.assert_allclose([t["t"], t["p"]], [ref.statistic, ref.pvalue], rtol=1e-10)
    half = sps.t.ppf(0.975, len(a) - 1) * np.std(a - b, ddof=1) / np.sqrt(len(a))
    np.testing.assert_allclose(t["ci95"], [np.mean(a - b) - half, np.mean(a - b) + half], rtol=1e-10)


def test_params_timing_and_markdown(report):
    out, run_dir = report
    assert out["variants"]["new"]["params"] == out["variants"]["recursive"]["params"]  # tied weights
    assert out["variants"]["recursive"]["mean_depth"] == 2.0
    assert out["timing"]["new"]["8"]["ratio_to_new"] == 1.0
    # memory: the parameters are arguments of both programs; the training step's also hold the
    # optimizer's two moments and the dataset it samples from, so they exceed 3x the parameters
    param_bytes = 4 * out["variants"]["new"]["params"]
    for name in ("new", "recursive"):
        train, infer = out["variants"][name]["train_memory"], out["timing"][name]["8"]["memory"]
        assert infer["arguments"] >= param_bytes and train["arguments"] > 3 * param_bytes
        for m in (train, infer):
            assert m["peak"] == m["arguments"] + m["outputs"] + m["temp"] - m["alias"] and m["temp"] > 0
    md = open(os.path.join(run_dir, "report.md")).read()
    for title in ("Table 3", "Table 4", "Table 5", "Table 6", "Table 7", "t(7)", "Peak memory"):
        assert title in md


def test_rerun_resumes_from_results(report):
    out, run_dir = report
    path = os.path.join(run_dir, "results", "new_seed0.json")
    with open(path) as f:
        saved = json.load(f)
    saved["metrics"]["mse"] = 123.0  # a marker: a rerun must read the JSON, not retrain
    with open(path, "w") as f:
        json.dump(saved, f)
    again = arvlat_report.run(run_dir, CFG, get_encoder("hash", dim=16), progress=False)
    assert again["variants"]["new"]["mean"]["mse"] == 123.0


def test_fusions_against_numpy():
    """The old model's concatenation fusion and the paper's gated fusion against float64 NumPy."""
    rng = np.random.default_rng(0)
    f_vl, e_p = rng.normal(size=(2, 3, 6)), rng.normal(size=(2, 3, 4))
    keys = tuple(jax.random.split(jax.random.PRNGKey(0), 3))
    concat = fusion.init(keys, "concat", 6, 4)
    assert set(concat) == {"fuse_concat"}
    w = {k: {n: np.asarray(v, np.float64) for n, v in p.items()} for k, p in concat.items()}
    both = np.concatenate([f_vl, e_p], -1)
    np.testing.assert_allclose(fusion.apply(concat, "concat", jnp.asarray(f_vl, jnp.float32), jnp.asarray(e_p, jnp.float32)),
                               both @ w["fuse_concat"]["w"] + w["fuse_concat"]["b"], atol=1e-5)
    gated = {k: {n: np.asarray(v, np.float64) for n, v in p.items()} for k, p in fusion.init(keys, "gated", 6, 4).items()}
    g = 1 / (1 + np.exp(-(both @ gated["gate"]["w"] + gated["gate"]["b"])))
    ref = g * (f_vl @ gated["gate_vision"]["w"]) + (1 - g) * (e_p @ gated["gate_proprio"]["w"])
    np.testing.assert_allclose(fusion.apply(fusion.init(keys, "gated", 6, 4), "gated", jnp.asarray(f_vl, jnp.float32),
                                            jnp.asarray(e_p, jnp.float32)), ref, atol=1e-5)
