"""benchmarks/bench_program_store.py: its argument checks (the benchmark itself compiles MJX
programs, minutes on a CPU: it runs as a benchmark, not a test)."""

import importlib.util
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_program_store", ROOT / "benchmarks" / "bench_program_store.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


@pytest.mark.parametrize("flags, message", [
    (["--suite", "libero_nope"], "libero_spatial"), (["--policy", "huge"], "tiny or default"),
    (["--episodes", "0"], "--episodes"), (["--image-size", "4"], "--image-size")])
def test_bad_arguments_are_refused(tmp_path, flags, message):
    with pytest.raises(bench.ArgError, match=message):
        bench.parse_args(["--out", str(tmp_path / "s.json"), *flags])


def test_arguments_parse(tmp_path):
    args = bench.parse_args(["--out", str(tmp_path / "s.json"), "--suite", "libero_10", "--episodes", "3"])
    assert (args.suite, args.episodes, args.policy, args.image_size) == ("libero_10", 3, "tiny", 64)
    with pytest.raises(bench.ArgError, match="directory"):
        bench.parse_args(["--out", str(tmp_path)])
    assert [store for _, store in bench.MODES] == ["0", "0", "1", "1"]
