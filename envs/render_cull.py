"""Culling for envs.render: each ray meets only the geoms that can cover its pixel.

Every drawn geom gets a bounding sphere (`raycast.bounding_radius`) and a bounding box in its own
frame (`raycast.half_extents`), both inflated by `_RADIUS_REL` and `_RADIUS_ABS` so that float32
rounding in the intersection code can never report a hit outside them. Per camera, the sphere's
centre in the camera frame gives its depth range and the exact bounds of its perspective
projection on the image plane (u = x / depth, v = y / depth; the two tangent planes of the sphere
through each image axis); the box gives the projected bounds of its part in front of depth
znear / 2 (its corners there and its edges' crossings of that plane: no hit nearer than znear
counts), which is far tighter for long thin geoms and for geoms that reach behind the camera (a
sphere that does covers the whole image). A geom's bounds are the intersection of the two. The
image is cut into tiles; a geom is a candidate of a tile when its depth range meets (znear, zfar)
and its bounds meet the tile's pixel centres (with a margin of `_UV_MARGIN`). An infinite plane is
a candidate everywhere.

Modes (`spec.cull`): "frustum" has one tile, the image (culling to the view frustum); "strips" cuts
it into strips of `spec.cull_tile` full-width rows, all stepped together; "strips_seq" runs the
strips one after another (`lax.map`), each for as many steps as it needs itself.

Shapes stay fixed under jit and vmap: per tile and geom type, the candidates are sorted to the
front (ascending geom id, as the uncull loop visits them), and a `lax.while_loop` runs as many
steps as the tile with the most candidates has (under vmap: the most over the batch), so no
candidate is ever dropped and there is no fallback to take. Skipped geoms cannot produce a hit,
and each step is the uncull loop's own step (`raycast.nearest_step`), so segmentation and colour
are those of `cull="none"`, and depth is too, bit for bit, on the renderer's test scenes
(tests/test_render_cull.py), on libero_spatial/0 (8 stored initial states, 64 and 128),
libero_goal/0 and libero_object/0 (64); on libero_10/0 (8 stored initial states, 64x64) 10 of
65,536 depths, all on cylinders, differed by at most 4e-7 relative. Tiles span whole rows: XLA:CPU fuses
a*b+c into one FMA where it fuses the two ops into one loop; with 2-D tiles ([T, th, tw]) it fused
some capsule and cylinder steps otherwise than on the [H, W] image, and a few depths moved in the
last bits (segmentation unchanged). For the same reason a type with a single geom, whose sizes XLA
folds into constants in the uncull program, is drawn uncull on the whole image.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import raycast as rc

CULLS = ("none", "frustum", "strips", "strips_seq")
_RADIUS_REL = 1e-2   # bounding radius inflation, relative
_RADIUS_ABS = 1e-3   # bounding radius inflation, metres
_UV_MARGIN = 1e-3    # tile bounds inflation on the image plane (tan units; a 128-px pixel is ~0.007)


def tile_shape(spec) -> tuple[int, int]:
    """(rows, cols) of one tile: the whole image for "frustum", else a strip of spec.cull_tile rows."""
    if spec.cull == "frustum":
        return spec.height, spec.width
    return min(spec.cull_tile, spec.height), spec.width


def tile_rays(spec):
    """Per camera and tile, the ray grid and the tile's bounds on the image plane (NumPy).

    Returns u [C, T, 1, tw], v [C, T, th, 1] and bounds [C, T, 4] = (u_min, u_max, v_min, v_max),
    tiles in row-major order over an image padded to whole tiles (padding pixels are cropped).
    """
    th, tw = tile_shape(spec)
    nty, ntx = -(-spec.height // th), -(-spec.width // tw)
    u, v = rc.pixel_grid(spec.cam_fovy, spec.height, spec.width, nty * th, ntx * tw)
    C = u.shape[0]
    u_tiles = u.reshape(C, 1, ntx, tw)                       # [C, 1, ntx, tw]
    v_tiles = v.reshape(C, nty, th)                          # [C, nty, th]
    u_t = np.broadcast_to(u_tiles, (C, nty, ntx, tw)).reshape(C, nty * ntx, 1, tw)
    v_t = np.broadcast_to(v_tiles[:, :, None, :], (C, nty, ntx, th)).reshape(C, nty * ntx, th, 1)
    bounds = np.stack([u_t.min(axis=(2, 3)), u_t.max(axis=(2, 3)),
                       v_t.min(axis=(2, 3)), v_t.max(axis=(2, 3))], axis=-1)
    return u_t, v_t, bounds


def retile(img, spec):
    """The [H, W] image as [T, th, tw] tiles (padded with the edge values to whole tiles)."""
    th, tw = tile_shape(spec)
    nty, ntx = -(-spec.height // th), -(-spec.width // tw)
    img = jnp.pad(img, ((0, nty * th - spec.height), (0, ntx * tw - spec.width)), mode="edge")
    return img.reshape(nty, th, ntx, tw).transpose(0, 2, 1, 3).reshape(nty * ntx, th, tw)


def untile(x, spec):
    """[T, th, tw] tiles back to the [H, W] image."""
    th, tw = tile_shape(spec)
    nty, ntx = -(-spec.height // th), -(-spec.width // tw)
    img = x.reshape(nty, ntx, th, tw).transpose(0, 2, 1, 3).reshape(nty * th, ntx * tw)
    return img[: spec.height, : spec.width]


# The 12 edges of a box as pairs of its 8 corners (corner k has signs (-1)^(bits of k) per axis).
_CORNERS = np.array([[1.0 if k & (1 << i) else -1.0 for i in range(3)] for k in range(8)], np.float32)
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])


def _sphere_bounds(spec, r, centre):
    """Each sphere's exact projected bounds (u_lo, u_hi, v_lo, v_hi), each [n]; +-inf for a sphere
    that reaches behind the camera's plane. centre [n, 3] camera frame, r [n] inflated radii."""
    x, y, depth = centre[:, 0], centre[:, 1], -centre[:, 2]
    in_front = depth > r   # the sphere lies wholly in front of the camera's plane
    den = jnp.where(in_front, depth * depth - r * r, 1.0)

    def extent(a):  # the projection's bounds along one image axis
        half = r * jnp.sqrt(jnp.maximum(a * a + depth * depth - r * r, 0.0))
        lo, hi = (a * depth - half) / den, (a * depth + half) / den
        return jnp.where(in_front, lo, -jnp.inf), jnp.where(in_front, hi, jnp.inf)

    return (*extent(x), *extent(y))


