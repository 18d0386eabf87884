"""The scripted experts started from states ANOTHER policy reached, against the experts from reset.

For DAgger the expert labels states it did not drive to, so its memory (plan row, phase) is
rebuilt from the state (`envs.libero.expert_resume`, `envs.so101.expert_resume`). This script
checks that the rebuilt expert still finishes the task. Every world is ONE `envs.rollout.rollout`
whose agent is a disturbing policy for `k` steps (k uniform in --prefix-steps, per world) and then
the expert with its memory rebuilt at the switch state (`switched_agent`), so velocities, contacts
and grasps carry over exactly (with `--expert stateless`, LIBERO only: the expert whose memory is
rebuilt at EVERY step, DAgger's labeller, takes over). Disturbances, each on the same stored
initial states:

  reset         k = 0: the expert from reset (its memory rebuilt there is `expert_init()`)
  random        smoothed random actions: LIBERO a_t = clip(0.8 a_(t-1) + 0.45 s N(0, 1)), s = 1 for
                position and gripper, 0.3 for rotation; SO-101 joint targets that random-walk from
                the last command (steps 0.8 d_(t-1) + 0.02 N rad, the jaw 0.1 N)
  noisy_expert  the expert with strong executed-motion noise (LIBERO: N(0, 0.3) on the six motion
                dimensions and N(0, 0.5) on the gripper; SO-101: N(0, 0.05) rad on the arm, 0.3
                on the jaw) -- states in every phase of the plan, grasps loosened or lost

Worlds are drawn per program from --seed (one program per LIBERO scene, one per SO-101 task), so
world b of every SO-101 task gets the same k and the same disturbance draws.

Success: the task's goal holds after some step in [k, k + max_steps) (the task's budget counted
from the switch). A world whose goal already holds at the switch is counted apart (`already`)
and left out of the disturbed success rate. Per suite the ratio is disturbed / reset success.

    python benchmarks/expert_relabel.py --suites so101,libero_spatial,libero_object,libero_goal,libero_10 \\
        --episodes 8 --prefix-steps 10,60 --backend c --out benchmarks/results/expert_relabel_cpu.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from envs.fileio import write_json
from envs.geometry import quat_to_mat
from envs.libero import expert_resume as libero_resume
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.experts import expert_agent as libero_expert_agent, task_expert
from envs.libero.suites import SUITES, suite_tasks
from envs.rollout import Agent, StepBar, rollout, unit_clip, with_motion_noise
from envs.so101 import expert_resume as so101_resume
from envs.so101 import robot as so101_robot
from envs.so101.env import So101Env, So101EnvConfig
from envs.so101.experts import PLANS, ExpertConfig as So101ExpertConfig, expert_agent as so101_expert_agent

DISTURBANCES = ("reset", "random", "noisy_expert")
LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
TARGET_RATIO = 0.90
TIPPED_RAD = 0.6   # an object this far off upright at the switch counts as knocked over
AT_LIMIT_RAD = 0.05   # an arm joint this close to its range end at the switch: the arm is folded against a limit


def mixed_agent(mode: jax.Array, agents: tuple[Agent, ...]) -> Agent:
    """Acts as `agents[mode]` (mode traced): every agent runs, the action is selected."""

    def act(carry, state, key):
        outs = [a.act(c, state, key) for a, c in zip(agents, carry)]
        actions = jnp.stack([o[0] for o in outs])
        return actions[mode], tuple(o[1] for o in outs), {}

    return Agent(lambda state: tuple(a.init(state) for a in agents), act)


def libero_random_agent() -> Agent:
    """Smoothed random LIBERO actions [7] (module docstring); carry: the last action."""
    scale = jnp.array([1.0, 1.0, 1.0, 0.3, 0.3, 0.3, 1.0], jnp.float32)

    def act(last, state, key):
        action = jnp.clip(0.8 * last + 0.45 * scale * jax.random.normal(key, (7,)), -1.0, 1.0)
        return action, action, {}

    return Agent(lambda state: jnp.zeros(7, jnp.float32), act)


def so101_random_agent(info) -> Agent:
    """Joint targets [6] random-walking from the last command (module docstring); carry: the last step."""
    scale = jnp.array([0.02] * 5 + [0.1], jnp.float32)
    lo = jnp.asarray(so101_robot.JOINT_RANGES_RAD[:, 0], jnp.float32)
    hi = jnp.asarray(so101_robot.JOINT_RANGES_RAD[:, 1], jnp.float32)

    def act(last, state, key):
        delta = 0.8 * last + scale * jax.random.normal(key, (6,))
        command = state.pipeline_state.ctrl[jnp.asarray(info.robot_actuators)]
        return jnp.clip(command + delta, lo, hi), delta, {}

    return Agent(lambda state: jnp.zeros(6, jnp.float32), act)


def _tilt(xquat) -> jax.Array:
    """Angle [...] of each body's z axis from the vertical (rad)."""
    return jnp.arccos(jnp.clip(jax.vmap(quat_to_mat)(xquat)[:, 2, 2], -1.0, 1.0))


