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
from envs.errors import ArvlaError
from envs.fileio import atomic_write, write_json

CAMERA_KEYS = ("agentview_rgb", "eye_in_hand_rgb")


def _frame(obs) -> tuple[jax.Array, jax.Array]:
    images = jnp.stack([obs[k] for k in CAMERA_KEYS], 0)  # (C, H, W, 3)
    return images, obs["proprio"]


def make_suite_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False):
    """`rollout(params, stats, lang_table [L, Dl], task_ids [B], init_indices [B], render_params=None,
    init_qpos=None, lang_ids=None) -> dict`.

    One jitted program for every task of `env` (a LiberoEnv over the tasks of one scene): world b
    runs task `task_ids[b]` from its initial state `init_indices[b]` (or from `init_qpos[b]`,
    e.g. a perturbed state from `envs.perturb.init_qpos_for`), fed the instruction embedding
    `lang_table[lang_ids[b]]` (default `lang_ids = task_ids`; other rows hold e.g. paraphrases),
    with the task's goal row (and, with `expert=True`, the scripted expert's plan row) gathered
    per world. Returns success [B] bool, length [B] (policy
    steps until success, or max_steps), nan_action [B] bool, task_index [B], and with `record`
    the camera frames [B, T+1, ...]. The expert ignores params, stats and lang_table.
    """
    n_frames = policy_cfg.n_frames if policy_cfg is not None else 1
    if expert:
        from envs.libero.experts import expert_init, expert_step, task_expert
        e_cfg, e_plans = task_expert(env)

    def one_world(params, stats, lang_emb, task_id, init_index, render_params, qpos):
        state = env.reset_to(init_index, render_params, task_index=task_id, qpos=qpos)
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

    def rollout(params, stats, lang_table, task_ids, init_indices, render_params=None, init_qpos=None,
                lang_ids=None):
        lang_ids = task_ids if lang_ids is None else lang_ids

        def world(task_id, init_index, rp, qpos, lang_id):
            lang = None if lang_table is None else lang_table[lang_id]
            return one_world(params, stats, lang, task_id, init_index, rp, qpos)

        # None arguments are empty pytrees: vmap passes them through
        return jax.vmap(world)(task_ids, init_indices, render_params, init_qpos, lang_ids)

    return rollout


