"""Whole LIBERO suites: one compiled program per scene, vmapped over (condition, task, episode).

`evaluate_suite` scores a policy (or the scripted experts) on every task of a suite in LIBERO's
protocol (`arvla_jax.evaluate`'s module docstring); `evaluate_suites` does several suites in one
call, with every scene's program compiled ahead by a pool of threads while the first scenes run.
Finished scenes can be kept on disk (`arvla_jax.scene_records`) and a rerun skips them.
"""

from __future__ import annotations

import inspect
import os
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from arvla_jax import scene_records
from arvla_jax.policy import ARVLATConfig
from arvla_jax.evaluate import _RESULT_KEYS, compile_rollout, make_suite_rollout, summarize
from envs import perturb
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.suites import get_suite, suite_tasks


def _check_suite_request(expert: bool, policy_cfg, encoder, conditions, batch_worlds) -> tuple[str, ...]:
    """The conditions to evaluate, after refusing what `evaluate_suite` cannot run."""
    if not expert and (policy_cfg is None or encoder is None):
        raise ArvlaError("evaluate_suite needs policy_cfg, params, stats and encoder (or expert=True)")
    conditions = tuple(conditions) or ("none",)
    for c in conditions:
        perturb.get_perturbation(c)
    if len(set(conditions)) != len(conditions):
        raise ArvlaError(f"conditions repeat: {conditions}")
    if batch_worlds is not None and batch_worlds < 1:
        raise ArvlaError(f"batch_worlds must be >= 1, got {batch_worlds}")
    return conditions


def _scene_worlds(env, n_tasks: int, n: int, conditions: tuple[str, ...], perturb_seed: int,
                  instructions: list[str] | None, encoder) -> tuple[dict, jax.Array | None]:
    """Every (condition, task, episode) world of one scene, condition-major then task-major, and
    the instruction table [conditions x tasks, Dl] (None for the expert, `instructions` None)."""
    task_ids = np.repeat(np.arange(n_tasks, dtype=np.int32), n)
    init_idx = np.tile(np.arange(n, dtype=np.int32), n_tasks)
    lang = None
    if instructions is not None:  # one row per (condition, task): paraphrases are other rows
        texts = [perturb.instruction_for(text, c, perturb_seed) for c in conditions for text in instructions]
        lang = jnp.asarray(encoder.encode(texts), jnp.float32)
    per = [(np.full_like(task_ids, c_i * n_tasks) + task_ids,
            perturb.render_params_for(env, c, task_ids.size, perturb_seed) if env.cfg.render else None,
            perturb.init_qpos_for(env, c, task_ids, init_idx, perturb_seed)) for c_i, c in enumerate(conditions)]
    worlds = {"task_ids": np.tile(task_ids, len(conditions)), "init_idx": np.tile(init_idx, len(conditions)),
              "lang_ids": np.concatenate([p[0] for p in per]),
              "looks": jax.tree.map(lambda *x: jnp.concatenate(x), *[p[1] for p in per]),
              "qpos": jnp.concatenate([p[2] for p in per])}
    return worlds, lang


def _world_args(worlds: dict, sl, params, stats, lang) -> tuple:
    """The arguments of one call of a suite rollout over the worlds `sl` (indices into `worlds`)."""
    return (params, stats, lang, jnp.asarray(worlds["task_ids"][sl]), jnp.asarray(worlds["init_idx"][sl]),
            jax.tree.map(lambda x: x[sl], worlds["looks"]), worlds["qpos"][sl], jnp.asarray(worlds["lang_ids"][sl]))