def _recorder(bodies: jax.Array, arm_qpos_adr, q_lo, q_hi):
    """Per step: success, the memory the expert acted with, the plan objects' tilt and the arm's
    smallest distance to a joint limit (rad)."""
    adr, lo, hi = jnp.asarray(arm_qpos_adr), jnp.asarray(q_lo, jnp.float32), jnp.asarray(q_hi, jnp.float32)

    def record(state, action, aux, next_state):
        est, phys = aux["then_carry"], state.pipeline_state
        est = est if hasattr(est, "phase") else est[0]  # the SO-101's resumed expert carries (memory, first step)
        q = phys.qpos[adr]
        return {"success": next_state.info["success"], "expert_step": est.step, "expert_phase": est.phase,
                "tilt": _tilt(phys.xquat[bodies]), "limit_margin": jnp.min(jnp.minimum(q - lo, hi - q))}
    return record


def _world_result(traj) -> dict:
    return {**traj.steps, "healthy": traj.healthy}


EXPERTS = {  # --expert: who takes over at the switch
    "resumed": "the expert with its memory rebuilt once, at the switch state, then carried (resumed_expert_agent)",
    "stateless": "the expert with its memory rebuilt at every step (stateless_expert_agent): DAgger's labeller "
                 "driving (LIBERO only)",
}


def libero_scene_program(env: LiberoEnv, n_steps: int, on_step=None, expert: str = "resumed"):
    """`run(task_ids [B], init_indices [B], modes [B], prefixes [B], keys [B, 2]) -> dict` (jitted);
    `expert` (EXPERTS) takes over at each world's switch."""
    cfg, plans = task_expert(env)
    take_over = libero_resume.stateless_expert_agent if expert == "stateless" else libero_resume.resumed_expert_agent
    noise = jnp.array([0.3] * 6 + [0.5], jnp.float32)

    def world(task_id, init_index, mode, prefix, key):
        state = env.reset_to(init_index, task_index=task_id)
        row = jax.tree.map(lambda x: x[task_id], plans)
        noisy = with_motion_noise(libero_expert_agent(cfg, row), 1.0, noise)
        disturb = mixed_agent(mode, (libero_random_agent(), libero_random_agent(), noisy))
        agent = libero_resume.switched_agent(disturb, take_over(cfg, row), prefix)
        record = _recorder(row.obj, env.arm.arm_qpos_adr, env.arm.q_min, env.arm.q_max)
        traj = rollout(env, agent, state, n_steps, key=key, sanitize=unit_clip, record=record, on_step=on_step)
        return _world_result(traj)

    return jax.jit(jax.vmap(world))


