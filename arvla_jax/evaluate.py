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


def make_policy_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False):
    """`rollout(params, stats, lang_emb [Dl], init_indices [B], render_params=None) -> dict`.

    Returns success [B] bool, length [B] (policy steps until success, or max_steps),
    nan_action [B] bool, and with `record` the camera frames [B, T+1, ...].
    With `expert=True` the scripted expert acts instead of the policy (same loop, same protocol).
    """
    n_frames = policy_cfg.n_frames if policy_cfg is not None else 1
    if expert:
        from envs.experts import expert_for_task
        e_cfg, e_idx, e_step, e_init = expert_for_task(env)

    def one_world(params, stats, lang_emb, init_index, render_params):
        state = env.reset_to(init_index, render_params)
        images, proprio = _frame(state.obs) if env.cfg.render else (None, state.obs["proprio"])
        window = None
        if not expert:
            window = (jnp.repeat(images[None], n_frames, 0), jnp.repeat(proprio[None], n_frames, 0))
        est = e_init() if expert else None

        def body(carry, t):
            state, window, est, done, length, nan = carry
            if expert:
                action, est = e_step(e_cfg, e_idx, state.pipeline_state, est)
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
        result = {"success": done, "length": length, "nan_action": nan}
        if record and env.cfg.render:
            result.update({k: jnp.concatenate([images[i][None], frames[k]], 0)
                           for i, k in enumerate(CAMERA_KEYS)})
        return result

    def rollout(params, stats, lang_emb, init_indices, render_params=None):
        if render_params is None:
            return jax.vmap(lambda i: one_world(params, stats, lang_emb, i, None))(init_indices)
        return jax.vmap(lambda i, rp: one_world(params, stats, lang_emb, i, rp))(init_indices, render_params)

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
