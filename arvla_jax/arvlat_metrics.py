"""The ARVLAT paper's offline metrics (§5, Tables 3-7 and the paired t-test), in float64 NumPy.

Every figure is computed on normalised actions (the [-1, 1] targets the heads regress), over
held-out windows: `pred`, `target` are `[W, D]` (D = 10: x y z, r6d_0..5, gripper). How the paper's
words are read here, since it does not spell them out:

- MSE, RMSE, MAE, "accuracy within 0.1" (Table 3): over every element (window x dimension);
  accuracy is the share of elements with |error| <= 0.1, the same count as Table 5's 0.10 row.
- Table 4: per dimension, MAE, RMSE, max |error| and Pearson's r of prediction and target.
- Table 5: share of elements with |error| <= threshold.
- Table 6: percentiles of the per-window error norm ||pred - target||_2 over the D dimensions
  (the paper's median 0.39 beside an MAE of 0.098 fits an L2 norm over 10 dimensions, not a
  per-element error).
- Table 7: the paper's four criteria. Position MAE < 0.15 and correlation > 0.70 must hold on
  each of x, y, z (the paper marked its 0.05-0.17 MAE "Met"; here a 0.17 axis fails it).
- t-test: paired over windows, on each window's MSE (mean over D), `ttest_rel(a, b)`, with the
  95 % confidence interval of the mean difference a - b.
"""

from __future__ import annotations

import numpy as np
from scipy import stats as sps

THRESHOLDS = (0.01, 0.05, 0.10, 0.20, 0.50)  # Table 5's rows
PERCENTILES = (50, 75, 90, 95, 99)  # Table 6's rows
ACCURACY_TOL = 0.10  # Table 3's "accuracy within 0.1"
# Table 7: (criterion, target as text, test on the metrics)
CRITERIA = (
    ("Position MAE", "< 0.15", lambda m: all(v < 0.15 for v in m["per_dim"]["mae"][:3])),
    ("Position Correlation", "> 0.70", lambda m: all(v > 0.70 for v in m["per_dim"]["corr"][:3])),
    ("Overall MSE", "< 0.05", lambda m: m["mse"] < 0.05),
    ("Accuracy @ 0.1", "> 65%", lambda m: m["accuracy"] > 0.65),
)


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson's r of two vectors; NaN where either is constant."""
    a, b = a - a.mean(), b - b.mean()
    denom = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / denom) if denom > 0 else float("nan")


def metrics(pred, target) -> dict:
    """Tables 3-6 of one configuration: `pred`, `target` `[W, D]` -> JSON-ready dict."""
    pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    err = pred - target  # [W, D]
    abs_err = np.abs(err)
    norm = np.linalg.norm(err, axis=-1)  # [W]
    return {
        "n_windows": int(err.shape[0]),
        "mse": float(np.mean(err ** 2)), "rmse": float(np.sqrt(np.mean(err ** 2))), "mae": float(abs_err.mean()),
        "accuracy": float(np.mean(abs_err <= ACCURACY_TOL)),
        "per_dim": {"mae": abs_err.mean(0).tolist(), "rmse": np.sqrt(np.mean(err ** 2, 0)).tolist(),
                    "max": abs_err.max(0).tolist(),
                    "corr": [_pearson(pred[:, d], target[:, d]) for d in range(err.shape[1])]},
        "within": {f"{t:.2f}": float(np.mean(abs_err <= t)) for t in THRESHOLDS},
        "percentiles": {f"P{p}": float(np.percentile(norm, p)) for p in PERCENTILES},
    }


def criteria(m: dict) -> list[dict]:
    """Table 7 rows for one configuration's metrics."""
    pos_mae, pos_corr = m["per_dim"]["mae"][:3], m["per_dim"]["corr"][:3]
    achieved = {"Position MAE": f"{min(pos_mae):.3f}-{max(pos_mae):.3f}",
                "Position Correlation": f"{min(pos_corr):.3f}-{max(pos_corr):.3f}",
                "Overall MSE": f"{m['mse']:.4f}", "Accuracy @ 0.1": f"{100 * m['accuracy']:.1f}%"}
    return [{"metric": name, "target": target, "achieved": achieved[name], "met": bool(test(m))}
            for name, target, test in CRITERIA]


def window_mse(pred, target) -> np.ndarray:
    """float64 `[W]`: each window's MSE over its dimensions."""
    return np.mean((np.asarray(pred, np.float64) - np.asarray(target, np.float64)) ** 2, axis=-1)


def paired_ttest(mse_a, mse_b) -> dict:
    """Paired two-sided t-test of per-window MSEs `a` vs `b` (`[W]` each): t, dof, p, the mean
    difference a - b and its 95 % confidence interval (positive: b has the lower error)."""
    a, b = np.asarray(mse_a, np.float64), np.asarray(mse_b, np.float64)
    diff = a - b
    n = diff.shape[0]
    res = sps.ttest_rel(a, b)
    half = sps.t.ppf(0.975, n - 1) * diff.std(ddof=1) / np.sqrt(n)
    return {"t": float(res.statistic), "dof": int(n - 1), "p": float(res.pvalue), "mean_diff": float(diff.mean()),
            "ci95": [float(diff.mean() - half), float(diff.mean() + half)]}
