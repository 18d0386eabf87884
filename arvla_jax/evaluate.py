"""Closed-loop evaluation: policy, renderer, controller and physics in ONE jitted `lax.scan`.

LIBERO protocol (facts C.6): the env's reset already ran the 10 no-op settle steps; then at most
`max_steps` policy steps; an episode succeeds as soon as the goal holds, and stops there.
"""

from __future__ import annotations

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax.errors import ArvlaError
from arvla_jax.fileio import atomic_write

CAMERA_KEYS = ("agentview_rgb", "eye_in_hand_rgb")


def _frame(obs) -> tuple[jax.Array, jax.Array]:
    images = jnp.stack([obs[k] for k in CAMERA_KEYS], 0)  # (C, H, W, 3)
    return images, obs["proprio"]


def make_suite_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False):
    """`rollout(params, stats, lang_table [T, Dl], task_ids [B], init_indices [B], render_params=None) -> dict`.

    One jitted program for every task of `env` (a LiberoEnv over the tasks of one scene): world b
    runs task `task_ids[b]` from its initial state `init_indices[b]`, fed the instruction
    embedding `lang_table[task_ids[b]]`, with the task's goal row (and, with `expert=True`, the
    scripted expert's plan row) gathered per world. Returns success [B] bool, length [B] (policy
    steps until success, or max_steps), nan_action [B] bool, task_index [B], and with `record`
    the camera frames [B, T+1, ...]. The expert ignores params, stats and lang_table.
    """
    n_frames = policy_cfg.n_frames if policy_cfg is not None else 1
    if expert:
        from envs.experts import expert_init, expert_step, task_expert
        e_cfg, e_plans = task_expert(env)

    def one_world(params, stats, lang_emb, task_id, init_index, render_params):
        state = env.reset_to(init_index, render_params, task_index=task_id)
        images, proprio = _frame(state.obs) if env.cfg.render else (None, state.obs["proprio"])
        window = None
        if not expert:
            window = (jnp.repeat(images[None], n_frames, 0), jnp.repeat(proprio[None], n_frames, 0))
        est = expert_init() if expert else None
        plan = jax.tree.map(lambda x: x[task_id], e_plans) if expert else None

        def body(carry, t):
            state, window, est, done, length, nan = carry
            if expert:
                action, est = expert_step(e_cfg, plan, state.pipeline_state, est)
            else:
                win_images, win_proprio = window
                action_n = policy_lib.apply(params, policy_cfg, win_images[None], win_proprio[None],
                                            lang_emb[None])[0]
                action = norm_lib.denormalize(stats, action_n)
            nan = nan | jnp.any(~jnp.isfinite(action))
            action = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)
            new_state = env.step(state, action)
            # Once done, the world is frozen (LIBERO stops the episode at success).
            state = jax.tree.map(lambda a, b: jnp.where(done, a, b), state, new_state)
            success = state.info["success"]
            length = jnp.where(done, length, t + 1)
            done = done | success
            if not expert:
                im, pr = _frame(state.obs)
                window = (jnp.concatenate([window[0][1:], im[None]], 0),
                          jnp.concatenate([window[1][1:], pr[None]], 0))
            out = {k: state.obs[k] for k in CAMERA_KEYS} if (record and env.cfg.render) else {}
            return (state, window, est, done, length, nan), out

        carry0 = (state, window, est, jnp.bool_(False), jnp.int32(0), jnp.bool_(False))
        (state, _, _, done, length, nan), frames = jax.lax.scan(body, carry0, jnp.arange(max_steps))
        result = {"success": done, "length": length, "nan_action": nan, "task_index": jnp.asarray(task_id, jnp.int32)}
        if record and env.cfg.render:
            result.update({k: jnp.concatenate([images[i][None], frames[k]], 0)
                           for i, k in enumerate(CAMERA_KEYS)})
        return result

    def rollout(params, stats, lang_table, task_ids, init_indices, render_params=None):
        def world(task_id, init_index, rp):
            lang = None if lang_table is None else lang_table[task_id]
            return one_world(params, stats, lang, task_id, init_index, rp)

        if render_params is None:
            return jax.vmap(lambda t, i: world(t, i, None))(task_ids, init_indices)
        return jax.vmap(world)(task_ids, init_indices, render_params)

    return rollout


def make_policy_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False):
    """`rollout(params, stats, lang_emb [Dl], init_indices [B], render_params=None) -> dict`.

    The single-task form of `make_suite_rollout` (every world runs `env.task`): returns success
    [B] bool, length [B] (policy steps until success, or max_steps), nan_action [B] bool, and with
    `record` the camera frames [B, T+1, ...]. With `expert=True` the scripted expert acts instead
    of the policy (same loop, same protocol).
    """
    suite_rollout = make_suite_rollout(env, policy_cfg, max_steps, record=record, expert=expert)

    def rollout(params, stats, lang_emb, init_indices, render_params=None):
        lang_table = None if lang_emb is None else jnp.asarray(lang_emb)[None]
        task_ids = jnp.zeros_like(jnp.asarray(init_indices, jnp.int32))
        result = suite_rollout(params, stats, lang_table, task_ids, init_indices, render_params)
        result.pop("task_index")
        return result

    return rollout


