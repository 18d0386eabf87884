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
        for c in range(2):
            cand = np.asarray(render_cull.candidates(spec, ids, jnp.asarray(worlds["geom_xpos"][b]),
                                                     jnp.asarray(cam_pos[c]), jnp.asarray(cam_mat[c]),
                                                     bounds[c]))                  # [T, n]
            n_culled += int((~cand).sum())
            for t in range(cand.shape[0]):
                shown = set(np.unique(seg[b, c, 8 * t:8 * t + 8])) - {-1}
                assert shown <= {g for g, ok in zip(ids, cand[t]) if ok}, (b, c, t)
    assert n_culled > 0


@pytest.mark.parametrize("gtype,size", [(rc.SPHERE, (0.04, 0, 0)), (rc.CAPSULE, (0.02, 0.05, 0)),
                                        (rc.CYLINDER, (0.03, 0.04, 0)), (rc.BOX, (0.04, 0.03, 0.02)),
                                        (rc.ELLIPSOID, (0.05, 0.03, 0.02)), (rc.PLANE, (0.12, 0.08, 0.01))])
def test_bounding_radius_holds_the_surface(gtype, size):
    """Rays from outside towards the geom: every hit point (float64 from the float32 t) lies within
    the bounding radius, and the farthest comes within 10 % of it (the bound is not loose)."""
    rng = np.random.default_rng(0)
    radius = rc.bounding_radius(gtype, size)
    origin = rng.normal(size=(3, 4096))
    origin = 3.0 * radius * origin / np.linalg.norm(origin, axis=0)
    target = rng.uniform(-1.0, 1.0, size=(3, 4096)) * np.asarray(size)[:, None]
    d = (target - origin).astype(np.float32)
    dd = (d * d).sum(0)
    t = np.asarray(rc.HIT[gtype](tuple(jnp.asarray(o, jnp.float32) for o in origin),
                                 tuple(jnp.asarray(x) for x in d), size, jnp.asarray(dd), jnp.asarray(1.0 / dd)))
    hit = np.isfinite(t) & (t > 0)
    assert hit.mean() > 0.3
    points = origin[:, hit] + t[hit] * d[:, hit].astype(np.float64)
    dist = np.linalg.norm(points, axis=0)
    assert dist.max() <= radius * (1 + 1e-5), (dist.max(), radius)
    assert dist.max() >= 0.9 * radius if gtype != rc.PLANE else dist.max() >= 0.8 * radius
    assert np.isinf(rc.bounding_radius(rc.PLANE, (0.0, 0.0, 0.05)))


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
