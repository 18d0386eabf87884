"""envs.render: parity with MuJoCo's OpenGL renderer (OSMesa), batching, no recompiles, shading."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from envs import render as R  # noqa: E402

H = W = 64
SEG_AGREE_MIN = 0.97     # fraction of pixels whose geom id matches MuJoCo's
DEPTH_MEDIAN_MAX = 5e-3  # median |depth error| in metres over pixels both renderers hit


def _quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _test_xml(seed: int = 0) -> str:
    """Floor, table and a scatter of primitives on free bodies; a fixed and a moving camera."""
    rng = np.random.default_rng(seed)
    shapes = [
        ("sphere", "0.04"), ("sphere", "0.03"), ("capsule", "0.025 0.05"), ("capsule", "0.02 0.04"),
        ("cylinder", "0.03 0.04"), ("cylinder", "0.05 0.015"), ("box", "0.04 0.03 0.02"),
        ("box", "0.02 0.05 0.03"), ("ellipsoid", "0.05 0.03 0.02"),
    ]
    colours = rng.uniform(0.15, 1.0, size=(len(shapes), 3))
    bodies = []
    for i, (kind, size) in enumerate(shapes):
        pos = (rng.uniform(-0.25, 0.25), rng.uniform(-0.2, 0.2), 0.45 + rng.uniform(0.0, 0.15))
        q = _quat(rng)
        r, g, b = colours[i]
        # One geom keeps the default colour and takes the material's instead.
        look = 'material="mat"' if i == 3 else f'rgba="{r:.3f} {g:.3f} {b:.3f} 1"'
        bodies.append(
            f'<body name="obj{i}" pos="{pos[0]:.4f} {pos[1]:.4f} {pos[2]:.4f}" '
            f'quat="{q[0]:.4f} {q[1]:.4f} {q[2]:.4f} {q[3]:.4f}"><freejoint/>'
            f'<geom name="g{i}" type="{kind}" size="{size}" {look}/></body>'
        )
    return f"""
<mujoco model="render_test">
  <asset><material name="mat" rgba="0.9 0.6 0.1 1"/></asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.4 0.4 0.4 1"/>
    <geom name="table" type="box" size="0.4 0.3 0.2" pos="0 0 0.2" rgba="0.6 0.45 0.3 1"/>
    <geom name="placemat" type="plane" size="0.12 0.08 0.01" pos="-0.2 0.1 0.402" euler="0 0 30"
          rgba="0.9 0.9 0.9 1"/>
    <geom name="hidden" type="sphere" size="0.05" pos="0.3 0.25 0.45" rgba="1 0 0 0"/>
    <geom name="collision_only" type="box" size="0.05 0.05 0.05" pos="-0.3 -0.2 0.45" group="3"/>
    <camera name="agentview" pos="0.9 0 0.95" xyaxes="0 1 0 -0.5 0 0.866" fovy="50"/>
    <body name="mover" pos="-0.35 -0.35 0.8">
      <joint name="mx" type="slide" axis="1 0 0"/>
      <joint name="my" type="slide" axis="0 1 0"/>
      <joint name="myaw" type="hinge" axis="0 0 1"/>
      <geom name="mover_geom" type="box" size="0.02 0.02 0.02" rgba="0.2 0.2 0.9 1"/>
      <camera name="wrist" pos="0 0 -0.03" xyaxes="0.7071 -0.7071 0 0.45 0.45 0.7713" fovy="70"/>
    </body>
    {''.join(bodies)}
  </worldbody>
</mujoco>"""


def _reference(model, data, cameras):
    """MuJoCo's OpenGL render: segmentation mapped to geom ids, linearised depth, per camera."""
    renderer = mujoco.Renderer(model, H, W)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.geomgroup[0:3] = 1
    segs, depths = [], []
    try:
        for cam in cameras:
            renderer.enable_segmentation_rendering()
            renderer.update_scene(data, cam, scene_option=option)
            seg = renderer.render()
            is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            segs.append(np.where(is_geom, seg[..., 0], -1))
            renderer.disable_segmentation_rendering()
            renderer.enable_depth_rendering()
            renderer.update_scene(data, cam, scene_option=option)
            depths.append(renderer.render().copy())
            renderer.disable_depth_rendering()
    finally:
        renderer.close()
    return np.stack(segs), np.stack(depths)


def _ours(spec, data):
    fn = jax.jit(lambda gp, gm, cp, cm, p: R.render(spec, gp, gm, cp, cm, p))
    frames = fn(data.geom_xpos, data.geom_xmat, data.cam_xpos, data.cam_xmat, R.default_params(spec))
    return jax.tree_util.tree_map(np.asarray, frames)


