"""Collection over a `data` mesh of 4 forced host CPU devices (tests/conftest.py): `collect_demos`
and `collect_suite` with `mesh` write the demos one device writes, with batches that do not fill
the devices (the padding worlds are never booked).

The drivers run a pure-JAX stand-in for the expert rollout (demos that depend on each world's key
and initial state, some failures, one unhealthy world), so they compile in well under a second;
the real expert's program under the same `shard_worlds` compiles in over 30 s per device layout
on a 2-core CPU (its MuJoCo C callback per shard is what tests/test_sharding.py's eval checks).
Measured once by hand: 3 noisy expert worlds over 4 devices against one device, 6 steps, 16 px
cameras: images, success and health identical, float32 states and actions within 6e-8."""

import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import sharding
from arvla_jax.cli import build_parser
from arvla_jax.data import read_demos
from arvla_jax.evaluate import compile_rollout, summarize
from arvla_jax.experiments import collect as collect_lib
from arvla_jax.experiments import suite_collect as suite_lib

T, H = 3, 8
ENV = SimpleNamespace(cfg=SimpleNamespace(render=True, backend="c", image_size=H, timestep=0.002, control_hz=20),
                      task=SimpleNamespace(name="libero_spatial/0", instruction="pick it", max_steps=T),
                      init_qpos=np.zeros((50, 9), np.float32))
DEMO_FIELDS = ("actions", "agentview_rgb", "eye_in_hand_rgb", "ee_pos", "ee_ori", "gripper_states", "joint_states",
               "rewards", "dones")


def _fake_collect_fn(env, max_steps, noise_std=0.0):
    """Actions: the world's key's uniform draws plus 100 x task + initial-state index; initial
    states 0 mod 3 fail, world (task 0, initial state 1) goes unhealthy."""

    def collect(init_indices, keys, render_params=None, task_ids=None):
        task_ids = jnp.zeros_like(init_indices) if task_ids is None else task_ids
        b = init_indices.shape[0]
        u = jax.vmap(lambda k: jax.random.uniform(k, (max_steps, 7)))(keys) + (100 * task_ids + init_indices)[:, None, None]
        image = (u[:, :, None, None, :3] * 40 % 255).astype(jnp.uint8)
        image = jnp.broadcast_to(image, (b, max_steps, H, H, 3))
        return {"actions": u, "agentview_rgb": image, "eye_in_hand_rgb": image, "ee_pos": u[..., :3],
                "ee_ori": u[..., :4], "gripper_states": u[..., :2], "joint_states": u,
                "first_success": jnp.where(init_indices % 3 == 0, -1, max_steps - 1 - init_indices % 2),
                "healthy": ~((task_ids == 0) & (init_indices == 1))}

    return collect


@pytest.fixture(scope="module")
def mesh():
    assert len(jax.devices()) == 4
    return sharding.make_mesh(4)


def _demos(path) -> list[dict]:
    return [{k: getattr(ep, k) for k in DEMO_FIELDS} for ep in read_demos(path).episodes]


def _assert_same_demos(a, b):
    assert len(a) == len(b) and a
    for x, y in zip(a, b):
        for k in DEMO_FIELDS:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_sharded_collect_demos_writes_the_one_device_file(tmp_path, monkeypatch, mesh):
    monkeypatch.setattr(collect_lib, "make_collect_fn", _fake_collect_fn)
    # batches of 3 worlds over 4 devices: one padding world per batch, never booked
    one = collect_lib.collect_demos(ENV, str(tmp_path / "one.hdf5"), 5, batch_size=3, progress=False)
    four = collect_lib.collect_demos(ENV, str(tmp_path / "four.hdf5"), 5, batch_size=3, progress=False, mesh=mesh)
    assert {k: v for k, v in one.items() if k not in ("path", "wall_s")} == \
        {k: v for k, v in four.items() if k not in ("path", "wall_s")}
    # 9 attempts from initial states 0..8: 0, 3, 6 fail, 1 is unhealthy -> 5 demos
    assert (four["expert_attempts"], four["expert_successes"], four["unhealthy"]) == (9, 5, 1)
    demos = _demos(tmp_path / "four.hdf5")
    assert [int(d["actions"][0, 0]) for d in demos] == [2, 4, 5, 7, 8]
    _assert_same_demos(_demos(tmp_path / "one.hdf5"), demos)


