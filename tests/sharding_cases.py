"""The tiny eval and train cases of tests/test_sharding.py, shared with its two-process worker.

Run as a script (`python tests/sharding_cases.py OUT_JSON CKPT_DIR`) it is one process of a
`jax.distributed` run (JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID set by the
test): the push eval and the toy regression's training on a mesh over every process's
devices, the regression checkpointed by both processes, process 0 writing the results. (The
BC step is checked on 4 devices of one process; its compile in two more processes would
take most of a minute on a 2-core machine.)
"""

import dataclasses
import json
import os
import sys

if __name__ == "__main__":  # before jax starts: a worker's cache and platform
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from arvla_jax import checkpoint as ckpt_lib  # noqa: E402
from arvla_jax import policy as policy_lib  # noqa: E402
from arvla_jax import sharding  # noqa: E402
from arvla_jax.data import Episode, make_windowed_dataset  # noqa: E402
from arvla_jax.evaluate import compile_rollout  # noqa: E402
from arvla_jax.train import TrainConfig, LogSpec, TrainState, make_optimizer, make_train_step, train_loop  # noqa: E402
from envs import rollout as rollout_lib  # noqa: E402
from envs.libero.env import EnvConfig, LiberoEnv  # noqa: E402

CFG = dataclasses.replace(policy_lib.ARVLATConfig.tiny(), image_size=16, conv_channels=(8,), vision_dim=16, d_model=32,
                          n_layers=1, n_heads=2, proprio_hidden=16, flow_hidden=16)
EVAL_WORLDS = 3  # not a multiple of the device count: the padding is exercised
EVAL_STEPS = 12  # control steps
TRAIN = TrainConfig(steps=3, batch_size=8, warmup_steps=1, log_every=3)


def eval_env() -> LiberoEnv:
    return LiberoEnv(EnvConfig(render=False, backend="c"))


def make_push_rollout(env):
    """`rollout(action [7], init_indices [B]) -> dict`: every world holds one delta-EEF action
    from its own stored initial state for EVAL_STEPS steps, through envs.rollout (a constant
    agent compiles in seconds, a scripted expert in tens of seconds on this CPU)."""

    def rollout(action, init_indices):
        def world(init_index):
            traj = rollout_lib.rollout(env, rollout_lib.constant_agent(action), env.reset_to(init_index), EVAL_STEPS,
                                       stop_on_success=True, sanitize=rollout_lib.unit_clip)
            return {"success": traj.success, "length": traj.length, "nan_action": traj.nan_action,
                    "healthy": traj.healthy, "joint_states": traj.final.obs["joint_states"],
                    "qpos": traj.final.pipeline_state.qpos}

        return jax.vmap(world)(init_indices)

    return rollout


def run_eval(env, mesh) -> dict:
    """Per-world success, length, health and final arm state of EVAL_WORLDS episodes through the
    one evaluator core (`compile_rollout`), on `mesh` (None: one device); host lists."""
    run = compile_rollout(make_push_rollout(env), mesh=mesh, n_shared=1, nan_context="the push rollout")
    result, _ = run(jnp.array([0.5, -0.3, -0.4, 0.0, 0.0, 0.2, 1.0], jnp.float32), jnp.arange(EVAL_WORLDS))
    return {k: np.asarray(v).tolist() for k, v in jax.device_get(result).items()}


def episodes(n=2, T=10, seed=0) -> list[Episode]:
    rng = np.random.default_rng(seed)
    return [Episode(actions=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
                    agentview_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
                    eye_in_hand_rgb=rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8),
                    ee_pos=rng.normal(size=(T, 3)).astype(np.float32),
                    ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (T, 1)),
                    gripper_states=np.full((T, 2), 0.02, np.float32), joint_states=np.zeros((T, 7), np.float32),
                    rewards=np.zeros(T, np.float32), dones=np.zeros(T, np.uint8), success=True)
            for _ in range(n)]


def run_train(mesh, ckpt_dir=None):
    """(params after TRAIN.steps BC steps on `episodes()`, the loop's TrainState) on `mesh` (None: one device)."""
    ds = jax.device_put(make_windowed_dataset(episodes(), n_frames=CFG.n_frames))
    optimizer = make_optimizer(TRAIN)
    params = policy_lib.init(jax.random.PRNGKey(0), CFG)
    step = jax.jit(make_train_step(CFG, optimizer, TRAIN.batch_size, mesh))
    lang = jnp.zeros((1, CFG.lang_dim), jnp.float32)
    out = train_loop(step, TrainState(0, params, optimizer.init(params)), (ds, lang), steps=TRAIN.steps,
                     key_for=lambda s: jax.random.fold_in(jax.random.PRNGKey(1), s),
                     log=LogSpec(TRAIN.log_every, bar=None), progress=False, mesh=mesh)
    if ckpt_dir is not None:
        ckpt_lib.save_checkpoint(ckpt_dir, TRAIN.steps, params=out.state.params, opt_state=out.state.opt_state,
                                 config={"case": "sharding"})
    return out.state


def toy_data():
    """64 rows of a noiseless linear regression: x [64, 4], y [64]."""
    x = np.random.default_rng(3).normal(size=(64, 4)).astype(np.float32)
    return {"x": x, "y": x @ np.array([1.0, -2.0, 0.5, 3.0], np.float32)}


def make_toy_step(mesh, batch_size: int = 8, lr: float = 0.05):
    """A step of `train_loop`'s contract that samples its batch on the device like BC's and
    splits it with `sharding.constrain_batch`: compiles in well under a second."""
    sharding.check_batch(batch_size, mesh)

    def step(params, opt_state, data, key):
        rows = jax.random.randint(key, (batch_size,), 0, data["y"].shape[0])
        batch = sharding.constrain_batch(jax.tree.map(lambda v: v[rows], data), mesh)
        loss, grad = jax.value_and_grad(lambda w: jnp.mean((batch["x"] @ w - batch["y"]) ** 2))(params)
        return params - lr * grad, opt_state, {"loss": loss}

    return jax.jit(step)


def run_toy_train(mesh, ckpt_dir=None, steps: int = 5):
    """The toy regression's TrainState after `steps` of `train_loop` on `mesh` (None: one device)."""
    out = train_loop(make_toy_step(mesh), TrainState(0, jnp.zeros(4), ()), (toy_data(),), steps=steps,
                     key_for=lambda s: jax.random.fold_in(jax.random.PRNGKey(2), s),
                     log=LogSpec(steps, bar=None), progress=False, mesh=mesh)
    if ckpt_dir is not None:
        ckpt_lib.save_checkpoint(ckpt_dir, steps, params={"w": out.state.params}, opt_state=(),
                                 config={"case": "toy"})
    return out.state


def main(out_path: str, ckpt_dir: str) -> None:
    joined = sharding.init_distributed()
    mesh = sharding.make_mesh()
    evaluation = run_eval(eval_env(), mesh)
    state = run_toy_train(mesh, ckpt_dir)
    if sharding.is_writer():
        with open(out_path, "w") as f:
            json.dump({"joined": joined, "processes": jax.process_count(), "devices": mesh.size,
                       "eval": evaluation, "params": np.asarray(state.params).tolist()}, f)


if __name__ == "__main__":
    cache = os.environ.get("ARVLA_JAX_CACHE")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    main(sys.argv[1], sys.argv[2])
