"""The README's commands stay true: every `arvla` line of its "Command line" block parses with
`arvla`'s own parser (command, flags, names, counts), every `python3 dev.py WORD` it shows is a
command of dev.py, and documented commands run in a subprocess up to their checks."""

import importlib.util
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

from arvla_jax import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def code_block(heading: str) -> str:
    """The first ``` block after the `## heading` line."""
    section = README.split(f"\n## {heading}\n", 1)[1]
    return section.split("```", 2)[1]


def arvla_lines(block: str) -> list[list[str]]:
    """The arguments of each `arvla ...` line of `block`, comments dropped."""
    return [shlex.split(line, comments=True)[1:] for line in block.splitlines() if line.startswith("arvla ")]


ARVLA_LINES = arvla_lines(code_block("Command line"))


def test_the_command_line_block_is_found():
    assert len(ARVLA_LINES) >= 15
    assert {argv[0] for argv in ARVLA_LINES} >= {"expert", "collect", "train", "eval", "bench", "demo"}


@pytest.mark.parametrize("argv", ARVLA_LINES, ids=[" ".join(a) for a in ARVLA_LINES])
def test_every_documented_arvla_line_parses(capsys, argv):
    try:
        args = cli.build_parser().parse_args(argv)
    except SystemExit:
        pytest.fail(f"README: `arvla {' '.join(argv)}` is refused: {capsys.readouterr().err}")
    assert args.command == argv[0]


def test_a_stale_line_would_be_caught(capsys):
    """The check above is not vacuous: an unknown flag or name fails to parse."""
    for argv in (["eval", "--run-dir", "runs/x", "--tasks", "libero_spatial/0"], ["bench", "--what", "physic"]):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args(argv)
    capsys.readouterr()


def test_every_dev_py_command_the_readme_shows_exists():
    spec = importlib.util.spec_from_file_location("dev", ROOT / "dev.py")
    dev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dev)  # dev.py runs nothing on import
    shown = set(re.findall(r"python3 dev\.py (\w+)", README))
    assert shown >= {"demo", "test", "arvla"} and shown <= set(dev.COMMANDS)


def test_documented_commands_run_in_a_subprocess(tmp_path):
    """As a user types them, in a fresh directory: `arvla --help` lists every command the block
    shows, and `arvla eval` before any training says what to do, at once."""
    arvla = pathlib.Path(sys.executable).parent / "arvla"  # the console script, beside the venv's python
    base = [str(arvla)] if arvla.exists() else [sys.executable, "-m", "arvla_jax.cli"]
    out = subprocess.run([*base, "--help"], capture_output=True, text=True, cwd=tmp_path, check=True).stdout
    assert all(argv[0] in out for argv in ARVLA_LINES)
    train_first = next(a for a in ARVLA_LINES if a[0] == "eval")
    proc = subprocess.run([*base, *train_first], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2 and "train there first" in proc.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written before the check refused the run
