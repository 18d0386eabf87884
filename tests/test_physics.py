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


def _resting_state(model, info, n_steps: int = 40):
    """MjData after `n_steps` physics steps from the home posture: objects on the table, arm holding."""
    import mujoco
    d = mujoco.MjData(model)
    d.qpos[:] = model.qpos0
    d.qpos[list(info.arm_qpos_adr)] = info.home_qpos
    d.ctrl[list(info.arm_actuators)] = info.home_qpos
    d.ctrl[info.gripper_actuator] = 0.04
    d.qvel[list(info.arm_qpos_adr)] = 0.3  # moving, so the velocity-dependent bias terms are not zero
    mujoco.mj_step(model, d, nstep=n_steps)
    return d


DERIVED_FIELDS = ("xpos", "xquat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat", "cam_xpos", "cam_xmat",
                  "qfrc_bias", "subtree_com", "cdof")


def test_c_derived_equals_mj_forward(scene):
    """The C backend's bookkeeping (`c_derived`) gives mj_forward's bits for every derived field,
    the TCP Jacobian and the contacts, on a state with contacts and moving joints."""
    import mujoco
    model, info = scene
    d_full = _resting_state(model, info)
    d_part = mujoco.MjData(model)
    for name in ("qpos", "qvel", "ctrl"):
        getattr(d_part, name)[:] = getattr(d_full, name)
    d_part.time = d_full.time
    mujoco.mj_forward(model, d_full)
    P.c_derived(model, d_part)
    assert d_full.ncon > 0 and np.abs(d_full.qfrc_bias).max() > 0
    for name in DERIVED_FIELDS:
        np.testing.assert_array_equal(getattr(d_part, name), getattr(d_full, name), err_msg=name)
    assert d_part.ncon == d_full.ncon
    np.testing.assert_array_equal(d_part.contact.dist, d_full.contact.dist)
    np.testing.assert_array_equal(d_part.contact.geom, d_full.contact.geom)
    jac_full, jac_part = np.zeros((6, model.nv)), np.zeros((6, model.nv))
    mujoco.mj_jacSite(model, d_full, jac_full[:3], jac_full[3:], info.tcp_site)
    mujoco.mj_jacSite(model, d_part, jac_part[:3], jac_part[3:], info.tcp_site)
    np.testing.assert_array_equal(jac_part, jac_full)


def test_mjx_derived_matches_mjx_forward(scene):
    """The MJX backend's bookkeeping (`mjx_derived`) against the whole `mjx.forward`, on the same state."""
    from mujoco import mjx
    model, info = scene
    d_c = _resting_state(model, info)
    m = mjx.put_model(model)
    d = mjx.make_data(m).replace(qpos=jnp.asarray(d_c.qpos, jnp.float32), qvel=jnp.asarray(d_c.qvel, jnp.float32),
                                 ctrl=jnp.asarray(d_c.ctrl, jnp.float32))
    full = jax.jit(mjx.forward)(m, d)
    part = jax.jit(P.mjx_derived)(m, d)
    for name in DERIVED_FIELDS:
        np.testing.assert_allclose(getattr(part, name), getattr(full, name), atol=1e-5, rtol=1e-5, err_msg=name)
    contact = lambda x: x._impl.contact if hasattr(x, "_impl") else x.contact  # noqa: E731
    np.testing.assert_allclose(contact(part).dist, contact(full).dist, atol=1e-6)
    assert int((contact(full).dist < 0).sum()) > 0


def test_batched_like_batches_constants_under_vmap():
    from envs.batching import batched_like
    ref = jnp.arange(4.0)
    tree = {"t": jnp.zeros(()), "flag": jnp.bool_(False), "n": jnp.int32(-1), "v": jnp.ones(3)}
    # an untied constant stays unbatched (vmap may return it with out_axes=None) ...
    jax.vmap(lambda r: tree, out_axes=None)(ref)
    # ... a tied one is per world, with its values and dtypes unchanged
    with pytest.raises(ValueError):
        jax.vmap(lambda r: batched_like(tree, r), out_axes=None)(ref)
    out = jax.jit(jax.vmap(lambda r: batched_like(tree, r)))(ref)
    assert out["v"].shape == (4, 3) and out["flag"].dtype == jnp.bool_ and out["n"].dtype == jnp.int32
    np.testing.assert_array_equal(out["v"], np.ones((4, 3)))
    np.testing.assert_array_equal(out["n"], np.full(4, -1))
    assert not bool(out["flag"].any()) and float(out["t"].max()) == 0.0
    # a NaN reference changes nothing either (the select's branches are the same leaf)
    np.testing.assert_array_equal(batched_like(tree, jnp.float32(np.nan))["v"], np.ones(3))
    # any pytree serves as the reference; an empty one leaves the tree as it is
    out = jax.vmap(lambda r: batched_like(tree, {"a": jnp.int32(3), "b": r}))(ref)
    assert out["v"].shape == (4, 3)
    assert batched_like(tree, {}) is tree
