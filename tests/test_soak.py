"""benchmarks/soak.py counts what it ran: world-steps, bad actions, unhealthy worlds by kind, and
stops at its time budget saying so. One tiny run (2 worlds, 5 steps, one scene, one compile)."""

import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("soak", ROOT / "benchmarks" / "soak.py")
soak = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(soak)

WORLDS, STEPS = 2, 5


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("soak") / "soak.jsonl"
    # every step carries a bad entry: NaN/inf in world 0, +-1e30 in world 1; the budget stops it
    # after its first call, 3 calls short of the target
    rows = soak.main(["--scenes", "so101", "--backends", "c", "--worlds", str(WORLDS), "--steps-per-call", str(STEPS),
                      "--world-steps-per-scene", str(4 * WORLDS * STEPS), "--time-budget-s", "1e-9",
                      "--bad-action-rate", "1", "--nonfinite-fraction", "0.5", "--out", str(out), "--no-progress"])
    return rows, out


def test_counts_of_a_run(run):
    rows, out = run
    (row,) = rows
    assert (row["scene"], row["backend"], row["calls"]) == ("so101", "c", 1)
    assert row["world_steps"] == WORLDS * STEPS and row["episodes"] == WORLDS
    assert row["complete"] is False and row["target_world_steps"] == 4 * WORLDS * STEPS
    assert (row["bad_actions_nonfinite"], row["bad_actions_huge"]) == (STEPS, STEPS)
    # the NaN world is unhealthy (held still), the world given only huge finite actions is not
    assert (row["episodes_nonfinite_action"], row["unhealthy_nonfinite_action"], row["unhealthy_finite_only"]) == (
        1, 1, 0)
    assert row["nonfinite_physics_states"] == 0 and row["nonfinite_final_states"] == 0
    assert row["world_steps_per_s"] > 0 and row["compile_s"] > 0
    assert [json.loads(line) for line in out.read_text().splitlines()] == rows


@pytest.mark.parametrize("flag", ["--worlds", "--steps-per-call", "--world-steps-per-scene", "--time-budget-s"])
def test_a_flag_at_or_below_zero_is_refused_by_name(flag, capsys):
    with pytest.raises(SystemExit):
        soak.main([flag, "0"])
    assert f"argument {flag}: must be > 0, got 0" in capsys.readouterr().err