def _box_bounds(spec, half, centre, cam_to_local):
    """Projected bounds of each geom's bounding box, clipped to the space in front of depth
    znear / 2 (no hit nearer than znear counts): the box's corners in front of that plane and
    its edges' crossings of it, projected; (u_lo, u_hi, v_lo, v_hi, any_in_front), each [n].

    half [n, 3] inflated half-extents in the geom's frame; centre [n, 3] camera frame;
    cam_to_local [n, 3, 3] (local = M @ camera), so a local offset x lies at x @ M in the camera frame.
    """
    zc = 0.5 * spec.znear
    corner = centre[:, None, :] + jnp.einsum("nkj,nji->nki", half[:, None, :] * _CORNERS, cam_to_local)  # [n, 8, 3]
    depth = -corner[..., 2]
    front = depth >= zc                                                               # [n, 8]
    def ends(x, e):   # x's values at end e of each edge, [n, 12, ...] (static slices, no gather)
        return jnp.stack([x[:, k] for k in _EDGES[:, e]], axis=1)

    pa, pb = ends(corner, 0), ends(corner, 1)                                           # [n, 12, 3]
    da, db = ends(depth, 0), ends(depth, 1)
    crosses = (da - zc) * (db - zc) < 0.0
    a = jnp.where(crosses, (da - zc) / jnp.where(crosses, da - db, 1.0), 0.0)
    cross = pa + a[..., None] * (pb - pa)                                             # on the plane depth = zc
    pts = jnp.concatenate([corner, cross], axis=1)                                    # [n, 20, 3]
    ok = jnp.concatenate([front, crosses], axis=1)
    d = jnp.maximum(-pts[..., 2], zc)
    u, v = pts[..., 0] / d, pts[..., 1] / d

    def lo_hi(w):
        return jnp.where(ok, w, jnp.inf).min(axis=1), jnp.where(ok, w, -jnp.inf).max(axis=1)

    return (*lo_hi(u), *lo_hi(v), ok.any(axis=1))