def _call_indices(total: int, batch_worlds: int | None) -> list[np.ndarray]:
    """The world indices of each call: equal calls of `batch_worlds` (all worlds when None), the
    last padded with world 0."""
    size = total if batch_worlds is None else min(batch_worlds, total)
    n_calls = -(-total // size)
    take = np.concatenate([np.arange(total), np.zeros(n_calls * size - total, np.int64)])
    return [take[k * size:(k + 1) * size] for k in range(n_calls)]


def _run_worlds(run, worlds: dict, params, stats, lang, batch_worlds: int | None, desc: str
                ) -> tuple[dict, dict]:
    """(result [worlds] on the host, {"compile_s", "compile_wait_s", "wall_s"[, "program_loaded"]}) of `run` (a
    `compile_rollout` of a suite rollout) over `worlds` in equal calls of `batch_worlds` (the
    last padded with world 0). A host loop over the calls, with a progress bar (episodes done,
    ETA) on a terminal."""
    total = worlds["task_ids"].size
    outs, times = [], {"compile_s": 0.0, "compile_wait_s": 0.0, "wall_s": 0.0}
    bar = tqdm(total=total, desc=desc, unit="episode", disable=None, mininterval=2.0)
    for sl in _call_indices(total, batch_worlds):
        out, timing = run(*_world_args(worlds, sl, params, stats, lang))
        outs.append(jax.device_get(out))
        for key in ("compile_s", "compile_wait_s", "wall_s"):
            times[key] += timing.get(key, 0.0)
        if "stored" in timing:  # the program came from program_store (True) or was traced into it
            times["program_loaded"] = timing["stored"]
        bar.update(min(sl.size, total - bar.n))
    bar.close()
    return {key: np.concatenate([o[key] for o in outs])[:total] for key in _RESULT_KEYS}, times


def _scene_rows(result: dict, tasks, n: int, conditions: tuple[str, ...], wall: float, scene_fields: dict, *,
                policy_name: str, perturb_seed: int, policy_instructions: bool) -> list[dict]:
    """One row per (condition, task) of a scene's `result` (laid out as `_scene_worlds`)."""
    rows = []
    for c_i, c in enumerate(conditions):
        for k, task in enumerate(tasks):
            lo = (c_i * len(tasks) + k) * n
            part = {key: result[key][lo:lo + n] for key in result}
            row = summarize(task.name, part, wall, policy_name=policy_name)
            row.update(instruction=task.instruction, **scene_fields, condition=c, perturb_seed=perturb_seed)
            if policy_instructions and c != "none":
                row["policy_instruction"] = perturb.instruction_for(task.instruction, c, perturb_seed)
            rows.append(row)
    return rows


def _scene_videos(env, policy_cfg, steps: int, expert: bool, tasks, n_vid: int, params, stats, lang,
                  condition: str, perturb_seed: int) -> dict:
    """{task name: (agentview [E, T+1, ...], wrist [E, T+1, ...], success [E], length [E])} of the
    first `n_vid` episodes of every task under `condition`, from a recording rollout."""
    rec = jax.jit(make_suite_rollout(env, policy_cfg, steps, record=True, expert=expert))
    vid_tasks = jnp.repeat(jnp.arange(len(tasks), dtype=jnp.int32), n_vid)
    vid_idx = jnp.tile(jnp.arange(n_vid, dtype=jnp.int32), len(tasks))
    frames = jax.device_get(rec(params, stats, lang, vid_tasks, vid_idx,
                                perturb.render_params_for(env, condition, vid_tasks.shape[0], perturb_seed),
                                perturb.init_qpos_for(env, condition, vid_tasks, vid_idx, perturb_seed)))
    videos = {}
    for k, task in enumerate(tasks):
        sl = slice(k * n_vid, (k + 1) * n_vid)
        videos[task.name] = (frames["agentview_rgb"][sl], frames["eye_in_hand_rgb"][sl],
                             frames["success"][sl], frames["length"][sl])
    return videos


def _condition_summary(rows: list[dict], suite: str, policy_name: str, condition: str, run_fields: dict) -> dict:
    """The suite's line for one condition, from its per-task `rows`: success over the healthy
    worlds, the unhealthy ones counted apart."""
    successes = sum(r["successes"] for r in rows)
    episodes = sum(r["episodes"] for r in rows)
    unhealthy = sum(r.get("unhealthy", 0) for r in rows)
    healthy = episodes - unhealthy
    rates = [r["success_rate"] for r in rows if r["success_rate"] is not None]
    lengths = [r["mean_length"] for r in rows if r["mean_length"] is not None]
    return {"suite": suite, "policy": policy_name, "condition": condition, "tasks": len(rows),
            "episodes": episodes, "successes": successes,
            "success_rate": successes / healthy if healthy else None,
            "mean_task_success_rate": float(np.mean(rates)) if rates else None,
            "mean_length": float(np.mean(lengths)) if lengths else None,
            "unhealthy": unhealthy, "excluded_from_success": unhealthy,
            "unhealthy_episodes": {r["task"]: r["unhealthy_episodes"] for r in rows if r.get("unhealthy")},
            **run_fields}


def _eval_scene(req: dict, job: dict) -> tuple[list[dict], dict, dict]:
    """(rows, videos, times) of one scene's `job` (`_scene_job`): its one compiled program over
    all its worlds; `times` as `_run_worlds`'."""
    scene, tasks, env, n, worlds, lang = (job[k] for k in ("scene", "tasks", "env", "n", "worlds", "lang"))
    result, times = _run_worlds(job["run"], worlds, req["params"], req["stats"], lang, req["batch_worlds"],
                                f"{scene.name} ({len(tasks)} tasks)")
    scene_fields = {"scene": scene.name, "backend": req["backend"], "device": req["device"],
                    "scene_compile_s": times["compile_s"], "scene_worlds": int(worlds["task_ids"].size)}
    if "program_loaded" in times:
        scene_fields["scene_program_loaded"] = times["program_loaded"]
    rows = _scene_rows(result, tasks, n, req["conditions"], times["wall_s"], scene_fields,
                       policy_name=req["policy_name"], perturb_seed=req["perturb_seed"],
                       policy_instructions=not req["expert"])
    n_vid = min(req["video_episodes"], n)
    videos = {}
    if n_vid:
        videos = _scene_videos(env, req["policy_cfg"], req["steps"], req["expert"], tasks, n_vid, req["params"],
                               req["stats"], lang, req["conditions"][0], req["perturb_seed"])
    return rows, videos, times


def _scene_job(req: dict, scene, resume_dir: str | None) -> dict:
    """One scene of `evaluate_suite`, ready to run: its tasks, env, worlds, instruction table and
    (uncompiled) program, with its resume file's path and settings; or, when that file exists,
    just {"rows": its rows read back}."""
    tasks = suite_tasks(req["suite"], scene.name)
    env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend=req["backend"],
                              image_size=req["image_size"], render=req["cameras"]))
    n = min(req["n_episodes"], int(env.task_init_qpos.shape[1]))
    instructions = None if req["expert"] else [t.instruction for t in tasks]
    worlds, lang = _scene_worlds(env, len(tasks), n, req["conditions"], req["perturb_seed"], instructions,
                                 req["encoder"])
    path = settings = None
    if resume_dir is not None:
        path = scene_records.scene_path(resume_dir, req["policy_name"], scene.name)
        settings = {"suite": req["suite"], "scene": scene.name, "policy": req["policy_name"],
                    "expert": req["expert"], "episodes": n, "max_steps": req["steps"],
                    "conditions": list(req["conditions"]), "perturb_seed": req["perturb_seed"],
                    "backend": req["backend"], "image_size": req["image_size"], "render": req["cameras"],
                    "video_episodes": req["video_episodes"],
                    "policy_sha1": scene_records.fingerprint(req["params"], req["stats"], lang)}
        rows = scene_records.read_scene(path, settings)
        if rows is not None:
            return {"rows": [dict(r, resumed=True) for r in rows]}
    run = compile_rollout(make_suite_rollout(env, req["policy_cfg"], req["steps"], expert=req["expert"]),
                          mesh=req["mesh"], store_as=_store_name(req, scene, env))
    return {"scene": scene, "tasks": tasks, "env": env, "n": n, "worlds": worlds, "lang": lang, "run": run,
            "path": path, "settings": settings}


