"""CLI: user mistakes give one clear message with the valid choices, not a traceback."""

import pytest

from arvla_jax import cli


def _run(capsys, *argv):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(list(argv))
    return exit_info.value.code, capsys.readouterr().err


def test_unknown_task_lists_valid_tasks(capsys):
    code, err = _run(capsys, "expert", "--task", "libero_spatial/42")
    assert code == 2
    assert "unknown task 'libero_spatial/42'" in err and "libero_spatial/0" in err


def test_unknown_preset_lists_valid_presets(capsys):
    code, err = _run(capsys, "collect", "--preset", "huge", "--run-dir", "/nonexistent")
    assert code == 2 and "unknown preset 'huge'" in err and "default, tiny" in err


def test_unknown_backend_lists_valid_backends(capsys):
    code, err = _run(capsys, "expert", "--backend", "warp")
    assert code == 2 and "valid backends: c, mjx" in err


def test_eval_without_training_says_what_to_do(capsys, tmp_path):
    code, err = _run(capsys, "eval", "--run-dir", str(tmp_path))
    assert code == 2 and "train there first" in err


def test_train_on_corrupt_demo_file_names_the_file(capsys, tmp_path):
    bad = tmp_path / "demos.hdf5"
    bad.write_bytes(b"not an hdf5 file")
    code, err = _run(capsys, "train", "--demos", str(bad), "--run-dir", str(tmp_path))
    assert code == 2 and "demos.hdf5" in err
