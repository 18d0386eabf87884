"""envs.render_cull: culled renders are bit for bit the uncull ones; bounds hold every geom."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from envs import raycast as rc  # noqa: E402
from envs import render as R  # noqa: E402
from envs import render_cull  # noqa: E402
from test_render import _test_xml, _world_states  # noqa: E402


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(_test_xml())


_REFERENCE = {}   # (height, width) -> the uncull frames, shared by the modes at one size


def _batched(spec, worlds):
    params = R.default_params(spec)
    fn = jax.jit(jax.vmap(lambda gp, gm, cp, cm: R.render(spec, gp, gm, cp, cm, params)))
    frames = fn(worlds["geom_xpos"], worlds["geom_xmat"], worlds["cam_xpos"], worlds["cam_xmat"])
    return jax.tree_util.tree_map(np.asarray, frames)


@pytest.mark.parametrize("cull,tile,height,width", [("frustum", 16, 48, 48), ("strips", 8, 48, 48),
                                                    ("strips_seq", 16, 37, 42)])
def test_culled_render_is_bit_identical(model, cull, tile, height, width):
    worlds = _world_states(model, 2, seed=4)
    base = R.make_render_spec(model, ["agentview", "wrist"], height=height, width=width)
    if (height, width) not in _REFERENCE:
        _REFERENCE[height, width] = _batched(base, worlds)
    ref = _REFERENCE[height, width]
    out = _batched(base._replace(cull=cull, cull_tile=tile), worlds)
    for field in ("rgb", "depth", "segmentation"):
        np.testing.assert_array_equal(getattr(out, field), getattr(ref, field), err_msg=field)
    assert len(np.unique(ref.segmentation)) >= 6   # the worlds show more than floor and table


def test_candidates_cover_every_hit_and_cull_some(model):
    """Every geom that the uncull render shows in a strip is a candidate of that strip, and some
    geoms are culled from some strips (else culling would be a no-op)."""
    worlds = _world_states(model, 2, seed=5)
    spec = R.make_render_spec(model, ["agentview", "wrist"], height=32, width=32, cull="strips", cull_tile=8)
    seg = _batched(spec._replace(cull="none"), worlds).segmentation          # [B, C, H, W]
    ids = list(spec.drawn)
    _, _, bounds = render_cull.tile_rays(spec)
    n_culled = 0
    for b in range(2):
        cam_pos = worlds["cam_xpos"][b][list(spec.cam_ids)]
        cam_mat = worlds["cam_xmat"][b].reshape(-1, 3, 3)[list(spec.cam_ids)]
        geom_mat = worlds["geom_xmat"][b].reshape(-1, 3, 3)
        for c in range(2):
            cam_to_local = jnp.asarray(np.einsum("gji,jk->gik", geom_mat, cam_mat[c]), jnp.float32)
            cand = np.asarray(render_cull.candidates(spec, ids, jnp.asarray(worlds["geom_xpos"][b]), cam_to_local,
                                                     jnp.asarray(cam_pos[c]), jnp.asarray(cam_mat[c]),
                                                     bounds[c]))                  # [T, n]
            n_culled += int((~cand).sum())
            for t in range(cand.shape[0]):
                shown = set(np.unique(seg[b, c, 8 * t:8 * t + 8])) - {-1}
                assert shown <= {g for g, ok in zip(ids, cand[t]) if ok}, (b, c, t)
    assert n_culled > 0


_SHAPES = [(rc.SPHERE, (0.04, 0, 0)), (rc.CAPSULE, (0.02, 0.05, 0)), (rc.CYLINDER, (0.03, 0.04, 0)),
           (rc.BOX, (0.04, 0.03, 0.02)), (rc.ELLIPSOID, (0.05, 0.03, 0.02)), (rc.PLANE, (0.12, 0.08, 0.01))]


def _hit_points(gtype, size, distance, spread, n, seed):
    """Local hit points [3, hits] (float64 from the float32 t) of n rays from random points at
    `distance` from the origin towards uniform targets in the box of half-sides `spread`."""
    rng = np.random.default_rng(seed)
    origin = rng.normal(size=(3, n))
    origin = distance * origin / np.linalg.norm(origin, axis=0)
    target = rng.uniform(-1.0, 1.0, size=(3, n)) * np.asarray(spread, np.float64)[:, None]
    d = (target - origin).astype(np.float32)
    dd = (d * d).sum(0)
    t = np.asarray(rc.HIT[gtype](tuple(jnp.asarray(o, jnp.float32) for o in origin),
                                 tuple(jnp.asarray(x) for x in d), size, jnp.asarray(dd), jnp.asarray(1.0 / dd)))
    hit = np.isfinite(t) & (t > 0)
    assert hit.mean() > 0.3
    return origin[:, hit] + t[hit] * d[:, hit].astype(np.float64)


@pytest.mark.parametrize("gtype,size", _SHAPES)
def test_bounding_radius_holds_the_surface(gtype, size):
    """Rays from outside towards the geom: every hit point lies within the bounding radius, and the
    farthest comes within 10 % of it (the bound is not loose)."""
    radius = rc.bounding_radius(gtype, size)
    dist = np.linalg.norm(_hit_points(gtype, size, 3.0 * radius, size, 4096, seed=0), axis=0)
    assert dist.max() <= radius * (1 + 1e-5), (dist.max(), radius)
    assert dist.max() >= 0.9 * radius if gtype != rc.PLANE else dist.max() >= 0.8 * radius
    assert np.isinf(rc.bounding_radius(rc.PLANE, (0.0, 0.0, 0.05)))


@pytest.mark.parametrize("gtype,size", _SHAPES)
def test_half_extents_hold_the_surface(gtype, size):
    """Rays from outside: every hit point lies in the box of half_extents (inflated as the culling
    inflates it), and along each axis the farthest comes within 5 % of it (the box is tight)."""
    half = np.asarray(rc.half_extents(gtype, size))
    points = np.abs(_hit_points(gtype, size, 3.0 * np.linalg.norm(half), half, 8192, seed=1))   # [3, n]
    inflated = half * (1.0 + render_cull._RADIUS_REL) + render_cull._RADIUS_ABS
    assert (points <= inflated[:, None]).all(), (points.max(axis=1), inflated)
    assert (points.max(axis=1) >= 0.95 * half).all(), (points.max(axis=1), half)
    assert rc.half_extents(rc.PLANE, (0.0, 0.3, 0.05)) == (float("inf"), 0.3, 0.0)


def _project(points_cam, min_depth):
    """Image-plane (u, v) of camera-frame points [n, 3] with depth > min_depth (float64)."""
    depth = -points_cam[:, 2]
    keep = depth > min_depth
    return points_cam[keep, 0] / depth[keep], points_cam[keep, 1] / depth[keep]


def test_box_bounds_hold_every_visible_point_and_clip_behind_the_camera(model):
    """A box straddling the camera's plane and one wholly behind it: the clipped bounds hold the
    projection of every surface point farther than znear (float64 reference), span those farther
    than the clip plane (znear / 2) within 2 %, and a box behind the camera is in front nowhere."""
    spec = R.make_render_spec(model, ["agentview"], height=32, width=32, cull="strips", cull_tile=8)
    rng = np.random.default_rng(2)
    half = np.array([[0.3, 0.05, 0.02], [0.04, 0.03, 0.02]], np.float32)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0].astype(np.float32)
    centre = np.array([[0.1, -0.05, -0.1], [0.0, 0.0, 0.5]], np.float32)   # camera frame: depth 0.1 / -0.5
    cam_to_local = np.stack([rot.T, rot.T])             # local = M @ camera: rotation camera -> local
    u_lo, u_hi, v_lo, v_hi, front = (np.asarray(x) for x in render_cull._box_bounds(
        spec, jnp.asarray(half), jnp.asarray(centre), jnp.asarray(cam_to_local)))
    assert front.tolist() == [True, False]
    signs = rng.uniform(-1.0, 1.0, size=(20000, 3))
    face = rng.integers(0, 3, 20000)
    signs[np.arange(20000), face] = np.sign(signs[np.arange(20000), face])    # points on the faces
    edges = np.sign(rng.uniform(-1.0, 1.0, size=(20000, 3)))
    edges[np.arange(20000), face] = np.linspace(-1.0, 1.0, 20000)               # and on the edges
    signs = np.concatenate([signs, edges])
    pts = centre[0].astype(np.float64) + (signs * half[0]) @ rot.T.astype(np.float64)
    u, v = _project(pts, spec.znear)
    assert len(u) > 1000
    assert u_lo[0] <= u.min() and u.max() <= u_hi[0] and v_lo[0] <= v.min() and v.max() <= v_hi[0]
    u, v = _project(pts, 0.5 * spec.znear)
    assert u.max() - u.min() >= 0.98 * (u_hi[0] - u_lo[0]) and v.max() - v.min() >= 0.98 * (v_hi[0] - v_lo[0])


def test_candidates_no_looser_than_the_spheres_and_tighter_on_a_suite_scene():
    """On libero_spatial/0's wrist camera, the box bounds cull geoms that the bounding spheres
    keep (long links, geoms behind the camera), and never keep one that the spheres cull."""
    from envs.libero.env import EnvConfig, LiberoEnv
    env = LiberoEnv(EnvConfig(task="libero_spatial/0", backend="c", render=False))
    m, data = env.mj_model, mujoco.MjData(env.mj_model)
    data.qpos[:] = np.asarray(env.init_qpos)[0]
    mujoco.mj_kinematics(m, data)
    mujoco.mj_camlight(m, data)
    spec = R.make_render_spec(m, list(env.scene.cameras), height=64, width=64, cull="strips", cull_tile=16)
    _, _, bounds = render_cull.tile_rays(spec)
    ids = list(spec.drawn)
    c = len(spec.cam_ids) - 1
    cam_pos, cam_mat = data.cam_xpos[spec.cam_ids[c]], data.cam_xmat[spec.cam_ids[c]].reshape(3, 3)
    geom_mat = data.geom_xmat.reshape(-1, 3, 3)
    args = (jnp.asarray(data.geom_xpos, jnp.float32),
            jnp.asarray(np.einsum("gji,jk->gik", geom_mat, cam_mat), jnp.float32),
            jnp.asarray(cam_pos, jnp.float32), jnp.asarray(cam_mat, jnp.float32), bounds[c])
    both = np.asarray(render_cull.candidates(spec, ids, *args))
    no_box = render_cull._box_bounds
    try:   # the spheres alone: box bounds that cover everything
        render_cull._box_bounds = lambda spec, half, centre, m: (*(jnp.full(len(half), x) for x in
                                                                   (-jnp.inf, jnp.inf, -jnp.inf, jnp.inf)),
                                                                 jnp.ones(len(half), bool))
        spheres = np.asarray(render_cull.candidates(spec, ids, *args))
    finally:
        render_cull._box_bounds = no_box
    assert not (both & ~spheres).any()
    assert both.sum() <= 0.8 * spheres.sum(), (both.sum(), spheres.sum())


def test_default_cull_comes_from_the_environment_then_the_backend(model, monkeypatch):
    monkeypatch.setenv("ARVLA_RENDER_CULL", "frustum")
    assert R.make_render_spec(model, ["agentview"], height=8, width=8).cull == "frustum"
    assert R.make_render_spec(model, ["agentview"], height=8, width=8, cull="strips").cull == "strips"  # an argument wins
    monkeypatch.delenv("ARVLA_RENDER_CULL")
    want = "none" if jax.default_backend() == "gpu" else "strips_seq"
    assert R.make_render_spec(model, ["agentview"], height=8, width=8).cull == want
    monkeypatch.setenv("ARVLA_RENDER_CULL", "tiles")
    with pytest.raises(Exception, match=r"ARVLA_RENDER_CULL='tiles'.*valid culls: none, frustum, strips, strips_seq"):
        R.make_render_spec(model, ["agentview"], height=8, width=8)
