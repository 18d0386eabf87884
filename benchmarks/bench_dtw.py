"""All-pairs banded DTW and the spectral bank build, one JSON line per figure.

    python benchmarks/bench_dtw.py --n 100 --t 300 --d 7 --radius 10 --out benchmarks/results_cpu.jsonl

JAX runs on the default device: each DTW recurrence is compiled on its own through
`.lower().compile()`, called once to burn in, then timed over `--iters` calls each ended by
`block_until_ready` (min and median reported). Beside it, on the host CPU: dtaidistance's C
distance matrix (if installed) with the same band (window = radius + 1) and frame cost, and the
pure-Python fastdtw, which is timed on `--fastdtw-pairs` pairs and extrapolated to all pairs (the
JSON says so). Last, `build_bank` end to end on the same demos, first call (compiles) and second.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import dtw as dtw_lib
from arvla_jax import spectral as sp


def demo_like(n: int, t: int, d: int, seed: int = 0) -> np.ndarray:
    """Smooth random motions [n, t, d] (random walks, unit RMS): DTW's work does not depend on
    the values, but fastdtw's refinement window follows the coarse path, so use plausible ones."""
    steps = np.random.default_rng(seed).normal(size=(n, t, d))
    walks = np.cumsum(steps, axis=1)
    return (walks / np.sqrt(np.mean(walks**2))).astype(np.float32)


def emit(record: dict, out: str | None) -> None:
    line = json.dumps(record)
    print(line, flush=True)
    if out:
        with open(out, "a") as fh:
            fh.write(line + "\n")


def time_calls(fn, args, iters: int) -> list[float]:
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return times


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="trajectories")
    ap.add_argument("--t", type=int, default=300, help="frames per trajectory")
    ap.add_argument("--d", type=int, default=7, help="action size per frame")
    ap.add_argument("--radius", type=int, default=10, help="Sakoe-Chiba band half-width")
    ap.add_argument("--methods", nargs="+", default=list(dtw_lib.DTW_METHODS), choices=dtw_lib.DTW_METHODS)
    ap.add_argument("--iters", type=int, default=5, help="timed calls per JAX figure")
    ap.add_argument("--fastdtw-pairs", type=int, default=20, help="pairs timed for fastdtw (0: skip)")
    ap.add_argument("--bank-t", type=int, default=64, help="resample length T of the bank")
    ap.add_argument("--out", default=None, help="append the JSON lines to this file too")
    return ap.parse_args()


def compile_timed(fn, *args):
    """(compiled executable, seconds to lower and compile it)."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def bench_methods(args, common: dict, trajs) -> np.ndarray:
    """Every DTW recurrence on equal-length demos; returns the first method's distances [N, N]."""
    n_pairs, reference = common["pairs"], None
    for method in args.methods:
        fn = jax.jit(lambda x, method=method: dtw_lib.pairwise_dtw(x, None, args.radius, method=method))
        compiled, compile_s = compile_timed(fn, trajs)
        dist = np.asarray(jax.block_until_ready(compiled(trajs)))  # burn-in
        reference = dist if reference is None else reference
        times = time_calls(compiled, (trajs,), args.iters)
        emit({**common, "figure": "jax_pairwise_dtw", "method": method, "compile_s": round(compile_s, 3),
              "seconds_min": round(min(times), 4), "seconds_median": round(statistics.median(times), 4),
              "iters": args.iters, "pairs_per_s": round(n_pairs / min(times), 1),
              "max_rel_diff_vs_first_method": float(np.max(np.abs(dist - reference) / np.maximum(reference, 1e-9)))},
             args.out)
    return reference


def bench_masked(args, common: dict, trajs, lengths: np.ndarray) -> None:
    """Variable lengths through masks and the exact length-difference bound, as build_bank runs it."""
    t = trajs.shape[1]
    masks = jnp.asarray(np.arange(t)[None, :] < lengths[:, None])
    spread = int(lengths.max() - lengths.min())
    fn = jax.jit(lambda x, m: dtw_lib.pairwise_dtw(x, m, args.radius, max_len_diff=spread))
    compiled, compile_s = compile_timed(fn, trajs, masks)
    jax.block_until_ready(compiled(trajs, masks))
    times = time_calls(compiled, (trajs, masks), args.iters)
    emit({**common, "figure": "jax_pairwise_dtw_masked", "method": dtw_lib.DTW_METHODS[0], "max_len_diff": spread,
          "compile_s": round(compile_s, 3), "seconds_min": round(min(times), 4),
          "seconds_median": round(statistics.median(times), 4), "iters": args.iters}, args.out)


