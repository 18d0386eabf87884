"""Single-task collection (`collect_demos`): an interrupted call keeps the demos of its finished
batches and the next call resumes it, giving the demos of an uninterrupted call.

The expert rollout is replaced by a pure-JAX stand-in (demos that depend on the batch key and
the initial-state index, some failures), so the test exercises the host loop without an env.
"""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax.data import read_demos
from arvla_jax.experiments import collect as collect_lib

T, H = 3, 8
ENV = SimpleNamespace(cfg=SimpleNamespace(render=True, backend="c", image_size=H, timestep=0.002, control_hz=20),
                      task=SimpleNamespace(name="libero_spatial/0", instruction="pick it", max_steps=T),
                      init_qpos=np.zeros((50, 9), np.float32))


def _fake_collect_fn(env, max_steps, noise_std=0.0):
    def collect(init_indices, key, render_params=None):
        b = init_indices.shape[0]
        u = jax.random.uniform(key, (b, max_steps, 7)) + init_indices[:, None, None]
        image = jnp.broadcast_to((u[:, :, None, None, :3] * 40).astype(jnp.uint8), (b, max_steps, H, H, 3))
        return {"actions": u, "agentview_rgb": image, "eye_in_hand_rgb": image, "ee_pos": u[..., :3],
                "ee_ori": u[..., :4], "gripper_states": u[..., :2], "joint_states": u,
                "first_success": jnp.where(init_indices % 3 == 0, -1, max_steps - 1 - init_indices % 2)}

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
