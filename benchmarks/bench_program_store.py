"""What a stored program saves: one LIBERO scene's evaluation program prepared four times.

  python benchmarks/bench_program_store.py --suite libero_spatial --image-size 64 --out benchmarks/results/x.json

The program is the one `arvla_jax.suite_eval` compiles for the suite's first scene (MJX physics,
both cameras, a freshly initialised ARVLAT of `--policy` size, `--episodes` per task), prepared
through `compile_rollout(...).prepare` exactly as a run does. Each preparation runs in a fresh
process on one compilation cache directory (a new temporary one unless `--cache`), in order:

  1. store off, empty cache:  trace, lower, XLA compile (cold)
  2. store off, cached:       trace, lower, XLA's cache read (what a rerun paid before the store)
  3. store on, empty store:   trace and export, lower, XLA compile (the exported program's own)
  4. store on, stored:        load, lower, XLA's cache read (what a rerun pays now)

Each row has the wall seconds of `prepare` and JAX's compile phases (trace, to_mlir,
backend_compile, cache retrieval) summed by its monitoring events.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
MODES = (("store off, empty cache", "0"), ("store off, cached", "0"), ("store on, empty store", "1"),
         ("store on, stored", "1"))


class ArgError(ValueError):
    """A bad command-line value: raised before anything slow starts."""


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--policy", default="tiny", help="policy preset: tiny, default")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per task (worlds = tasks x episodes)")
    ap.add_argument("--cache", default=None, help="compilation cache directory (default: a new temporary one)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)  # one preparation, JSON on stdout
    args = ap.parse_args(argv)
    from envs.libero.scenes import SUITES  # noqa: PLC0415  (light: names only)
    if args.suite not in SUITES:
        raise ArgError(f"--suite {args.suite!r} is not a LIBERO suite; choose from {sorted(SUITES)}")
    if args.policy not in ("tiny", "default"):
        raise ArgError(f"--policy must be tiny or default, got {args.policy!r}")
    if args.image_size < 8 or args.episodes < 1:
        raise ArgError(f"--image-size must be >= 8 and --episodes >= 1, got {args.image_size}, {args.episodes}")
    if pathlib.Path(args.out).is_dir():
        raise ArgError(f"--out {args.out} is a directory; name a JSON file")
    return args


def prepare_once(args) -> dict:
    """One preparation of the scene's program in this process (the child's work)."""
    from arvla_jax.cli import setup_jax  # noqa: PLC0415  (after ARVLA_JAX_CACHE is set)
    setup_jax()
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    from arvla_jax import normalize as norm_lib  # noqa: PLC0415
    from arvla_jax import policy as policy_lib  # noqa: PLC0415
    from arvla_jax import suite_eval  # noqa: PLC0415
    from arvla_jax.experiments.bench import compile_phases  # noqa: PLC0415
    from arvla_jax.language import get_encoder  # noqa: PLC0415
    from arvla_jax.presets import policy_config  # noqa: PLC0415

    cfg = policy_config(args.policy, args.image_size)
    signature = inspect.signature(suite_eval.evaluate_suite)
    defaults = {k: p.default for k, p in signature.parameters.items() if k != "suite"}
    opts = {**defaults, "n_episodes": args.episodes, "backend": "mjx", "image_size": args.image_size,
            "policy_cfg": cfg, "params": policy_lib.init(jax.random.PRNGKey(0), cfg), "encoder": get_encoder("hash"),
            "stats": norm_lib.ActionStats(-jnp.ones(7), jnp.ones(7), jnp.zeros(7, bool))}
    req = suite_eval._suite_request(args.suite, opts)
    job = suite_eval._scene_job(req, req["spec"].scenes[0], None)
    first = suite_eval._call_indices(job["worlds"]["task_ids"].size, req["batch_worlds"])[0]
    call_args = suite_eval._world_args(job["worlds"], first, req["params"], req["stats"], job["lang"])
    with compile_phases() as phases:
        t0 = time.perf_counter()
        job["run"].prepare(*call_args)
        prepare_s = time.perf_counter() - t0
    return {"scene": req["spec"].scenes[0].name, "worlds": int(first.size), "prepare_s": prepare_s,
            "phases": phases, "device": str(jax.devices()[0].device_kind)}


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.child:
        print(json.dumps(prepare_once(args)), flush=True)
        return {}
    cache = args.cache or tempfile.mkdtemp(prefix="arvla_store_bench_")
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    result = {"bench": "program_store", "suite": args.suite, "image_size": args.image_size, "policy": args.policy,
              "episodes_per_task": args.episodes, "backend": "mjx", "cache": cache,
              "load_average_before": list(os.getloadavg()), "rows": []}
    child = [sys.executable, str(HERE / "bench_program_store.py"), "--child", "--suite", args.suite, "--image-size",
             str(args.image_size), "--policy", args.policy, "--episodes", str(args.episodes), "--out", args.out]
    for label, store in MODES:
        env = {**os.environ, "ARVLA_JAX_CACHE": cache, "ARVLA_JAX_EXPORT": store}
        done = subprocess.run(child, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{label}: the preparation failed:\n{done.stderr[-4000:]}")
        row = {"mode": label, **json.loads(done.stdout.strip().splitlines()[-1])}
        result["rows"].append(row)
        print(f"{label:24s} prepare {row['prepare_s']:7.2f} s  "
              + "  ".join(f"{k} {v:.2f}" for k, v in row["phases"].items()), flush=True)
        pathlib.Path(args.out).write_text(json.dumps(result, indent=1))  # each row kept as it comes
    result["load_average_after"] = list(os.getloadavg())
    pathlib.Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    try:
        main()
    except ArgError as e:
        print(f"bench_program_store: error: {e}", file=sys.stderr)
        sys.exit(2)