def summarize(task_name: str, result: dict, wall_s: float, *, policy_name: str) -> dict:
    result = jax.device_get(result)
    if np.any(result["nan_action"]):
        bad = np.nonzero(result["nan_action"])[0].tolist()
        raise ArvlaError(f"the policy produced NaN/inf actions in episodes {bad} of task {task_name!r}: "
                         "the checkpoint is broken (diverged training?)")
    success = np.asarray(result["success"], bool)
    return {"task": task_name, "policy": policy_name, "episodes": int(success.size),
            "success_rate": float(success.mean()), "successes": int(success.sum()),
            "mean_length": float(np.mean(result["length"])),
            "mean_success_length": float(np.mean(result["length"][success])) if success.any() else None,
            "wall_s": wall_s}


def format_table(rows: list[dict]) -> str:
    """A small success table: one row per (policy, task)."""
    header = f"{'policy':<10} {'task':<20} {'condition':<11} {'episodes':>8} {'success':>9} {'mean len':>9}"
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r['policy']:<10} {r['task']:<20} {r.get('condition', 'none'):<11} {r['episodes']:>8d} "
                     f"{100 * r['success_rate']:>8.1f}% {r['mean_length']:>9.1f}")
    return "\n".join(lines)


def write_json(path: str, payload) -> None:
    with atomic_write(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(payload, f, indent=2)


def timed(fn, *args):
    """Runs fn, blocks on its result, returns (result, seconds)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def make_evaluator(env, policy_cfg, encoder, n_episodes: int, *, record: bool = False):
    """`evaluate(params, stats, condition="none", seed=0) -> (row, result)` over episodes 0..n-1.

    One compiled rollout serves every checkpoint and every render perturbation (params, stats,
    instruction embedding and per-episode looks are all arguments); it is compiled on the first
    call, whose row carries `compile_s`. `condition` names an `envs.perturb` perturbation;
    `row` is `summarize`'s plus condition, seed, instruction, device and episodes/min.
    """
    from envs import perturb

    n = min(n_episodes, int(env.init_qpos.shape[0]))
    rollout = jax.jit(make_policy_rollout(env, policy_cfg, env.task.max_steps, record=record))
    compiled = {}

    def evaluate(params, stats, condition: str = "none", seed: int = 0, policy_name: str = "arvlat"):
        instruction = perturb.instruction_for(env.task.instruction, condition, seed)
        lang = jnp.asarray(encoder.encode([instruction])[0], jnp.float32)
        looks = perturb.render_params_for(env, condition, n, seed)
        args = (params, stats, lang, jnp.arange(n), looks)
        compile_s = None
        if "fn" not in compiled:
            t0 = time.perf_counter()
            compiled["fn"] = rollout.lower(*args).compile()
            compile_s = time.perf_counter() - t0
        result, wall = timed(compiled["fn"], *args)
        row = summarize(env.task.name, {k: result[k] for k in ("success", "length", "nan_action")}, wall,
                        policy_name=policy_name)
        row.update(condition=condition, seed=seed, instruction=instruction, episodes_per_min=60 * n / wall,
                   device=str(jax.devices()[0].device_kind), backend=env.cfg.backend)
        if compile_s is not None:
            row["compile_s"] = compile_s
        return row, result

    return evaluate


# ------------------------------------------------------------------------------------------------
# whole suites: one program per scene, vmapped over (task, episode)

SUITE_COLUMNS = (("libero_spatial", "LIBERO-Spatial"), ("libero_object", "LIBERO-Object"),
                 ("libero_goal", "LIBERO-Goal"), ("libero_10", "LIBERO-Long"))


def evaluate_suite(suite: str, *, n_episodes: int = 50, backend: str = "c", image_size: int = 128,
                   policy_cfg=None, params=None, stats=None, encoder=None, expert: bool = False,
                   video_episodes: int = 0, policy_name: str = "arvlat", progress=None,
                   max_steps: int | None = None, render: bool | None = None) -> dict:
    """Success of a policy (or, with `expert`, the scripted experts) on every task of `suite`.

    Each scene of the suite (envs.suites) is one compiled rollout over all (task, episode) pairs
    of its tasks: world k runs task k // n_episodes from initial state k % n_episodes. With
    `video_episodes` > 0, a second, recording rollout runs the first episodes of every task and
    their frames come back per task. `max_steps` overrides the suite's step budget (LIBERO's
    protocol: leave it None). `render` forces the cameras on or off (default: on for a policy, off
    for the expert unless videos are asked for; the expert ignores the frames, so turning them on
    only times the rendering). Returns {"rows": [per-task row], "suite": summary row,
    "videos": {task name: (agentview [E, T+1, ...], wrist [E, T+1, ...], success [E], length [E])}}.
    """
    from envs.libero_env import EnvConfig, LiberoEnv
    from envs.suites import get_suite, suite_tasks

    spec = get_suite(suite)
    steps = spec.max_steps if max_steps is None else max_steps
    if not expert and (policy_cfg is None or encoder is None):
        raise ArvlaError("evaluate_suite needs policy_cfg, params, stats and encoder (or expert=True)")
    rows, videos, scene_walls, scene_compiles = [], {}, [], []
    for scene in spec.scenes:
        tasks = suite_tasks(suite, scene.name)
        env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend=backend, image_size=image_size,
                                  render=(not expert or video_episodes > 0) if render is None else render))
        n = min(n_episodes, int(env.task_init_qpos.shape[1]))
        lang = None if expert else jnp.asarray(encoder.encode([t.instruction for t in tasks]), jnp.float32)
        task_ids = jnp.repeat(jnp.arange(len(tasks), dtype=jnp.int32), n)
        init_idx = jnp.tile(jnp.arange(n, dtype=jnp.int32), len(tasks))
        rollout = jax.jit(make_suite_rollout(env, policy_cfg, steps, expert=expert))
        t0 = time.perf_counter()
        compiled = rollout.lower(params, stats, lang, task_ids, init_idx).compile()
        compile_s = time.perf_counter() - t0
        scene_compiles.append(compile_s)
        result, wall = timed(compiled, params, stats, lang, task_ids, init_idx)
        scene_walls.append(wall)
        result = jax.device_get(result)
        for k, task in enumerate(tasks):
            part = {key: result[key][k * n:(k + 1) * n] for key in ("success", "length", "nan_action")}
            row = summarize(task.name, part, wall, policy_name=policy_name)
            row.update(instruction=task.instruction, scene=scene.name, backend=backend,
                       device=str(jax.devices()[0].device_kind), scene_compile_s=compile_s,
                       scene_worlds=int(task_ids.shape[0]))
            rows.append(row)
            if progress is not None:
                progress(row)
        n_vid = min(video_episodes, n)
        if n_vid:
            rec = jax.jit(make_suite_rollout(env, policy_cfg, steps, record=True, expert=expert))
            vid_tasks = jnp.repeat(jnp.arange(len(tasks), dtype=jnp.int32), n_vid)
            vid_idx = jnp.tile(jnp.arange(n_vid, dtype=jnp.int32), len(tasks))
            frames = jax.device_get(rec(params, stats, lang, vid_tasks, vid_idx))
            for k, task in enumerate(tasks):
                sl = slice(k * n_vid, (k + 1) * n_vid)
                videos[task.name] = (frames["agentview_rgb"][sl], frames["eye_in_hand_rgb"][sl],
                                     frames["success"][sl], frames["length"][sl])
    order = {t.name: i for i, t in enumerate(suite_tasks(suite))}
    rows.sort(key=lambda r: order[r["task"]])     # LIBERO's order, whatever the scene split
    successes = sum(r["successes"] for r in rows)
    episodes = sum(r["episodes"] for r in rows)
    summary = {"suite": suite, "policy": policy_name, "tasks": len(rows), "episodes": episodes,
               "successes": successes, "success_rate": successes / max(episodes, 1),
               "mean_task_success_rate": float(np.mean([r["success_rate"] for r in rows])),
               "mean_length": float(np.mean([r["mean_length"] for r in rows])),
               "wall_s": float(sum(scene_walls)), "compile_s": float(sum(scene_compiles)),
               "render": bool(env.cfg.render), "backend": backend, "image_size": image_size,
               "device": str(jax.devices()[0].device_kind),
               "compiled_programs": len(spec.scenes)}
    return {"rows": rows, "suite": summary, "videos": videos}


def format_suite_table(rows: list[dict], summaries: list[dict]) -> str:
    """Per-task success, then one line per policy in the layout of SpinVLA's Table 1 (suites as
    columns, success in %, '-' for suites not evaluated)."""
    header = f"{'task':<18} {'success':>9} {'episodes':>8} {'mean len':>9}  instruction"
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r['task']:<18} {100 * r['success_rate']:>8.1f}% {r['episodes']:>8d} {r['mean_length']:>9.1f}  "
                     f"{r.get('instruction', '')}")
    lines.append("")
    head = f"{'Method':<12}" + "".join(f"{title:>16}" for _, title in SUITE_COLUMNS)
    lines += [head, "-" * len(head)]
    for policy in dict.fromkeys(s["policy"] for s in summaries):
        by_suite = {s["suite"]: s for s in summaries if s["policy"] == policy}
        cells = "".join(f"{100 * by_suite[name]['success_rate']:>16.1f}" if name in by_suite else f"{'-':>16}"
                        for name, _ in SUITE_COLUMNS)
        lines.append(f"{policy:<12}" + cells)
    return "\n".join(lines)