def so101_task_program(env: So101Env, n_steps: int, on_step=None):
    """`run(init_indices [B], modes [B], prefixes [B], keys [B, 2]) -> dict` (jitted) for env.task."""
    plan = PLANS[env.task.name]
    cfg = So101ExpertConfig(control_hz=env.cfg.control_hz)
    noise = jnp.array([0.05] * 5 + [0.3], jnp.float32)
    bodies = jnp.asarray([env.scene.body(p.obj) for p in plan])

    def world(init_index, mode, prefix, key):
        state = env.reset_to(init_index)
        expert = so101_expert_agent(cfg, plan, env.scene)
        noisy = with_motion_noise(expert, 1.0, noise)
        random = so101_random_agent(env.scene)
        disturb = mixed_agent(mode, (random, random, noisy))
        agent = libero_resume.switched_agent(disturb, so101_resume.resumed_expert_agent(cfg, plan, env.scene),
                                             prefix)
        record = _recorder(bodies, env.scene.robot_qpos_adr[:5], so101_robot.JOINT_RANGES_RAD[:5, 0],
                           so101_robot.JOINT_RANGES_RAD[:5, 1])
        return _world_result(rollout(env, agent, state, n_steps, key=key, record=record, on_step=on_step))

    return jax.jit(jax.vmap(world))


def _worlds(n_tasks: int, n_episodes: int, prefix: tuple[int, int], seed: int) -> dict:
    """Per world: task, initial state, disturbance, prefix length, key (numpy; tasks x disturbances x episodes)."""
    rng = np.random.default_rng(seed)
    task, mode, episode = np.meshgrid(np.arange(n_tasks), np.arange(len(DISTURBANCES)), np.arange(n_episodes),
                                      indexing="ij")
    task, mode, episode = task.ravel(), mode.ravel(), episode.ravel()
    prefixes = np.where(mode == 0, 0, rng.integers(prefix[0], prefix[1] + 1, size=mode.size))
    keys = jax.random.split(jax.random.PRNGKey(seed), mode.size)
    return dict(task=task.astype(np.int32), init=episode.astype(np.int32), mode=mode.astype(np.int32),
                prefix=prefixes.astype(np.int32), keys=keys)


def _score(out: dict, worlds: dict, max_steps: int, task_names) -> list[dict]:
    """One row per world: success after the switch within max_steps, already-done, the rebuilt memory."""
    success = np.asarray(out["success"])
    rows = []
    for b in range(success.shape[0]):
        k = int(worlds["prefix"][b])
        already = bool(k > 0 and success[b, k - 1])
        ok = bool(success[b, k:k + max_steps].any())
        first = int(np.argmax(success[b, k:k + max_steps])) + 1 if ok else None
        rows.append(dict(task=task_names[int(worlds["task"][b])], disturbance=DISTURBANCES[int(worlds["mode"][b])],
                         init_index=int(worlds["init"][b]), prefix=k, success=ok, already=already, steps=first,
                         rebuilt_step=int(np.asarray(out["expert_step"])[b, k]),
                         rebuilt_phase=int(np.asarray(out["expert_phase"])[b, k]),
                         tipped=bool(np.asarray(out["tilt"])[b, k].max() > TIPPED_RAD),
                         at_limit=bool(np.asarray(out["limit_margin"])[b, k] < AT_LIMIT_RAD),
                         healthy=bool(np.asarray(out["healthy"])[b])))
    return rows


def _run_program(run, args: tuple, desc: str) -> tuple[dict, float, float]:
    t0 = time.perf_counter()
    compiled = run.lower(*args).compile()
    t1 = time.perf_counter()
    out = jax.tree.map(np.asarray, jax.block_until_ready(compiled(*args)))
    t2 = time.perf_counter()
    print(f"  {desc}: compile {t1 - t0:.1f} s, run {t2 - t1:.1f} s", file=sys.stderr, flush=True)
    return out, t1 - t0, t2 - t1