def _parity(seg_ref, depth_ref, frames):
    agree = float(np.mean(seg_ref == frames.segmentation))
    both = (seg_ref >= 0) & (frames.segmentation >= 0)
    depth_err = float(np.median(np.abs(depth_ref[both] - frames.depth[both])))
    return agree, depth_err


@pytest.fixture(scope="module")
def scene():
    model = mujoco.MjModel.from_xml_string(_test_xml())
    data = mujoco.MjData(model)
    data.qpos[:3] = (0.1, 0.15, 0.4)   # move the camera body off its rest pose
    mujoco.mj_forward(model, data)
    spec = R.make_render_spec(model, ["agentview", "wrist"], height=H, width=W)
    return model, data, spec


@pytest.fixture(scope="module")
def batched(scene):
    """One jitted, vmapped render over worlds and a call counter for traces."""
    model, _, spec = scene
    traces = []

    def one(gp, gm, cp, cm, p):
        traces.append(1)
        return R.render(spec, gp, gm, cp, cm, p)

    fn = jax.jit(jax.vmap(one))
    return fn, traces


def _world_states(model, n, seed):
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    out = {k: [] for k in ("geom_xpos", "geom_xmat", "cam_xpos", "cam_xmat")}
    for _ in range(n):
        qpos = model.qpos0.copy()
        qpos[:3] = rng.uniform([-0.1, -0.1, -1.0], [0.2, 0.3, 1.0])
        free = qpos[3:].reshape(-1, 7)
        free[:, :3] += rng.uniform(-0.05, 0.05, size=(len(free), 3))
        free[:, 3:] = rng.normal(size=(len(free), 4))
        free[:, 3:] /= np.linalg.norm(free[:, 3:], axis=1, keepdims=True)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        for k in out:
            out[k].append(getattr(data, k).copy())
    return {k: np.stack(v).astype(np.float32) for k, v in out.items()}


def test_spec_reads_model(scene):
    model, _, spec = scene
    hidden = model.geom("hidden").id
    collision_only = model.geom("collision_only").id
    assert hidden not in spec.drawn and collision_only not in spec.drawn
    assert model.geom("floor").id in spec.drawn and model.geom("g3").id in spec.drawn
    np.testing.assert_allclose(spec.geom_rgba[model.geom("g3").id], model.mat_rgba[0], atol=1e-6)
    assert spec.cam_ids == (model.camera("agentview").id, model.camera("wrist").id)
    hash(spec)
    with pytest.raises(ValueError, match="valid cameras: agentview, wrist"):
        R.make_render_spec(model, ["nope"])


def test_parity_with_mujoco_renderer(scene):
    model, data, spec = scene
    seg_ref, depth_ref = _reference(model, data, spec.cam_names)
    frames = _ours(spec, data)
    assert frames.rgb.shape == (2, H, W, 3) and frames.rgb.dtype == np.uint8
    assert frames.depth.shape == (2, H, W) and frames.depth.dtype == np.float32
    assert frames.segmentation.shape == (2, H, W) and frames.segmentation.dtype == np.int32
    for c, cam in enumerate(spec.cam_names):
        agree, depth_err = _parity(seg_ref[c], depth_ref[c], frames._replace(
            segmentation=frames.segmentation[c], depth=frames.depth[c]))
        print(f"{cam}: seg agree {agree:.4f}, median |depth err| {depth_err * 1e3:.4f} mm")
        # The camera must see more than the floor for the comparison to mean anything.
        assert len(np.unique(seg_ref[c])) >= 4, cam
        assert agree >= SEG_AGREE_MIN, (cam, agree)
        assert depth_err < DEPTH_MEDIAN_MAX, (cam, depth_err)
    background = frames.segmentation < 0
    np.testing.assert_allclose(frames.depth[background], spec.zfar)
    np.testing.assert_allclose(depth_ref[seg_ref < 0], spec.zfar, rtol=1e-3)


def test_parity_on_project_scene():
    from envs.libero.scene import build_scene

    model, info = build_scene()
    data = mujoco.MjData(model)
    data.qpos[np.asarray(info.arm_qpos_adr)] = np.asarray(info.home_qpos)
    mujoco.mj_forward(model, data)
    spec = R.make_render_spec(model, ["agentview", "eye_in_hand"], height=H, width=W)
    seg_ref, depth_ref = _reference(model, data, spec.cam_names)
    frames = _ours(spec, data)
    for c, cam in enumerate(spec.cam_names):
        agree, depth_err = _parity(seg_ref[c], depth_ref[c], frames._replace(
            segmentation=frames.segmentation[c], depth=frames.depth[c]))
        print(f"project scene {cam}: seg agree {agree:.4f}, median |depth err| {depth_err * 1e3:.4f} mm")
        assert agree >= SEG_AGREE_MIN, (cam, agree)
        assert depth_err < DEPTH_MEDIAN_MAX, (cam, depth_err)


