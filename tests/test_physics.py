"""The two physics backends agree: MuJoCo C (via pure_callback) and MJX, from the same state.

Tolerance: 50 control steps (2.5 s) of the LIBERO scene with the arm driven through a smooth joint
trajectory. The backends use different solvers' warm starts and float32 (MJX) vs float64 (C)
arithmetic, so they agree closely but not bit-for-bit: arm joints within 2e-3 rad, the TCP within
2 mm, resting objects within 2 mm.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import physics as P
from envs.libero.scene import build_scene

N_STEPS = 50
N_SUB = 10


@pytest.fixture(scope="module")
def scene():
    return build_scene()


def _controls(info, nu):
    t = np.arange(N_STEPS) / 20.0
    home = np.asarray(info.home_qpos)
    ctrl = np.zeros((N_STEPS, nu), np.float32)
    for k, a in enumerate(info.arm_actuators):
        ctrl[:, a] = home[k] + 0.15 * np.sin(2 * np.pi * 0.4 * t + k)
    ctrl[:, info.gripper_actuator] = 0.04
    return jnp.asarray(ctrl)


def _trajectory(model, info, backend):
    physics = P.make_physics(model, backend=backend, n_substeps=N_SUB, tcp_site=info.tcp_site)
    qpos = np.array(model.qpos0, np.float32)
    qpos[list(info.arm_qpos_adr)] = info.home_qpos
    ctrl = _controls(info, model.nu)

    def run(qpos, ctrl):
        s0 = P.initial_state(physics, qpos, ctrl[0])

        def body(s, c):
            s = P.step(physics, s, c)
            return s, (s.qpos, s.site_xpos[info.tcp_site], s.xpos)

        return jax.lax.scan(body, s0, ctrl)[1]

    return jax.device_get(jax.jit(run)(jnp.asarray(qpos), ctrl))


def test_c_and_mjx_backends_agree(scene):
    model, info = scene
    q_c, tcp_c, x_c = _trajectory(model, info, "c")
    q_m, tcp_m, x_m = _trajectory(model, info, "mjx")
    arm = list(info.arm_qpos_adr)
    assert np.all(np.isfinite(q_m)) and np.all(np.isfinite(q_c))
    # The arm really moved, so the comparison is not of two resting states.
    assert np.ptp(q_c[:, arm], axis=0).max() > 0.1
    np.testing.assert_allclose(q_m[:, arm], q_c[:, arm], atol=2e-3)
    np.testing.assert_allclose(tcp_m, tcp_c, atol=2e-3)
    movable = [b for b, a in zip(info.object_body, info.object_qpos_adr) if a >= 0]
    np.testing.assert_allclose(x_m[:, movable], x_c[:, movable], atol=2e-3)


def test_c_backend_batches_under_vmap(scene):
    model, info = scene
    physics = P.make_physics(model, backend="c", n_substeps=N_SUB, tcp_site=info.tcp_site)
    qpos = np.array(model.qpos0, np.float32)
    qpos[list(info.arm_qpos_adr)] = info.home_qpos
    ctrl = np.zeros(model.nu, np.float32)
    ctrl[list(info.arm_actuators)] = info.home_qpos
    ctrl[info.gripper_actuator] = 0.04
    s0 = P.initial_state(physics, jnp.asarray(qpos), jnp.asarray(ctrl))
    offsets = jnp.linspace(-0.2, 0.2, 4)
    ctrls = jnp.stack([jnp.asarray(ctrl).at[info.arm_actuators[0]].add(o) for o in offsets])
    batched = jax.jit(jax.vmap(lambda c: P.step(physics, s0, c)))(ctrls)
    singles = [jax.jit(lambda c: P.step(physics, s0, c))(c) for c in ctrls]
    for i, s in enumerate(singles):
        np.testing.assert_allclose(batched.qpos[i], s.qpos, atol=1e-6)
        np.testing.assert_allclose(batched.geom_xpos[i], s.geom_xpos, atol=1e-6)
    # Different commands gave different results.
    assert float(jnp.abs(batched.qpos[0] - batched.qpos[-1]).max()) > 1e-3


def test_unknown_backend_lists_choices(scene):
    model, info = scene
    with pytest.raises(ValueError, match="valid backends: c, mjx"):
        P.make_physics(model, backend="warp", n_substeps=N_SUB, tcp_site=info.tcp_site)
