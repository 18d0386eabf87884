"""Where a policy's success comes from: behaviour cloning on clean demos, BC with executed-motion
noise (DART), and DAgger, each with and without action chunks, over seeds.

Every row runs the project's own commands, as a user would (`arvla collect`, `arvla train`,
`arvla dagger`, `arvla eval`), in its own run directory under --runs, and appends one JSON line
to --out when its evaluation is done; a rerun skips the (row, seed) pairs already there, so an
interrupted table loses nothing. The markdown table (mean +- std over the seeds, with demos,
train steps and wall time per row) is printed and written beside --out.

    python benchmarks/recipe_table.py --task libero_spatial/0 --seeds 0,1,2
    python benchmarks/recipe_table.py --suite libero_spatial --seeds 0 --recipes bc_noise,dagger
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

from arvla_jax.experiments.ablation import mean_std

RECIPES = {
    "bc_clean": "BC on 50 noise-free expert demos per task",
    "bc_noise": "BC on 50 expert demos per task with executed-motion noise 0.05 (the default)",
    "dagger": "DAgger from scratch: rounds of policy rollouts labelled by the memory-less expert",
    "dagger_demos": "BC on the noisy demos (bc_noise), then DAgger rounds driven by that policy, demos kept",
    "dagger_gate": "as dagger_demos, with the expert's gate (--takeover): the expert drives where the policy strays, "
                   "and only its steps are labelled",
}
CHUNKS = {"single": [], "chunk4": ["--action-horizon", "4", "--chunk-exec", "ensemble"],
          "chunk8": ["--action-horizon", "8", "--chunk-exec", "ensemble"]}
CHUNK_NAMES = {"single": "H=1", "chunk4": "H=4 ensemble", "chunk8": "H=8 ensemble"}


def _arvla(*args: str, log: str) -> None:
    with open(log, "a") as f:
        f.write(f"$ arvla {' '.join(args)}\n")
        f.flush()
        proc = subprocess.run([sys.executable, "-m", "arvla_jax.cli", *args], stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode:
        raise SystemExit(f"arvla {' '.join(args)} failed (exit {proc.returncode}); see {log}")


def _target(args) -> list[str]:
    return ["--suite", args.suite] if args.suite else ["--task", args.task]


def _success(run_dir: str, args) -> tuple[float, int]:
    """(success rate over healthy episodes, episodes) from the evaluation JSON in `run_dir`."""
    if args.suite:
        with open(os.path.join(run_dir, f"eval_{args.suite}.json")) as f:
            rows = [r for r in json.load(f)["tasks"] if r.get("condition", "none") == "none"]
    else:
        with open(os.path.join(run_dir, f"eval_{args.task.replace('/', '_')}.json")) as f:
            rows = [json.load(f)]
    ok = sum(r["successes"] for r in rows)
    counted = sum(r["episodes"] - r.get("unhealthy", 0) for r in rows)
    return ok / max(counted, 1), sum(r["episodes"] for r in rows)


def _collect(recipe: str, run: str, seed: int, args, log: str) -> None:
    """`arvla collect` of the row's demos into `run` (noise-free for bc_clean)."""
    noise = "0" if recipe == "bc_clean" else "0.05"
    _arvla("collect", *_target(args), *_common(run, args), "--expert-noise", noise, "--n-demos", str(args.n_demos),
           "--seed", str(seed), "--out", _demos_path(run, args), log=log)


def _common(run: str, args) -> list[str]:
    return ["--preset", args.preset, "--run-dir", run, "--backend", args.backend,
            *(["--encoder", args.encoder] if args.encoder else [])]


def _demos_path(run: str, args) -> str:
    return os.path.join(run, "demos" if args.suite else "demos.hdf5")


def run_row(recipe: str, chunk: str, seed: int, args) -> dict:
    run = os.path.join(args.runs, f"{recipe}_{chunk}", f"seed{seed}")
    os.makedirs(run, exist_ok=True)
    log = os.path.join(run, "recipe.log")
    common = _common(run, args)
    t0 = time.perf_counter()
    policy = [*CHUNKS[chunk], *(["--n-rec", str(args.n_rec)] if args.n_rec else [])]
    rounds = ["--rounds", str(args.rounds), "--worlds", str(args.worlds), "--round-steps", str(args.round_steps),
              "--seed", str(seed), *policy]
    if recipe == "dagger":
        _arvla("dagger", *_target(args), *common, *rounds, log=log)
        steps = args.rounds * args.round_steps
        demos = f"{args.rounds} rounds x {args.worlds} worlds"
    else:
        _collect(recipe, run, seed, args, log)
        steps, demos = args.train_steps, f"{args.n_demos} per task"
        if recipe in ("dagger_demos", "dagger_gate"):
            gate = ["--takeover", str(args.takeover), "--takeover-steps", str(args.takeover_steps)] \
                if recipe == "dagger_gate" else []
            _arvla("dagger", *_target(args), *common, *rounds, "--demos", _demos_path(run, args), "--init-steps",
                   str(args.train_steps), "--beta0", "0", "--horizon", str(args.horizon), "--buffer-rounds",
                   str(args.rounds), *gate, log=log)
            steps += args.rounds * args.round_steps
            demos += f" + {args.rounds} rounds x {args.worlds} worlds" + (" (gated)" if gate else "")
        else:
            _arvla("train", *common, "--demos", _demos_path(run, args), "--steps", str(args.train_steps),
                   *policy, log=log)
    train_wall = time.perf_counter() - t0
    _arvla("eval", *_target(args), *common, "--episodes", str(args.episodes), "--video", "0", log=log)
    rate, episodes = _success(run, args)
    return {"recipe": recipe, "chunk": chunk, "seed": seed, "success_rate": rate, "episodes": episodes,
            "demos": demos, "train_steps": steps, "wall_s": time.perf_counter() - t0,
            "data_and_train_s": train_wall, "target": args.suite or args.task, "preset": args.preset,
            **({"n_rec": args.n_rec} if args.n_rec else {}),
            "backend": args.backend, "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"}