def test_sharded_collect_suite_writes_the_one_device_files(tmp_path, monkeypatch, mesh):
    monkeypatch.setattr(suite_lib, "make_collect_fn", _fake_collect_fn)
    monkeypatch.setattr(suite_lib, "LiberoEnv",
                        lambda cfg: SimpleNamespace(cfg=cfg, task_init_qpos=np.zeros((len(cfg.tasks), 50, 9))))
    tasks = ["libero_spatial/0", "libero_spatial/1"]
    runs = {}
    for name, m in (("one", None), ("four", mesh)):
        runs[name] = suite_lib.collect_suite("libero_spatial", tmp_path / name, 2, image_size=H, batch_worlds=3,
                                             tasks=tasks, max_steps=T, progress=False, mesh=m)
    assert sorted(runs["four"]["collected"]) == tasks and runs["four"]["unhealthy"] == 1
    for key in ("expert_attempts", "expert_successes", "unhealthy", "demos_collected"):
        assert runs["one"][key] == runs["four"][key], key
    for t in suite_lib.suite_tasks("libero_spatial"):
        if t.name in tasks:
            _assert_same_demos(_demos(suite_lib.suite_demo_path(tmp_path / "one", t)),
                               _demos(suite_lib.suite_demo_path(tmp_path / "four", t)))
    manifests = {n: json.load(open(tmp_path / n / suite_lib.MANIFEST)) for n in runs}
    assert manifests["four"]["runs"][-1]["devices"] == 4 and manifests["one"]["runs"][-1]["devices"] == 1
    rows = {n: {t: (r["expert_attempts"], r["expert_successes"], r["unhealthy"]) for t, r in m["tasks"].items()}
            for n, m in manifests.items()}
    assert rows["one"] == rows["four"]


def test_mesh_flag_on_collect_and_expert():
    parser = build_parser()
    assert parser.parse_args(["collect", "--mesh", "data=2"]).mesh == "data=2"
    assert parser.parse_args(["collect", "--suite", "libero_spatial", "--mesh", "data"]).mesh == "data"
    assert parser.parse_args(["expert", "--suite", "libero_goal", "--mesh", "data=4"]).mesh == "data=4"
    assert parser.parse_args(["expert"]).mesh is None
    with pytest.raises(SystemExit):
        parser.parse_args(["collect", "--mesh", "model=2"])


def test_expert_rollout_shape_runs_on_the_mesh_with_no_policy_arguments(mesh):
    # `arvla expert --task --mesh`: compile_rollout(rollout, mesh) called as rollout(None, None, None, worlds)

    def rollout(params, stats, lang, init_indices):
        assert params is None and stats is None and lang is None
        return {"success": init_indices % 3 != 0, "length": 10 + init_indices, "nan_action": init_indices < 0,
                "healthy": init_indices != 4, "unhealthy_step": jnp.where(init_indices == 4, 2, -1)}

    one, _ = compile_rollout(rollout)(None, None, None, jnp.arange(5))
    four, _ = compile_rollout(rollout, mesh=mesh)(None, None, None, jnp.arange(5))  # 5 worlds over 4: 3 padding
    assert jax.tree.map(np.asarray, jax.device_get(four))["length"].tolist() == [10, 11, 12, 13, 14]
    rows = [summarize("t", r, 1.0, policy_name="expert") for r in (one, four)]
    assert rows[0] == rows[1] and (rows[1]["successes"], rows[1]["episodes"], rows[1]["unhealthy"]) == (2, 5, 1)  # world 4 not counted
