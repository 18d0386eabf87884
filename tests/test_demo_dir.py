"""The suite directory's writes in a multi-process run (`arvla_jax.experiments.demo_dir`): every
process of a mesh over several processes holds the same collected worlds, and process 0 alone
writes a task's file and the manifest; the manifest row is the same in every process."""

import types

import jax
import numpy as np
import pytest

from arvla_jax.data import Episode, read_demos
from arvla_jax.experiments import demo_dir
from envs.libero.tasks import get_task


def _episodes(n=2, T=5):
    rng = np.random.default_rng(0)
    z = np.zeros((T, 8, 8, 3), np.uint8)
    return [Episode(actions=rng.normal(size=(T, 7)).astype(np.float32), agentview_rgb=z, eye_in_hand_rgb=z,
                    ee_pos=np.zeros((T, 3), np.float32), ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
                    gripper_states=np.zeros((T, 2), np.float32), joint_states=np.zeros((T, 7), np.float32),
                    rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True) for _ in range(n)]


def _write(out_dir, task):
    settings = {"image_size": 8, "n_demos": 2, "expert_noise_std": 0.0, "seed": 0, "perturbation": "none",
                "backend": "c", "timestep": 0.002, "control_hz": 20}
    manifest = demo_dir.open_manifest(out_dir, [task.suite], settings, [], 2, {"collected": []})
    row = demo_dir.write_task(out_dir, types.SimpleNamespace(cfg=types.SimpleNamespace(backend="c")), task,
                              _episodes(), settings, suite=task.suite, max_steps=10, attempts=3, successes=2,
                              wall_s=1.0, device="cpu")
    manifest["tasks"][task.name] = row
    demo_dir.write_manifest(out_dir / demo_dir.MANIFEST, manifest)
    return row


@pytest.mark.parametrize("process", [0, 1])
def test_only_process_zero_writes_the_files_and_the_manifest(tmp_path, monkeypatch, process):
    monkeypatch.setattr(jax, "process_index", lambda: process)
    task = get_task("libero_spatial/0")
    row = _write(tmp_path, task)
    assert (row["file"], row["n_demos"], row["expert_success_rate"]) == (
        demo_dir.suite_demo_path(tmp_path, task).name, 2, 2 / 3)
    path = demo_dir.suite_demo_path(tmp_path, task)
    assert path.exists() == (process == 0) and (tmp_path / demo_dir.MANIFEST).exists() == (process == 0)
    if process == 0:
        back = read_demos(path)
        np.testing.assert_array_equal(back.episodes[1].actions, _episodes()[1].actions)
        assert demo_dir.read_manifest(tmp_path / demo_dir.MANIFEST)["tasks"][task.name]["n_demos"] == 2
    else:
        assert list(tmp_path.iterdir()) == []  # nothing at all from another process
