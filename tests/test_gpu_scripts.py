"""The GPU scripts parse, and pick the instruction encoder the machine can run."""

import glob
import os
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("script", sorted(glob.glob(os.path.join(ROOT, "benchmarks", "*.sh"))),
                         ids=os.path.basename)
def test_script_parses(script):
    subprocess.run(["bash", "-n", script], check=True)


@pytest.mark.parametrize("python, encoder", [("false", "hash"), ("true", "minilm")])
def test_encoder_falls_back_to_hash_without_the_weights_package(python, encoder):
    # PY stands for the machine's python: `false` cannot import the weights package, `true` can
    env = {k: v for k, v in os.environ.items() if k != "ENCODER"}
    out = subprocess.run(["bash", "-c", "source benchmarks/gpu_env.sh && echo \"=$ENCODER\""], cwd=ROOT,
                         env=dict(env, PY=python, SKIP_WHEELS="1"), capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == f"={encoder}"
    assert f"instruction encoder: {encoder}" in out.stdout


def test_a_chosen_encoder_is_kept():
    out = subprocess.run(["bash", "-c", "source benchmarks/gpu_env.sh && echo \"=$ENCODER\""], cwd=ROOT,
                         env=dict(os.environ, PY="false", SKIP_WHEELS="1", ENCODER="minilm"),
                         capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "=minilm"
