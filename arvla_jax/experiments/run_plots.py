"""`arvla plot`: a run's training curves and success against training step, from its JSONL logs, as one PNG.

What a run directory may hold, and what is drawn from it:
  train_log.jsonl, stacked_train_log.jsonl   one row per log point: step, loss and the other losses,
                                             learning_rate, grad_norm (a stacked run: one value per run)
  dagger_log.jsonl                           one row per DAgger round: step, success_rate of its rollout
  eval_*.json (beside checkpoints/)          `arvla eval`'s rows: success_rate at the run's last step
One panel per metric name (losses share a log-scale panel), and a success panel when there is success.
"""

from __future__ import annotations

import glob
import json
import os

import matplotlib
import numpy as np

from envs.errors import ArvlaError

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the non-interactive backend is chosen)

TRAIN_LOGS = ("train_log.jsonl", "stacked_train_log.jsonl")
SUCCESS_LOG = "dagger_log.jsonl"


def read_jsonl(path: str) -> list[dict]:
    """The rows of a JSONL file; a torn last line (a run killed mid-write) is skipped."""
    rows = []
    with open(path) as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


def training_series(rows: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{metric: (steps [N], values [N] or [N, R] for R stacked runs)} of a training log."""
    names = [k for k in rows[0] if k != "step"] if rows else []
    out = {}
    for name in names:
        kept = [(r["step"], r[name]) for r in rows if isinstance(r.get(name), (int, float, list))]
        if kept:
            steps, values = zip(*kept)
            out[name] = (np.asarray(steps), np.asarray(values, dtype=np.float64))
    return out


def success_series(run_dir: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{label: (steps, success rates)} from DAgger's round log and `arvla eval`'s JSON files."""
    out = {}
    path = os.path.join(run_dir, SUCCESS_LOG)
    if os.path.exists(path):
        rows = [r for r in read_jsonl(path) if r.get("success_rate") is not None and "step" in r]
        if rows:
            out["DAgger rollouts"] = (np.asarray([r["step"] for r in rows]),
                                      np.asarray([r["success_rate"] for r in rows], np.float64))
    step = _last_checkpoint_step(os.path.join(run_dir, "checkpoints"))
    for path in sorted(glob.glob(os.path.join(run_dir, "eval_*.json"))):
        with open(path) as f:
            row = json.load(f)
        if step is not None and isinstance(row, dict) and "success_rate" in row:
            label = os.path.splitext(os.path.basename(path))[0]
            out[label] = (np.asarray([step]), np.asarray([row["success_rate"]], np.float64))
    return out


def _last_checkpoint_step(directory: str) -> int | None:
    """The largest step directory (orbax names them by step) under `directory`, None if there is none."""
    steps = [int(n) for n in os.listdir(directory) if n.isdigit()] if os.path.isdir(directory) else []
    return max(steps) if steps else None


def _draw(ax, steps, values, label: str) -> None:
    if values.ndim == 1:
        ax.plot(steps, values, label=label)
    else:
        for i in range(values.shape[1]):
            ax.plot(steps, values[:, i], label=f"{label} [{i}]", lw=0.8)


def plot_run(run_dir: str, out: str | None = None) -> dict:
    """Draws the run's curves (module docstring) into `out` (default RUN_DIR/training_curves.png).
    Returns {"png", "series"}; ArvlaError when the run has no log to draw."""
    logs = [os.path.join(run_dir, n) for n in TRAIN_LOGS if os.path.exists(os.path.join(run_dir, n))]
    series = {}
    for path in logs:
        rows = read_jsonl(path)
        series.update({(os.path.basename(path), k): v for k, v in training_series(rows).items()})
    success = success_series(run_dir)
    if not series and not success:
        raise ArvlaError(f"{run_dir!r} holds no training log ({', '.join(TRAIN_LOGS)}), {SUCCESS_LOG} or eval_*.json "
                         "to plot")
    names = sorted({name for _, name in series}, key=lambda n: (not n.endswith("loss"), n))
    losses = [n for n in names if "loss" in n]
    panels = (["losses"] if losses else []) + [n for n in names if n not in losses] + (["success"] if success else [])
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.4 * len(panels)), sharex=True, squeeze=False)
    for ax, panel in zip(axes[:, 0], panels):
        if panel == "success":
            for label, (steps, rates) in success.items():
                ax.plot(steps, rates, marker="o", label=label)
            ax.set_ylim(-0.02, 1.02)
        else:
            for (log, name), (steps, values) in series.items():
                if name == panel or (panel == "losses" and name in losses):
                    _draw(ax, steps, values, name if len(logs) == 1 else f"{log}: {name}")
            if panel == "losses" and all(np.all(series[k][1] > 0) for k in series if k[1] in losses):
                ax.set_yscale("log")
        ax.set_ylabel(panel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("training step")
    fig.suptitle(os.path.basename(os.path.normpath(run_dir)))
    fig.tight_layout()
    out = out or os.path.join(run_dir, "training_curves.png")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return {"png": out, "series": sorted({n for _, n in series}) + sorted(success)}
