"""benchmarks/expert_relabel.py's flags and its per-suite arithmetic (no simulation: the experts it
drives are tested in test_expert_relabel)."""

import importlib.util
import math
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("expert_relabel", ROOT / "benchmarks" / "expert_relabel.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_expert_flag_and_its_robot(capsys):
    args = bench.parse_args(["--suites", "libero_goal", "--expert", "stateless"])
    assert args.expert == "stateless" and args.suites == ("libero_goal",)
    assert bench.parse_args([]).expert == "resumed"
    with pytest.raises(SystemExit):
        bench.parse_args(["--suites", "libero_goal,so101", "--expert", "stateless"])
    assert "leave so101 out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.parse_args(["--expert", "memoryless"])
    assert "resumed" in capsys.readouterr().err


def _row(task, disturbance, success, already=False):
    return dict(task=task, disturbance=disturbance, init_index=0, prefix=0 if disturbance == "reset" else 20,
                success=success, already=already, steps=None, rebuilt_step=0, rebuilt_phase=0, tipped=False,
                at_limit=False, healthy=True)


def test_summary_counts_and_ratio():
    rows = ([_row("a", "reset", True), _row("a", "reset", True), _row("b", "reset", True), _row("b", "reset", False)]
            + [_row("a", "random", True), _row("a", "random", False), _row("b", "random", True, already=True)]
            + [_row("a", "noisy_expert", True), _row("b", "noisy_expert", True)])
    s = bench.summarize("libero_goal", rows)
    assert s["reset_success"] == 0.75 and s["disturbed_episodes"] == 4   # the already-done world left out
    assert s["disturbed_success"] == 0.75 and math.isclose(s["ratio"], 1.0) and s["meets_target"]
    assert s["random_success"] == 0.5 and s["already_done"] == {"random": 1, "noisy_expert": 0}
    assert s["failures"] == 1 and s["reset_failures"] == ["b#0"]
    per = {t["task"]: t for t in bench.per_task(rows)}
    assert per["a"]["random"] == [1, 2] and per["b"]["random"] == [0, 0]
