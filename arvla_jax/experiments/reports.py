"""Evaluation reports as `arvla expert`, `arvla eval` and `arvla joint-variance` print and write them.

One task: a success row per perturbation condition, its JSON and an MP4 of the first episodes.
Whole suites: per-task and per-suite rows in the layout of SpinVLA's Table 1, one JSON per suite,
an MP4 per task (policies) and the compile / run timing of the evaluation.
"""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax.evaluate import (compile_rollout, format_suite_table, format_table, make_evaluator,
                                make_policy_rollout, summarize)
from arvla_jax import sharding
from arvla_jax.experiments import joint_variance as jv
from arvla_jax.experiments.pipeline import libero_env
from arvla_jax.suite_eval import evaluate_suites
from arvla_jax.runs import TrainedRun
from arvla_jax.video import grid, tile_cameras, write_mp4
from envs.errors import ArvlaError
from envs.fileio import write_json
from envs.rollout import StepBar
from envs.libero.suites import get_suite


def write_episode_grid(path: str, agentview, wrist, success, length, image_size: int) -> str:
    """One MP4 of episodes side by side, each captioned with its outcome and cut at its end.
    agentview, wrist [B, T, H, W, 3] uint8; success [B]; length [B] (steps, frame count - 1)."""
    tiles = [tile_cameras(agentview[b, :int(length[b]) + 1], wrist[b, :int(length[b]) + 1])
             for b in range(agentview.shape[0])]
    captions = [f"ep {b} {'success' if success[b] else 'fail'}" for b in range(agentview.shape[0])]
    write_mp4(path, grid(tiles, captions=captions), fps=20, scale=2 if image_size < 128 else 1)
    return path


def expert_task(task: str, backend: str, n_episodes: int | None = None, *, mesh=None) -> dict:
    """The scripted expert's success over the task's first `n_episodes` fixed initial states (all
    of them when None); no rendering. `mesh`: the episodes split over its devices (padded, the
    padding never counted; no step bar, which every device would drive)."""
    env = libero_env(task, backend, 64, render=False)
    n_states = int(env.init_qpos.shape[0])
    n = n_states if n_episodes is None else min(n_episodes, n_states)
    bar = StepBar.terminal(f"expert {env.task.name} ({n} worlds)", env.task.max_steps) if mesh is None else None
    run = compile_rollout(make_policy_rollout(env, None, env.task.max_steps, expert=True, on_step=bar), mesh=mesh)
    result, timing = run(None, None, None, jnp.arange(n))
    wall = timing["compile_s"] + timing["wall_s"]
    row = summarize(env.task.name, result, wall, policy_name="expert")
    rate = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f}%"
    length = "-" if row["mean_length"] is None else f"{row['mean_length']:.1f}"
    unhealthy = f", {row['unhealthy']} unhealthy not counted" if row["unhealthy"] else ""
    print(f"expert on {env.task.name}: {row['successes']}/{row['episodes'] - row['unhealthy']} = {rate} "
          f"(mean length {length} steps, {wall:.1f} s incl. compile{unhealthy})")
    return row


def eval_task(run: TrainedRun, run_dir: str, task: str, *, backend: str, encoder, n_episodes: int,
              conditions: Sequence[str] = ("none",), perturb_seed: int = 0, video_episodes: int = 0,
              print_table: bool = True, policy_name: str = "arvlat", row_fields=None, mesh=None) -> list[dict]:
    """The trained policy `run` on `task` under each condition: a row each, written to
    RUN_DIR/eval_<task>[_<condition>].json, with an MP4 of the first `video_episodes` episodes.
    Prints the rows' table unless `print_table` is off (a caller that prints them in its own).
    `row_fields()`, when given, adds its fields to each row before it is written (e.g. a policy
    server's timing). A run whose extras name no instructions (a policy server) gets no note.
    `mesh`: the episodes split over its devices; in a multi-process run process 0 alone writes."""
    env = libero_env(task, backend, run.policy_cfg.image_size)
    trained_on = run.extras.get("instructions")
    if trained_on is not None and env.task.instruction not in trained_on:
        print(f"note: task {env.task.name!r} was not in the training set {run.extras['instructions']}")
    n = min(n_episodes, env.init_qpos.shape[0])
    bar = StepBar.terminal(f"evaluate {env.task.name} ({n} worlds)", env.task.max_steps)
    evaluate = make_evaluator(env, run.policy_cfg, encoder, n, record=True, on_step=bar, mesh=mesh)
    rows = []
    for condition in conditions:
        row, result = evaluate(run.params, run.stats, condition, perturb_seed, policy_name)
        row.update(row_fields() if row_fields is not None else {})
        stem = f"eval_{env.task.file_stem}{'' if condition == 'none' else '_' + condition}"
        n_vid = min(video_episodes, n) if sharding.is_writer() else 0
        if n_vid:
            result = jax.device_get(result)
            row["video"] = write_episode_grid(
                os.path.join(run_dir, f"{stem}.mp4"), result["agentview_rgb"][:n_vid],
                result["eye_in_hand_rgb"][:n_vid], np.asarray(result["success"]), result["length"],
                run.policy_cfg.image_size)
        json_path = os.path.join(run_dir, f"{stem}.json")
        if sharding.is_writer():
            write_json(json_path, row)
        row["json"] = json_path
        rows.append(row)
    if print_table:
        print(format_table(rows))
    return rows


