"""`arvla collect --suite`: one complete file per task, resumable; `arvla train` on the directory.

One collection of the whole of LIBERO-Spatial (10 tasks, one scene, one compiled program) with 2
demos per task at 32 x 32 is shared by the module; tests that change files work on a copy.
"""

import json
import os
import shutil

import numpy as np
import pytest

from arvla_jax import cli
from arvla_jax.experiments.suite_collect import MANIFEST, collect_suite, suite_demo_path
from arvla_jax.data import Episode, read_demos, write_demos
from arvla_jax.runs import load_run
from envs.errors import ArvlaError
from envs.libero.suites import suite_tasks
from envs.libero.tasks import get_task

SUITE = "libero_spatial"
N_DEMOS = 2
IMAGE = 32
TASKS = suite_tasks(SUITE)


def _cli(*argv):
    """Runs an `arvla` command in this process (ArvlaError propagates, JAX's cache stays the tests')."""
    args = cli.build_parser().parse_args([str(a) for a in argv])
    return args.fn(args)


def _collect(out, *extra):
    return _cli("collect", "--suite", SUITE, "--out", out, "--n-demos", N_DEMOS, "--image-size", IMAGE,
                "--backend", "c", "--batch-worlds", 20, *extra)


def _mtimes(directory):
    return {name: os.stat(os.path.join(directory, name)).st_mtime_ns
            for name in os.listdir(directory) if name.endswith(".hdf5")}


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite_demos")
    return out, _collect(out)


def test_one_complete_file_per_task(collected):
    out, summary = collected
    assert summary["collected"] == [t.name for t in TASKS] and summary["skipped"] == [] and not summary["failed"]
    assert sorted(os.listdir(out)) == sorted([suite_demo_path(out, t).name for t in TASKS] + [MANIFEST])
    for task in TASKS:
        demos = read_demos(suite_demo_path(out, task))
        assert demos.instruction == get_task(task.name).instruction
        assert demos.problem_info["problem_name"] == task.name
        assert demos.env_args["image_size"] == IMAGE and demos.env_args["n_demos"] == N_DEMOS
        assert len(demos.episodes) == N_DEMOS
        for ep in demos.episodes:
            # LIBERO demos end at the first success: done and rewarded on the last step only
            assert ep.success and ep.agentview_rgb.shape[1:] == (IMAGE, IMAGE, 3)
            assert ep.dones[-1] == 1 and not ep.dones[:-1].any() and ep.rewards[-1] == 1.0
    manifest = json.load(open(out / MANIFEST))
    assert sorted(manifest["tasks"]) == sorted(t.name for t in TASKS) and manifest["failed"] == {}
    for task in TASKS:
        row = manifest["tasks"][task.name]
        assert row["n_demos"] == N_DEMOS and row["expert_successes"] >= N_DEMOS
        assert 0 < row["expert_success_rate"] <= 1 and row["file"] == suite_demo_path(out, task).name
    run = manifest["runs"][-1]
    assert run["backend"] == "c" and run["device"] and run["wall_s"] > 0 and run["compile_s"] > 0


def test_rerun_is_a_noop(collected):
    out, _ = collected
    before = _mtimes(out)
    summary = _collect(out)
    assert summary["collected"] == [] and summary["skipped"] == [t.name for t in TASKS]
    assert _mtimes(out) == before
    assert all(len(read_demos(suite_demo_path(out, t)).episodes) == N_DEMOS for t in TASKS)


def test_deleting_one_file_recollects_only_that_task(collected, tmp_path):
    src, _ = collected
    out = tmp_path / "demos"
    shutil.copytree(src, out)
    task = TASKS[3]
    original = read_demos(suite_demo_path(out, task))
    os.remove(suite_demo_path(out, task))
    before = _mtimes(out)
    summary = _collect(out)
    assert summary["collected"] == [task.name] and len(summary["skipped"]) == len(TASKS) - 1
    after = _mtimes(out)
    assert {k: v for k, v in after.items() if k in before} == before
    again = read_demos(suite_demo_path(out, task))
    # A world's noise is keyed by (seed, task, attempt), not by its batch: the same demos come back.
    assert len(again.episodes) == N_DEMOS
    for a, b in zip(original.episodes, again.episodes):
        np.testing.assert_array_equal(a.actions, b.actions)
    assert json.load(open(out / MANIFEST))["runs"][-1]["collected"] == [task.name]