def measure_libero(suite: str, n_episodes: int, prefix: tuple[int, int], backend: str, seed: int, bar,
                   expert: str = "resumed") -> tuple:
    """(world rows, seconds) for every task of `suite`, one program per scene, `expert` taking over."""
    rows, wall = [], 0.0
    for scene in sorted({t.scene for t in suite_tasks(suite)}):
        tasks = suite_tasks(suite, scene)
        env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend=backend, render=False))
        max_steps = tasks[0].max_steps
        n_steps = prefix[1] + max_steps
        w = _worlds(len(tasks), n_episodes, prefix, seed)
        run = libero_scene_program(env, n_steps, StepBar.terminal(scene, n_steps), expert)
        out, c, r = _run_program(run, (w["task"], w["init"], w["mode"], w["prefix"], w["keys"]), scene)
        rows += _score(out, w, max_steps, [t.name for t in tasks])
        wall += c + r
        bar.update(len(tasks))
    return rows, wall


def measure_so101(n_episodes: int, prefix: tuple[int, int], backend: str, seed: int, bar) -> tuple:
    """(world rows, seconds) for every SO-101 task with a scripted expert, one program per task."""
    rows, wall = [], 0.0
    for name in PLANS:
        env = So101Env(So101EnvConfig(task=name, backend=backend, render=False))
        max_steps = env.task.max_steps
        n_steps = prefix[1] + max_steps
        w = _worlds(1, n_episodes, prefix, seed)
        run = so101_task_program(env, n_steps, StepBar.terminal(name, n_steps))
        out, c, r = _run_program(run, (w["init"], w["mode"], w["prefix"], w["keys"]), name)
        rows += _score(out, w, max_steps, [name])
        wall += c + r
        bar.update(1)
    return rows, wall


def per_task(rows: list[dict]) -> list[dict]:
    """Successes / counted episodes per task and disturbance (already-done worlds left out)."""
    out = []
    for task in dict.fromkeys(r["task"] for r in rows):
        entry = {"task": task}
        for d in DISTURBANCES:
            sel = [r for r in rows if r["task"] == task and r["disturbance"] == d and not r["already"]]
            entry[d] = [sum(r["success"] for r in sel), len(sel)]
        out.append(entry)
    return out


def summarize(suite: str, rows: list[dict]) -> dict:
    """A suite's figures from its world rows."""
    def rate(sel):
        n = len(sel)
        return (sum(r["success"] for r in sel) / n) if n else float("nan")

    by = {d: [r for r in rows if r["disturbance"] == d] for d in DISTURBANCES}
    counted = {d: [r for r in by[d] if not r["already"]] for d in DISTURBANCES[1:]}
    disturbed = counted["random"] + counted["noisy_expert"]
    reset = rate(by["reset"])
    failures = [r for r in disturbed if not r["success"]]
    out = dict(suite=suite, tasks=len({r["task"] for r in rows}), reset_episodes=len(by["reset"]),
               reset_success=reset, disturbed_episodes=len(disturbed), disturbed_success=rate(disturbed),
               ratio=rate(disturbed) / reset if reset > 0 else float("nan"),
               already_done={d: sum(r["already"] for r in by[d]) for d in DISTURBANCES[1:]},
               reset_rebuild_is_init=all(r["rebuilt_step"] == 0 and r["rebuilt_phase"] == 0 for r in by["reset"]),
               failures=len(failures), failures_tipped=sum(r["tipped"] for r in failures),
               failures_at_joint_limit=sum(r["at_limit"] for r in failures),
               failures_unhealthy=sum(not r["healthy"] for r in failures),
               reset_failures=[f"{r['task']}#{r['init_index']}" for r in by["reset"] if not r["success"]],
               disturbed_failures=[f"{r['task']}#{r['init_index']}:{r['disturbance']}:k={r['prefix']}"
                                   f":row{r['rebuilt_step']}/phase{r['rebuilt_phase']}"
                                   + (":tipped" if r["tipped"] else "") + (":at_limit" if r["at_limit"] else "")
                                   for r in failures])
    for d in DISTURBANCES[1:]:
        out[f"{d}_success"] = rate(counted[d])
        out[f"{d}_episodes"] = len(counted[d])
    out["meets_target"] = bool(out["ratio"] >= TARGET_RATIO)
    return out


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _prefix_range(text: str) -> tuple[int, int]:
    """'LO,HI' (uniform in [LO, HI]) or 'N' (always N); both > 0."""
    parts = [int(p) for p in text.split(",")]
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or min(parts) <= 0 or parts[0] > parts[1]:
        raise argparse.ArgumentTypeError(f"--prefix-steps wants N or LO,HI with 0 < LO <= HI, got {text!r}")
    return parts[0], parts[1]


