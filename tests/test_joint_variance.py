"""Joint-variance analysis: a float64 reference, its invariances, the figure and the command."""

import json

import cv2
import numpy as np
import pytest

from arvla_jax.experiments import joint_variance as jv
from envs.errors import ArvlaError


def test_variance_matches_a_float64_reference_on_resampled_time():
    rng = np.random.default_rng(0)
    trajs = [rng.normal(size=(int(rng.integers(20, 60)), 6)) for _ in range(7)]
    got = jv.joint_variance(trajs, n_bins=50)
    grid = np.linspace(0, 1, 50)
    ref = np.zeros((50, 6))
    for k, s in enumerate(grid):
        vals = []
        for t in trajs:
            x = s * (len(t) - 1)
            lo = int(np.floor(x))
            hi = min(lo + 1, len(t) - 1)
            vals.append((1 - (x - lo)) * t[lo] + (x - lo) * t[hi])
        vals = np.array(vals)
        ref[k] = ((vals - vals.mean(0)) ** 2).mean(0)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_time_warped_copies_have_no_variance_and_offsets_do():
    t = np.linspace(0, 1, 80)[:, None]
    base = np.sin(3 * t + np.arange(6))
    # the same motion recorded at different rates: identical on normalised time (up to interpolation)
    slow = np.sin(3 * np.linspace(0, 1, 160)[:, None] + np.arange(6))
    var = jv.joint_variance([base, slow], n_bins=40)
    assert var.max() < 1e-4
    shifted = jv.joint_variance([base, base + np.array([0, 0, 0, 0, 0, 0.2])], n_bins=40)
    np.testing.assert_allclose(shifted[:, 5], 0.01, rtol=1e-9)  # (0.1)^2: half the gap, squared
    np.testing.assert_allclose(shifted[:, :5], 0.0, atol=1e-15)
    s = jv.summary(shifted, [f"j{i}" for i in range(6)])
    assert s["j5"]["mean_variance"] == pytest.approx(0.01) and s["j5"]["active_time_share"] == 1.0
    assert s["j0"]["active_time_share"] == 0.0


def test_errors_name_the_problem():
    with pytest.raises(ArvlaError, match="at least 2 episodes"):
        jv.joint_variance([np.zeros((5, 6))])
    with pytest.raises(ArvlaError, match="different joint counts"):
        jv.joint_variance([np.zeros((5, 6)), np.zeros((5, 7))])
    with pytest.raises(ArvlaError, match="NaN"):
        jv.joint_variance([np.zeros((5, 6)), np.full((5, 6), np.nan)])
    with pytest.raises(ArvlaError, match="no demonstration files"):
        jv.load_joint_states([])


def test_plot_writes_a_png(tmp_path):
    rng = np.random.default_rng(1)
    curves = {"pick-and-place": rng.random((30, 6)), "HeteroMotion": rng.random((30, 6))}
    path = jv.plot(curves, [f"j{i}" for i in range(6)], str(tmp_path / "v.png"), title="test")
    img = cv2.imread(path)
    assert img is not None and img.shape[1] > img.shape[0] > 200 and img.std() > 5


def test_command_reads_hdf5_sets_and_writes_json_and_png(tmp_path):
    from arvla_jax import cli
    from arvla_jax.data import write_demos
    from tests.test_spin_train import _episodes

    for name, seed in (("a", 0), ("b", 1)):
        eps = _episodes(3, seed)
        for e in eps:
            e.joint_states = np.cumsum(np.random.default_rng(seed).normal(size=e.joint_states.shape), 0).astype(np.float32)
        write_demos(str(tmp_path / f"{name}.hdf5"), eps, instruction=name, env_args={"joint_names": list("ABCDEFG")},
                    problem_name=name)
    out = tmp_path / "out"
    cli.main(["joint-variance", "--set", f"pick={tmp_path / 'a.hdf5'}", "--set", f"all={tmp_path}/*.hdf5",
              "--out", str(out), "--bins", "20"])
    res = json.load(open(out / "joint_variance.json"))
    assert res["sets"]["pick"]["episodes"] == 3 and res["sets"]["all"]["episodes"] == 6
    assert list(res["sets"]["all"]["summary"]) == list("ABCDEFG")
    assert len(res["sets"]["all"]["variance"]) == 20 and cv2.imread(str(out / "joint_variance.png")) is not None
