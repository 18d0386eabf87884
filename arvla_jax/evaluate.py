"""Closed-loop evaluation: policy, renderer, controller and physics in ONE jitted `lax.scan`.

The evaluator core is env-agnostic: `compile_rollout` wraps any batched rollout (built on
`envs.rollout.rollout`, any env, any agent) into a function that compiles once, times every call
and, when asked, refuses NaN actions. The LIBERO evaluators (`make_evaluator` below for one task,
`arvla_jax.suite_eval.evaluate_suite` for whole suites) and the SO-101 studies use it.

World health (envs.rollout): a world whose policy sent a NaN/inf action (replaced by the env's
hold-still action) or whose physics broke is unhealthy. Rows and summaries count such worlds
apart (`unhealthy`, `unhealthy_episodes`) and never average them into success: `success_rate`
is successes among the healthy worlds over the healthy worlds (None when there is none).

LIBERO protocol (facts C.6): the env's reset already ran the 10 no-op settle steps; then at most
`max_steps` policy steps; an episode succeeds as soon as the goal holds, and stops there.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import program_store, sharding
from arvla_jax.eval_tables import SUITE_COLUMNS, format_suite_table, format_table  # noqa: F401 (re-exported)
from arvla_jax.agents import LIBERO_CAMERA_KEYS, libero_frame, policy_agent
from envs import perturb
from envs import rollout as rollout_lib
from envs.errors import ArvlaError
from envs.libero.experts import expert_agent, task_expert


# ------------------------------------------------------------------------------------------------
# the evaluator core: any env, any agent


def check_actions_finite(nan_action, context: str) -> None:
    """Raises an ArvlaError naming the worlds (batch indices) whose `nan_action` [B] is set;
    `context` says what ran, e.g. "task 'libero_spatial/0'"."""
    nan_action = np.asarray(jax.device_get(nan_action), bool).reshape(-1)
    if np.any(nan_action):
        bad = np.nonzero(nan_action)[0].tolist()
        raise ArvlaError(f"the policy produced NaN/inf actions in episodes {bad} of {context}: "
                         "the checkpoint is broken (diverged training?)")


def timed(fn, *args):
    """Runs fn, blocks on its result, returns (result, seconds)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


# Tracing is Python work under the interpreter's lock: traces in several threads interleave and all
# end late. One at a time, each program's XLA compile (which runs without that lock) starts as soon
# as its own trace is done.
_TRACE_LOCK = threading.Lock()


def compile_rollout(rollout: Callable[..., dict], *, nan_context: str | None = None, mesh=None,
                    n_shared: int | tuple[int, ...] = 3,
                    store_as: str | None = None) -> Callable[..., tuple[dict, dict]]:
    """The one evaluator core: `run(*args) -> (result, timing)` for any batched closed-loop rollout.

    `rollout(*args) -> dict` is an un-jitted, batched rollout over worlds (e.g. the function
    `make_suite_rollout` returns, or an SO-101 policy rollout: `jax.vmap` of `envs.rollout.rollout`
    with an agent) whose result holds `nan_action` [B] bool. The first call lowers and compiles
    `jax.jit(rollout)` for its arguments, timed on its own (`timing["compile_s"]`, on the first
    call only, with `timing["compile_wait_s"]`: how long that call waited for it, less when
    `run.prepare(*args)` compiled it ahead, e.g. in another thread); every call then runs that
    one program and blocks on its result (`timing["wall_s"]`, compile excluded). Later calls must
    keep the arguments' shapes and dtypes, so one compile serves every checkpoint, instruction and
    perturbation (they are all arguments).

    With `nan_context` (what ran, e.g. "task 'libero_spatial/0'"), a NaN/inf action in any world
    raises an ArvlaError naming the worlds (`check_actions_finite`); without it such worlds come
    back as reported by the rollout (e.g. `healthy` False, for `summarize`). `result` stays on the
    device. With `mesh` (a `jax.sharding.Mesh`), the worlds are split over its `data` axis
    (`sharding.shard_worlds`: the first `n_shared` arguments go whole to every device, the others
    are per world, padded to a multiple of the device count, the padding cut off) and `result`
    comes back replicated, so every process of a multi-host run holds all of it.

    With `store_as` (a name saying everything the program closes over) and no mesh, the program
    goes through `program_store`: a rerun loads it serialized instead of tracing it again
    (`timing["stored"]` True on the first call). Only for rollouts without host callbacks (MJX).
    """
    jitted = jax.jit(rollout) if mesh is None else jax.jit(sharding.shard_worlds(rollout, mesh, n_shared),
                                                           out_shardings=sharding.replicated(mesh))
    program, lock = {}, threading.Lock()

    def prepare(*args) -> float:
        """Lowers and compiles the program for `args`' shapes and dtypes unless that is done;
        returns its compile seconds. Thread-safe: another thread may compile ahead of the first
        call (`evaluate_suite` compiles its later scenes while the first ones run)."""
        with lock:
            if "compiled" not in program:
                t0 = time.perf_counter()
                store = program_store.store_dir() if store_as is not None and mesh is None else None
                if store is not None:  # the trace (or load) under the lock, XLA's compile after it
                    program["compiled"], program["stored"] = program_store.compile_stored(
                        rollout, args, store_as, store, lock=_TRACE_LOCK)
                else:
                    with _TRACE_LOCK:   # one trace at a time, so the first program's is done first
                        lowered = jitted.lower(*(args if mesh is None else sharding.put_replicated(mesh, args)))
                    program["compiled"] = lowered.compile()
                program["compile_s"] = time.perf_counter() - t0
        return program["compile_s"]

    def run(*args) -> tuple[dict, dict]:
        timing = {}
        if "reported" not in program:
            t0 = time.perf_counter()
            timing["compile_s"] = prepare(*args)
            timing["compile_wait_s"] = time.perf_counter() - t0
            if "stored" in program:
                timing["stored"] = program["stored"]
            program["reported"] = True
        args = args if mesh is None else sharding.put_replicated(mesh, args)
        result, timing["wall_s"] = timed(program["compiled"], *args)
        if nan_context is not None:
            check_actions_finite(result["nan_action"], nan_context)
        return result, timing

    run.prepare = prepare
    return run


