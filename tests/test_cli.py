"""CLI: user mistakes give one clear message with the valid choices, not a traceback.

Most tests stop at the parser (no env, no compile): count flags, defaults, the lazy command
modules, the presets the commands resolve their values from.
"""

import argparse
import importlib
import subprocess
import sys

import pytest

from arvla_jax import cli
from arvla_jax.experiments.pipeline import throughput, train_config
from arvla_jax.presets import PRESETS, get_preset
from envs.errors import ArvlaError

COMMANDS = ("collect", "expert", "train", "eval", "demo", "ablation", "adapt", "joint-variance", "so101-collect",
            "pretrain-scale", "init-states", "bench")

# Every count flag, each command that takes it, and the smallest valid value.
COUNT_FLAGS = [
    ("collect", "--n-demos", 1), ("collect", "--batch-worlds", 1), ("collect", "--image-size", 1),
    ("expert", "--episodes", 1), ("expert", "--batch-worlds", 1),
    ("train", "--steps", 1), ("train", "--batch-size", 1),
    ("eval", "--episodes", 1), ("eval", "--video", 0), ("eval", "--batch-worlds", 1),
    ("demo", "--n-demos", 1), ("demo", "--steps", 1), ("demo", "--batch-size", 1), ("demo", "--episodes", 1),
    ("demo", "--video", 0),
    ("ablation", "--n-demos", 1), ("ablation", "--steps", 1), ("ablation", "--batch-size", 1),
    ("ablation", "--episodes", 1),
    ("adapt", "--n-target-demos", 1), ("adapt", "--adapt-steps", 1), ("adapt", "--episodes", 1),
    ("joint-variance", "--bins", 1),
    ("so101-collect", "--n-demos", 1), ("so101-collect", "--width", 1), ("so101-collect", "--height", 1),
    ("so101-collect", "--batch", 1),
    ("pretrain-scale", "--pretrain-steps", 1), ("pretrain-scale", "--finetune-steps", 1),
    ("pretrain-scale", "--batch-size", 1), ("pretrain-scale", "--episodes", 1),
    ("bench", "--episodes", 1), ("bench", "--batch-worlds", 1), ("bench", "--image-size", 1),
]


def _run(capsys, *argv):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(list(argv))
    return exit_info.value.code, capsys.readouterr().err


def _parse(*argv):
    return cli.build_parser().parse_args(list(argv))


def test_unknown_task_lists_valid_tasks(capsys):
    code, err = _run(capsys, "expert", "--task", "libero_spatial/42")
    assert code == 2
    assert "unknown task 'libero_spatial/42'" in err and "libero_spatial/0" in err


def test_unknown_preset_lists_valid_presets(capsys):
    code, err = _run(capsys, "collect", "--preset", "huge", "--run-dir", "/nonexistent")
    assert code == 2 and "unknown preset 'huge'" in err and "default, tiny" in err


def test_unknown_pretrain_scale_preset_is_refused(capsys):
    code, err = _run(capsys, "pretrain-scale", "--preset", "huge", "--out", "/nonexistent")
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


def test_joint_variance_set_without_a_name_is_refused(capsys, tmp_path):
    code, err = _run(capsys, "joint-variance", "--set", "no-equals-sign", "--out", str(tmp_path))
    assert code == 2 and "NAME=GLOB" in err and "no-equals-sign" in err


@pytest.mark.parametrize("command,flag,minimum", COUNT_FLAGS)
def test_count_flags_refuse_values_below_their_range(capsys, command, flag, minimum):
    assert getattr(_parse(command, flag, str(minimum)), flag[2:].replace("-", "_")) == minimum
    for bad in (str(minimum - 1), "-3", "two", "1.5"):
        with pytest.raises(SystemExit) as exit_info:
            _parse(command, flag, bad)
        err = capsys.readouterr().err
        assert exit_info.value.code == 2
        assert f"argument {flag}: expected an integer >= {minimum}, got '{bad}'" in err