def suite_timing(summaries: list[dict]) -> dict:
    """Wall time of the suites evaluated together (`evaluate_suites`), with the device named:
    `total_s` the whole call (measured), `run_s` the scenes' runs, `compile_s` their programs'
    compiles (overlapping each other and the runs), `compile_wait_s` the time runs waited for them."""
    compile_s = float(sum(s["compile_s"] for s in summaries))
    run_s = float(sum(s["wall_s"] for s in summaries))
    return {"suites": [s["suite"] for s in summaries], "policy": summaries[0]["policy"],
            "episodes": int(sum(s["episodes"] for s in summaries)),
            "compiled_programs": int(sum(s["compiled_programs"] for s in summaries)),
            "compile_s": compile_s, "compile_wait_s": float(sum(s["compile_wait_s"] for s in summaries)),
            "run_s": run_s, "total_s": float(max(s["span_s"] for s in summaries)),
            "episodes_per_min_run": 60.0 * sum(s["episodes"] for s in summaries) / max(run_s, 1e-9),
            "device": summaries[0]["device"], "backend": summaries[0]["backend"],
            "render": all(s["render"] for s in summaries), "image_size": summaries[0]["image_size"]}


def _print_task_row(r: dict) -> None:
    length = "-" if r["mean_length"] is None else f"{r['mean_length']:.1f}"
    unhealthy = f", {r['unhealthy']} unhealthy (not counted)" if r.get("unhealthy") else ""
    print(f"  {r['task']:<18} {r['successes']:>3d}/{r['episodes'] - r.get('unhealthy', 0)} mean length {length}"
          f"{unhealthy}", flush=True)


def _evaluate_suites(names: Sequence[str], run_dir: str, *, policy, n_episodes: int, backend: str, conditions,
                     perturb_seed, batch_worlds, image_size: int, render: bool, video_episodes: int, max_steps,
                     policy_name: str = "arvlat", mesh=None) -> dict:
    """evaluate_suites for the experts (policy None) or a policy (params, stats, policy_cfg, encoder),
    with the policy's MP4s written and named in their rows as each scene finishes. Finished scenes
    are kept in RUN_DIR (evaluate_suite's `resume_dir`): a rerun skips them."""
    common = dict(n_episodes=n_episodes, backend=backend, max_steps=max_steps, conditions=tuple(conditions),
                  perturb_seed=perturb_seed, batch_worlds=batch_worlds, resume_dir=run_dir, mesh=mesh)
    if policy is None:
        return evaluate_suites(names, expert=True, policy_name="expert", render=True if render else None,
                               image_size=image_size, progress=_print_task_row, **common)
    params, stats, policy_cfg, encoder = policy

    def write_videos(rows, videos):
        for task_name, (agent, wrist, succ, length) in videos.items():
            if not sharding.is_writer():  # videos from process 0 only
                break
            path = write_episode_grid(os.path.join(run_dir, f"eval_{task_name.replace('/', '_')}.mp4"),
                                      agent, wrist, succ, length, policy_cfg.image_size)
            next(r for r in rows if r["task"] == task_name)["video"] = path

    return evaluate_suites(names, image_size=policy_cfg.image_size, policy_cfg=policy_cfg, params=params,
                           stats=stats, encoder=encoder, video_episodes=min(video_episodes, n_episodes),
                           on_scene=write_videos, policy_name=policy_name, **common)


def _write_timing(run_dir: str, kind: str, per_suite: list[dict]) -> dict:
    timing = suite_timing(per_suite)
    timing_path = os.path.join(run_dir, f"{kind}_timing.json")
    if sharding.is_writer():
        write_json(timing_path, timing)
    print(f"\n{timing['episodes']} episodes on {timing['device']} ({timing['backend']}, rendering "
          f"{'on' if timing['render'] else 'off'}): {timing['total_s']:.1f} s in all, run {timing['run_s']:.1f} s, "
          f"compile {timing['compile_s']:.1f} s (the runs waited {timing['compile_wait_s']:.1f} s for it) "
          f"-> {timing_path}")
    return timing


