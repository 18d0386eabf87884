"""Pretraining-scale study: CI arithmetic against NumPy, and a tiny end-to-end run on CPU."""

import dataclasses
import json
import math
import os
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax.experiments import pretrain_scale as ps
from arvla_jax.experiments import so101_collect as sd
from arvla_jax.data import read_demos
from arvla_jax.language import get_encoder
from envs.errors import ArvlaError


def _reference_ci(x):
    x = np.asarray(x, np.float64)
    z = NormalDist().inv_cdf(0.975)
    half = z * np.sqrt(np.sum((x - x.mean()) ** 2) / (x.size - 1)) / np.sqrt(x.size)
    return x.mean(), x.mean() - half, x.mean() + half


def test_mean_ci95_matches_numpy_reference():
    for scores in ([0.0, 0.5, 1.0, 1.0, 0.25], [1.0, 1.0, 0.0], np.random.default_rng(0).uniform(size=37)):
        ci = ps.mean_ci95(scores)
        mean, lo, hi = _reference_ci(scores)
        assert ci["mean"] == pytest.approx(mean, abs=1e-12)
        assert ci["ci_low"] == pytest.approx(lo, abs=1e-12) and ci["ci_high"] == pytest.approx(hi, abs=1e-12)
        assert ci["ci_low"] <= ci["mean"] <= ci["ci_high"]
    constant = ps.mean_ci95([0.5, 0.5])
    assert constant["ci_low"] == constant["mean"] == constant["ci_high"] == 0.5


def test_average_ci95_combines_task_standard_errors():
    a, b = [0.0, 1.0, 1.0, 0.5], [0.25, 0.75]
    avg = ps.average_ci95([ps.mean_ci95(a), ps.mean_ci95(b)])
    se = math.sqrt(np.var(a, ddof=1) / len(a) + np.var(b, ddof=1) / len(b)) / 2
    assert avg["mean"] == pytest.approx((np.mean(a) + np.mean(b)) / 2, abs=1e-12)
    assert avg["ci_high"] - avg["mean"] == pytest.approx(NormalDist().inv_cdf(0.975) * se, abs=1e-12)


def test_subset_keeps_every_task_and_is_seeded():
    assert len(ps.subset_indices(50, 0.1, 0, 3)) == 5
    assert len(ps.subset_indices(3, 0.1, 0, 3)) == 1  # never drops a task
    assert len(ps.subset_indices(50, 0.0, 0, 3)) == 0
    np.testing.assert_array_equal(ps.subset_indices(50, 0.25, 0, 1), ps.subset_indices(50, 0.25, 0, 1))


def test_square_frames_letterbox():
    img = np.full((2, 6, 8, 3), 200, np.uint8)
    out = np.asarray(ps.square_frames(img, 8))
    assert out.shape == (2, 8, 8, 3)
    assert (out[:, 0] == 0).all() and (out[:, -1] == 0).all() and (out[:, 1:7] == 200).all()
    assert np.asarray(ps.square_frames(img, 4)).shape == (2, 4, 4, 3)


def test_evaluator_compiles_once_and_refuses_nan_actions():
    policy_cfg = ps.policy_config(ps.PretrainScaleConfig.tiny())
    evaluate = ps.make_evaluator("pick_place_cup", policy_cfg, get_encoder("hash", dim=policy_cfg.lang_dim), 2,
                                 width=32, height=24)
    params = policy_lib.init(jax.random.PRNGKey(0), policy_cfg)
    stats = norm_lib.fit_action_stats(np.linspace(-1, 1, 24, dtype=np.float32).reshape(4, 6), passthrough=())
    row = evaluate(params, stats)
    assert "compile_s" in row and row["episodes"] == 2 and len(row["scores"]) == 2
    assert all(0.0 <= s <= 1.0 for s in row["scores"]) and 1 <= row["mean_length"] <= 300
    broken = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), params)
    with pytest.raises(ArvlaError, match=r"NaN/inf actions in episodes \[0, 1\] of task 'pick_place_cup'"):
        evaluate(broken, stats)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("pretrain_scale")
    demo_dir = str(root / "demos")
    rows = sd.collect_tasks(["push_block_to_box", "pick_place_cup"], demo_dir, 2, width=32, height=24, batch_size=2,
                            progress=False)
    cfg = dataclasses.replace(ps.PretrainScaleConfig.tiny(), pretrain_tasks=("push_block_to_box",), encoder="hash")
    out_dir = str(root / "out")
    return demo_dir, out_dir, cfg, rows, ps.run(demo_dir, out_dir, cfg, progress=False)


def test_collected_file_layout(tiny_run):
    demo_dir, _, _, rows, _ = tiny_run
    demos = read_demos(os.path.join(demo_dir, "pick_place_cup.hdf5"))
    assert demos.env_args["robot"] == "so101" and demos.env_args["task"] == "pick_place_cup"
    assert demos.env_args["joint_names"][0] == "shoulder_pan.pos" and len(demos.env_args["joint_names"]) == 6
    assert demos.env_args["cameras"] == {"agentview_rgb": "top", "eye_in_hand_rgb": "side"}
    ep = demos.episodes[0]
    assert ep.actions.shape[1] == 6 and ep.joint_states.shape[1] == 6
    assert ep.agentview_rgb.shape[1:] == (24, 32, 3) and ep.dones[-1] == 1 and ep.dones[:-1].sum() == 0
    assert len(demos.episodes) == 2 and all(r["n_demos"] == 2 for r in rows)
    again = sd.collect_tasks(["pick_place_cup"], demo_dir, 2, progress=False)  # resume: already complete
    assert again[0]["skipped"]


def test_table_and_json_structure(tiny_run):
    _, out_dir, cfg, _, result = tiny_run
    with open(os.path.join(out_dir, "pretrain_scale.json")) as f:
        saved = json.load(f)
    assert [r["variant"] for r in saved["rows"]] == ["pt000", "pt100"]
    for row in saved["rows"]:
        cell = row["cells"]["pick_place_cup"]
        assert cell["n"] == cfg.eval_episodes
        assert cell["ci_low"] <= cell["mean"] <= cell["ci_high"]
        scores = saved["scores"][row["variant"]]["pick_place_cup"]
        assert all(0.0 <= s <= 1.0 for s in scores)
        assert cell["mean"] == pytest.approx(np.mean(scores)) and cell["ci_high"] == pytest.approx(_reference_ci(scores)[2])
        assert row["average"]["mean"] == pytest.approx(cell["mean"])
    md = open(os.path.join(out_dir, "pretrain_scale.md")).read()
    assert "| Model Configuration | Pick and Place | Average |" in md
    assert "ARVLAT (0% Pre-trained)" in md and "ARVLAT (100% Pre-trained)" in md
    assert [r["stage"] for r in saved["runs"]] == ["finetune_pick_place_cup", "pretrain", "finetune_pick_place_cup"]
    assert result["markdown"] == saved["markdown"]


def test_rerun_skips_finished_work(tiny_run):
    demo_dir, out_dir, cfg, _, first = tiny_run
    again = ps.run(demo_dir, out_dir, cfg, progress=False)
    assert again["scores"] == first["scores"]
    assert all(r["skipped"] for r in again["runs"])  # only the pretraining stage remains, from its checkpoint
