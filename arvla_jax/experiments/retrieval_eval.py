"""Base policy vs Retrieval-base (arvla_jax.retrieval) on a LIBERO task or suites, LIBERO's protocol.

One task: one compiled program for the base policy and ONE for the retrieval policy, whose
params carry lambda and the memory, so every (lambda, condition, seed) call reuses it. Suites:
`suite_eval.evaluate_suite` per (method, seed), one compiled program per scene holding every
`--perturb` condition; each lambda lowers the same program again (same shapes), which XLA's
persistent cache serves. Seeds are the perturbations' seeds (`perturb_seed`); under "none"
every seed evaluates the same episodes.

Also measured in the same run: the cost per control step of the retrieval part alone (keypoint
render + k-means + frame matching of every world, jitted and vmapped over the worlds as in the
rollout), timed after its compile with a burn-in, blocked on its result.
"""

from __future__ import annotations

import os
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import keypoints as kp_lib
from arvla_jax import retrieval
from arvla_jax import retrieval_memory as mem_lib
from arvla_jax.evaluate import SUITE_COLUMNS, make_evaluator
from arvla_jax.suite_eval import evaluate_suite
from envs.errors import ArvlaError
from envs.fileio import write_json
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.suites import suite_tasks

DEFAULT_LAMBDAS = (5.0, 10.0, 20.0, 30.0)


def open_memory(demos: str | None, memory: str | None, encoder, cfg: kp_lib.KeypointConfig,
                n_per_task: int) -> tuple[mem_lib.Memory, str]:
    """The memory at `memory` (default: beside `demos`), built from `demos` and written there if
    it does not exist yet; refused if built with another encoder or keypoint settings."""
    if memory is None and demos is None:
        raise ArvlaError("name the demonstrations (--demos) or a built memory (--memory)")
    path = memory or str(mem_lib.memory_path(demos))
    if os.path.exists(path):
        return mem_lib.load_memory(path, encoder_name=encoder.name, cfg=cfg), path
    if demos is None:
        raise ArvlaError(f"retrieval memory {path!r} does not exist and no --demos were given to build it")
    print(f"building the retrieval memory from {demos} ({n_per_task} demos per task) -> {path}", flush=True)
    built = mem_lib.build_memory(demos, encoder, n_per_task=n_per_task, cfg=cfg)
    mem_lib.save_memory(built, path)
    return built, path


def method_name(lam: float | None) -> str:
    return "base" if lam is None else f"retrieval l={lam:g}"


def step_cost(env, policy: retrieval.RetrievalPolicy, memory: mem_lib.Memory, lang_emb, n_worlds: int,
              repeats: int = 5) -> dict:
    """Seconds per control step of keypoints + matching for `n_worlds` worlds (module docstring)."""
    bound = policy.bind(env)
    arrays = {k: jnp.asarray(v) for k, v in memory.arrays.items()}
    states = jax.jit(jax.vmap(env.reset_to))(jnp.arange(n_worlds) % env.init_qpos.shape[0])

    def one(state):
        demo = retrieval.retrieve(arrays, lang_emb)
        return retrieval.retrieval_step(bound, arrays, demo, jnp.int32(0), state)

    t0 = time.perf_counter()
    compiled = jax.jit(jax.vmap(one)).lower(states).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(states))  # burn-in
    t0 = time.perf_counter()
    for _ in range(repeats):  # host loop over timed repeats
        jax.block_until_ready(compiled(states))
    per_step = (time.perf_counter() - t0) / repeats
    return {"worlds": n_worlds, "retrieval_step_s": per_step, "retrieval_step_per_world_ms": 1e3 * per_step / n_worlds,
            "compile_s": compile_s, "keypoint_image_size": policy.keypoints.image_size,
            "memory_demos": int(memory.arrays["length"].shape[0]), "device": str(jax.devices()[0].device_kind)}


def _task_rows(run, env, policy, memory, encoder, n, lambdas, conditions, seeds) -> list[dict]:
    rows = []
    base_eval = make_evaluator(env, run.policy_cfg, encoder, n)
    retr_eval = make_evaluator(env, policy, encoder, n)
    for seed in seeds:
        for c in conditions:
            row, _ = base_eval(run.params, run.stats, c, seed, method_name(None))
            rows.append(dict(row, method=method_name(None), lam=None, suite=env.task.suite))
            for lam in lambdas:
                params = retrieval.retrieval_params(run.params, memory.arrays, lam)
                row, _ = retr_eval(params, run.stats, c, seed, method_name(lam))
                rows.append(dict(row, method=method_name(lam), lam=lam, suite=env.task.suite))
                print(f"{env.task.name} {c} seed {seed} {method_name(lam)}: {100 * (row['success_rate'] or 0):.1f}%",
                      flush=True)
    return rows


