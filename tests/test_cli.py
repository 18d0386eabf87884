"""CLI: user mistakes give one clear message with the valid choices, not a traceback, before
anything slow is imported or run.

Most tests stop at the parser or the checks (no env, no compile): count flags, names, paths,
defaults, the lazy command modules, the presets the commands resolve their values from, and the
light name lists the parser checks against, compared with the registries.
"""

import argparse
import importlib
import inspect
import re
import subprocess
import sys

import pytest

from arvla_jax import cli
from arvla_jax import dagger, language
from arvla_jax import policy as policy_lib
from arvla_jax import presets
from arvla_jax.cli import names as known
from arvla_jax.cli.studies import PRETRAIN_SCALE_PRESETS
from arvla_jax.experiments import ablation, arvlat_report, bench, so101_collect
from arvla_jax.experiments.pipeline import throughput, train_config
from arvla_jax.presets import PRESETS, get_preset
from envs import perturb, physics
from envs.errors import ArvlaError
from envs.libero.scenes import SUITES
from envs.libero.tasks import TASKS
from envs.so101 import tasks as so101_tasks

COMMANDS = ("collect", "expert", "train", "dagger", "eval", "retrieval-eval", "demo", "ablation", "adapt", "joint-variance", "so101-collect",
            "pretrain-scale", "arvlat-report", "init-states", "export-lerobot", "import-lerobot", "plot", "bench",
            "serve")