def suite_report(run_dir: str, suites: Sequence[str], *, n_episodes: int, backend: str, policy=None,
                 conditions: Sequence[str] = ("none",), perturb_seed: int = 0, batch_worlds: int | None = None,
                 image_size: int = 128, render: bool = False, video_episodes: int = 1,
                 max_steps: int | None = None, policy_name: str = "arvlat", suite_fields=None, mesh=None) -> dict:
    """Every task of `suites` under every condition: the experts (policy None; `image_size` and
    `render` apply) or a policy `(params, stats, policy_cfg, encoder)` named `policy_name` (an
    MP4 of `video_episodes` per task). Prints the table; writes RUN_DIR/<kind>_<suite>.json (with
    the fields of `suite_fields()` when given, e.g. a policy server's timing) and
    <kind>_timing.json, kind "expert" or "eval". Returns rows, timing, per-condition summaries
    and their mean success."""
    for name in suites:
        get_suite(name)
    kind = "expert" if policy is None else "eval"
    rows, summaries, per_suite = [], [], []
    os.makedirs(run_dir, exist_ok=True)
    outs = _evaluate_suites(suites, run_dir, policy=policy, n_episodes=n_episodes, backend=backend,
                            conditions=conditions, perturb_seed=perturb_seed, batch_worlds=batch_worlds,
                            image_size=image_size, render=render, video_episodes=video_episodes,
                            max_steps=max_steps, mesh=mesh, **({} if policy is None else {"policy_name": policy_name}))
    for name, out in outs.items():
        rows += out["rows"]
        conds = out.get("conditions", {"none": out["suite"]})
        summaries += list(conds.values())
        per_suite.append(dict(out["suite"], episodes=sum(c["episodes"] for c in conds.values())))
        json_path = os.path.join(run_dir, f"{kind}_{name}.json")
        if sharding.is_writer():  # every process holds the whole table; process 0 writes it
            write_json(json_path, {"suite": out["suite"], "conditions": conds, "tasks": out["rows"],
                                   **(suite_fields() if suite_fields is not None else {})})
        for c, summ in conds.items():
            summ["json"] = json_path
            label = "" if c == "none" else f" [{c}]"
            rate = "-" if summ["success_rate"] is None else f"{100 * summ['success_rate']:.1f}%"
            unhealthy = f", {summ['unhealthy']} unhealthy not counted" if summ.get("unhealthy") else ""
            print(f"{name}{label}: {rate} over {summ['episodes'] - summ.get('unhealthy', 0)} episodes{unhealthy} "
                  f"({summ['compiled_programs']} compiled program(s), {summ['wall_s']:.0f} s) -> {json_path}")
    print()
    print(format_suite_table(rows, summaries))
    timing = _write_timing(run_dir, kind, per_suite)
    return {"rows": rows, "timing": timing, "suites": summaries,
            "mean_success": float(np.mean([s["success_rate"] for s in summaries if s["success_rate"] is not None]
                                          or [np.nan]))}


def joint_variance_report(sets: Mapping[str, Sequence[str]], n_bins: int, out_dir: str) -> dict:
    """Per-joint variance over normalised episode time of each named set of demo-file globs:
    OUT/joint_variance.json and .png, a summary line per set."""
    results, names = {}, None
    for label, patterns in sets.items():
        trajs, joint_names, files = jv.load_joint_states(list(patterns))
        if names is not None and joint_names != names:
            raise ArvlaError(f"set {label!r} has joints {joint_names}, the first set {names}: one robot at a time")
        names = joint_names
        var = jv.joint_variance(trajs, n_bins)
        results[label] = {"files": files, "episodes": len(trajs), "variance": var.tolist(),
                          "summary": jv.summary(var, joint_names)}
    if not results:
        raise ArvlaError("give at least one --set NAME=GLOB")
    os.makedirs(out_dir, exist_ok=True)
    png = jv.plot({k: np.asarray(v["variance"]) for k, v in results.items()}, names,
                  os.path.join(out_dir, "joint_variance.png"), title="per-joint variance across episodes")
    result = {"joint_names": names, "n_bins": n_bins, "sets": results, "figure": png}
    write_json(os.path.join(out_dir, "joint_variance.json"), result)
    for label, v in results.items():
        print(f"{label} ({v['episodes']} episodes): " + ", ".join(
            f"{j} {s['mean_variance']:.4f}" for j, s in v["summary"].items()))
    print(f"figure: {png}")
    return result