def _store_name(req: dict, scene, env) -> str | None:
    """The scene program's name in `program_store` (everything it closes over), or None when it
    cannot be stored: the C backend calls back into Python, and a policy other than a plain
    `ARVLATConfig` (a retrieval or remote policy) closes over more than its config says."""
    if req["backend"] != "mjx" or not (req["expert"] or type(req["policy_cfg"]) is ARVLATConfig):
        return None
    return repr(("suite_rollout", scene.name, env.cfg, None if req["expert"] else req["policy_cfg"],
                 req["steps"], req["expert"]))


def _compile_ahead(jobs: list[tuple[dict, dict]], workers: int) -> ThreadPoolExecutor | None:
    """A pool of `workers` threads compiling every (request, job)'s program for its first call, in
    order, while the host loop runs the scenes already compiled (None when `workers` is 0).
    Tracing holds Python's lock, XLA's compile does not: compiles overlap each other and runs."""
    todo = [(req, job) for req, job in jobs if "run" in job]
    if workers < 1 or not todo:
        return None
    pool = ThreadPoolExecutor(max_workers=min(workers, len(todo)), thread_name_prefix="compile-scene")
    for req, job in todo:
        first = _call_indices(job["worlds"]["task_ids"].size, req["batch_worlds"])[0]
        pool.submit(job["run"].prepare, *_world_args(job["worlds"], first, req["params"], req["stats"], job["lang"]))
    return pool