# ------------------------------------------------------------------------------------------------
# LIBERO rollouts

_RESULT_KEYS = ("success", "length", "nan_action", "healthy", "unhealthy_step")  # per world, what a row reads


def _record_cameras(state, action, aux, next_state) -> dict:
    """The frames the agent saw before each step (frozen after success)."""
    return {k: state.obs[k] for k in LIBERO_CAMERA_KEYS}


def make_suite_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False,
                       on_step=None):
    """`rollout(params, stats, lang_table [L, Dl], task_ids [B], init_indices [B], render_params=None,
    init_qpos=None, lang_ids=None) -> dict`.

    One jitted program for every task of `env` (a LiberoEnv over the tasks of one scene): world b
    runs task `task_ids[b]` from its initial state `init_indices[b]` (or from `init_qpos[b]`,
    e.g. a perturbed state from `envs.perturb.init_qpos_for`), fed the instruction embedding
    `lang_table[lang_ids[b]]` (default `lang_ids = task_ids`; other rows hold e.g. paraphrases),
    with the task's goal row (and, with `expert=True`, the scripted expert's plan row) gathered
    per world. Returns success [B] bool, length [B] (policy
    steps until success, or max_steps), nan_action [B] bool, healthy [B] bool, unhealthy_step [B]
    (envs.rollout's world health), task_index [B], and with `record` the camera frames [B, T+1, ...]
    (the reset frame first). The expert ignores params, stats
    and lang_table. `on_step`: envs.rollout's per-step host hook (e.g. a `StepBar`).
    """
    expert_cfg, expert_plans = task_expert(env) if expert else (None, None)
    cameras = record and env.cfg.render

    def one_world(params, stats, lang_emb, task_id, init_index, render_params, qpos):
        state = env.reset_to(init_index, render_params, task_index=task_id, qpos=qpos)
        if expert:
            agent = expert_agent(expert_cfg, jax.tree.map(lambda x: x[task_id], expert_plans))
        else:
            agent = policy_agent(params, policy_cfg, stats, lang_emb, libero_frame, env=env)
        traj = rollout_lib.rollout(env, agent, state, max_steps, stop_on_success=True,
                                   sanitize=rollout_lib.unit_clip, record=_record_cameras if cameras else None,
                                   on_step=on_step)
        result = {"success": traj.success, "length": traj.length, "nan_action": traj.nan_action,
                  "healthy": traj.healthy, "unhealthy_step": traj.unhealthy_step,
                  "task_index": jnp.asarray(task_id, jnp.int32)}
        if cameras:  # the frames before each step, then the final one: [T+1]
            result.update({k: jnp.concatenate([traj.steps[k], traj.final.obs[k][None]], 0)
                           for k in LIBERO_CAMERA_KEYS})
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