def table(rows: list[dict]) -> str:
    lines = ["| recipe | chunks | seeds | success (mean ± sample std) | episodes/seed | demos | train steps | wall/seed |",
             "|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["recipe"], r["chunk"]) for r in rows}, key=lambda k: (list(RECIPES).index(k[0]), k[1]))
    for recipe, chunk in keys:
        rs = [r for r in rows if (r["recipe"], r["chunk"]) == (recipe, chunk)]
        rates = 100 * np.array([r["success_rate"] for r in rs])
        lines.append(f"| {recipe} | {CHUNK_NAMES[chunk]} | {len(rs)} | "
                     f"{mean_std(rates / 100)} ({', '.join(f'{x:.0f}' for x in rates)}) | "
                     f"{rs[0]['episodes']} | {rs[0]['demos']} | {rs[0]['train_steps']} | "
                     f"{np.mean([r['wall_s'] for r in rs]) / 60:.1f} min |")
    return "\n".join(lines)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="libero_spatial/0")
    p.add_argument("--suite", default=None, help="one suite, multi-task, instead of --task")
    p.add_argument("--recipes", default=",".join(RECIPES))
    p.add_argument("--chunks", default=",".join(CHUNKS))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--preset", default="tiny")
    p.add_argument("--n-rec", type=_positive, default=None,
                   help="ARVLAT's recursion depth for every row (arvla train --n-rec; default: the preset's 2); "
                        "give such rows their own --out")
    p.add_argument("--backend", default="c")
    p.add_argument("--encoder", default=None, help="instruction encoder passed to every command (default: arvla's)")
    p.add_argument("--n-demos", type=_positive, default=50)
    p.add_argument("--train-steps", type=_positive, default=2500)
    p.add_argument("--rounds", type=_positive, default=4)
    p.add_argument("--worlds", type=_positive, default=16)
    p.add_argument("--round-steps", type=_positive, default=500)
    p.add_argument("--horizon", type=_positive, default=150,
                   help="dagger_demos, dagger_gate: control steps per round rollout")
    p.add_argument("--takeover", type=float, default=1.0, help="dagger_gate: the expert's gate (arvla dagger --takeover)")
    p.add_argument("--takeover-steps", type=_positive, default=10, help="dagger_gate: steps per takeover")
    p.add_argument("--episodes", type=_positive, default=50)
    p.add_argument("--runs", default="runs/recipes")
    p.add_argument("--out", default="benchmarks/results/recipes_cpu.jsonl")
    args = p.parse_args(argv)
    recipes, chunks = args.recipes.split(","), args.chunks.split(",")
    for name, valid in ((recipes, RECIPES), (chunks, CHUNKS)):
        bad = [x for x in name if x not in valid]
        if bad:
            p.error(f"unknown {bad}; valid: {', '.join(valid)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    target = args.suite or args.task
    done = []
    if os.path.exists(args.out):
        with open(args.out) as f:
            done = [json.loads(line) for line in f if line.strip()]
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    for recipe in recipes:
        for chunk in chunks:
            for seed in seeds:
                if any((r["recipe"], r["chunk"], r["seed"], r["target"]) == (recipe, chunk, seed, target) for r in done):
                    continue
                print(f"{recipe} {chunk} seed {seed} on {target} ...", flush=True)
                row = run_row(recipe, chunk, seed, args)
                print(f"  success {100 * row['success_rate']:.1f}% in {row['wall_s'] / 60:.1f} min", flush=True)
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")
                done.append(row)
    md = table([r for r in done if r["target"] == target])
    print(md)
    with open(os.path.splitext(args.out)[0] + f"_{target.replace('/', '_')}.md", "w") as f:
        f.write(md + "\n")


if __name__ == "__main__":
    main()
