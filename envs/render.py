"""Pure-JAX ray casting of MuJoCo primitive geoms: RGB, depth and segmentation per camera.

`render(spec, geom_xpos, geom_xmat, cam_xpos, cam_xmat, params)` draws ONE world; callers `jit`
it together with physics and `vmap` it over worlds. Everything about the model that does not
change per world (geom types and sizes, which geoms are drawn, cameras, image size) lives in the
hashable `RenderSpec`, so Python branches on geom types at trace time; everything a perturbation
may change per world (colours, lighting) is in the traced `RenderParams`.

Conventions follow MuJoCo's OpenGL renderer (`mujoco.Renderer`), which the tests compare against:
- a camera looks along its local -z with +y up and +x right; `cam_fovy` is the vertical field of
  view in degrees; pixel centres sit at +0.5; row 0 is the TOP of the image;
- depth is the z-depth along the viewing axis in metres (what MuJoCo's linearised depth buffer
  holds); pixels that hit nothing get `spec.zfar`, i.e. `vis.map.zfar * stat.extent`;
- hits closer than `vis.map.znear * stat.extent` are clipped, and faces are one-sided (a camera
  inside a solid geom does not see it), except planes, which are seen from both sides;
- drawn geoms: groups 0, 1, 2 (MuJoCo's default `geomgroup`) with non-zero alpha; the colour is the
  material's rgba when the geom has a material and its own rgba is left at MuJoCo's default
  (0.5, 0.5, 0.5, 1), else the geom's rgba. Textures and transparency are not modelled (drawn
  geoms are opaque);
- a plane's size[0] / size[1] are half-extents along its local x / y; a half-extent <= 0 makes
  the plane infinite along that axis (each axis on its own, as MuJoCo draws it).

Supported geom types: plane, sphere, capsule, ellipsoid, cylinder, box. Mesh, height-field and
SDF geoms are skipped (never drawn); this project's scenes use primitives only.

Memory: a running (z-depth, geom id) pair per ray is carried across geoms, so no [G, H*W] array is
built; surface normals are recomputed once per pixel from the winning geom afterwards, through
per-pixel gathers of that geom's frame and size (XLA:CPU materialises them: about 100 bytes of
scratch per ray there, e.g. 48 MiB for 16 worlds x 2 cameras x 128x128).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.errors import ArvlaError

# MuJoCo's default geom colour; a geom left at it takes its material's colour instead.
_MJ_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)
_DRAWN_GROUPS = (0, 1, 2)

PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
SUPPORTED_TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)
GEOM_LOOPS = ("unroll", "scan")


class RenderSpec(NamedTuple):
    """Static, hashable description of what to draw; built once on the host by make_render_spec."""

    geom_type: tuple[int, ...]                         # [G] mjtGeom per model geom
    geom_size: tuple[tuple[float, float, float], ...]  # [G, 3] MuJoCo geom_size, metres
    geom_rgba: tuple[tuple[float, float, float, float], ...]  # [G, 4] effective default colour
    drawn: tuple[int, ...]                             # ids of the geoms that are drawn, ascending
    cam_ids: tuple[int, ...]                           # [C] model camera ids to render, in order
    cam_names: tuple[str, ...]                         # [C]
    cam_fovy: tuple[float, ...]                        # [C] vertical field of view, degrees
    height: int                                        # image rows
    width: int                                         # image columns
    znear: float                                       # near clip distance along the view axis, m
    zfar: float                                        # far clip distance; background depth, m
    headlight: float                                   # diffuse light carried by the camera, [0, 1]
    geom_loop: str                                     # "scan" (lax.scan per geom type) or "unroll"
    scan_unroll: int                                   # geoms per scan step (XLA may fuse them)

    @property
    def ngeom(self) -> int:
        return len(self.geom_type)


class RenderParams(NamedTuple):
    """Traced look of a world; may differ per world (lighting and colour perturbations)."""

    geom_rgba: jax.Array        # [G, 4] colour per model geom in [0, 1]; alpha is ignored
    light_dir: jax.Array        # [3] direction the light travels, world frame (normalised inside)
    light_intensity: jax.Array  # [] diffuse scale of the directional light
    ambient: jax.Array          # [] ambient term
    background: jax.Array       # [3] colour of pixels that hit nothing, in [0, 1]
    cam_offset_pos: jax.Array | None = None  # [C, 3] camera shift in its own frame, m (None: none)
    cam_offset_rot: jax.Array | None = None  # [C, 3, 3] camera rotation after the shift, own frame (None: none)


class Frames(NamedTuple):
    rgb: jax.Array           # uint8 [C, H, W, 3]
    depth: jax.Array         # float32 [C, H, W] z-depth in metres; spec.zfar where nothing is hit
    segmentation: jax.Array  # int32 [C, H, W] model geom id of the hit; -1 for background


def make_render_spec(
    mj_model: mujoco.MjModel,
    cameras: Sequence[str],
    height: int = 128,
    width: int = 128,
    headlight: float = 0.2,
    geom_loop: str = "scan",
    scan_unroll: int | None = None,
) -> RenderSpec:
    """Reads geoms and cameras from `mj_model` (host side). `cameras` are camera names.

    headlight: diffuse strength of a light at the camera. geom_loop: how the per-ray loop over
    geoms is built: "scan" (one lax.scan per geom type, `scan_unroll` geoms per step; compiles
    fast) or "unroll" (a Python loop over every drawn geom, one long fused chain). scan_unroll
    None picks by the default JAX backend: 4 on GPU (about 30% faster than 1 on an H200 at 4096
    worlds), 1 elsewhere (on a 2-core CPU unrolling gained nothing reliable and compiles slower).
    """
    if scan_unroll is None:
        scan_unroll = 4 if jax.default_backend() == "gpu" else 1
    if geom_loop not in GEOM_LOOPS:
        raise ArvlaError(f"unknown geom_loop {geom_loop!r}; valid geom_loops: {', '.join(GEOM_LOOPS)}")
    if scan_unroll < 1:
        raise ArvlaError(f"scan_unroll must be >= 1, got {scan_unroll}")
    if height < 1 or width < 1:
        raise ArvlaError(f"image size must be positive, got height={height}, width={width}")
    m = mj_model
    cam_ids, fovy = [], []
    valid_names = [m.camera(i).name for i in range(m.ncam)]
    for name in cameras:
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if cid < 0:
            raise ArvlaError(f"unknown camera {name!r}; valid cameras: {', '.join(valid_names) or '(none)'}")
        if int(m.cam_projection[cid]) != int(mujoco.mjtProjection.mjPROJ_PERSPECTIVE):
            raise ArvlaError(f"camera {name!r} is orthographic; only perspective cameras are supported")
        if np.any(m.cam_sensorsize[cid] > 0):
            raise ArvlaError(f"camera {name!r} uses sensorsize/intrinsics; only fovy cameras are supported")
        cam_ids.append(int(cid))
        fovy.append(float(m.cam_fovy[cid]))

    rgba = np.array(m.geom_rgba, dtype=np.float64)
    for g in range(m.ngeom):
        matid = int(m.geom_matid[g])
        if matid >= 0 and np.allclose(rgba[g], _MJ_DEFAULT_RGBA):
            rgba[g] = m.mat_rgba[matid]
    drawn = tuple(
        g
        for g in range(m.ngeom)
        if int(m.geom_type[g]) in SUPPORTED_TYPES
        and int(m.geom_group[g]) in _DRAWN_GROUPS
        and rgba[g, 3] > 0.0
    )
    extent = float(m.stat.extent)
    return RenderSpec(
        geom_type=tuple(int(t) for t in m.geom_type),
        geom_size=tuple(tuple(float(s) for s in row) for row in m.geom_size),
        geom_rgba=tuple(tuple(float(c) for c in row) for row in rgba),
        drawn=drawn,
        cam_ids=tuple(cam_ids),
        cam_names=tuple(cameras),
        cam_fovy=tuple(fovy),
        height=int(height),
        width=int(width),
        znear=float(m.vis.map.znear) * extent,
        zfar=float(m.vis.map.zfar) * extent,
        headlight=float(headlight),
        geom_loop=geom_loop,
        scan_unroll=int(scan_unroll),
    )


def default_params(spec: RenderSpec) -> RenderParams:
    """The unperturbed look: model colours, a light from above and slightly behind, grey-blue sky."""
    light = np.array([0.3, 0.2, -1.0], np.float32)
    return RenderParams(
        geom_rgba=jnp.asarray(np.array(spec.geom_rgba, np.float32).reshape(spec.ngeom, 4)),
        light_dir=jnp.asarray(light / np.linalg.norm(light)),
        light_intensity=jnp.asarray(0.6, jnp.float32),
        ambient=jnp.asarray(0.3, jnp.float32),
        background=jnp.asarray([0.45, 0.55, 0.65], jnp.float32),
        cam_offset_pos=jnp.zeros((len(spec.cam_ids), 3), jnp.float32),
        cam_offset_rot=jnp.tile(jnp.eye(3, dtype=jnp.float32), (len(spec.cam_ids), 1, 1)),
    )


# --- ray / primitive intersection, in the geom's local frame ----------------------------------
# A ray is o + t d with o [3] (one per camera and geom) and d a tuple of three [H, W] arrays. d is
# NOT normalised: its camera-frame z is -1, so t is the z-depth directly. Each returns t [H, W]
# of the entry point, +inf on a miss.

_INF = np.float32(np.inf)


def _quadratic_near(a, b, c, inv_a):
    """Smaller root of a t^2 + 2 b t + c = 0 (inv_a = 1 / a); +inf where there is none."""
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) * inv_a
    return jnp.where(disc >= 0.0, t, _INF)


def _safe_inv(x):
    return 1.0 / jnp.where(jnp.abs(x) < 1e-12, 1e-12, x)


def _hit_sphere_at(ob, oo, r, dd, inv_dd):
    """Sphere of radius r about the local origin, given ob = o.d and oo = o.o."""
    return _quadratic_near(dd, ob, oo - r * r, inv_dd)


def _hit_plane(o, d, size, dd, inv_dd):
    t = -o[2] * _safe_inv(d[2])
    x = o[0] + t * d[0]
    y = o[1] + t * d[1]
    inside_x = (size[0] <= 0.0) | (jnp.abs(x) <= size[0])
    inside_y = (size[1] <= 0.0) | (jnp.abs(y) <= size[1])
    return jnp.where(inside_x & inside_y, t, _INF)


def _hit_sphere(o, d, size, dd, inv_dd):
    ob = o[0] * d[0] + o[1] * d[1] + o[2] * d[2]
    oo = o[0] * o[0] + o[1] * o[1] + o[2] * o[2]
    return _hit_sphere_at(ob, oo, size[0], dd, inv_dd)


def _hit_ellipsoid(o, d, size, dd, inv_dd):
    os_ = tuple(o[i] / size[i] for i in range(3))
    ds = tuple(d[i] * (1.0 / size[i]) for i in range(3))
    a = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
    ob = os_[0] * ds[0] + os_[1] * ds[1] + os_[2] * ds[2]
    oo = os_[0] * os_[0] + os_[1] * os_[1] + os_[2] * os_[2]
    return _quadratic_near(a, ob, oo - 1.0, 1.0 / a)


def _hit_side(o, d, r, h):
    """Entry through the curved side of a z-axis cylinder of radius r, half-height h."""
    a = jnp.maximum(d[0] * d[0] + d[1] * d[1], 1e-20)
    b = o[0] * d[0] + o[1] * d[1]
    c = o[0] * o[0] + o[1] * o[1] - r * r
    t = _quadratic_near(a, b, c, 1.0 / a)
    z = o[2] + t * d[2]
    return jnp.where(jnp.abs(z) <= h, t, _INF)


def _hit_capsule(o, d, size, dd, inv_dd):
    r, h = size[0], size[1]
    t = _hit_side(o, d, r, h)
    # A capsule is the union of its side and two end spheres: its entry is the earliest entry.
    # For the end centres (0, 0, +-h): o'.d = o.d -+ h dz and o'.o' = o.o -+ 2 h oz + h^2.
    ob = o[0] * d[0] + o[1] * d[1] + o[2] * d[2]
    oo = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] + h * h
    for sign in (-1.0, 1.0):
        t_end = _hit_sphere_at(ob - sign * h * d[2], oo - sign * 2.0 * h * o[2], r, dd, inv_dd)
        t = jnp.minimum(t, t_end)
    return t


def _hit_cylinder(o, d, size, dd, inv_dd):
    r, h = size[0], size[1]
    t = _hit_side(o, d, r, h)
    inv_dz = _safe_inv(d[2])
    for cap_z in (-h, h):
        t_cap = (cap_z - o[2]) * inv_dz
        x = o[0] + t_cap * d[0]
        y = o[1] + t_cap * d[1]
        # The exit cap lies beyond the entry, so taking the minimum keeps the entry.
        t = jnp.minimum(t, jnp.where(x * x + y * y <= r * r, t_cap, _INF))
    return t


def _hit_box(o, d, size, dd, inv_dd):
    t_enter, t_exit = None, None
    for i in range(3):
        inv = _safe_inv(d[i])
        mid, half = -o[i] * inv, size[i] * jnp.abs(inv)   # slab i spans mid -+ half along the ray
        near, far = mid - half, mid + half
        t_enter = near if t_enter is None else jnp.maximum(t_enter, near)
        t_exit = far if t_exit is None else jnp.minimum(t_exit, far)
    return jnp.where(t_enter <= t_exit, t_enter, _INF)


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule,
        ELLIPSOID: _hit_ellipsoid, CYLINDER: _hit_cylinder, BOX: _hit_box}


def _normal_local(gtype: int, p, size):
    """Outward surface normal (unnormalised) at local point p on a geom of type `gtype`."""
    px, py, pz = p
    one, zero = jnp.ones_like(px), jnp.zeros_like(px)
    if gtype == PLANE:
        return zero, zero, one
    if gtype == SPHERE:
        return px, py, pz
    if gtype == ELLIPSOID:
        return px / size[0] ** 2, py / size[1] ** 2, pz / size[2] ** 2
    if gtype == CAPSULE:
        return px, py, pz - jnp.clip(pz, -size[1], size[1])
    if gtype == CYLINDER:
        side_err = jnp.abs(jnp.sqrt(px * px + py * py) - size[0])
        cap_err = jnp.abs(jnp.abs(pz) - size[1])
        on_cap = cap_err < side_err
        return (jnp.where(on_cap, 0.0, px), jnp.where(on_cap, 0.0, py),
                jnp.where(on_cap, jnp.sign(pz), 0.0))
    if gtype == BOX:
        q = (jnp.abs(px) / size[0], jnp.abs(py) / size[1], jnp.abs(pz) / size[2])
        on_x = (q[0] >= q[1]) & (q[0] >= q[2])
        on_y = ~on_x & (q[1] >= q[2])
        on_z = ~on_x & ~on_y
        return (jnp.where(on_x, jnp.sign(px), 0.0), jnp.where(on_y, jnp.sign(py), 0.0),
                jnp.where(on_z, jnp.sign(pz), 0.0))
    raise AssertionError(gtype)


# --- one camera ------------------------------------------------------------------------------


def _pixel_grid(spec: RenderSpec):
    """Camera-frame ray directions (u, v, -1) as u [C, 1, W], v [C, H, 1]; row 0 is the top."""
    tan_half = np.tan(np.deg2rad(np.asarray(spec.cam_fovy, np.float64)) / 2.0)[:, None, None]
    aspect = spec.width / spec.height
    cols = (np.arange(spec.width) + 0.5) / spec.width * 2.0 - 1.0
    rows = 1.0 - (np.arange(spec.height) + 0.5) / spec.height * 2.0
    u = (cols[None, None, :] * tan_half * aspect).astype(np.float32)
    v = (rows[None, :, None] * tan_half).astype(np.float32)
    return jnp.asarray(u), jnp.asarray(v)


def _render_camera(spec, geom_pos, geom_mat, cam_pos, cam_mat, u, v, params):
    """One camera: cam_pos [3], cam_mat [3, 3] (camera-to-world), u [1, W], v [H, 1]."""
    H, W = spec.height, spec.width
    geom_size = jnp.asarray(np.array(spec.geom_size, np.float32).reshape(spec.ngeom, 3))
    # Per geom: camera origin and the camera-to-local rotation, so that a ray's local direction is
    # M @ (u, v, -1): nine multiply-adds per ray and geom, with no [G, H*W] array anywhere.
    origin_local = jnp.einsum("gji,gj->gi", geom_mat, cam_pos[None, :] - geom_pos)  # [G, 3]
    cam_to_local = jnp.einsum("gji,jk->gik", geom_mat, cam_mat)                    # [G, 3, 3]

    def ray_dir(M):
        return tuple(u * M[i, 0] + v * M[i, 1] - M[i, 2] for i in range(3))  # 3 x [H, W]

    dd = u * u + v * v + 1.0   # |d|^2 is the same in every geom's frame  [H, W]
    inv_dd = 1.0 / dd

    def update(carry, t, gid):
        t_best, id_best = carry
        better = (t > spec.znear) & (t < t_best)
        return jnp.where(better, t, t_best), jnp.where(better, gid, id_best)

    carry = (jnp.full((H, W), spec.zfar, jnp.float32), jnp.full((H, W), -1, jnp.int32))
    by_type: dict[int, list[int]] = {}
    for g in spec.drawn:
        by_type.setdefault(spec.geom_type[g], []).append(g)

    if spec.geom_loop == "unroll":
        for g in spec.drawn:
            hit = _HIT[spec.geom_type[g]]
            o = tuple(origin_local[g, i] for i in range(3))
            t = hit(o, ray_dir(cam_to_local[g]), spec.geom_size[g], dd, inv_dd)
            carry = update(carry, t, jnp.int32(g))
    else:
        for gtype, ids in by_type.items():
            hit = _HIT[gtype]
            idx = np.asarray(ids)

            def body(carry, xs, hit=hit):
                o, M, size, gid = xs
                t = hit(tuple(o[i] for i in range(3)), ray_dir(M), tuple(size[i] for i in range(3)),
                        dd, inv_dd)
                return update(carry, t, gid), None

            xs = (origin_local[idx], cam_to_local[idx], geom_size[idx], jnp.asarray(idx, jnp.int32))
            carry, _ = jax.lax.scan(body, carry, xs, unroll=min(spec.scan_unroll, len(ids)))
    depth, seg = carry

    # Shade once per pixel from the winning geom: local hit point -> local normal -> Lambert.
    gid = jnp.maximum(seg, 0)
    M = cam_to_local[gid]                      # [H, W, 3, 3]
    o = origin_local[gid]                      # [H, W, 3]
    size = geom_size[gid]                      # [H, W, 3]
    d = tuple(u * M[..., i, 0] + v * M[..., i, 1] - M[..., i, 2] for i in range(3))
    p = tuple(o[..., i] + depth * d[i] for i in range(3))
    sz = tuple(size[..., i] for i in range(3))
    gtype_px = jnp.asarray(np.array(spec.geom_type, np.int32))[gid]
    n = [jnp.zeros((H, W), jnp.float32)] * 3
    for gtype in by_type:
        n_t = _normal_local(gtype, p, sz)
        is_t = gtype_px == gtype
        n = [jnp.where(is_t, n_t[i], n[i]) for i in range(3)]
    n_len = jnp.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) + 1e-12
    d_len = jnp.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    cos_view = -(n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) / (n_len * d_len)
    facing = jnp.where(cos_view < 0.0, -1.0, 1.0)   # planes are seen from both sides
    light = params.light_dir / (jnp.linalg.norm(params.light_dir) + 1e-12)
    light_local = jnp.einsum("gji,j->gi", geom_mat, light)[gid]   # [H, W, 3]
    cos_light = -facing * (n[0] * light_local[..., 0] + n[1] * light_local[..., 1]
                           + n[2] * light_local[..., 2]) / n_len
    shade = (params.ambient + params.light_intensity * jnp.maximum(cos_light, 0.0)
             + spec.headlight * jnp.abs(cos_view))
    colour = params.geom_rgba[gid, :3] * jnp.clip(shade, 0.0, 1.0)[..., None]   # [H, W, 3]
    hit = (seg >= 0)[..., None]
    colour = jnp.where(hit, colour, params.background.astype(jnp.float32))
    rgb = jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    return rgb, depth, seg


def render(spec: RenderSpec, geom_xpos, geom_xmat, cam_xpos, cam_xmat, params: RenderParams) -> Frames:
    """Renders the cameras of `spec` for one world.

    geom_xpos [G, 3], geom_xmat [G, 3, 3] or [G, 9] (world, as in mjx.Data / MjData);
    cam_xpos [ncam, 3], cam_xmat [ncam, 3, 3] or [ncam, 9] for ALL model cameras.
    Returns Frames with rgb uint8 [C, H, W, 3], depth float32 [C, H, W], segmentation int32 [C, H, W].
    """
    G = spec.ngeom
    if geom_xpos.shape[-2:] != (G, 3):
        raise ArvlaError(f"geom_xpos must be [{G}, 3] for this spec, got {tuple(geom_xpos.shape)}")
    geom_pos = jnp.asarray(geom_xpos, jnp.float32)
    geom_mat = jnp.asarray(geom_xmat, jnp.float32).reshape(G, 3, 3)
    cam_idx = np.asarray(spec.cam_ids, np.int32)
    cam_pos = jnp.asarray(cam_xpos, jnp.float32).reshape(-1, 3)[cam_idx]
    cam_mat = jnp.asarray(cam_xmat, jnp.float32).reshape(-1, 3, 3)[cam_idx]
    u, v = _pixel_grid(spec)
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params)
    if params.cam_offset_pos is not None:  # pose perturbation, in each camera's own frame
        cam_pos = cam_pos + jnp.einsum("cij,cj->ci", cam_mat, params.cam_offset_pos)
    if params.cam_offset_rot is not None:
        cam_mat = jnp.einsum("cij,cjk->cik", cam_mat, params.cam_offset_rot)

    def one(cp, cm, cu, cv):
        return _render_camera(spec, geom_pos, geom_mat, cp, cm, cu, cv, params)

    rgb, depth, seg = jax.vmap(one)(cam_pos, cam_mat, u, v)
    return Frames(rgb=rgb, depth=depth, segmentation=seg)