def test_video_zero_means_no_video_not_the_presets():
    assert _parse("eval", "--video", "0").video == 0
    assert _parse("demo", "--video", "0").video == 0


def test_defaults_as_before_the_split():
    """Flags not given are None (the command resolves them from the preset) or these values."""
    libero = {"task": "libero_spatial/0", "preset": "tiny", "backend": "auto", "run_dir": "runs/latest",
              "encoder": "hash"}
    expected = {
        "collect": {**libero, "task": None, "seed": 0},
        "expert": {**libero, "perturb": "none", "perturb_seed": 0, "render": False},
        "train": libero,
        "eval": {**libero, "perturb": "none", "perturb_seed": 0},
        "demo": {**libero, "run_dir": "runs/demo"},
        "ablation": {**libero, "run_dir": "runs/ablation", "seeds": "0,1,2", "conditions": "none,color,light",
                     "report": False},
        "adapt": {**libero, "run_dir": "runs/ablation", "condition": "color", "n_target_demos": 10,
                  "seeds": "0,1,2"},
        "joint-variance": {"set": [], "bins": 100, "out": "runs/joint_variance"},
        "so101-collect": {"tasks": "all", "n_demos": 50, "out": "data/so101", "width": 128, "height": 96,
                          "no_render": False, "batch": 25, "noise": 0.02, "seed": 0},
        "pretrain-scale": {"demos": "data/so101", "out": "runs/pretrain_scale", "preset": "default"},
        "init-states": {"task": "libero_spatial/0"},
        "bench": {"task": "libero_spatial/0", "what": "physics,render,rollout,train",
                  "suites": "libero_spatial,libero_object,libero_goal,libero_10", "episodes": 50,
                  "backends": "c,mjx", "worlds": "16,64", "image_size": 128, "policy": "tiny",
                  "out": "benchmarks/results.jsonl"},
    }
    for command in COMMANDS:
        parsed = {k: v for k, v in vars(_parse(command)).items() if k not in ("fn", "command")}
        given = {k: v for k, v in parsed.items() if v is not None}
        assert given == {k: v for k, v in expected[command].items() if v is not None}, command


def test_every_command_has_help_and_a_command_function(capsys):
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert tuple(sub.choices) == COMMANDS
    modules = {}
    for command in COMMANDS:
        with pytest.raises(SystemExit) as exit_info:
            _parse(command, "--help")
        assert exit_info.value.code == 0 and f"usage: arvla {command}" in capsys.readouterr().out
        fn = _parse(command).fn
        assert fn.__name__ == "cmd_" + command.replace("-", "_")
        modules[fn.__name__] = fn
    for module in ("data", "evaluate", "train", "demo", "studies", "bench"):
        commands = [n for n in vars(importlib.import_module(f"arvla_jax.cli.{module}")) if n.startswith("cmd_")]
        assert commands and all(n in modules for n in commands)


def test_help_does_not_import_the_command_modules():
    code = ("import sys; from arvla_jax import cli; cli.build_parser().format_help(); "
            "print(sorted(m for m in sys.modules if m.startswith('arvla_jax.cli.') and m not in "
            "('arvla_jax.cli.parsers', 'arvla_jax.cli.flags')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_train_config_takes_explicit_values_and_caps_checkpoints():
    tiny = get_preset("tiny")
    cfg = train_config(tiny)
    assert cfg.steps == PRESETS["tiny"].train_steps
    short = train_config(tiny, steps=3, batch_size=5)
    assert (short.steps, short.batch_size, short.ckpt_every) == (3, 5, min(cfg.ckpt_every, 3))
    with pytest.raises(ArvlaError, match="unknown preset 'huge'"):
        get_preset("huge")


@pytest.mark.parametrize("samples_per_s,text", [(1234.4, "1234 samples/s"), (None, "already finished"),
                                                (0.0, "already finished")])
def test_throughput_of_a_finished_run_does_not_crash(samples_per_s, text):
    assert text in throughput(samples_per_s)