def candidates(spec, ids, geom_pos, cam_to_local, cam_pos, cam_mat, bounds):
    """bool [T, len(ids)]: which of the geoms `ids` may cover each tile of one camera.

    A geom's bounds on the image plane are the tighter of its bounding sphere's exact projection
    and its bounding box's projection clipped to the space in front of the camera (both hold the
    whole geom, so their intersection does too). geom_pos [G, 3] world; cam_to_local [G, 3, 3] as
    envs.render builds it; cam_pos [3], cam_mat [3, 3] camera-to-world; bounds [T, 4] as tile_rays.
    """
    idx = np.asarray(ids)
    radius = np.array([rc.bounding_radius(spec.geom_type[g], spec.geom_size[g]) for g in ids])
    everywhere = jnp.asarray(~np.isfinite(radius))
    r = jnp.asarray(np.where(np.isfinite(radius), radius * (1.0 + _RADIUS_REL) + _RADIUS_ABS, 0.0),
                    jnp.float32)                                                    # [n]
    half = np.array([rc.half_extents(spec.geom_type[g], spec.geom_size[g]) for g in ids], np.float32)
    half = jnp.asarray(np.where(np.isfinite(half), half * (1.0 + _RADIUS_REL) + _RADIUS_ABS, 0.0), jnp.float32)
    centre = jnp.einsum("ji,gj->gi", cam_mat, geom_pos[idx] - cam_pos)             # [n, 3]
    depth = -centre[:, 2]
    in_depth = (depth + r > spec.znear) & (depth - r < spec.zfar)
    s_ulo, s_uhi, s_vlo, s_vhi = _sphere_bounds(spec, r, centre)
    b_ulo, b_uhi, b_vlo, b_vhi, in_front = _box_bounds(spec, half, centre, cam_to_local[idx])
    u_lo, u_hi = jnp.maximum(s_ulo, b_ulo), jnp.minimum(s_uhi, b_uhi)
    v_lo, v_hi = jnp.maximum(s_vlo, b_vlo), jnp.minimum(s_vhi, b_vhi)
    b = jnp.asarray(bounds, jnp.float32)[:, :, None]                                # [T, 4, 1]
    overlap = ((u_lo <= b[:, 1] + _UV_MARGIN) & (u_hi >= b[:, 0] - _UV_MARGIN)
               & (v_lo <= b[:, 3] + _UV_MARGIN) & (v_hi >= b[:, 2] - _UV_MARGIN))   # [T, n]
    return everywhere | (in_depth & in_front & overlap)


def _group_hits(spec, gtype, ids, geoms, rays, cand, carry):
    """Nearest hits over the candidates among geoms `ids` (all of type gtype) in one tile.

    rays = (u [1, tw], v [th, 1], dd, inv_dd [th, tw]); cand bool [n]; carry (t_best, id_best)
    [th, tw]. Step k draws the k-th candidate in ascending geom id, as the uncull loop visits them
    (found by its rank among the candidates: no sort), with raycast.nearest_step, the step the
    uncull scan takes.
    """
    origin_local, cam_to_local, geom_size = geoms
    hit = rc.HIT[gtype]
    ids = jnp.asarray(np.asarray(ids, np.int32))
    rank = jnp.where(cand, jnp.cumsum(cand.astype(jnp.int32)) - 1, -1)   # [n] 0, 1, ... over the candidates

    def body(state):
        k, carry = state
        gid = ids[jnp.argmax(rank == k)]
        carry = rc.nearest_step(hit, rays, carry, origin_local[gid], cam_to_local[gid],
                                geom_size[gid], gid, spec.znear)
        return k + 1, carry

    return jax.lax.while_loop(lambda s: s[0] < cand.sum(), body, (jnp.int32(0), carry))[1]


def nearest_hits(spec, by_type, geoms, geom_pos, cam_pos, cam_mat, tiles, image_rays, carry):
    """(depth [H, W], geom id [H, W]) of one camera with culling, the geoms of by_type {gtype: [geom
    ids]} drawn over `carry` (depth, geom id [H, W]; envs.render starts from nothing hit, or from a
    static layer).

    tiles = (u [T, 1, tw], v [T, th, 1], bounds [T, 4]) of this camera, from tile_rays;
    image_rays = (u [1, W], v [H, 1], dd, inv_dd [H, W]) of the whole image. A type with a single
    geom is drawn uncull on the whole image: XLA folds that geom's sizes into constants in the
    uncull program, so only the same program gives the same bits.
    """
    u, v, bounds = tiles
    dd = u * u + v * v + 1.0
    tile_rays_ = (u, v, dd, 1.0 / dd)
    for gtype, ids in by_type.items():
        if len(ids) == 1:
            carry = rc.scan_group(rc.HIT[gtype], image_rays, geoms, carry, ids, spec.znear)
            continue
        cand = candidates(spec, ids, geom_pos, geoms[1], cam_pos, cam_mat, bounds)  # [T, n]

        def one_tile(xs, gtype=gtype, ids=ids):
            *rays, c, t_best, id_best = xs
            return _group_hits(spec, gtype, ids, geoms, tuple(rays), c, (t_best, id_best))

        xs = (*tile_rays_, cand, retile(carry[0], spec), retile(carry[1], spec))
        if spec.cull == "strips_seq":
            t_best, id_best = jax.lax.map(one_tile, xs)
        else:   # all tiles step together, as many steps as the busiest tile needs
            t_best, id_best = jax.vmap(one_tile)(xs)
        carry = (untile(t_best, spec), untile(id_best, spec))
    return carry