def test_other_settings_name_the_file_and_the_setting(collected):
    out, _ = collected
    before = _mtimes(out)
    with pytest.raises(ArvlaError,
                       match=r"libero_spatial_0_demo\.hdf5 was collected with image_size=32.*--image-size 32"):
        _collect(out, "--image-size", 64)
    with pytest.raises(ArvlaError, match=r"n_demos=2, expert_noise_std=0\.02 but this run asks for n_demos=3, "
                                         r"expert_noise_std=0\.1"):
        _collect(out, "--n-demos", 3, "--expert-noise", 0.1)
    assert _mtimes(out) == before


def test_suite_and_task_together_is_an_error(tmp_path):
    with pytest.raises(ArvlaError, match="either --suite .* or --task .*not both"):
        _cli("collect", "--suite", SUITE, "--task", "libero_spatial/0", "--out", tmp_path)


def test_expert_that_cannot_reach_n_demos_names_the_task(tmp_path):
    # one policy step is too short for any expert: every attempt fails
    with pytest.raises(ArvlaError, match=r"libero_spatial/1: 0 successes in 3 attempts"):
        collect_suite(SUITE, tmp_path, 1, backend="c", image_size=IMAGE, batch_worlds=2, tasks=["libero_spatial/1"],
                      max_steps=1, max_attempts=3, progress=False)
    assert os.listdir(tmp_path) == [MANIFEST]  # no partial demo file
    failed = json.load(open(tmp_path / MANIFEST))["failed"]
    assert failed["libero_spatial/1"]["expert_attempts"] == 3


def test_train_on_the_directory_is_one_multitask_run(collected, tmp_path):
    out, _ = collected
    run = tmp_path / "run"
    summary = _cli("train", "--demos", out, "--run-dir", run, "--steps", 2, "--batch-size", 4, "--preset", "tiny",
                   "--encoder", "hash")
    assert summary["tasks"] == [t.name for t in TASKS] and np.isfinite(summary["final"]["loss"])
    # what `arvla eval --suite` loads
    _, _, extras, policy_cfg, run_cfg = load_run(str(run))
    assert run_cfg["tasks"] == [t.name for t in TASKS] and policy_cfg.image_size == IMAGE
    assert extras["instructions"] == [t.instruction for t in TASKS]


def test_train_refuses_files_of_another_image_size(collected, tmp_path):
    out, _ = collected
    T = 3
    odd = Episode(actions=np.zeros((T, 7), np.float32), agentview_rgb=np.zeros((T, 16, 16, 3), np.uint8),
                  eye_in_hand_rgb=np.zeros((T, 16, 16, 3), np.uint8), ee_pos=np.zeros((T, 3), np.float32),
                  ee_ori=np.tile(np.float32([0, 0, 0, 1]), (T, 1)), gripper_states=np.zeros((T, 2), np.float32),
                  joint_states=np.zeros((T, 7), np.float32), rewards=np.zeros(T, np.float32),
                  dones=np.zeros(T, np.uint8), success=False)
    small = write_demos(tmp_path / "small.hdf5", [odd], instruction="x", env_args={}, problem_name="x")
    files = f"{suite_demo_path(out, TASKS[0])},{small}"
    with pytest.raises(ArvlaError, match=r"small\.hdf5' has 16x16 images but .*libero_spatial_0_demo\.hdf5' has 32x32"):
        _cli("train", "--demos", files, "--run-dir", tmp_path / "run", "--steps", 1)