def _suites(text: str) -> tuple[str, ...]:
    names = tuple(s for s in text.split(",") if s)
    valid = (*LIBERO_SUITES, "so101")
    bad = [s for s in names if s not in valid]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown suite(s) {bad}; valid: {', '.join(valid)}")
    return names


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suites", type=_suites, default=(*LIBERO_SUITES, "so101"),
                   help="comma-separated: libero_spatial, libero_object, libero_goal, libero_10, so101")
    p.add_argument("--episodes", type=_positive_int, default=10, help="stored initial states per task and disturbance")
    p.add_argument("--prefix-steps", type=_prefix_range, default=(10, 60),
                   help="disturbed steps before the switch: N, or LO,HI drawn uniformly per world")
    p.add_argument("--expert", choices=tuple(EXPERTS), default="resumed",
                   help="who takes over at the switch: " + "; ".join(f"{k}: {v}" for k, v in EXPERTS.items()))
    p.add_argument("--backend", choices=("c", "mjx"), default="c")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON file to write")
    args = p.parse_args(argv)
    if args.expert == "stateless" and "so101" in args.suites:
        p.error("--expert stateless is LIBERO's DAgger labeller; leave so101 out of --suites "
                f"(given: {','.join(args.suites)})")
    return args


def _print_suite(s: dict) -> None:
    print(f"{s['suite']:15s} reset {s['reset_success']:.3f}  disturbed {s['disturbed_success']:.3f} "
          f"(random {s['random_success']:.3f}, noisy expert {s['noisy_expert_success']:.3f})  "
          f"ratio {s['ratio']:.3f}  failures {s['failures']} (tipped {s['failures_tipped']}, "
          f"at a joint limit {s['failures_at_joint_limit']})", flush=True)


def main(argv=None) -> dict:
    args = parse_args(argv)
    n_tasks = sum(len(suite_tasks(s)) for s in args.suites if s in SUITES) + ("so101" in args.suites) * len(PLANS)
    result = dict(benchmark="expert_relabel", machine=platform.node(),
                  processor=platform.processor() or platform.machine(), cpu_count=os.cpu_count(),
                  device=str(jax.devices()[0]), backend=args.backend, expert=args.expert, episodes=args.episodes,
                  prefix_steps=list(args.prefix_steps), seed=args.seed, target_ratio=TARGET_RATIO, wall_s=0.0,
                  suites=[], tasks=[])
    with tqdm(total=n_tasks, desc="tasks", unit="task", file=sys.stderr) as bar:
        for suite in args.suites:
            if suite == "so101":
                rows, secs = measure_so101(args.episodes, args.prefix_steps, args.backend, args.seed, bar)
            else:
                rows, secs = measure_libero(suite, args.episodes, args.prefix_steps, args.backend, args.seed, bar,
                                            args.expert)
            result["suites"].append({**summarize(suite, rows), "wall_s": round(secs, 1)})
            result["tasks"] += [{"suite": suite, **t} for t in per_task(rows)]
            result["wall_s"] = round(result["wall_s"] + secs, 1)
            _print_suite(result["suites"][-1])
            if args.out:   # after every suite: a long run keeps what it measured
                write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
