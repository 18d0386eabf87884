"""benchmarks/recipe_table.py without running anything: the commands each row gives `arvla`, the
gated DAgger row's reuse of the BC row it starts from, the skip of rows already written, and the
table's mean and std."""

import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("recipe_table", ROOT / "benchmarks" / "recipe_table.py")
table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table)


@pytest.fixture
def calls(monkeypatch, tmp_path):
    """Every `arvla` command the table gives, as argument lists; a train or dagger call makes its
    run's checkpoints/ and an eval call writes the run's evaluation JSON (7 of 10 episodes)."""
    made = []

    def fake(*args, log):
        made.append(list(args))
        run = pathlib.Path(args[args.index("--run-dir") + 1])
        if args[0] in ("train", "dagger"):
            (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        if args[0] == "eval":
            (run / "eval_libero_spatial_0.json").write_text(json.dumps({"successes": 7, "episodes": 10}))

    monkeypatch.setattr(table, "_arvla", fake)
    return made


def _main(tmp_path, *extra):
    out = tmp_path / "rows.jsonl"
    table.main(["--runs", str(tmp_path / "runs"), "--out", str(out), "--encoder", "hash", "--episodes", "10", *extra])
    return [json.loads(line) for line in out.read_text().splitlines()]


def test_the_gated_row_starts_from_the_bc_row_of_its_seed_and_chunks(tmp_path, calls):
    rows = _main(tmp_path, "--recipes", "bc_noise,dagger_gate", "--chunks", "chunk8", "--seeds", "1",
                 "--takeover", "0.8")
    assert [(r["recipe"], r["seed"], r["success_rate"]) for r in rows] == [("bc_noise", 1, 0.7), ("dagger_gate", 1, 0.7)]
    assert [c[0] for c in calls] == ["collect", "train", "eval", "dagger", "eval"]  # no second BC for the gate
    bc_run = str(tmp_path / "runs" / "bc_noise_chunk8" / "seed1")
    dagger = calls[3]
    assert dagger[dagger.index("--init-from") + 1] == bc_run
    assert dagger[dagger.index("--demos") + 1] == bc_run + "/demos.hdf5"
    assert dagger[dagger.index("--takeover") + 1] == "0.8" and dagger[dagger.index("--beta0") + 1] == "0"
    assert dagger[dagger.index("--action-horizon") + 1] == "8" and "hash" in dagger
    assert rows[1]["train_steps"] == 2500 + 4 * 500
    assert rows[1]["data_and_train_s"] >= rows[0]["data_and_train_s"]  # the BC row's time is counted in
    # a rerun skips both rows; a gated row alone runs its BC first, in the BC row's directory
    assert _main(tmp_path, "--recipes", "bc_noise,dagger_gate", "--chunks", "chunk8", "--seeds", "1") == rows
    calls.clear()
    _main(tmp_path, "--recipes", "dagger_gate", "--chunks", "single", "--seeds", "0")
    assert [c[0] for c in calls] == ["collect", "train", "dagger", "eval"]
    assert calls[1][calls[1].index("--run-dir") + 1] == str(tmp_path / "runs" / "bc_noise_single" / "seed0")


def test_the_table_is_mean_and_population_std_over_seeds():
    rows = [dict(recipe="bc_noise", chunk="chunk8", seed=s, success_rate=x, episodes=50, demos="50 per task",
                 train_steps=2500, wall_s=600.0) for s, x in enumerate((0.9, 0.8, 1.0))]
    md = table.table(rows)
    assert "| bc_noise | H=8 ensemble | 3 | 90.0 +- 8.2 (90, 80, 100) | 50 | 50 per task | 2500 | 10.0 min |" in md


def test_an_unknown_recipe_is_refused_with_the_valid_ones(tmp_path, calls, capsys):
    with pytest.raises(SystemExit):
        _main(tmp_path, "--recipes", "bc_noisy")
    assert "dagger_gate" in capsys.readouterr().err and not calls