def bench_dtaidistance(args, common: dict, host: str, demos: np.ndarray, reference: np.ndarray) -> None:
    """dtaidistance's C distance matrix with the same band, serial and parallel (skipped if absent)."""
    try:
        from dtaidistance import dtw_ndim  # optional peer library
    except ImportError:
        return
    n = demos.shape[0]
    series = [np.ascontiguousarray(x, np.float64) for x in demos]
    for parallel in (False, True):
        t0 = time.perf_counter()
        mat = dtw_ndim.distance_matrix_fast(series, window=args.radius + 1, inner_dist="euclidean", parallel=parallel)
        seconds = time.perf_counter() - t0
        iu = np.triu_indices(n, 1)
        rel = float(np.max(np.abs(mat[iu] - reference[iu]) / np.maximum(mat[iu], 1e-9)))
        emit({**common, "figure": "dtaidistance_distance_matrix_fast", "device": host,
              "parallel": parallel, "seconds": round(seconds, 4), "max_rel_diff_vs_jax": rel}, args.out)


def bench_fastdtw(args, common: dict, host: str, demos: np.ndarray) -> None:
    """Pure-Python fastdtw on --fastdtw-pairs pairs, extrapolated to all pairs (skipped if absent)."""
    try:
        from fastdtw import fastdtw  # optional peer library
        from scipy.spatial.distance import euclidean
    except ImportError:
        return
    n_pairs = common["pairs"]
    pairs = list(zip(*np.triu_indices(demos.shape[0], 1)))[: args.fastdtw_pairs]  # host loop over pairs
    t0 = time.perf_counter()
    for a, b in pairs:
        fastdtw(demos[a].astype(np.float64), demos[b].astype(np.float64), radius=args.radius, dist=euclidean)
    seconds = time.perf_counter() - t0
    emit({**common, "figure": "fastdtw_all_pairs", "device": host, "pairs_timed": len(pairs),
          "extrapolated": True, "seconds": round(seconds * n_pairs / len(pairs), 2),
          "seconds_timed": round(seconds, 3),
          "note": "pure-Python fastdtw timed on pairs_timed pairs, scaled to all pairs"}, args.out)


def bench_build_bank(args, common: dict, demos: np.ndarray, lengths: np.ndarray) -> None:
    """`build_bank` end to end on the variable-length demos: first call (compiles), then second."""
    demo_list = [demos[i, : lengths[i]] for i in range(demos.shape[0])]
    for call in ("first", "second"):
        t0 = time.perf_counter()
        bank = sp.build_bank(demo_list, None, T=args.bank_t, radius=args.radius)
        jax.block_until_ready(bank.basis)
        seconds = time.perf_counter() - t0
        emit({**common, "figure": "build_bank", "call": call, "includes_compile": call == "first",
              "bank_T": args.bank_t, "max_len_diff": int(lengths.max() - lengths.min()), "seconds": round(seconds, 3),
              "k_star": bank.k_star, "k": bank.k}, args.out)


def main() -> None:
    args = parse_args()
    n, t, d = args.n, args.t, args.d
    host = f"{os.cpu_count()} host CPUs"
    common = {"bench": "dtw", "device": str(jax.devices()[0]), "n": n, "T": t, "d": d, "radius": args.radius,
              "pairs": n * (n - 1) // 2, "cost": "euclidean"}
    demos = demo_like(n, t, d)
    trajs = jnp.asarray(demos)
    reference = bench_methods(args, common, trajs)
    lengths = np.random.default_rng(1).integers(int(0.8 * t), t + 1, n)  # 80-100% of T
    bench_masked(args, common, trajs, lengths)
    bench_dtaidistance(args, common, host, demos, reference)
    if args.fastdtw_pairs > 0:
        bench_fastdtw(args, common, host, demos)
    bench_build_bank(args, common, demos, lengths)


if __name__ == "__main__":
    main()
