"""Demo sets: files recorded differently are refused by name before any frame is loaded, and a
resumed `collect --suite` refuses to make such a directory; the one demo-file writer leaves no
temporary file behind, not even one of a killed write; `arvla train` reports the steps the call ran."""

import os

import numpy as np
import pytest

from arvla_jax import demos
from arvla_jax.experiments import suite_collect as suite_lib
from arvla_jax.experiments import pipeline
from arvla_jax.experiments.demo_dir import RESUME_SETTINGS, suite_demo_path
from arvla_jax.presets import get_preset
from arvla_jax.runs import RECORDING_SETTINGS, load_demo_files, load_demos
from envs.errors import ArvlaError
from envs.libero.tasks import get_task

T, H = 4, 8
COLLECTED = {"task": "libero_spatial/0", "backend": "c", "image_size": H, "expert_noise_std": 0.05,
             "perturbation": "none", "perturbation_seed": 0, "timestep": 0.002, "control_hz": 20}


def _episode(rng, action_dim=7, joint_dim=7) -> demos.Episode:
    return demos.Episode(
        actions=rng.uniform(-1, 1, (T, action_dim)).astype(np.float32),
        agentview_rgb=rng.integers(0, 256, (T, H, H, 3), dtype=np.uint8),
        eye_in_hand_rgb=rng.integers(0, 256, (T, H, H, 3), dtype=np.uint8),
        ee_pos=np.zeros((T, 3), np.float32), ee_ori=np.tile(np.float32([0, 0, 0, 1]), (T, 1)),
        gripper_states=np.zeros((T, 2), np.float32), joint_states=np.zeros((T, joint_dim), np.float32),
        rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True)


def _write(path, seed=0, action_dim=7, joint_dim=7, **env_args):
    rng = np.random.default_rng(seed)
    return demos.write_demos(path, [_episode(rng, action_dim, joint_dim) for _ in range(2)], instruction="pick it",
                             env_args={**COLLECTED, **env_args}, problem_name=COLLECTED["task"])


def test_files_recorded_alike_form_one_task(tmp_path):
    _write(tmp_path / "a.hdf5", 0)
    _write(tmp_path / "b.hdf5", 1)
    demo_set = load_demo_files(str(tmp_path), action_dim=7)
    assert demo_set.task_names == ["libero_spatial/0"] and demo_set.task_ids == [0, 0, 0, 0]
    assert len(demo_set.episodes) == 4


@pytest.mark.parametrize("setting,odd", [("timestep", 0.001), ("control_hz", 10), ("backend", "mjx"),
                                         ("expert_noise_std", 0.2)])
def test_a_directory_mixing_recording_settings_names_the_files_and_the_setting(tmp_path, setting, odd):
    _write(tmp_path / "a.hdf5", 0)
    _write(tmp_path / "b.hdf5", 1)
    _write(tmp_path / "c.hdf5", 2, **{setting: odd})
    with pytest.raises(ArvlaError, match=rf"differ in {setting}\b") as err:
        load_demo_files(str(tmp_path))
    msg = str(err.value)
    assert f"{COLLECTED[setting]!r} in {tmp_path / 'a.hdf5'}, {tmp_path / 'b.hdf5'}" in msg
    assert f"{odd!r} in {tmp_path / 'c.hdf5'}" in msg


def test_mixed_action_widths_name_the_files(tmp_path):
    _write(tmp_path / "franka.hdf5", 0)
    _write(tmp_path / "so101.hdf5", 1, action_dim=6, joint_dim=6)
    with pytest.raises(ArvlaError, match=rf"differ in action width: 7 in {tmp_path / 'franka.hdf5'}; "
                                         rf"6 in {tmp_path / 'so101.hdf5'}"):
        load_demo_files(str(tmp_path))


def test_a_file_of_another_action_width_than_the_policy_is_named(tmp_path):
    path = _write(tmp_path / "so101.hdf5", 0, action_dim=6, joint_dim=6)
    for spec in (str(path), str(tmp_path)):  # one file, a directory
        with pytest.raises(ArvlaError, match=rf"{path}.* hold 6-wide actions but this policy outputs 7-wide"):
            load_demos(spec, "libero_spatial/0", action_dim=7)


def test_a_killed_writes_temporary_file_is_removed_by_the_next_write(tmp_path):
    stale = tmp_path / ".demos.hdf5.k1ll3d.tmp"  # what `atomic_write` leaves when its process is killed
    stale.write_bytes(b"\x89HDF half a file")
    other = tmp_path / ".other.hdf5.k1ll3d.tmp"
    other.write_bytes(b"")
    _write(tmp_path / "demos.hdf5")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.hdf5.k1ll3d.tmp", "demos.hdf5"]


def test_train_says_how_many_steps_this_call_ran(tmp_path, monkeypatch, capsys):
    _write(tmp_path / "demos.hdf5")
    resumed = {"steps": 40, "start_step": 20, "steps_run": 20, "final": {"loss": 0.5}, "samples_per_s": 100.0,
               "checkpoint_dir": "ckpt"}
    monkeypatch.setattr(pipeline, "train", lambda *a, **k: dict(resumed))
    pipeline.train_on_demos(str(tmp_path / "run"), str(tmp_path / "demos.hdf5"), fallback_task="libero_spatial/0",
                            preset=get_preset("tiny"), steps=40, batch_size=None, encoder="hash")
    assert "trained 20 steps (step 20 -> 40): final loss 0.5000, 100 samples/s -> ckpt" in capsys.readouterr().out
    monkeypatch.setattr(pipeline, "train", lambda *a, **k: dict(resumed, start_step=40, steps_run=0, final={},
                                                                 samples_per_s=None))
    pipeline.train_on_demos(str(tmp_path / "run"), str(tmp_path / "demos.hdf5"), fallback_task="libero_spatial/0",
                            preset=get_preset("tiny"), steps=40, batch_size=None, encoder="hash")
    assert "trained 0 steps: no new steps" in capsys.readouterr().out


def test_a_suite_resume_compares_every_setting_a_demo_set_must_not_mix():
    assert {k: RESUME_SETTINGS[k] for k in RECORDING_SETTINGS if k in RESUME_SETTINGS} == RECORDING_SETTINGS


def test_a_suite_resume_on_another_backend_is_refused_before_any_work(tmp_path, monkeypatch):
    task = get_task("libero_spatial/0")
    path = suite_demo_path(tmp_path, task)
    settings = {"image_size": H, "n_demos": 2, "expert_noise_std": 0.02, "seed": 0, "perturbation": "none",
                "timestep": 0.005, "control_hz": 20.0}
    rng = np.random.default_rng(0)
    demos.write_demos(path, [_episode(rng) for _ in range(2)], instruction=task.instruction, problem_name=task.name,
                      env_args={"task": task.name, "suite": task.suite, "scene": task.scene, "backend": "c",
                                **settings, "perturbation_seed": 0, "max_steps": 220})

    def collect_scene(*args, **kwargs):
        raise AssertionError("the collection started")

    monkeypatch.setattr(suite_lib, "_collect_scene", collect_scene)
    with pytest.raises(ArvlaError, match=rf"{path.name} was collected with backend='c' but this run asks for "
                                         rf"backend='mjx'; pass --backend c to resume it"):
        suite_lib.collect_suite("libero_spatial", tmp_path, 2, backend="mjx", image_size=H, noise_std=0.02,
                                  tasks=[task.name], progress=False)
    assert os.listdir(tmp_path) == [path.name]  # no manifest either
