"""Success tables of the evaluator: one row per (policy, task), and SpinVLA's Table 1 layout for suites."""

from __future__ import annotations

SUITE_COLUMNS = (("libero_spatial", "LIBERO-Spatial"), ("libero_object", "LIBERO-Object"),
                 ("libero_goal", "LIBERO-Goal"), ("libero_10", "LIBERO-Long"))


def _pct(rate) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def _num(value) -> str:
    return "-" if value is None else f"{value:.1f}"


def format_table(rows: list[dict]) -> str:
    """A small success table: one row per (policy, task); `unhealthy` worlds are not in success."""
    header = (f"{'policy':<10} {'task':<20} {'condition':<11} {'episodes':>8} {'success':>9} {'mean len':>9} "
              f"{'unhealthy':>9}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r['policy']:<10} {r['task']:<20} {r.get('condition', 'none'):<11} {r['episodes']:>8d} "
                     f"{_pct(r['success_rate']):>9} {_num(r['mean_length']):>9} {r.get('unhealthy', 0):>9d}")
    return "\n".join(lines)


def _method(summary: dict) -> str:
    c = summary.get("condition", "none")
    return summary["policy"] if c == "none" else f"{summary['policy']} [{c}]"


def format_suite_table(rows: list[dict], summaries: list[dict]) -> str:
    """Per-task success, then one line per (policy, condition) in the layout of SpinVLA's Table 1
    (suites as columns, success in %, '-' for suites not evaluated), with the unhealthy worlds
    (not counted in success) in a column of their own."""
    perturbed = any(r.get("condition", "none") != "none" for r in rows)
    cond = f" {'condition':<11}" if perturbed else ""
    header = f"{'task':<18}{cond} {'success':>9} {'episodes':>8} {'mean len':>9} {'unhealthy':>9}  instruction"
    lines = [header, "-" * len(header)]
    for r in rows:
        c = f" {r.get('condition', 'none'):<11}" if perturbed else ""
        lines.append(f"{r['task']:<18}{c} {_pct(r['success_rate']):>9} {r['episodes']:>8d} "
                     f"{_num(r['mean_length']):>9} {r.get('unhealthy', 0):>9d}  {r.get('instruction', '')}")
    lines.append("")
    width = max([12] + [len(_method(s)) + 1 for s in summaries])
    head = f"{'Method':<{width}}" + "".join(f"{title:>16}" for _, title in SUITE_COLUMNS) + f"{'unhealthy':>11}"
    lines += [head, "-" * len(head)]
    for method in dict.fromkeys(_method(s) for s in summaries):
        by_suite = {s["suite"]: s for s in summaries if _method(s) == method}
        rates = {name: s["success_rate"] for name, s in by_suite.items()}
        cells = "".join(f"{_num(None if rates.get(name) is None else 100 * rates[name]):>16}"
                        for name, _ in SUITE_COLUMNS)
        unhealthy = sum(s.get("unhealthy", 0) for s in by_suite.values())
        lines.append(f"{method:<{width}}" + cells + f"{unhealthy:>11d}")
    return "\n".join(lines)
