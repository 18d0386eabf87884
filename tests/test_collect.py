"""Collection's host loops: an interrupted `collect_demos` keeps the demos of its finished batches
and the next call resumes it, giving the demos of an uninterrupted call; a world that went
unhealthy is never written as a demo (`collect_demos`, `collect_suite`) and is counted.

The expert rollout is replaced by a pure-JAX stand-in (demos that depend on the batch key and
the initial-state index, some failures), so the test exercises the host loop without an env.
"""

import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax.data import read_demos
from arvla_jax.experiments import collect as collect_lib
from arvla_jax.experiments import suite_collect as suite_lib

T, H = 3, 8
ENV = SimpleNamespace(cfg=SimpleNamespace(render=True, backend="c", image_size=H, timestep=0.002, control_hz=20),
                      task=SimpleNamespace(name="libero_spatial/0", instruction="pick it", max_steps=T),
                      init_qpos=np.zeros((50, 9), np.float32))


def _fake_collect_fn(env, max_steps, noise_std=0.0, unhealthy_init=()):
    """Demos whose actions' integer part is the world's initial-state index; the worlds starting
    from `unhealthy_init` go unhealthy (their success flag still set)."""
    def collect(init_indices, keys, render_params=None, task_ids=None):
        b = init_indices.shape[0]
        u = jax.vmap(lambda k: jax.random.uniform(k, (max_steps, 7)))(keys) + init_indices[:, None, None]
        image = jnp.broadcast_to((u[:, :, None, None, :3] * 40).astype(jnp.uint8), (b, max_steps, H, H, 3))
        return {"actions": u, "agentview_rgb": image, "eye_in_hand_rgb": image, "ee_pos": u[..., :3],
                "ee_ori": u[..., :4], "gripper_states": u[..., :2], "joint_states": u,
                "first_success": jnp.where(init_indices % 3 == 0, -1, max_steps - 1 - init_indices % 2),
                "healthy": ~jnp.isin(init_indices, jnp.asarray(unhealthy_init, jnp.int32))}

    return collect


class Interrupted(Exception):
    pass


def _collect(out, monkeypatch, stop_at_batch=None):
    calls = []
    real = collect_lib.trajectories_to_episodes

    def counted(traj):
        calls.append(1)
        if len(calls) == stop_at_batch:
            raise Interrupted  # a kill while the batch runs
        return real(traj)

    monkeypatch.setattr(collect_lib, "make_collect_fn", _fake_collect_fn)
    monkeypatch.setattr(collect_lib, "trajectories_to_episodes", counted)
    summary = collect_lib.collect_demos(ENV, str(out), 6, batch_size=4, progress=False)
    return summary, len(calls)


def test_an_interrupted_collection_resumes_where_it_stopped(tmp_path, monkeypatch):
    whole, n_batches = _collect(tmp_path / "whole.hdf5", monkeypatch)
    assert n_batches == 3 and (whole["expert_attempts"], whole["expert_successes"]) == (12, 8)
    out = tmp_path / "demos.hdf5"
    with pytest.raises(Interrupted):
        _collect(out, monkeypatch, stop_at_batch=3)
    assert not out.exists() and len(read_demos(collect_lib.partial_path(out)).episodes) == 5
    stale = tmp_path / ".demos.hdf5.k1ll3d.tmp"  # what a write killed mid-way leaves
    stale.write_bytes(b"half a file")
    resumed, n_batches = _collect(out, monkeypatch)
    assert n_batches == 1 and (resumed["expert_attempts"], resumed["expert_successes"]) == (12, 8)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.hdf5", "whole.hdf5"]
    got, want = read_demos(out), read_demos(tmp_path / "whole.hdf5")
    assert got.env_args == want.env_args and len(got.episodes) == 6
    for a, b in zip(got.episodes, want.episodes):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.agentview_rgb, b.agentview_rgb)


def test_a_partial_file_of_other_settings_is_started_over(tmp_path, monkeypatch):
    out = tmp_path / "demos.hdf5"
    with pytest.raises(Interrupted):
        _collect(out, monkeypatch, stop_at_batch=2)
    monkeypatch.setattr(ENV.cfg, "control_hz", 10)
    _, n_batches = _collect(out, monkeypatch)
    assert n_batches == 3 and not collect_lib.partial_path(out).exists()


def test_an_unhealthy_world_is_never_a_demo_and_is_counted(tmp_path, monkeypatch, capsys):
    # initial state 1 succeeds but its world went unhealthy (a NaN action, broken physics)
    monkeypatch.setattr(collect_lib, "make_collect_fn",
                        lambda env, steps, noise: _fake_collect_fn(env, steps, noise, unhealthy_init=(1,)))
    out = tmp_path / "demos.hdf5"
    summary = collect_lib.collect_demos(ENV, str(out), 6, batch_size=4, progress=False)
    starts = [int(ep.actions[0, 0]) for ep in read_demos(out).episodes]
    assert starts == [2, 4, 5, 7, 8, 10]  # 0, 3, 6, 9 fail; 1 is unhealthy
    assert (summary["expert_attempts"], summary["expert_successes"], summary["unhealthy"]) == (12, 7, 1)
    assert "1 of 12 expert episodes went unhealthy" in capsys.readouterr().out


def _fake_suite_collect_fn(env, max_steps, noise_std=0.0):
    """Every world succeeds; actions' integer part is 100 x task + initial-state index; the world
    of task 0 starting from initial state 1 goes unhealthy."""
    def collect(init_indices, keys, render_params=None, task_ids=None):
        b = init_indices.shape[0]
        start = 100 * task_ids + init_indices  # [B]
        u = jax.vmap(lambda k: jax.random.uniform(k, (max_steps, 7)))(keys) + start[:, None, None]
        image = jnp.zeros((b, max_steps, H, H, 3), jnp.uint8)
        return {"actions": u, "agentview_rgb": image, "eye_in_hand_rgb": image, "ee_pos": u[..., :3],
                "ee_ori": u[..., :4], "gripper_states": u[..., :2], "joint_states": u,
                "first_success": jnp.full(b, max_steps - 1), "healthy": ~((task_ids == 0) & (init_indices == 1))}

    return collect


def test_collect_suite_keeps_no_unhealthy_world_and_counts_it(tmp_path, monkeypatch):
    monkeypatch.setattr(suite_lib, "make_collect_fn", _fake_suite_collect_fn)
    monkeypatch.setattr(suite_lib, "LiberoEnv",
                        lambda cfg: SimpleNamespace(cfg=cfg, task_init_qpos=np.zeros((len(cfg.tasks), 50, 9))))
    tasks = ["libero_spatial/0", "libero_spatial/1"]
    summary = suite_lib.collect_suite("libero_spatial", tmp_path, 2, image_size=H, batch_worlds=4, tasks=tasks,
                                        max_steps=T, progress=False)
    starts = {t.name: [int(ep.actions[0, 0]) for ep in read_demos(suite_lib.suite_demo_path(tmp_path, t)).episodes]
              for t in suite_lib.suite_tasks("libero_spatial") if t.name in tasks}
    assert starts == {"libero_spatial/0": [0, 2], "libero_spatial/1": [100, 101]}
    rows = json.load(open(tmp_path / suite_lib.MANIFEST))["tasks"]
    assert [(rows[t]["expert_attempts"], rows[t]["expert_successes"], rows[t]["unhealthy"]) for t in tasks] == [
        (6, 5, 1), (2, 2, 0)]
    assert summary["unhealthy"] == 1
