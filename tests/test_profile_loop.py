"""benchmarks/profile_loop.py: its argument checks, and the stand-in callback it times the
host<->device transfer with (same operands and result shapes as the C physics step, no work)."""

import importlib.util
import pathlib
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import physics as phys_lib

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
_spec = importlib.util.spec_from_file_location("profile_loop", ROOT / "benchmarks" / "profile_loop.py")
profile = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(profile)

XML = """<mujoco><worldbody><body name="arm"><joint name="j" type="hinge" axis="0 1 0"/>
<geom type="capsule" size="0.02 0.1"/><site name="tcp" pos="0 0 0.1"/></body></worldbody>
<actuator><position joint="j" kp="10"/></actuator></mujoco>"""


@pytest.mark.parametrize("flags, message", [
    (["--sizes", "64,x"], "--sizes"), (["--sizes", "4"], "--sizes"), (["--worlds", "0"], "--worlds"),
    (["--repeats", "0"], "--repeats"), (["--loop-steps", "0"], "--loop-steps"),
    (["--backend", "warp"], "--backend must be one of"), (["--policy", "huge"], "--policy must be one of")])
def test_bad_arguments_are_refused(tmp_path, flags, message):
    with pytest.raises(profile.ArgError, match=message):
        profile.parse_args(["--out", str(tmp_path / "p.json"), *flags])


def test_arguments_parse(tmp_path):
    args = profile.parse_args(["--out", str(tmp_path / "p.json"), "--sizes", "32,64", "--worlds", "2"])
    assert args.sizes == (32, 64) and args.worlds == (2,) and args.repeats == 20
    assert (args.backend, args.policy) == ("c", "tiny")
    args = profile.parse_args(["--out", str(tmp_path / "p.json"), "--backend", "mjx", "--policy", "default"])
    assert (args.backend, args.policy) == ("mjx", "default")
    with pytest.raises(profile.ArgError, match="directory"):
        profile.parse_args(["--out", str(tmp_path)])


def test_noop_callback_matches_the_physics_step_shapes():
    model = mujoco.MjModel.from_xml_string(XML)
    physics = phys_lib.make_physics(model, backend="c", n_substeps=2, tcp_site=0, n_threads=1)
    states = jax.vmap(lambda q: phys_lib.initial_state(physics, q, jnp.zeros(1)))(jnp.asarray([[0.1], [0.3], [-0.2]]))
    ctrl = jnp.ones((3, 1))
    noop = jax.jit(jax.vmap(lambda s, c: profile._noop_callback(physics, s, c)))(states, ctrl)
    stepped = jax.jit(jax.vmap(lambda s, c: phys_lib.step(physics, s, c).qpos))(states, ctrl)
    assert noop.shape == stepped.shape == (3, 1) and noop.dtype == stepped.dtype
    np.testing.assert_array_equal(np.asarray(noop), 0.0)
    # the physics step did move the joint towards its target, so the shapes compared are real ones
    assert np.all(np.abs(np.asarray(stepped) - np.asarray(states.qpos)) > 1e-6)


def test_host_timing_statistics():
    t = profile.time_host(lambda: sum(range(1000)), repeats=5)
    assert 0 < t["min_ms"] <= t["median_ms"] and t["cpu_min_ms"] >= 0


def test_stages_per_backend():
    """MJX has no callback and no host side: those stages are C's alone, the rest are shared."""
    c, mjx = profile.stage_names("c"), profile.stage_names("mjx")
    assert c == profile.STAGES + profile.HOST_STAGES
    assert mjx == ("physics", "derived", "controller", "observation", "render", "policy")
