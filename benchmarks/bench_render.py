"""Renderer throughput: camera frames per second for a batch of worlds, one JSON line per result.

    python benchmarks/bench_render.py --batch 64 --size 64 128 --geom-loop scan unroll --scan-unroll 1 4
    python benchmarks/bench_render.py --scene suite --task libero_spatial/0 --batch 16 --cull none frustum strips
    python benchmarks/bench_render.py --scene suite --batch 16 --size 128 --cull strips_seq --static-cache 0 1

The scene is a floor, a table and `--objects` primitives of every supported type on free bodies,
seen by two cameras (a fixed agentview and one on a moving body), or, with `--scene project`,
the project scene from envs.libero.scene.build_scene (cameras agentview and eye_in_hand), or, with
`--scene suite`, the compiled suite scene of `--task` at its stored initial states (arm and objects
as the LIBERO protocol starts them). Each synthetic or project world gets its own random object
poses. `--cull` takes several culling modes (envs.render_cull), measured back to back; `--static-cache 1`
draws the fixed cameras' static geoms once per world beforehand (`render_static`, untimed: the env
does it once per episode) and times the per-step frames over it. Compilation is timed on its own
through `.lower().compile()`, then a burn-in call, then `--iters` timed calls each ended by
`block_until_ready`.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import render as R
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.scene import build_scene

_SHAPES = (("sphere", "0.03"), ("capsule", "0.02 0.05"), ("cylinder", "0.03 0.03"),
           ("box", "0.03 0.02 0.04"), ("ellipsoid", "0.04 0.03 0.02"))


def synthetic_model(n_objects: int) -> mujoco.MjModel:
    rng = np.random.default_rng(0)
    bodies = []
    for i in range(n_objects):
        kind, size = _SHAPES[i % len(_SHAPES)]
        x, y = rng.uniform(-0.35, 0.35), rng.uniform(-0.25, 0.25)
        r, g, b = rng.uniform(0.2, 1.0, 3)
        bodies.append(f'<body pos="{x:.3f} {y:.3f} 0.45"><freejoint/>'
                      f'<geom type="{kind}" size="{size}" rgba="{r:.2f} {g:.2f} {b:.2f} 1"/></body>')
    xml = f"""
<mujoco><asset><material name="m"/></asset><worldbody>
  <geom type="plane" size="0 0 0.05" rgba="0.4 0.4 0.4 1"/>
  <geom type="box" size="0.4 0.3 0.2" pos="0 0 0.2" rgba="0.6 0.45 0.3 1"/>
  <camera name="agentview" pos="0.9 0 0.95" xyaxes="0 1 0 -0.5 0 0.866" fovy="50"/>
  <body name="mover" pos="-0.3 -0.25 0.8"><joint type="slide" axis="1 0 0"/>
    <geom type="box" size="0.02 0.02 0.02" rgba="0.2 0.2 0.9 1"/>
    <camera name="wrist" pos="0 0 -0.03" xyaxes="0.7071 -0.7071 0 0.45 0.45 0.7713" fovy="70"/>
  </body>
  {''.join(bodies)}
</worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def world_batch(model: mujoco.MjModel, batch: int, seed: int = 0):
    """Host-side kinematics for `batch` random object poses: stacked float32 arrays."""
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    n_unique = min(batch, 64)   # poses repeat after 64 worlds; the work per world is the same
    out = {k: [] for k in ("geom_xpos", "geom_xmat", "cam_xpos", "cam_xmat")}
    free_adr = [model.jnt_qposadr[j] for j in range(model.njnt)
                if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    for _ in range(n_unique):
        data.qpos[:] = model.qpos0
        for adr in free_adr:
            data.qpos[adr:adr + 3] += rng.uniform(-0.03, 0.03, 3)
            q = rng.normal(size=4)
            data.qpos[adr + 3:adr + 7] = q / np.linalg.norm(q)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        for k in out:
            out[k].append(getattr(data, k).astype(np.float32).copy())
    reps = -(-batch // n_unique)
    return tuple(jnp.asarray(np.concatenate([np.stack(out[k])] * reps)[:batch]) for k in out)


def suite_worlds(task: str, batch: int):
    """The suite scene of `task` and host-side kinematics of its stored initial states (repeated)."""
    env = LiberoEnv(EnvConfig(task=task, backend="c", render=False))
    model, data = env.mj_model, mujoco.MjData(env.mj_model)
    init = np.asarray(env.init_qpos, np.float64)
    out = {k: [] for k in ("geom_xpos", "geom_xmat", "cam_xpos", "cam_xmat")}
    for b in range(batch):
        data.qpos[:] = init[b % len(init)]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        for k in out:
            out[k].append(getattr(data, k).astype(np.float32).copy())
    return model, list(env.scene.cameras), tuple(jnp.asarray(np.stack(out[k])) for k in out)


def bench(model, cameras, batch, size, geom_loop, iters, scan_unroll=None, cull="none", cull_tile=16,
          worlds=None, static_cache=False):
    spec = R.make_render_spec(model, cameras, height=size, width=size, geom_loop=geom_loop,
                              scan_unroll=scan_unroll, cull=cull, cull_tile=cull_tile, static_cache=static_cache)
    params = R.default_params(spec)
    args = world_batch(model, batch) if worlds is None else worlds
    static = None
    if spec.static_cache:
        static = jax.jit(jax.vmap(lambda gp, gm, cp, cm: R.render_static(spec, gp, gm, cp, cm, params)))(*args)
    fn = jax.jit(jax.vmap(lambda gp, gm, cp, cm, st: R.render(spec, gp, gm, cp, cm, params, st),
                          in_axes=(0, 0, 0, 0, None if static is None else 0)))
    args = (*args, static)
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    memory = compiled.memory_analysis()
    jax.block_until_ready(compiled(*args))   # burn-in
    t0 = time.perf_counter()
    for _ in range(iters):
        out = compiled(*args)
    jax.block_until_ready(out)
    elapsed = time.perf_counter() - t0
    n_frames = batch * len(cameras) * iters
    return {
        "bench": "render",
        "device": jax.devices()[0].device_kind,
        "platform": jax.devices()[0].platform,
        "batch": batch,
        "cameras": len(cameras),
        "height": size,
        "width": size,
        "drawn_geoms": len(spec.drawn),
        "geom_loop": geom_loop,
        "scan_unroll": spec.scan_unroll if geom_loop == "scan" else None,
        "cull": cull,
        "cull_tile": cull_tile if cull in ("strips", "strips_seq") else None,
        "static_cache": spec.static_cache,
        "static_geoms": len(spec.static) if spec.static_cache else 0,
        "compile_s": round(compile_s, 3),
        "temp_mib": None if memory is None else round(memory.temp_size_in_bytes / 2**20, 1),
        "ms_per_batch": round(1e3 * elapsed / iters, 3),
        "frames_per_s": round(n_frames / elapsed, 1),   # one frame = one camera image of one world
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[64], help="worlds per call")
    ap.add_argument("--size", type=int, nargs="+", default=[64, 128], help="square image side, pixels")
    ap.add_argument("--geom-loop", nargs="+", default=["scan"], choices=R.GEOM_LOOPS)
    ap.add_argument("--scan-unroll", type=int, nargs="+", default=[None],
                    help="geoms per scan step (default: the renderer's choice for this backend)")
    ap.add_argument("--objects", type=int, default=56, help="primitives on the table (synthetic scene)")
    ap.add_argument("--scene", choices=("synthetic", "project", "suite"), default="synthetic")
    ap.add_argument("--task", default="libero_spatial/0", help="task whose suite scene --scene suite draws")
    ap.add_argument("--cull", nargs="+", default=["none"], choices=R.CULLS)
    ap.add_argument("--cull-tile", type=int, nargs="+", default=[16], help="tile side, pixels")
    ap.add_argument("--static-cache", type=int, nargs="+", default=[0], choices=(0, 1),
                    help="1: fixed cameras draw the static geoms once beforehand (render_static)")
    ap.add_argument("--iters", type=int, default=5, help="timed calls per result")
    args = ap.parse_args()
    worlds = None
    if args.scene == "project":
        model, _ = build_scene()
        cameras = ["agentview", "eye_in_hand"]
    elif args.scene == "suite":
        model, cameras, worlds = suite_worlds(args.task, max(args.batch))
    else:
        model = synthetic_model(args.objects)
        cameras = ["agentview", "wrist"]
    for batch in args.batch:
        for size in args.size:
            for geom_loop in args.geom_loop:
                for unroll in args.scan_unroll if geom_loop == "scan" else [None]:
                    for cull in args.cull:
                        for tile in args.cull_tile if cull in ("strips", "strips_seq") else [None]:
                            for static_cache in args.static_cache:
                                result = bench(model, cameras, batch, size, geom_loop, args.iters, unroll,
                                               cull, tile or 16,
                                               None if worlds is None else tuple(w[:batch] for w in worlds),
                                               bool(static_cache))
                                if args.scene == "suite":
                                    result["task"] = args.task
                                print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