def test_geom_loops_agree(scene):
    model, data, spec = scene
    spec = spec._replace(cull="none")     # the geom loops are those of the unculled renderer
    ref = _ours(spec, data)
    for loop, unroll in (("scan", 3), ("unroll", 1)):
        other = _ours(spec._replace(geom_loop=loop, scan_unroll=unroll), data)
        np.testing.assert_array_equal(other.segmentation, ref.segmentation)
        np.testing.assert_allclose(other.depth, ref.depth, rtol=1e-4)


def test_vmap_matches_single_and_does_not_recompile(scene, batched):
    model, _, spec = scene
    fn, traces = batched
    params = R.default_params(spec)
    worlds = _world_states(model, 4, seed=1)
    batch_params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (4,) + x.shape), params)
    args = (worlds["geom_xpos"], worlds["geom_xmat"], worlds["cam_xpos"], worlds["cam_xmat"])
    frames = fn(*args, batch_params)
    single = jax.jit(lambda gp, gm, cp, cm, p: R.render(spec, gp, gm, cp, cm, p))
    for b in range(4):
        one = single(*(a[b] for a in args), params)
        np.testing.assert_array_equal(frames.segmentation[b], one.segmentation)
        np.testing.assert_allclose(frames.depth[b], one.depth, rtol=1e-5, atol=1e-5)
        assert np.abs(frames.rgb[b].astype(int) - np.asarray(one.rgb).astype(int)).max() <= 1
    # The worlds differ, so their images must too.
    assert not np.array_equal(frames.segmentation[0], frames.segmentation[1])
    assert np.all(np.isfinite(np.asarray(frames.depth)))

    n_traces = len(traces)
    worlds2 = _world_states(model, 4, seed=2)
    fn(worlds2["geom_xpos"], worlds2["geom_xmat"], worlds2["cam_xpos"], worlds2["cam_xmat"],
       batch_params._replace(ambient=batch_params.ambient + 0.1))
    assert len(traces) == n_traces
    assert fn._cache_size() == 1


def _box_scene_spec():
    """A cube lit from +x: its +x face faces the light, its -x face faces away."""
    xml = """
<mujoco><asset><material name="m"/></asset><worldbody>
  <geom name="cube" type="box" size="0.1 0.1 0.1" rgba="0.8 0.8 0.8 1"/>
  <geom name="ball" type="sphere" size="0.05" pos="0 0.25 0" rgba="0.2 0.7 0.3 1"/>
  <camera name="from_px" pos="1 0 0" xyaxes="0 1 0 0 0 1" fovy="40"/>
  <camera name="from_mx" pos="-1 0 0" xyaxes="0 -1 0 0 0 1" fovy="40"/>
</worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data, R.make_render_spec(model, ["from_px", "from_mx"], height=32, width=32, headlight=0.0)


def test_lit_face_brighter_and_colour_changes_only_that_geom():
    model, data, spec = _box_scene_spec()
    fn = jax.jit(lambda gp, gm, cp, cm, p: R.render(spec, gp, gm, cp, cm, p))
    args = (data.geom_xpos, data.geom_xmat, data.cam_xpos, data.cam_xmat)
    params = R.default_params(spec)._replace(light_dir=jnp.array([-1.0, 0.0, 0.0]))
    frames = fn(*args, params)
    cube = model.geom("cube").id
    ball = model.geom("ball").id
    seg, rgb = np.asarray(frames.segmentation), np.asarray(frames.rgb).astype(int)
    lit = rgb[0][seg[0] == cube].mean()    # +x face, seen by the camera on +x
    dark = rgb[1][seg[1] == cube].mean()   # -x face
    assert lit > dark + 50, (lit, dark)

    rgba = params.geom_rgba.at[ball].set(jnp.array([0.9, 0.1, 0.1, 1.0]))
    recoloured = fn(*args, params._replace(geom_rgba=rgba))
    rgb2 = np.asarray(recoloured.rgb).astype(int)
    is_ball = seg == ball
    assert is_ball.sum() > 10
    changed = np.any(rgb2 != rgb, axis=-1)
    assert np.all(changed[is_ball])
    assert not np.any(changed[~is_ball])
    np.testing.assert_array_equal(recoloured.segmentation, frames.segmentation)
