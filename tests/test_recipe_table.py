"""benchmarks/recipe_table.py without running anything: the commands each row gives `arvla`, the
skip of rows already written, and the table's mean and sample std."""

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


def test_the_gated_row_is_bc_inside_dagger_then_gated_rounds(tmp_path, calls):
    rows = _main(tmp_path, "--recipes", "bc_noise,dagger_gate", "--chunks", "chunk8", "--seeds", "1",
                 "--takeover", "0.8", "--rounds", "3")
    assert [(r["recipe"], r["seed"], r["success_rate"]) for r in rows] == [("bc_noise", 1, 0.7), ("dagger_gate", 1, 0.7)]
    assert [c[0] for c in calls] == ["collect", "train", "eval", "collect", "dagger", "eval"]
    gate_run = str(tmp_path / "runs" / "dagger_gate_chunk8" / "seed1")
    collect, dagger = calls[3], calls[4]
    assert collect[collect.index("--seed") + 1] == "1" and collect[collect.index("--expert-noise") + 1] == "0.05"
    assert dagger[dagger.index("--demos") + 1] == gate_run + "/demos.hdf5"
    assert dagger[dagger.index("--init-steps") + 1] == "2500" and dagger[dagger.index("--beta0") + 1] == "0"
    assert dagger[dagger.index("--takeover") + 1] == "0.8" and dagger[dagger.index("--takeover-steps") + 1] == "10"
    assert dagger[dagger.index("--action-horizon") + 1] == "8" and "hash" in dagger
    assert rows[1]["train_steps"] == 2500 + 3 * 500 and "(gated)" in rows[1]["demos"]
    # the ungated row gives no gate; a rerun skips the rows already written
    calls.clear()
    _main(tmp_path, "--recipes", "dagger_demos", "--chunks", "chunk8", "--seeds", "1")
    assert [c[0] for c in calls] == ["collect", "dagger", "eval"] and "--takeover" not in calls[1]
    calls.clear()
    _main(tmp_path, "--recipes", "bc_noise,dagger_gate,dagger_demos", "--chunks", "chunk8", "--seeds", "1")
    assert calls == []


def test_n_rec_goes_to_train_and_dagger_and_into_the_row(tmp_path, calls):
    rows = _main(tmp_path, "--recipes", "bc_noise,dagger", "--chunks", "chunk8", "--seeds", "0", "--n-rec", "1")
    train, dagger = calls[1], calls[3]
    assert [c[0] for c in calls] == ["collect", "train", "eval", "dagger", "eval"]
    assert train[train.index("--n-rec") + 1] == "1" and dagger[dagger.index("--n-rec") + 1] == "1"
    assert [r["n_rec"] for r in rows] == [1, 1] and "--n-rec" not in calls[0]


def test_the_table_is_mean_and_sample_std_over_seeds():
    rows = [dict(recipe="bc_noise", chunk="chunk8", seed=s, success_rate=x, episodes=50, demos="50 per task",
                 train_steps=2500, wall_s=600.0) for s, x in enumerate((0.9, 0.8, 1.0))]
    md = table.table(rows)
    assert "| bc_noise | H=8 ensemble | 3 | 90.0 ± 10.0 (90, 80, 100) | 50 | 50 per task | 2500 | 10.0 min |" in md


def test_an_unknown_recipe_is_refused_with_the_valid_ones(tmp_path, calls, capsys):
    with pytest.raises(SystemExit):
        _main(tmp_path, "--recipes", "bc_noisy")
    assert "dagger_gate" in capsys.readouterr().err and not calls