def make_policy_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False):
    """`rollout(params, stats, lang_emb [Dl], init_indices [B], render_params=None, init_qpos=None) -> dict`.

    The single-task form of `make_suite_rollout` (every world runs `env.task`): returns success
    [B] bool, length [B] (policy steps until success, or max_steps), nan_action [B] bool, and with
    `record` the camera frames [B, T+1, ...]. With `expert=True` the scripted expert acts instead
    of the policy (same loop, same protocol).
    """
    suite_rollout = make_suite_rollout(env, policy_cfg, max_steps, record=record, expert=expert)

    def rollout(params, stats, lang_emb, init_indices, render_params=None, init_qpos=None):
        lang_table = None if lang_emb is None else jnp.asarray(lang_emb)[None]
        task_ids = jnp.zeros_like(jnp.asarray(init_indices, jnp.int32))
        result = suite_rollout(params, stats, lang_table, task_ids, init_indices, render_params, init_qpos)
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
        qpos = perturb.init_qpos_for(env, condition, np.zeros(n, np.int64), np.arange(n), seed)
        args = (params, stats, lang, jnp.arange(n), looks, qpos)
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
                   max_steps: int | None = None, render: bool | None = None,
                   conditions: tuple[str, ...] = ("none",), perturb_seed: int = 0,
                   batch_worlds: int | None = None) -> dict:
    """Success of a policy (or, with `expert`, the scripted experts) on every task of `suite`.

    Each scene of the suite (envs.libero.suites) is one compiled rollout over all (condition, task,
    episode) worlds of its tasks: within a condition, world k runs task k // n_episodes from
    initial state k % n_episodes. `conditions` are `envs.perturb` perturbations; each gets its
    own looks, initial states or instruction rows per world, all arguments of the same program,
    so evaluating under five perturbations costs one compile per scene. `batch_worlds` splits
    the worlds into equal calls of that many (the last padded) to bound device memory.
    With `video_episodes` > 0, a second, recording rollout runs the first episodes of every task
    (first condition) and their frames come back per task. `max_steps` overrides the suite's step
    budget (LIBERO's protocol: leave it None). `render` forces the cameras on or off (default: on
    for a policy, off for the expert unless videos are asked for; the expert ignores the frames,
    so turning them on only times the rendering). Returns {"rows": [per (condition, task) row],
    "suite": summary of the first condition, "conditions": {condition: summary},
    "videos": {task name: (agentview [E, T+1, ...], wrist [E, T+1, ...], success [E], length [E])}}.
    """
    from envs import perturb
    from envs.libero.env import EnvConfig, LiberoEnv
    from envs.libero.suites import get_suite, suite_tasks

    spec = get_suite(suite)
    steps = spec.max_steps if max_steps is None else max_steps
    if not expert and (policy_cfg is None or encoder is None):
        raise ArvlaError("evaluate_suite needs policy_cfg, params, stats and encoder (or expert=True)")
    conditions = tuple(conditions) or ("none",)
    for c in conditions:
        perturb.get_perturbation(c)
    if len(set(conditions)) != len(conditions):
        raise ArvlaError(f"conditions repeat: {conditions}")
    if batch_worlds is not None and batch_worlds < 1:
        raise ArvlaError(f"batch_worlds must be >= 1, got {batch_worlds}")
    device = str(jax.devices()[0].device_kind)
    rows, videos, scene_walls, scene_compiles = [], {}, [], []
    for scene in spec.scenes:
        tasks = suite_tasks(suite, scene.name)
        env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend=backend, image_size=image_size,
                                  render=(not expert or video_episodes > 0) if render is None else render))
        n = min(n_episodes, int(env.task_init_qpos.shape[1]))
        n_t = len(tasks)
        task_ids = np.repeat(np.arange(n_t, dtype=np.int32), n)
        init_idx = np.tile(np.arange(n, dtype=np.int32), n_t)
        lang = None
        if not expert:   # one row per (condition, task): paraphrases are other rows
            texts = [perturb.instruction_for(t.instruction, c, perturb_seed) for c in conditions for t in tasks]
            lang = jnp.asarray(encoder.encode(texts), jnp.float32)
        per = [(np.full_like(task_ids, c_i * n_t) + task_ids,
                perturb.render_params_for(env, c, task_ids.size, perturb_seed) if env.cfg.render else None,
                perturb.init_qpos_for(env, c, task_ids, init_idx, perturb_seed)) for c_i, c in enumerate(conditions)]
        worlds = {"task_ids": np.tile(task_ids, len(conditions)), "init_idx": np.tile(init_idx, len(conditions)),
                  "lang_ids": np.concatenate([p[0] for p in per]),
                  "looks": jax.tree.map(lambda *x: jnp.concatenate(x), *[p[1] for p in per]),
                  "qpos": jnp.concatenate([p[2] for p in per])}
        total = worlds["task_ids"].size
        size = total if batch_worlds is None else min(batch_worlds, total)
        n_calls = -(-total // size)
        pad = n_calls * size - total
        take = np.concatenate([np.arange(total), np.zeros(pad, np.int64)])
        rollout = jax.jit(make_suite_rollout(env, policy_cfg, steps, expert=expert))

        def call_args(k):
            sl = take[k * size:(k + 1) * size]
            return (params, stats, lang, jnp.asarray(worlds["task_ids"][sl]), jnp.asarray(worlds["init_idx"][sl]),
                    jax.tree.map(lambda x: x[sl], worlds["looks"]), worlds["qpos"][sl],
                    jnp.asarray(worlds["lang_ids"][sl]))

        t0 = time.perf_counter()
        compiled = rollout.lower(*call_args(0)).compile()
        compile_s = time.perf_counter() - t0
        scene_compiles.append(compile_s)
        outs, wall = [], 0.0
        for k in range(n_calls):
            out, w = timed(compiled, *call_args(k))
            outs.append(jax.device_get(out))
            wall += w
        scene_walls.append(wall)
        result = {key: np.concatenate([o[key] for o in outs])[:total] for key in ("success", "length", "nan_action")}
        for c_i, c in enumerate(conditions):
            for k, task in enumerate(tasks):
                lo = c_i * n_t * n + k * n
                part = {key: result[key][lo:lo + n] for key in result}
                row = summarize(task.name, part, wall, policy_name=policy_name)
                row.update(instruction=task.instruction, scene=scene.name, backend=backend, device=device,
                           scene_compile_s=compile_s, scene_worlds=int(total), condition=c, perturb_seed=perturb_seed)
                if not expert and c != "none":
                    row["policy_instruction"] = perturb.instruction_for(task.instruction, c, perturb_seed)
                rows.append(row)
                if progress is not None:
                    progress(row)
        n_vid = min(video_episodes, n)
        if n_vid:
            rec = jax.jit(make_suite_rollout(env, policy_cfg, steps, record=True, expert=expert))
            vid_tasks = jnp.repeat(jnp.arange(n_t, dtype=jnp.int32), n_vid)
            vid_idx = jnp.tile(jnp.arange(n_vid, dtype=jnp.int32), n_t)
            c0 = conditions[0]
            frames = jax.device_get(rec(params, stats, lang, vid_tasks, vid_idx,
                                        perturb.render_params_for(env, c0, vid_tasks.shape[0], perturb_seed),
                                        perturb.init_qpos_for(env, c0, vid_tasks, vid_idx, perturb_seed)))
            for k, task in enumerate(tasks):
                sl = slice(k * n_vid, (k + 1) * n_vid)
                videos[task.name] = (frames["agentview_rgb"][sl], frames["eye_in_hand_rgb"][sl],
                                     frames["success"][sl], frames["length"][sl])
    order = {t.name: i for i, t in enumerate(suite_tasks(suite))}
    cond_order = {c: i for i, c in enumerate(conditions)}
    rows.sort(key=lambda r: (cond_order[r["condition"]], order[r["task"]]))   # LIBERO's order, whatever the scenes
    summaries = {}
    for c in conditions:
        mine = [r for r in rows if r["condition"] == c]
        successes = sum(r["successes"] for r in mine)
        episodes = sum(r["episodes"] for r in mine)
        summaries[c] = {
            "suite": suite, "policy": policy_name, "condition": c, "tasks": len(mine), "episodes": episodes,
            "successes": successes, "success_rate": successes / max(episodes, 1),
            "mean_task_success_rate": float(np.mean([r["success_rate"] for r in mine])),
            "mean_length": float(np.mean([r["mean_length"] for r in mine])),
            # the scenes' wall and compile times cover all conditions together
            "wall_s": float(sum(scene_walls)), "compile_s": float(sum(scene_compiles)),
            "conditions_in_program": len(conditions),
            "render": bool(env.cfg.render), "backend": backend, "image_size": image_size, "device": device,
            "compiled_programs": len(spec.scenes), "perturb_seed": perturb_seed}
    return {"rows": rows, "suite": summaries[conditions[0]], "conditions": summaries, "videos": videos}


def _method(summary: dict) -> str:
    c = summary.get("condition", "none")
    return summary["policy"] if c == "none" else f"{summary['policy']} [{c}]"


def format_suite_table(rows: list[dict], summaries: list[dict]) -> str:
    """Per-task success, then one line per (policy, condition) in the layout of SpinVLA's Table 1
    (suites as columns, success in %, '-' for suites not evaluated)."""
    perturbed = any(r.get("condition", "none") != "none" for r in rows)
    cond = f" {'condition':<11}" if perturbed else ""
    header = f"{'task':<18}{cond} {'success':>9} {'episodes':>8} {'mean len':>9}  instruction"
    lines = [header, "-" * len(header)]
    for r in rows:
        c = f" {r.get('condition', 'none'):<11}" if perturbed else ""
        lines.append(f"{r['task']:<18}{c} {100 * r['success_rate']:>8.1f}% {r['episodes']:>8d} "
                     f"{r['mean_length']:>9.1f}  {r.get('instruction', '')}")
    lines.append("")
    width = max([12] + [len(_method(s)) + 1 for s in summaries])
    head = f"{'Method':<{width}}" + "".join(f"{title:>16}" for _, title in SUITE_COLUMNS)
    lines += [head, "-" * len(head)]
    for method in dict.fromkeys(_method(s) for s in summaries):
        by_suite = {s["suite"]: s for s in summaries if _method(s) == method}
        cells = "".join(f"{100 * by_suite[name]['success_rate']:>16.1f}" if name in by_suite else f"{'-':>16}"
                        for name, _ in SUITE_COLUMNS)
        lines.append(f"{method:<{width}}" + cells)
    return "\n".join(lines)