# Every count flag, each command that takes it, and the smallest valid value.
COUNT_FLAGS = [
    ("collect", "--n-demos", 1), ("collect", "--batch-worlds", 1), ("collect", "--image-size", 1),
    ("expert", "--episodes", 1), ("expert", "--batch-worlds", 1),
    ("train", "--steps", 1), ("train", "--batch-size", 1), ("train", "--action-horizon", 1),
    ("train", "--chunk-steps", 0), ("train", "--n-rec", 1), ("dagger", "--n-rec", 1), ("demo", "--n-rec", 1),
    ("dagger", "--rounds", 1), ("dagger", "--worlds", 1), ("dagger", "--round-steps", 1),
    ("dagger", "--buffer-rounds", 1), ("dagger", "--horizon", 1), ("dagger", "--batch-size", 1),
    ("eval", "--episodes", 1), ("eval", "--video", 0), ("eval", "--batch-worlds", 1),
    ("retrieval-eval", "--n-per-task", 1), ("retrieval-eval", "--keypoint-size", 1),
    ("eval", "--replan-steps", 1), ("eval", "--resize-size", 1), ("serve", "--port", 1),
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
    ("pretrain-scale", "--finetune-demos", 1),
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
    assert code == 2 and "unknown backend 'warp'; valid backends: auto, c, mjx" in err


def test_eval_without_training_says_what_to_do(capsys, tmp_path):
    code, err = _run(capsys, "eval", "--run-dir", str(tmp_path))
    assert code == 2 and "has no run_config.json: train there first" in err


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


def test_n_rec_reaches_the_policy_config_and_only_when_given():
    from arvla_jax.cli.common import policy_overrides
    assert policy_overrides(_parse("train", "--n-rec", "1", "--action-horizon", "8")) == {"n_rec": 1, "action_horizon": 8}
    assert policy_overrides(_parse("dagger")) == {}
    assert presets.policy_config("tiny", 64, **policy_overrides(_parse("demo", "--n-rec", "3"))).n_rec == 3


def test_defaults_as_before_the_split():
    """Flags not given are None (the command resolves them from the preset) or these values."""
    libero = {"task": "libero_spatial/0", "preset": "tiny", "backend": "auto", "run_dir": "runs/latest",
              "encoder": None}
    expected = {
        "collect": {**libero, "task": None, "seed": 0},
        "expert": {**libero, "perturb": "none", "perturb_seed": 0, "render": False},
        "train": libero,
        "dagger": {**libero, "run_dir": "runs/dagger", "rounds": 8, "worlds": 16, "round_steps": 300,
                   "buffer_rounds": 8, "beta0": 1.0, "beta_decay": 0.5, "labels": "rebuilt", "mixing": "step",
                   "action_bounds": "symmetric", "takeover": 0.0, "takeover_steps": 10,
                   "seed": 0, "init_steps": 0},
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
        "arvlat-report": {"run_dir": "runs/arvlat_report", "preset": "tiny", "seeds": "0,1,2", "eval_windows": 1500,
                          "timing_batches": "1,256", "encoder": None, "demos": None,
                          "configs": "old,new,recursive,n_rec3,exit_0.95,exit_0.99"},
        "init-states": {"task": "libero_spatial/0"},
        "export-lerobot": {"overwrite": False},
        "import-lerobot": {},
        "plot": {},
        "bench": {"task": "libero_spatial/0", "what": "physics,render,rollout,train",
                  "suites": "libero_spatial,libero_object,libero_goal,libero_10", "episodes": 50,
                  "backends": "c,mjx", "worlds": "16,64", "image_size": 128, "policy": "tiny",
                  "out": "benchmarks/results.jsonl"},
        "serve": {"run_dir": "runs/latest", "host": "127.0.0.1", "port": 8000},
        "retrieval-eval": {**libero, "task": None, "perturb": "none", "n_per_task": 20, "lambdas": "5,10,20,30", "seeds": "0",
                           "progress_pointer": False, "keypoint_size": 64, "keypoint_radius": 0.03,
                           "no_gripper_keypoints": False},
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
    for module in ("data", "evaluate", "train", "demo", "studies", "bench", "interop"):
        commands = [n for n in vars(importlib.import_module(f"arvla_jax.cli.{module}")) if n.startswith("cmd_")]
        assert commands and all(n in modules for n in commands)


def test_help_does_not_import_the_command_modules():
    code = ("import sys; from arvla_jax import cli; cli.build_parser().format_help(); "
            "print(sorted(m for m in sys.modules if m.startswith('arvla_jax.cli.') and m not in "
            "('arvla_jax.cli.parsers', 'arvla_jax.cli.flags', 'arvla_jax.cli.checks', 'arvla_jax.cli.names', "
            "'arvla_jax.cli.interop_checks')))")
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


# A wrong name in one flag: refused while parsing, naming the flag, the value and the valid ones.
UNKNOWN_NAMES = [
    (("bench", "--what", "physics,nonsense"), "--what", "unknown benchmark 'nonsense'; valid benchmarks: physics, "
                                                        "render, rollout, spin_train, suite_eval, train"),
    (("demo", "--preset", "nope"), "--preset", "unknown preset 'nope'; valid presets: default, tiny"),
    (("eval", "--task", "nope"), "--task", "unknown task 'nope'; valid tasks: libero_10/0"),
    (("eval", "--perturb", "none,fog"), "--perturb", "unknown perturbation 'fog'"),
    (("expert", "--suite", "libero_90"), "--suite", "unknown suite 'libero_90'"),
    (("collect", "--encoder", "bert"), "--encoder",
     "unknown instruction encoder 'bert'; valid instruction encoders: hash"),
    (("ablation", "--rows", "full,nope"), "--rows", "unknown ablation row 'nope'"),
    (("ablation", "--conditions", "blur"), "--conditions", "unknown perturbation 'blur'"),
    (("ablation", "--seeds", "0,x"), "--seeds", "expected a comma list of integers >= 0, got '0,x'"),
    (("adapt", "--condition", "distractor"), "--condition", "unknown visual perturbation 'distractor'; valid visual "
                                                            "perturbations: camera, color, light"),
    (("so101-collect", "--tasks", "cond_bowl,nope"), "--tasks", "unknown HeteroMotion task 'nope'"),
    (("pretrain-scale", "--fractions", "0,2"), "--fractions", "expected a comma list of numbers in [0, 1], got '0,2'"),
    (("pretrain-scale", "--downstream", "nope"), "--downstream", "unknown HeteroMotion task 'nope'"),
    (("pretrain-scale", "--backend", "auto"), "--backend", "unknown backend 'auto'; valid backends: c, mjx"),
    (("init-states", "--suite", ","), "--suite", "expected a comma list of suites, got ','"),
    (("bench", "--worlds", "16,0"), "--worlds", "expected a comma list of integers >= 1, got '16,0'"),
    (("bench", "--backends", "c,warp"), "--backends", "unknown backend 'warp'"),
    (("bench", "--suites", "libero_90"), "--suites", "unknown suite 'libero_90'"),
    (("bench", "--policy", "huge"), "--policy", "unknown policy size 'huge'"),
    (("joint-variance", "--set", "a="), "--set", "expected NAME=GLOB[,GLOB...], got 'a='"),
    (("retrieval-eval", "--lambdas", "5,-1"), "--lambdas", "expected a comma list of finite numbers >= 0, got '5,-1'"),
]


@pytest.mark.parametrize("argv,flag,message", UNKNOWN_NAMES, ids=[" ".join(argv) for argv, _, _ in UNKNOWN_NAMES])
def test_unknown_names_are_refused_while_parsing(capsys, argv, flag, message):
    with pytest.raises(SystemExit) as exit_info:
        _parse(*argv)
    assert exit_info.value.code == 2
    assert f"argument {flag}: {message}" in capsys.readouterr().err


def test_missing_paths_and_clashing_flags_are_refused_before_the_command_runs(capsys, tmp_path):
    missing = str(tmp_path / "missing")
    cases = [
        (("eval", "--run-dir", missing), f"run directory {missing!r} does not exist: train there first"),
        (("train", "--demos", f"{missing}.hdf5"), f"demo file '{missing}.hdf5' does not exist"),
        (("train", "--run-dir", missing), f"demo file '{missing}/demos.hdf5' does not exist"),
        (("adapt", "--run-dir", missing), f"run directory '{missing}/no_reg/seed0' does not exist"),
        (("ablation", "--report", "--run-dir", missing), f"run directory {missing!r} does not exist: --report"),
        (("joint-variance", "--set", f"a={missing}/*.hdf5"), f"no file matches '{missing}/*.hdf5'"),
        (("joint-variance",), "give at least one --set NAME=GLOB"),
        (("pretrain-scale", "--demos", missing), f"demo directory {missing!r} does not exist"),
        (("collect", "--suite", "libero_goal", "--task", "libero_goal/0"), "not both"),
        (("retrieval-eval", "--run-dir", missing), f"run directory {missing!r} does not exist: train there first"),
    ]
    for argv, message in cases:
        code, err = _run(capsys, *argv)
        assert code == 2 and err.startswith(f"arvla {argv[0]}: error: ") and message in err, (argv, err)
    assert not (tmp_path / "missing").exists()


def test_retrieval_eval_takes_a_suite_alone_and_refuses_a_suite_with_a_task(tmp_path):
    from arvla_jax.cli import checks
    (tmp_path / "run_config.json").write_text("{}")
    (tmp_path / "d.hdf5").touch()
    common = ("retrieval-eval", "--run-dir", str(tmp_path), "--demos", str(tmp_path / "d.hdf5"))
    checks.retrieval_eval(_parse(*common, "--suite", "libero_spatial"))  # --task is not implied
    assert _parse(*common).task is None  # the command falls back to libero_spatial/0
    with pytest.raises(ArvlaError, match="either --suite .*'libero_spatial'.* or --task .*'libero_spatial/0'.*not both"):
        checks.retrieval_eval(_parse(*common, "--suite", "libero_spatial", "--task", "libero_spatial/0"))


def test_mistakes_are_reported_before_jax_or_mujoco_is_imported():
    """In a fresh interpreter: a wrong name or a missing path exits 2 with its message, and neither
    JAX, MuJoCo, brax, OpenCV nor a command module has been imported (they take seconds)."""
    argvs = [["eval", "--task", "nope", "--run-dir", "/nonexistent"], ["eval", "--run-dir", "/nonexistent"],
             ["demo", "--preset", "nope"], ["bench", "--what", "nonsense"], ["train", "--demos", "/nonexistent.hdf5"]]
    code = ("import sys\nfrom arvla_jax import cli\n"
            f"for argv in {argvs!r}:\n"
            "    try:\n        cli.main(argv)\n    except SystemExit as e:\n        print(e.code)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'mujoco', 'brax', 'cv2', 'orbax') "
            "or m in ('arvla_jax.cli.evaluate', 'arvla_jax.cli.demo', 'arvla_jax.cli.bench', 'arvla_jax.cli.train')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["2"] * len(argvs) + ["[]"]
    for message in ("argument --task: unknown task 'nope'", "run directory '/nonexistent' does not exist",
                    "argument --preset: unknown preset 'nope'", "argument --what: unknown benchmark 'nonsense'",
                    "demo file '/nonexistent.hdf5' does not exist"):
        assert message in proc.stderr


def test_light_names_match_the_registries():
    """cli/names.py copies the registries' names so that flags are checked without importing JAX;
    each copy equals its registry."""
    assert known.LIBERO_SUITES == tuple(SUITES)
    assert known.LIBERO_TASKS == tuple(TASKS)
    assert known.PRESETS == tuple(PRESETS)
    assert (known.TASK_EXPERT_NOISE, known.SUITE_EXPERT_NOISE) == (presets.TASK_EXPERT_NOISE,
                                                                   presets.SUITE_EXPERT_NOISE)
    assert known.PRETRAIN_SCALE_PRESETS == tuple(PRETRAIN_SCALE_PRESETS)
    assert known.PHYSICS_BACKENDS == tuple(physics.BACKENDS)
    assert known.PERTURBATIONS == tuple(perturb.PERTURBATIONS)
    assert known.RENDER_PERTURBATIONS == tuple(n for n, p in perturb.PERTURBATIONS.items() if p.kind == "render")
    assert known.ENCODERS == tuple(language.ENCODERS)
    assert known.CHUNK_EXECS == tuple(policy_lib.CHUNK_EXEC)
    assert known.DAGGER_LABELS == tuple(dagger.LABELS)
    assert known.DAGGER_MIXING == dagger.MIXING
    assert known.DAGGER_ACTION_BOUNDS == tuple(dagger.ACTION_BOUNDS)
    assert known.DEMO_RECIPES == tuple(presets.RECIPES)
    assert known.ARVLAT_CONFIGS == tuple(arvlat_report.VARIANTS)
    assert {p.recipe for p in PRESETS.values()} <= set(presets.RECIPES)
    assert {p.demo_chunk_exec for p in PRESETS.values()} <= set(policy_lib.CHUNK_EXEC)
    assert known.ABLATION_ROWS == tuple(row[0] for row in ablation.ABLATION_ROWS)
    assert set(known.BENCH_ITEMS) == set(re.findall(r'"(\w+)" in what', inspect.getsource(bench.main)))
    assert set(known.POLICY_SIZES) == {p.policy for p in PRESETS.values()}
    assert known.SO101_TASKS == tuple(so101_tasks.HETERO_TASKS)
    assert (known.SO101_TABLE2_TASKS, known.SO101_DOWNSTREAM_TASKS) == (so101_tasks.TABLE2_TASKS,
                                                                       so101_tasks.DOWNSTREAM_TASKS)
    assert known.SO101_TASK_SETS == tuple(so101_collect.TASK_SETS)