def _suite_rows(run, suite, policy, memory, encoder, n, lambdas, conditions, seeds, backend, batch_worlds):
    rows = []
    for seed in seeds:
        for lam in (None, *lambdas):
            cfg = run.policy_cfg if lam is None else policy
            params = run.params if lam is None else retrieval.retrieval_params(run.params, memory.arrays, lam)
            out = evaluate_suite(suite, n_episodes=n, backend=backend, image_size=run.policy_cfg.image_size,
                                 policy_cfg=cfg, params=params, stats=run.stats, encoder=encoder,
                                 policy_name=method_name(lam), conditions=conditions, perturb_seed=seed,
                                 batch_worlds=batch_worlds)
            for r in out["rows"]:
                rows.append(dict(r, method=method_name(lam), lam=lam, suite=suite, seed=seed))
            print(f"{suite} seed {seed} {method_name(lam)}: {100 * (out['suite']['success_rate'] or 0):.1f}%", flush=True)
    return rows


def format_retrieval_table(rows: list[dict]) -> str:
    """SpinVLA's Table 1 layout: one line per (method, condition), a column per suite (success in
    %, the mean over seeds of the suite's success over its tasks' healthy episodes, with the
    seeds' std when there are several), '-' for suites not evaluated."""
    suites = [s for s, _ in SUITE_COLUMNS if any(r["suite"] == s for r in rows)]
    titles = dict(SUITE_COLUMNS)
    keys = list(dict.fromkeys((r["method"], r.get("condition", "none")) for r in rows))
    width = max(16, *(len(m) + len(c) + 4 for m, c in keys))
    head = f"{'Method':<{width}}" + "".join(f"{titles[s]:>18}" for s in suites)
    lines = [head, "-" * len(head)]
    for method, cond in keys:
        cells = []
        for s in suites:
            part = [r for r in rows if r["method"] == method and r.get("condition", "none") == cond and r["suite"] == s]
            by_seed = {}
            for r in part:
                ok, bad = by_seed.get(r.get("seed", 0), (0, 0))
                by_seed[r.get("seed", 0)] = (ok + r["successes"], bad + r["episodes"] - r.get("unhealthy", 0))
            rates = [100 * ok / n for ok, n in by_seed.values() if n]
            cell = "-" if not rates else f"{np.mean(rates):.1f}" + (f" +-{np.std(rates):.1f}" if len(rates) > 1 else "")
            cells.append(f"{cell:>18}")
        label = method if cond == "none" else f"{method} [{cond}]"
        lines.append(f"{label:<{width}}" + "".join(cells))
    return "\n".join(lines)


def retrieval_eval(run, encoder, *, task: str | None, suites: Sequence[str], demos: str | None,
                   memory: str | None, out_dir: str, lambdas: Sequence[float] = DEFAULT_LAMBDAS,
                   seeds: Sequence[int] = (0,), n_episodes: int = 50, backend: str = "c",
                   conditions: Sequence[str] = ("none",), n_per_task: int = mem_lib.DEFAULT_DEMOS_PER_TASK,
                   progress: bool = False, keypoint_cfg: kp_lib.KeypointConfig = kp_lib.KeypointConfig(),
                   batch_worlds: int | None = None, cost_worlds: int | None = None) -> dict:
    """Base vs Retrieval-base (`run`: a TrainedRun) on `task` or `suites`; prints the table and
    writes OUT_DIR/retrieval_eval.json (rows, table, per-step retrieval cost, memory)."""
    if (task is None) == (not suites):
        raise ArvlaError("give a task or suites, not both")
    mem, mem_path = open_memory(demos, memory, encoder, keypoint_cfg, n_per_task)
    policy = retrieval.RetrievalPolicy(base=run.policy_cfg, keypoints=keypoint_cfg, objects=mem.objects,
                                       progress=progress)
    first = task or suite_tasks(suites[0])[0].name
    env = LiberoEnv(EnvConfig(task=first, backend=backend, image_size=run.policy_cfg.image_size))
    n = min(n_episodes, int(env.init_qpos.shape[0]))
    if task is not None:
        rows = _task_rows(run, env, policy, mem, encoder, n, lambdas, conditions, seeds)
    else:
        rows = [r for s in suites for r in _suite_rows(run, s, policy, mem, encoder, n, lambdas, conditions, seeds,
                                                       backend, batch_worlds)]
    lang = jnp.asarray(encoder.encode([env.task.instruction])[0], jnp.float32)
    cost = step_cost(env, policy, mem, lang, cost_worlds or n)
    table = format_retrieval_table(rows)
    print(table)
    print(f"retrieval + keypoints per control step: {1e3 * cost['retrieval_step_s']:.1f} ms for {cost['worlds']} "
          f"worlds ({cost['retrieval_step_per_world_ms']:.2f} ms per world, {cost['device']})")
    report = {"rows": rows, "table": table, "retrieval_cost": cost, "memory": mem_path,
              "memory_tasks": sorted(set(mem.meta["tasks"])), "lambdas": list(lambdas), "seeds": list(seeds),
              "conditions": list(conditions), "progress_pointer": progress,
              "keypoints": dict(vars(keypoint_cfg)) if hasattr(keypoint_cfg, "__dict__") else None}
    os.makedirs(out_dir, exist_ok=True)
    write_json(os.path.join(out_dir, "retrieval_eval.json"), report)
    return report