def make_policy_rollout(env, policy_cfg, max_steps: int, *, record: bool = False, expert: bool = False,
                        on_step=None):
    """`rollout(params, stats, lang_emb [Dl], init_indices [B], render_params=None, init_qpos=None) -> dict`.

    The single-task form of `make_suite_rollout` (every world runs `env.task`): returns success
    [B] bool, length [B] (policy steps until success, or max_steps), nan_action [B] bool, healthy
    [B] bool, unhealthy_step [B], and with `record` the camera frames [B, T+1, ...]. With
    `expert=True` the scripted expert acts instead of the policy (same loop, same protocol).
    """
    suite_rollout = make_suite_rollout(env, policy_cfg, max_steps, record=record, expert=expert, on_step=on_step)

    def rollout(params, stats, lang_emb, init_indices, render_params=None, init_qpos=None):
        lang_table = None if lang_emb is None else jnp.asarray(lang_emb)[None]
        task_ids = jnp.zeros_like(jnp.asarray(init_indices, jnp.int32))
        result = suite_rollout(params, stats, lang_table, task_ids, init_indices, render_params, init_qpos)
        result.pop("task_index")
        return result

    return rollout


def summarize(task_name: str, result: dict, wall_s: float, *, policy_name: str) -> dict:
    """A task's row from its worlds' `result` (success [E], length [E], nan_action [E], and from
    envs.rollout's health check healthy [E], unhealthy_step [E]): success and lengths over the
    healthy worlds only; `unhealthy` counts the others and `unhealthy_episodes` lists them (with the
    first bad step in `unhealthy_steps`). A result without `healthy` cannot tell a NaN action apart
    (its rollout sent it on to the physics): a NaN action there raises an ArvlaError."""
    result = jax.device_get(result)
    if "healthy" not in result:
        check_actions_finite(result["nan_action"], f"task {task_name!r}")
    success = np.asarray(result["success"], bool)
    length = np.asarray(result["length"])
    healthy = np.asarray(result.get("healthy", np.ones_like(success)), bool)
    bad = np.nonzero(~healthy)[0]
    ok, ok_length = success[healthy], length[healthy]
    steps = np.asarray(result.get("unhealthy_step", np.full(success.shape, -1)))
    return {"task": task_name, "policy": policy_name, "episodes": int(success.size),
            "success_rate": float(ok.mean()) if ok.size else None, "successes": int(ok.sum()),
            "mean_length": float(np.mean(ok_length)) if ok.size else None,
            "mean_success_length": float(np.mean(ok_length[ok])) if ok.any() else None,
            "wall_s": wall_s, "unhealthy": int(bad.size), "unhealthy_episodes": bad.tolist(),
            "unhealthy_steps": steps[bad].tolist()}


def make_evaluator(env, policy_cfg, encoder, n_episodes: int, *, record: bool = False, on_step=None, mesh=None):
    """`evaluate(params, stats, condition="none", seed=0) -> (row, result)` over episodes 0..n-1.

    One compiled rollout (`compile_rollout`) serves every checkpoint and every perturbation
    (params, stats, instruction embedding, per-episode looks and initial states are all
    arguments); it is compiled on the first call, whose row carries `compile_s`. `condition` names
    an `envs.perturb` perturbation; `row` is `summarize`'s plus condition, seed, instruction,
    device and episodes/min. `on_step`: envs.rollout's per-step host hook (e.g. a `StepBar`; not
    under a `mesh`, whose devices would each report). `mesh`: the episodes split over devices.
    """
    n = min(n_episodes, int(env.init_qpos.shape[0]))
    rollout = make_policy_rollout(env, policy_cfg, env.task.max_steps, record=record,
                                  on_step=on_step if mesh is None else None)
    run = compile_rollout(rollout, mesh=mesh)

    def evaluate(params, stats, condition: str = "none", seed: int = 0, policy_name: str = "arvlat"):
        instruction = perturb.instruction_for(env.task.instruction, condition, seed)
        lang = jnp.asarray(encoder.encode([instruction])[0], jnp.float32)
        looks = perturb.render_params_for(env, condition, n, seed)
        qpos = perturb.init_qpos_for(env, condition, np.zeros(n, np.int64), np.arange(n), seed)
        result, timing = run(params, stats, lang, jnp.arange(n), looks, qpos)
        wall = timing["wall_s"]
        row = summarize(env.task.name, {k: result[k] for k in _RESULT_KEYS}, wall, policy_name=policy_name)
        row.update(condition=condition, seed=seed, instruction=instruction, episodes_per_min=60 * n / wall,
                   device=str(jax.devices()[0].device_kind), backend=env.cfg.backend,
                   devices=1 if mesh is None else mesh.size)
        if "compile_s" in timing:
            row["compile_s"] = timing["compile_s"]
        return row, result

    return evaluate
