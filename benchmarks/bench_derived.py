"""What the physics step's bookkeeping costs: the derived quantities after each control period.

After its substeps a control period fills what the controller, renderer and predicates read
(poses, cameras, the TCP Jacobian, contacts, bias forces). `envs.physics` computes only the
stages of `mj_forward` those depend on (`c_derived`, `mjx_derived`). This script measures, per
LIBERO scene, the host CPU time of one whole `mj_forward` against `c_derived` on a settled state
(minimum over repeats of many calls), and with `--trace SUITE` the CPU time JAX spends tracing one
suite scene's whole evaluation program (MJX physics, a `--policy` ARVLAT, both cameras) and its
equation count: the trace is the part of a compile the persistent cache never saves. CPU time,
not wall time, so a loaded machine distorts it least. One JSON object to `--out`.

    python benchmarks/bench_derived.py --tasks libero_spatial/0,libero_goal/0 --trace libero_goal --out d.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import physics as phys_lib


def host_times(task: str, calls: int, repeats: int) -> dict:
    """CPU microseconds per call of `mj_forward` and of `c_derived` on `task`'s first stored
    state after 20 physics steps (objects resting, contacts active)."""
    from envs.libero.env import EnvConfig, LiberoEnv
    env = LiberoEnv(EnvConfig(tasks=(task,), backend="c", image_size=64, render=False))
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:] = np.asarray(env.task_init_qpos[0, 0])
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=20)
    row = {"task": task, "ngeom": int(m.ngeom), "ncon": int(d.ncon)}
    for name, fn in (("mj_forward", lambda: mujoco.mj_forward(m, d)), ("c_derived", lambda: phys_lib.c_derived(m, d))):
        best = float("inf")
        for _ in range(repeats):
            t0 = time.process_time()
            for _ in range(calls):
                fn()
            best = min(best, (time.process_time() - t0) / calls)
        row[f"{name}_us"] = 1e6 * best
    return row


def trace_cost(suite: str, policy: str, image_size: int) -> dict:
    """CPU seconds to trace and to lower the first scene program of `suite`'s evaluation (MJX),
    and its top-level equation count."""
    from arvla_jax import normalize as norm_lib
    from arvla_jax import policy as policy_lib
    from arvla_jax.evaluate import make_suite_rollout
    from arvla_jax.suite_eval import _scene_worlds
    from arvla_jax.language import get_encoder
    from arvla_jax.presets import policy_config
    from envs.libero.env import EnvConfig, LiberoEnv
    from envs.libero.suites import get_suite, suite_tasks
    spec = get_suite(suite)
    tasks = suite_tasks(suite, spec.scenes[0].name)
    env = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend="mjx", image_size=image_size, render=True))
    cfg = policy_config(policy, image_size)
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                 passthrough=np.zeros(7, bool))
    worlds, lang = _scene_worlds(env, len(tasks), 1, ("none",), 0, [t.instruction for t in tasks], get_encoder("hash"))
    args = (params, stats, lang, jnp.asarray(worlds["task_ids"]), jnp.asarray(worlds["init_idx"]), worlds["looks"],
            worlds["qpos"], jnp.asarray(worlds["lang_ids"]))
    t0 = time.process_time()
    traced = jax.jit(make_suite_rollout(env, cfg, spec.max_steps)).trace(*args)
    t1 = time.process_time()
    traced.lower()
    t2 = time.process_time()
    return {"suite": suite, "scene": spec.scenes[0].name, "policy": policy, "image_size": image_size,
            "trace_cpu_s": t1 - t0, "lower_cpu_s": t2 - t1, "top_level_eqns": len(traced.jaxpr.eqns)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="libero_spatial/0,libero_goal/0,libero_10/0")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--trace", default="", help="a suite whose first scene program's trace to time (MJX)")
    ap.add_argument("--policy", default="default")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.calls < 1 or a.repeats < 1:
        ap.error(f"--calls and --repeats must be >= 1, got {a.calls} and {a.repeats}")
    out = {"machine": platform.processor() or platform.machine(), "mujoco": mujoco.__version__, "jax": jax.__version__,
           "host": [host_times(t, a.calls, a.repeats) for t in a.tasks.split(",") if t]}
    for row in out["host"]:
        print(f"{row['task']}: mj_forward {row['mj_forward_us']:.1f} us, c_derived {row['c_derived_us']:.1f} us "
              f"({row['ncon']} contacts)", flush=True)
    if a.trace:
        out["trace"] = trace_cost(a.trace, a.policy, a.image_size)
        print(f"{a.trace} scene program: trace {out['trace']['trace_cpu_s']:.1f} s CPU, lower "
              f"{out['trace']['lower_cpu_s']:.1f} s, {out['trace']['top_level_eqns']} equations", flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
