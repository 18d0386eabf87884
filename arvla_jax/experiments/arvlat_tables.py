"""Markdown of an `arvla arvlat-report` report (`arvlat_report.summarize`), in the layout of the
ARVLAT paper's Tables 3-7, with the t-tests, parameter counts and inference times beside them."""

from __future__ import annotations

from arvla_jax import arvlat_metrics as am
from arvla_jax.droid import ACTION_NAMES

_T5_NAMES = {"0.01": "Ultra-Precise", "0.05": "Precise", "0.10": "Standard", "0.20": "Loose", "0.50": "Coarse"}


def _cell(report: dict, name: str, get, fmt: str, pct: bool = False) -> str:
    scale = 100.0 if pct else 1.0
    mean = get(report["variants"][name]["mean"]) * scale
    text = format(mean, fmt) + ("%" if pct else "")
    if len(report["seeds"]) > 1:
        text += " ± " + format(get(report["variants"][name]["std"]) * scale, fmt)
    return text


def _table(report: dict, title: str, rows, fmt: str, pct: bool = False, improvement: bool = False) -> list[str]:
    order = report["order"]
    head = ["Metric", *(report["variants"][n]["label"] for n in order)]
    show_imp = improvement and "old" in order and "recursive" in order
    head += ["Improvement (old -> N = 2)"] if show_imp else []
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, get in rows:
        cells = [_cell(report, n, get, fmt, pct) for n in order]
        if show_imp:
            old, rec = get(report["variants"]["old"]["mean"]), get(report["variants"]["recursive"]["mean"])
            cells.append(f"{100 * (old - rec) / old:.1f}%" if old else "n/a")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def _table4(report: dict) -> list[str]:
    name = "recursive" if "recursive" in report["order"] else report["order"][-1]
    lines = [f"### Table 4: {report['variants'][name]['label']}, metrics per control dimension", "",
             "| Dimension | MAE | RMSE | Max Error | Correlation |", "|---|---|---|---|---|"]
    for d, dim in enumerate(ACTION_NAMES):
        cells = [_cell(report, name, lambda m, k=k, d=d: m["per_dim"][k][d], ".4f") for k in ("mae", "rmse", "max", "corr")]
        lines.append(f"| {dim} | " + " | ".join(cells) + " |")
    return lines + [""]


def _table7(report: dict) -> list[str]:
    name = "recursive" if "recursive" in report["order"] else report["order"][-1]
    v = report["variants"][name]
    lines = [f"### Table 7: {v['label']} versus the paper's target criteria (seed mean)", "",
             "| Metric | Target | Achieved | Status |", "|---|---|---|---|"]
    for row in v["criteria"]:
        lines.append(f"| {row['metric']} | {row['target']} | {row['achieved']} | {'Met' if row['met'] else 'Not met'} |")
    return lines + [""]


def _efficiency(report: dict) -> list[str]:
    sizes = list(next(iter(report["timing"].values())))
    head = ["Configuration", "Trainable params", "Mean passes"]
    for s in sizes:
        head += [f"ms/window @ {s}", f"ratio to new @ {s}", f"compile s @ {s}"]
    lines = ["### Parameters and inference time", "", f"Device: {report['device']}.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in report["order"]:
        v, t = report["variants"][name], report["timing"][name]
        cells = [v["label"], f"{v['params']:,}", f"{v['mean_depth']:.2f}"]
        for s in sizes:
            ratio = t[s].get("ratio_to_new")
            cells += [f"{t[s]['per_window_ms']:.3f}", "n/a" if ratio is None else f"{ratio:.2f}x",
                      f"{t[s]['compile_s']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _memory(report: dict) -> list[str]:
    """Peak memory per configuration: XLA's buffer assignment of the training step (the dataset it
    samples from is one of its arguments, so its temporaries are shown apart) and of inference."""
    sizes = list(next(iter(report["timing"].values())))
    mib = lambda m, k="peak": "n/a" if not m else f"{m[k] / 2**20:,.1f}"
    head = ["Configuration", "training step peak", "of it temporaries"] + [f"inference peak @ {s}" for s in sizes]
    lines = ["### Peak memory (MiB, XLA's buffer assignment of each compiled program)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in report["order"]:
        v, t = report["variants"][name], report["timing"][name]
        train = v.get("train_memory")
        lines.append("| " + " | ".join([v["label"], mib(train), mib(train, "temp")]
                                       + [mib(t[s].get("memory")) for s in sizes]) + " |")
    return lines + [""]


def _ttests(report: dict) -> list[str]:
    lines = ["### Paired t-tests over held-out windows (per-window MSE, seed mean)", ""]
    for key, t in report["ttests"].items():
        a, b = key.split("_vs_")
        lines.append(f"- {a} vs {b}: t({t['dof']}) = {t['t']:.3f}, p = {t['p']:.3g}, mean MSE difference "
                     f"({a} - {b}) = {t['mean_diff']:.5f}, 95 % CI [{t['ci95'][0]:.5f}, {t['ci95'][1]:.5f}]")
    return lines + [""]


def markdown(report: dict) -> str:
    """The report's tables as one markdown document."""
    seeds = report["seeds"]
    lines = ["# ARVLAT report", "",
             f"{report['n_eval_windows']} held-out windows; seeds {seeds} (mean" + (" ± std" if len(seeds) > 1 else "")
             + f"); {report['train']['steps']} steps at batch {report['train']['batch_size']}; normalised actions.", ""]
    lines += _table(report, "Table 3: overall performance", [
        ("MSE", lambda m: m["mse"]), ("RMSE", lambda m: m["rmse"]), ("MAE", lambda m: m["mae"]),
        ("Accuracy @ 0.1", lambda m: m["accuracy"])], ".4f", improvement=True)
    lines += _table4(report)
    lines += _table(report, "Table 5: share of actions within a tolerance", [
        (f"{k} ({_T5_NAMES[k]})", lambda m, k=k: m["within"][k]) for k in (f"{t:.2f}" for t in am.THRESHOLDS)],
        ".2f", pct=True)
    lines += _table(report, "Table 6: error percentiles (per-window L2 norm)", [
        (f"P{p}", lambda m, p=p: m["percentiles"][f"P{p}"]) for p in am.PERCENTILES], ".4f")
    return "\n".join(lines + _table7(report) + _ttests(report) + _efficiency(report) + _memory(report))