def default_compile_workers() -> int:
    """Threads compiling the scene programs ahead: half the host's cores, at least 1."""
    return max(1, (os.cpu_count() or 1) // 2)


def _run_job(req: dict, job: dict, on_scene, progress) -> tuple[list[dict], dict, dict]:
    """(rows, videos, times) of one scene: evaluated, or its rows read back from its resume file; a
    newly evaluated scene goes to `on_scene(rows, videos)`, then to its file; its rows go to
    `progress(row)`."""
    if "run" in job:
        rows, videos, times = _eval_scene(req, job)
        if on_scene is not None:
            on_scene(rows, videos)
        if job["path"] is not None:
            scene_records.write_scene(job["path"], job["settings"], rows)
    else:
        rows, videos, times = job["rows"], {}, {"compile_s": 0.0, "compile_wait_s": 0.0, "wall_s": 0.0}
    job.clear()   # the scene's env and worlds are not needed any more
    for row in rows if progress is not None else ():
        progress(row)
    return rows, videos, times


def _suite_request(suite: str, opts: dict) -> dict:
    """What every scene of `suite` needs, from `evaluate_suite`'s options, after checking them."""
    spec = get_suite(suite)
    expert = opts["expert"]
    conditions = _check_suite_request(expert, opts["policy_cfg"], opts["encoder"], opts["conditions"],
                                      opts["batch_worlds"])
    cameras = (not expert or opts["video_episodes"] > 0) if opts["render"] is None else opts["render"]
    return {"suite": suite, "spec": spec, "steps": spec.max_steps if opts["max_steps"] is None else opts["max_steps"],
            "conditions": conditions, "cameras": bool(cameras), "device": str(jax.devices()[0].device_kind),
            **{k: opts[k] for k in ("n_episodes", "perturb_seed", "batch_worlds", "backend", "image_size", "expert",
                                     "policy_cfg", "params", "stats", "encoder", "policy_name", "video_episodes",
                                     "mesh")}}


def _suite_result(req: dict, scenes: list[tuple[list[dict], dict, dict]], span_s: float) -> dict:
    """`evaluate_suite`'s result from its scenes' (rows, videos, times)."""
    rows = [r for scene_rows, _, _ in scenes for r in scene_rows]
    videos = {k: v for _, scene_videos, _ in scenes for k, v in scene_videos.items()}
    conditions = req["conditions"]
    order = {t.name: i for i, t in enumerate(suite_tasks(req["suite"]))}
    cond_order = {c: i for i, c in enumerate(conditions)}
    rows.sort(key=lambda r: (cond_order[r["condition"]], order[r["task"]]))   # LIBERO's order, whatever the scenes
    # the scenes' wall and compile times cover all conditions together
    times = {key: float(sum(t[key] for _, _, t in scenes)) for key in ("wall_s", "compile_s", "compile_wait_s")}
    run_fields = {**times, "span_s": span_s, "conditions_in_program": len(conditions), "render": req["cameras"],
                  "backend": req["backend"], "image_size": req["image_size"], "device": req["device"],
                  "compiled_programs": len(req["spec"].scenes), "perturb_seed": req["perturb_seed"],
                  "resumed_scenes": len({r["scene"] for r in rows if r.get("resumed")})}
    summaries = {c: _condition_summary([r for r in rows if r["condition"] == c], req["suite"], req["policy_name"], c,
                                       run_fields) for c in conditions}
    return {"rows": rows, "suite": summaries[conditions[0]], "conditions": summaries, "videos": videos}


def _evaluate_suites(suites: tuple[str, ...], opts: dict) -> dict[str, dict]:
    """{suite: result} of `evaluate_suite` with options `opts`, over every scene of every suite in
    order, with one compile-ahead pool (`_compile_ahead`) for all of them."""
    if not suites or len(set(suites)) != len(suites):
        raise ArvlaError(f"name each suite to evaluate once, at least one; got {list(suites)}")
    workers = default_compile_workers() if opts["compile_workers"] is None else opts["compile_workers"]
    if workers < 0:
        raise ArvlaError(f"compile_workers must be >= 0 (0: compile each scene when it starts), got {workers}")
    reqs = [_suite_request(suite, opts) for suite in suites]
    t0 = time.perf_counter()
    jobs = [(req, _scene_job(req, scene, opts["resume_dir"])) for req in reqs for scene in req["spec"].scenes]
    pool = _compile_ahead(jobs, workers)
    done, spans = {req["suite"]: [] for req in reqs}, {}
    try:
        for req, job in jobs:   # host loop: one compiled program per scene
            done[req["suite"]].append(_run_job(req, job, opts["on_scene"], opts["progress"]))
            spans[req["suite"]] = time.perf_counter() - t0
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
    return {req["suite"]: _suite_result(req, done[req["suite"]], spans[req["suite"]]) for req in reqs}


def evaluate_suite(suite: str, *, n_episodes: int = 50, backend: str = "c", image_size: int = 128,
                   policy_cfg=None, params=None, stats=None, encoder=None, expert: bool = False,
                   video_episodes: int = 0, policy_name: str = "arvlat", progress=None,
                   max_steps: int | None = None, render: bool | None = None,
                   conditions: tuple[str, ...] = ("none",), perturb_seed: int = 0,
                   batch_worlds: int | None = None, resume_dir: str | None = None, on_scene=None,
                   mesh=None, compile_workers: int | None = None) -> dict:
    """Success of a policy (or, with `expert`, the scripted experts) on every task of `suite`.

    Each scene of the suite (envs.libero.suites) is one compiled rollout over all (condition, task,
    episode) worlds of its tasks: within a condition, world k runs task k // n_episodes from
    initial state k % n_episodes. `conditions` are `envs.perturb` perturbations; each gets its
    own looks, initial states or instruction rows per world, all arguments of the same program,
    so evaluating under five perturbations costs one compile per scene. `batch_worlds` splits
    the worlds into equal calls of that many (the last padded) to bound device memory; `mesh`
    splits each call's worlds over devices (`compile_rollout`). `compile_workers` threads
    compile the scenes' programs ahead, in order, while the first scenes run (default
    `default_compile_workers()`; 0: each scene compiles when it starts). The summaries' times:
    `wall_s` the scenes' runs, `compile_s` their programs' compiles (overlapping when compiled
    ahead), `compile_wait_s` the time the runs waited for them, `span_s` the whole call.
    With `video_episodes` > 0, a second, recording rollout runs the first episodes of every task
    (first condition) and their frames come back per task. `max_steps` overrides the suite's step
    budget (LIBERO's protocol: leave it None). `render` forces the cameras on or off (default: on
    for a policy, off for the expert unless videos are asked for; the expert ignores the frames,
    so turning them on only times the rendering). `progress(row)` sees every row as its scene
    finishes. Unhealthy worlds (module docstring) are counted apart in every row and summary.

    With `resume_dir`, each finished scene is written to RESUME_DIR/<policy_name>_scene_<scene>.json
    (after `on_scene(rows, videos)`, e.g. to write its videos) before the next scene starts, and a
    scene whose file exists is read back instead of evaluated (its rows carry `resumed`); a file
    written with other settings (episodes, steps, conditions, seed, backend, image size, render,
    videos, or other policy weights, statistics or instructions) is refused with an ArvlaError.
    Returns {"rows": [per (condition, task) row], "suite": summary of the first condition,
    "conditions": {condition: summary}, "videos": {task name: (agentview [E, T+1, ...], wrist
    [E, T+1, ...], success [E], length [E])} of the scenes evaluated in this call}.
    """
    opts = {k: v for k, v in locals().items() if k != "suite"}
    return _evaluate_suites((suite,), opts)[suite]


def evaluate_suites(suites, **options) -> dict[str, dict]:
    """{suite: `evaluate_suite(suite, **options)`} for each of `suites`, in order, with one
    compile-ahead pool over all their scenes: later suites' programs compile while the first
    ones run. Each suite's `span_s` runs from this call's start to the end of its last scene."""
    bound = inspect.signature(evaluate_suite).bind("", **options)   # refuses what evaluate_suite would
    bound.apply_defaults()
    return _evaluate_suites(tuple(suites), {k: v for k, v in bound.arguments.items() if k != "suite"})
