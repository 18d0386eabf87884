"""envs.render's static layer: the fixed cameras draw the geoms that never move once per episode
(render_static) and only the rest per step, with the images of drawing every geom, bit for bit."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from envs import render as R  # noqa: E402
from test_render import _test_xml, _world_states  # noqa: E402


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(_test_xml())


def _geom(model, name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_static_geoms_and_fixed_cameras(model):
    spec = R.make_render_spec(model, ["agentview", "wrist"], height=8, width=8, static_cache=True)
    # floor, table and placemat hang on the world; the hidden and collision-only geoms are not drawn
    assert spec.static == tuple(sorted(_geom(model, n) for n in ("floor", "table", "placemat")))
    assert spec.fixed_cams == (0,)   # agentview; the wrist camera rides the mover's joints
    assert spec.static_cache
    assert not R.make_render_spec(model, ["agentview"], height=8, width=8, static_cache=False).static_cache
    # only moving cameras: nothing to cache
    assert not R.make_render_spec(model, ["wrist"], height=8, width=8, static_cache=True).static_cache


def test_mocap_bodies_and_tracking_cameras_move():
    xml = """<mujoco><worldbody>
      <geom name="floor" type="plane" size="1 1 0.1"/>
      <body name="mocap" mocap="true" pos="0 0 0.5"><geom name="on_mocap" type="box" size=".1 .1 .1"/>
        <body name="child" pos="0 0 0.2"><geom name="on_child" type="sphere" size=".05"/></body></body>
      <body name="welded" pos="0.5 0 0.1"><geom name="welded_geom" type="sphere" size=".05"/>
        <camera name="on_welded" pos="0 0 1" xyaxes="1 0 0 0 1 0"/></body>
      <camera name="tracking" mode="trackcom" pos="0 0 2" xyaxes="1 0 0 0 1 0"/>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    spec = R.make_render_spec(m, ["tracking", "on_welded"], height=8, width=8, static_cache=True)
    assert spec.static == (_geom(m, "floor"), _geom(m, "welded_geom"))
    assert spec.fixed_cams == (1,)


@pytest.mark.parametrize("cull", ["strips_seq"])   # "none": the LIBERO env test below
def test_render_over_static_layer_is_bit_identical(model, cull):
    """World 1 drawn over the layer of world 0 (a different pose of every moving body, so the layer
    can only carry what never moves), plainly and with a camera pose offset, at 37x42."""
    worlds = _world_states(model, 2, seed=7)
    spec = R.make_render_spec(model, ["agentview", "wrist"], height=37, width=42, cull=cull, cull_tile=16,
                              static_cache=True)
    w0, w1 = ({k: v[i] for k, v in worlds.items()} for i in range(2))
    args = ("geom_xpos", "geom_xmat", "cam_xpos", "cam_xmat")
    plain = R.default_params(spec)
    shifted = plain._replace(cam_offset_pos=plain.cam_offset_pos.at[0].set(np.array([0.03, -0.02, 0.05])))
    full = jax.jit(lambda w, p: R.render(spec, *(w[k] for k in args), p))
    layer = jax.jit(lambda w, p: R.render_static(spec, *(w[k] for k in args), p))
    over = jax.jit(lambda w, p, s: R.render(spec, *(w[k] for k in args), p, s))
    for params in (plain, shifted):
        static = layer(w0, params)
        assert static.depth.shape == (1, 37, 42)
        shown = set(np.unique(np.asarray(static.segmentation))) - {-1}
        assert shown and shown <= set(spec.static)
        ref, out = full(w1, params), over(w1, params, static)
        for field in ("rgb", "depth", "segmentation"):
            np.testing.assert_array_equal(np.asarray(getattr(out, field)), np.asarray(getattr(ref, field)),
                                          err_msg=f"{field}, {cull}")
        seg = np.asarray(ref.segmentation[0])
        assert len(set(np.unique(seg)) - set(spec.static) - {-1}) >= 3   # moving geoms in agentview's view
    # the layer is the episode's: drawn with the shifted camera it is not the plain one
    assert not np.array_equal(np.asarray(layer(w0, plain).depth), np.asarray(layer(w0, shifted).depth))


def test_libero_env_carries_the_layer_and_renders_the_same(monkeypatch):
    """LiberoEnv with the layer (drawn at reset into state.info) and without: the same camera
    images at reset and after two control steps, under a colour-and-camera perturbation."""
    from envs.libero.env import EnvConfig, LiberoEnv
    from envs.perturb import render_params_for

    envs = {}
    for flag in ("0", "1"):
        monkeypatch.setenv("ARVLA_RENDER_STATIC", flag)
        envs[flag] = LiberoEnv(EnvConfig(task="libero_spatial/0", backend="c", image_size=24))
    assert not envs["0"].render_spec.static_cache and envs["1"].render_spec.static_cache
    look = jax.tree.map(lambda x: x[1], render_params_for(envs["1"], "camera", 2, 0))
    action = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.1, -1.0], np.float32)

    def episode(env):
        s0 = env.reset_to(1, look)
        s2 = env.step(env.step(s0, action), action)
        return s0, s2

    runs = {flag: jax.jit(lambda env=env: episode(env))() for flag, env in envs.items()}
    assert "render_static" not in runs["0"][0].info
    assert runs["1"][0].info["render_static"].depth.shape == (1, 24, 24)
    for s_off, s_on in zip(runs["0"], runs["1"]):
        for cam in envs["1"].cameras:
            key = f"{cam}_rgb"
            np.testing.assert_array_equal(np.asarray(s_on.obs[key]), np.asarray(s_off.obs[key]), err_msg=key)
    assert not np.array_equal(np.asarray(runs["1"][0].obs["eye_in_hand_rgb"]),
                              np.asarray(runs["1"][1].obs["eye_in_hand_rgb"]))   # the arm moved
