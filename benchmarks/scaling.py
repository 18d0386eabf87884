"""Scaling with device count: eval episodes/s and train samples/s on a `data` mesh of 1, 2, 4 ... devices.

For each device count N (powers of two up to the visible devices, or `--devices`), one JSON line
per figure:

* `eval`: the one evaluator (`evaluate.compile_rollout` of `make_policy_rollout`) over
  `--worlds` worlds of `--task` split over N devices (the scripted expert by default, or the
  tiny ARVLAT policy with `--policy`, which turns the cameras on), `--steps` control steps each;
  compiled first (timed on its own), one burn-in call, then `--repeats` timed calls.
* `train`: the one BC step (`train.make_train_step` with the mesh) of the tiny ARVLAT policy on
  synthetic windows, global batch `--batch-size` split over N devices, parameters replicated;
  compiled, burned in, then `--train-steps` timed steps through `train.train_loop`.

On a CPU, `--cpu-devices K` forces K host devices (XLA_FLAGS, set before JAX starts): that proves
the sharded path runs but shares the same cores, so expect no speed-up there; on a GPU machine
the devices are the GPUs.

    python benchmarks/scaling.py --cpu-devices 4 --worlds 8 --steps 20 --out benchmarks/results/scaling_cpu.jsonl
    python benchmarks/scaling.py --backend mjx --worlds 1024 --policy --out benchmarks/results/scaling_gpu.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cpu-devices", type=int, default=None, help="force this many host CPU devices (CPU runs)")
    p.add_argument("--devices", default=None, help="comma list of device counts (default 1, 2, 4, ... visible)")
    p.add_argument("--task", default="libero_spatial/0")
    p.add_argument("--backend", default="c", choices=("c", "mjx"))
    p.add_argument("--worlds", type=int, default=16, help="eval worlds per call (padded to the device count)")
    p.add_argument("--steps", type=int, default=40, help="control steps per eval episode")
    p.add_argument("--policy", action="store_true", help="evaluate the tiny policy (cameras on) instead of the expert")
    p.add_argument("--image-size", type=int, default=32)
    p.add_argument("--repeats", type=int, default=2, help="timed eval calls")
    p.add_argument("--batch-size", type=int, default=64, help="global training batch")
    p.add_argument("--train-steps", type=int, default=20, help="timed training steps")
    p.add_argument("--what", default="eval,train", help="comma list: eval, train")
    p.add_argument("--out", default=None, help="JSONL file (appended); stdout as well")
    return p


ARGS = build_parser().parse_args() if __name__ == "__main__" else None
if ARGS is not None and ARGS.cpu_devices:  # before JAX is imported
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={ARGS.cpu_devices}").strip()
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from arvla_jax import normalize as norm_lib  # noqa: E402
from arvla_jax import policy as policy_lib  # noqa: E402
from arvla_jax import sharding  # noqa: E402
from arvla_jax.data import Episode, make_windowed_dataset  # noqa: E402
from arvla_jax.evaluate import compile_rollout, make_policy_rollout  # noqa: E402
from arvla_jax.train import LogSpec, TrainConfig, TrainState, make_optimizer, make_train_step, train_loop  # noqa: E402
from envs.libero.env import EnvConfig, LiberoEnv  # noqa: E402


def policy_cfg(image_size: int):
    return dataclasses.replace(policy_lib.ARVLATConfig.tiny(), image_size=image_size)


def _mesh(n: int):
    return None if n == 1 else sharding.make_mesh(n)


def bench_eval(args, n: int) -> dict:
    cfg = policy_cfg(args.image_size)
    env = LiberoEnv(EnvConfig(task=args.task, backend=args.backend, render=args.policy, image_size=args.image_size))
    rollout = make_policy_rollout(env, cfg if args.policy else None, args.steps, expert=not args.policy)
    run = compile_rollout(rollout, mesh=_mesh(n))
    if args.policy:
        params = policy_lib.init(jax.random.PRNGKey(0), cfg)
        stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                     passthrough=np.zeros(7, bool))
        call = (params, stats, jnp.zeros(cfg.lang_dim))
    else:
        call = (None, None, None)
    idx = jnp.arange(args.worlds) % int(env.init_qpos.shape[0])
    _, timing = run(*call, idx)  # compile + burn-in
    compile_s = timing["compile_s"]
    walls = [run(*call, idx)[1]["wall_s"] for _ in range(args.repeats)]
    wall = float(np.median(walls))
    return {"figure": "eval", "agent": "policy" if args.policy else "expert", "backend": args.backend,
            "worlds": args.worlds, "padded_worlds": args.worlds if n == 1 else sharding.padded_size(args.worlds, _mesh(n)),
            "steps": args.steps, "compile_s": compile_s, "wall_s": wall, "episodes_per_s": args.worlds / wall,
            "world_steps_per_s": args.worlds * args.steps / wall}


def _episodes(image_size: int, n: int = 4, T: int = 20) -> list[Episode]:
    rng = np.random.default_rng(0)
    return [Episode(actions=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
                    agentview_rgb=rng.integers(0, 255, (T, image_size, image_size, 3), dtype=np.uint8),
                    eye_in_hand_rgb=rng.integers(0, 255, (T, image_size, image_size, 3), dtype=np.uint8),
                    ee_pos=rng.normal(size=(T, 3)).astype(np.float32),
                    ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
                    gripper_states=np.full((T, 2), 0.02, np.float32), joint_states=np.zeros((T, 7), np.float32),
                    rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True) for _ in range(n)]


def bench_train(args, n: int) -> dict:
    cfg = policy_cfg(args.image_size)
    mesh = _mesh(n)
    tcfg = TrainConfig(steps=args.train_steps + 1, batch_size=args.batch_size, warmup_steps=1)
    optimizer = make_optimizer(tcfg)
    params = policy_lib.init(jax.random.PRNGKey(0), cfg)
    ds = jax.device_put(make_windowed_dataset(_episodes(args.image_size), n_frames=cfg.n_frames))
    step = jax.jit(make_train_step(cfg, optimizer, args.batch_size, mesh))
    key = jax.random.PRNGKey(1)
    args_ = (ds, jnp.zeros((1, cfg.lang_dim), jnp.float32))
    common = dict(key_for=lambda s: jax.random.fold_in(key, s), log=LogSpec(10 ** 9, bar=None), progress=False,
                  mesh=mesh)
    state = TrainState(0, params, optimizer.init(params))
    if mesh is not None:  # the compiled program takes the replicated placement train_loop gives
        params, opt_state, args_ = sharding.put_replicated(mesh, (state.params, state.opt_state, args_))
        state = TrainState(0, params, opt_state)
    t0 = time.perf_counter()
    compiled = step.lower(state.params, state.opt_state, *args_, key).compile()
    compile_s = time.perf_counter() - t0
    burn = train_loop(compiled, state, args_, steps=1, **common)  # one burn-in step
    timed = train_loop(compiled, burn.state, args_, steps=tcfg.steps, **common)
    return {"figure": "train", "batch_size": args.batch_size, "steps": timed.n_steps, "compile_s": compile_s,
            "wall_s": timed.wall_s, "samples_per_s": timed.samples_per_s(args.batch_size)}


def device_counts(args) -> list[int]:
    visible = len(jax.devices())
    if args.devices:
        return [int(x) for x in args.devices.split(",")]
    return [n for n in (2 ** k for k in range(12)) if n <= visible]


def main(args) -> None:
    what = [w.strip() for w in args.what.split(",") if w.strip()]
    device = jax.devices()[0]
    for n in device_counts(args):
        for name in what:
            row = (bench_eval if name == "eval" else bench_train)(args, n)
            row = {"devices": n, "device": str(device.device_kind), "platform": device.platform,
                   "forced_cpu_devices": args.cpu_devices, "host": platform.node(), "cpus": os.cpu_count(), **row}
            line = json.dumps(row)
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(line + "\n")


if __name__ == "__main__":
    main(ARGS)
    sys.exit(0)
