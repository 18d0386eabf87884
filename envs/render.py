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

Static layer: a camera that never moves (fixed mode, on a body welded to the world: LIBERO's
agentview, SO-101's top and side views) sees the geoms that never move (table, floor, walls: no
joint and no mocap body between them and the world) the same way all episode long. With
`spec.static_cache`, `render_static` draws those once per episode into a `StaticLayer` (nearest
depth and geom id per pixel; the envs do it at reset and carry it in `state.info`), and `render`
starts those cameras' per-pixel search from it, drawing only the geoms that move. The nearest hit
is a minimum over geoms, so the images are the same bit for bit (an exact tie in depth between a
static and a moving geom could change which id wins; none occurs on the test scenes,
tests/test_render_static.py).

Memory: a running (z-depth, geom id) pair per ray is carried across geoms, so no [G, H*W] array is
built; surface normals are recomputed once per pixel from the winning geom afterwards, through
per-pixel gathers of that geom's frame and size (XLA:CPU materialises them: about 100 bytes of
scratch per ray there, e.g. 48 MiB for 16 worlds x 2 cameras x 128x128).
"""

from __future__ import annotations

import os
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import render_cull
from envs.batching import take_rows
from envs.errors import ArvlaError
from envs.raycast import (BOX, CAPSULE, CYLINDER, ELLIPSOID, HIT, PLANE, SPHERE,  # noqa: F401
                          SUPPORTED_TYPES, materialise_on_cpu, normal_local, pixel_grid, scan_group)

# MuJoCo's default geom colour; a geom left at it takes its material's colour instead.
_MJ_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)
_DRAWN_GROUPS = (0, 1, 2)

GEOM_LOOPS = ("unroll", "scan")
CULLS = render_cull.CULLS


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
    cull: str = "none"                                 # one of CULLS (envs.render_cull); "none": every geom meets every ray
    cull_tile: int = 16                                # rows per strip for cull "strips" / "strips_seq"
    static: tuple[int, ...] = ()                       # drawn geoms that never move (welded to the world, no mocap)
    fixed_cams: tuple[int, ...] = ()                   # indices into cam_ids of the cameras that never move
    static_cache: bool = False                         # fixed cameras take `static` from a StaticLayer (render_static)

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


class StaticLayer(NamedTuple):
    """What the fixed cameras see of the static geoms, drawn once per episode by `render_static`."""

    depth: jax.Array  # float32 [F, H, W] per fixed camera (spec.fixed_cams); spec.zfar where no static geom
    segmentation: jax.Array  # int32 [F, H, W] the static geom hit; -1 where none


class Frames(NamedTuple):
    rgb: jax.Array           # uint8 [C, H, W, 3]
    depth: jax.Array         # float32 [C, H, W] z-depth in metres; spec.zfar where nothing is hit
    segmentation: jax.Array  # int32 [C, H, W] model geom id of the hit; -1 for background


def _resolve_cull(cull: str | None) -> str:
    """`cull`, else ARVLA_RENDER_CULL, else the backend's default (make_render_spec); checked."""
    from_env = cull is None and bool(os.environ.get("ARVLA_RENDER_CULL"))
    if cull is None:
        cull = os.environ.get("ARVLA_RENDER_CULL") or ("none" if jax.default_backend() == "gpu" else "strips_seq")
    if cull not in CULLS:
        where = "ARVLA_RENDER_CULL=" if from_env else "cull "
        raise ArvlaError(f"unknown {where}{cull!r}; valid culls: {', '.join(CULLS)}")
    return cull


def _read_cameras(m: mujoco.MjModel, cameras: Sequence[str]) -> tuple[list[int], list[float]]:
    """The ids and vertical fields of view of the named cameras; clear errors for any the renderer can't draw."""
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
    return cam_ids, fovy


def _drawn_geoms(m: mujoco.MjModel) -> tuple[np.ndarray, tuple[int, ...]]:
    """Each geom's colour (its material's where the geom keeps MuJoCo's default) and the geoms drawn."""
    rgba = np.array(m.geom_rgba, dtype=np.float64)
    for g in range(m.ngeom):
        matid = int(m.geom_matid[g])
        if matid >= 0 and np.allclose(rgba[g], _MJ_DEFAULT_RGBA):
            rgba[g] = m.mat_rgba[matid]
    drawn = tuple(g for g in range(m.ngeom)
                  if int(m.geom_type[g]) in SUPPORTED_TYPES and int(m.geom_group[g]) in _DRAWN_GROUPS
                  and rgba[g, 3] > 0.0)
    return rgba, drawn


def _resolve_static_cache(static_cache: bool | None) -> bool:
    """`static_cache` as given, else ARVLA_RENDER_STATIC ("0" / "1"), else on on CPU and off on GPU."""
    if static_cache is not None:
        return bool(static_cache)
    flag = os.environ.get("ARVLA_RENDER_STATIC") or ("0" if jax.default_backend() == "gpu" else "1")
    if flag not in ("0", "1"):
        raise ArvlaError(f"ARVLA_RENDER_STATIC must be 0 or 1, got {flag!r}")
    return flag == "1"


def make_render_spec(
    mj_model: mujoco.MjModel,
    cameras: Sequence[str],
    height: int = 128,
    width: int = 128,
    headlight: float = 0.2,
    geom_loop: str = "scan",
    scan_unroll: int | None = None,
    cull: str | None = None,
    cull_tile: int = 16,
    static_cache: bool | None = None,
) -> RenderSpec:
    """Reads geoms and cameras from `mj_model` (host side). `cameras` are camera names.

    headlight: diffuse strength of a light at the camera. geom_loop: how the per-ray loop over
    geoms is built: "scan" (one lax.scan per geom type, `scan_unroll` geoms per step; compiles
    fast) or "unroll" (a Python loop over every drawn geom, one long fused chain). scan_unroll
    None picks by the default JAX backend: 4 on GPU (about 30% faster than 1 on an H200 at 4096
    worlds), 1 elsewhere (on a 2-core CPU unrolling gained nothing reliable and compiles slower).
    cull: which geoms each ray meets (envs.render_cull; the same images, see there): "none" all,
    "frustum" those whose bounding sphere meets the camera's view, "strips" / "strips_seq" those
    whose projected bounds cover the ray's strip of `cull_tile` rows (geom_loop: "none" only).
    None: the environment variable ARVLA_RENDER_CULL when set (the test suite sets "none": the same
    images, tested against every mode in tests/test_render_cull.py, with 10-15 s less compile per
    renderer), else "strips_seq" on CPU (2.7-3.3x "none" on a suite scene), "none" on GPU (not measured).
    static_cache: whether the cameras that never move (fixed mode, on a body welded to the world) take
    the geoms that never move from a `StaticLayer` drawn once per episode (`render_static`; the env
    does this at reset) and draw only the rest per step, the same images (tests/test_render_static.py).
    None: ARVLA_RENDER_STATIC ("0" or "1") when set (the test suite sets "0", for compile time), else
    on on CPU and off on GPU (not measured there).
    """
    if scan_unroll is None:
        scan_unroll = 4 if jax.default_backend() == "gpu" else 1
    if geom_loop not in GEOM_LOOPS:
        raise ArvlaError(f"unknown geom_loop {geom_loop!r}; valid geom_loops: {', '.join(GEOM_LOOPS)}")
    cull = _resolve_cull(cull)
    if cull_tile < 1 or scan_unroll < 1:
        raise ArvlaError(f"cull_tile and scan_unroll must be >= 1, got {cull_tile} and {scan_unroll}")
    if height < 1 or width < 1:
        raise ArvlaError(f"image size must be positive, got height={height}, width={width}")
    m = mj_model
    cam_ids, fovy = _read_cameras(m, cameras)

    rgba, drawn = _drawn_geoms(m)
    static_cache = _resolve_static_cache(static_cache)
    static = tuple(g for g in drawn if _never_moves(m, int(m.geom_bodyid[g])))
    fixed_cams = tuple(i for i, cid in enumerate(cam_ids)
                       if int(m.cam_mode[cid]) == int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
                       and _never_moves(m, int(m.cam_bodyid[cid])))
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
        cull=cull,
        cull_tile=int(cull_tile),
        static=static,
        fixed_cams=fixed_cams,
        static_cache=bool(static_cache) and bool(static) and bool(fixed_cams),
    )


def _never_moves(m: mujoco.MjModel, body: int) -> bool:
    """Whether `body` is welded to the world: no joint and no mocap body on its way up to it."""
    while body != 0:
        if int(m.body_jntnum[body]) > 0 or int(m.body_mocapid[body]) >= 0:
            return False
        body = int(m.body_parentid[body])
    return True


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




# --- one camera ------------------------------------------------------------------------------


def _pixel_grid(spec: RenderSpec):
    """Camera-frame ray directions (u, v, -1) as u [C, 1, W], v [C, H, 1]; row 0 is the top."""
    u, v = pixel_grid(spec.cam_fovy, spec.height, spec.width, spec.height, spec.width)
    return jnp.asarray(u), jnp.asarray(v)


def _by_type(spec, ids=None) -> dict[int, list[int]]:
    """Geom ids `ids` (default: the drawn ones) grouped by type, groups in order of first
    appearance, ids ascending."""
    by_type: dict[int, list[int]] = {}
    for g in spec.drawn if ids is None else ids:
        by_type.setdefault(spec.geom_type[g], []).append(g)
    return by_type


def _no_hits(spec):
    """The (depth, geom id) carry before any geom: spec.zfar and -1 everywhere, [H, W]."""
    H, W = spec.height, spec.width
    return jnp.full((H, W), spec.zfar, jnp.float32), jnp.full((H, W), -1, jnp.int32)


def _nearest_hits(spec, geoms, u, v, ids, carry):
    """(depth [H, W], geom id [H, W]): the geoms `ids` tested against every ray, on top of `carry`."""
    origin_local, cam_to_local, geom_size = geoms

    def ray_dir(M):
        return tuple(u * M[i, 0] + v * M[i, 1] - M[i, 2] for i in range(3))  # 3 x [H, W]

    dd = u * u + v * v + 1.0   # |d|^2 is the same in every geom's frame  [H, W]
    inv_dd = 1.0 / dd

    def update(carry, t, gid):
        t_best, id_best = carry
        better = (t > spec.znear) & (t < t_best)
        return jnp.where(better, t, t_best), jnp.where(better, gid, id_best)

    if spec.geom_loop == "unroll":
        for g in ids:
            hit = HIT[spec.geom_type[g]]
            o = tuple(origin_local[g, i] for i in range(3))
            t = hit(o, ray_dir(cam_to_local[g]), spec.geom_size[g], dd, inv_dd)
            carry = update(carry, t, jnp.int32(g))
        return carry
    for gtype, group in _by_type(spec, ids).items():
        carry = scan_group(HIT[gtype], (u, v, dd, inv_dd), geoms, carry, group, spec.znear, spec.scan_unroll)
    return carry


def _hits(spec, geom_pos, geom_mat, cam_pos, cam_mat, u, v, tiles, ids, carry):
    """One camera's nearest hits of the geoms `ids` on top of `carry` (depth, geom id [H, W]), and
    the per-geom camera frames the shading reuses: ((depth, seg), geoms)."""
    geom_size = jnp.asarray(np.array(spec.geom_size, np.float32).reshape(spec.ngeom, 3))
    # Per geom: camera origin and the camera-to-local rotation, so that a ray's local direction is
    # M @ (u, v, -1): nine multiply-adds per ray and geom, with no [G, H*W] array anywhere.
    origin_local = jnp.einsum("gji,gj->gi", geom_mat, cam_pos[None, :] - geom_pos)  # [G, 3]
    cam_to_local = jnp.einsum("gji,jk->gik", geom_mat, cam_mat)                    # [G, 3, 3]
    geoms = (origin_local, cam_to_local, geom_size)
    if tiles is None:
        return _nearest_hits(spec, geoms, u, v, ids, carry), geoms
    dd = u * u + v * v + 1.0
    image_rays = (u, v, dd, 1.0 / dd)
    return render_cull.nearest_hits(spec, _by_type(spec, ids), geoms, geom_pos, cam_pos, cam_mat, tiles,
                                    image_rays, carry), geoms


def _render_camera(spec, geom_pos, geom_mat, cam_pos, cam_mat, u, v, tiles, params, ids=None, carry=None):
    """One camera: cam_pos [3], cam_mat [3, 3] (camera-to-world), u [1, W], v [H, 1];
    tiles: this camera's (u, v, bounds) of render_cull.tile_rays, or None without culling;
    ids: the geoms to draw (default: every drawn geom) over `carry` (default: nothing hit)."""
    ids = spec.drawn if ids is None else ids
    carry = _no_hits(spec) if carry is None else carry
    (depth, seg), geoms = _hits(spec, geom_pos, geom_mat, cam_pos, cam_mat, u, v, tiles, ids, carry)
    return _shade(spec, depth, seg, geoms, geom_mat, u, v, params)


def _shade(spec, depth, seg, geoms, geom_mat, u, v, params):
    """(rgb, depth, seg) of one camera from its nearest hits: local hit point -> local normal -> Lambert,
    once per pixel from the winning geom.

    The winning geom's numbers reach each pixel as one scalar gather per component
    (`batching.take_rows` of a [G] column: plain gathers under vmap, and [H, W] arrays that the
    elementwise math reads contiguously), and on the CPU the shade is materialised before the three
    colour channels are drawn from it (else XLA recomputes it per channel): on libero_spatial/0 (16 worlds
    x 2 cameras, 128x128) that took this function from 23-29 ms to 7 ms on the 2-core CPU, with the
    same float operations per pixel and so the same images."""
    H, W = spec.height, spec.width
    origin_local, cam_to_local, geom_size = geoms
    gid = jnp.maximum(seg, 0)

    def per_pixel(column):  # [G] -> [H, W], the winning geom's value
        return take_rows(column, gid)

    M = [[per_pixel(cam_to_local[:, i, j]) for j in range(3)] for i in range(3)]
    o = [per_pixel(origin_local[:, i]) for i in range(3)]
    sz = tuple(per_pixel(geom_size[:, i]) for i in range(3))
    d = tuple(u * M[i][0] + v * M[i][1] - M[i][2] for i in range(3))
    p = tuple(o[i] + depth * d[i] for i in range(3))
    gtype_px = jnp.asarray(np.array(spec.geom_type, np.int32))[gid]
    n = [jnp.zeros((H, W), jnp.float32)] * 3
    for gtype in _by_type(spec):
        n_t = normal_local(gtype, p, sz)
        is_t = gtype_px == gtype
        n = [jnp.where(is_t, n_t[i], n[i]) for i in range(3)]
    n_len = jnp.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) + 1e-12
    d_len = jnp.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    cos_view = -(n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) / (n_len * d_len)
    facing = jnp.where(cos_view < 0.0, -1.0, 1.0)   # planes are seen from both sides
    light = params.light_dir / (jnp.linalg.norm(params.light_dir) + 1e-12)
    light_geom = jnp.einsum("gji,j->gi", geom_mat, light)   # [G, 3] in each geom's frame
    light_local = [per_pixel(light_geom[:, i]) for i in range(3)]
    cos_light = -facing * (n[0] * light_local[0] + n[1] * light_local[1] + n[2] * light_local[2]) / n_len
    shade = (params.ambient + params.light_intensity * jnp.maximum(cos_light, 0.0)
             + spec.headlight * jnp.abs(cos_view))
    shade = materialise_on_cpu(jnp.clip(shade, 0.0, 1.0))
    colour = take_rows(params.geom_rgba[:, :3], gid) * shade[..., None]   # [H, W, 3]
    colour = jnp.where((seg >= 0)[..., None], colour, params.background.astype(jnp.float32))
    rgb = jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    return rgb, depth, seg


def _world_inputs(spec, geom_xpos, geom_xmat, cam_xpos, cam_xmat, params):
    """Checked float32 geom poses, the rendered cameras' poses (with the params' pose offsets) and
    the params: (geom_pos [G, 3], geom_mat [G, 3, 3], cam_pos [C, 3], cam_mat [C, 3, 3], params)."""
    G = spec.ngeom
    if geom_xpos.shape[-2:] != (G, 3):
        raise ArvlaError(f"geom_xpos must be [{G}, 3] for this spec, got {tuple(geom_xpos.shape)}")
    geom_pos = jnp.asarray(geom_xpos, jnp.float32)
    geom_mat = jnp.asarray(geom_xmat, jnp.float32).reshape(G, 3, 3)
    cam_idx = np.asarray(spec.cam_ids, np.int32)
    cam_pos = jnp.asarray(cam_xpos, jnp.float32).reshape(-1, 3)[cam_idx]
    cam_mat = jnp.asarray(cam_xmat, jnp.float32).reshape(-1, 3, 3)[cam_idx]
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params)
    if params.cam_offset_pos is not None:  # pose perturbation, in each camera's own frame
        cam_pos = cam_pos + jnp.einsum("cij,cj->ci", cam_mat, params.cam_offset_pos)
    if params.cam_offset_rot is not None:
        cam_mat = jnp.einsum("cij,cjk->cik", cam_mat, params.cam_offset_rot)
    return geom_pos, geom_mat, cam_pos, cam_mat, params


def _rays(spec):
    """The rendered cameras' ray grids: (u [C, 1, W], v [C, H, 1], tiles of render_cull.tile_rays or None)."""
    u, v = _pixel_grid(spec)
    return u, v, None if spec.cull == "none" else render_cull.tile_rays(spec)


def render(spec: RenderSpec, geom_xpos, geom_xmat, cam_xpos, cam_xmat, params: RenderParams,
           static: StaticLayer | None = None) -> Frames:
    """Renders the cameras of `spec` for one world.

    geom_xpos [G, 3], geom_xmat [G, 3, 3] or [G, 9] (world, as in mjx.Data / MjData);
    cam_xpos [ncam, 3], cam_xmat [ncam, 3, 3] or [ncam, 9] for ALL model cameras; `static`: this
    world's `render_static` with the same params (with spec.static_cache, the fixed cameras then
    draw only the geoms that move over it; without it, or None, every camera draws every geom).
    Returns Frames with rgb uint8 [C, H, W, 3], depth float32 [C, H, W], segmentation int32 [C, H, W].
    """
    geom_pos, geom_mat, cam_pos, cam_mat, params = _world_inputs(spec, geom_xpos, geom_xmat, cam_xpos,
                                                                 cam_xmat, params)
    u, v, tiles = _rays(spec)
    if static is None or not spec.static_cache:
        def one(cp, cm, cu, cv, ct):
            return _render_camera(spec, geom_pos, geom_mat, cp, cm, cu, cv, ct, params)

        rgb, depth, seg = jax.vmap(one)(cam_pos, cam_mat, u, v, tiles)
        return Frames(rgb=rgb, depth=depth, segmentation=seg)
    moving = tuple(g for g in spec.drawn if g not in set(spec.static))
    frames = []
    for c in range(len(spec.cam_ids)):  # per camera: its own geoms, so no vmap over cameras
        tile = None if tiles is None else tuple(t[c] for t in tiles)
        if c in spec.fixed_cams:
            f = spec.fixed_cams.index(c)
            ids, carry = moving, (static.depth[f], static.segmentation[f])
        else:
            ids, carry = spec.drawn, None
        frames.append(_render_camera(spec, geom_pos, geom_mat, cam_pos[c], cam_mat[c], u[c], v[c], tile, params,
                                     ids, carry))
    rgb, depth, seg = (jnp.stack(x) for x in zip(*frames))
    return Frames(rgb=rgb, depth=depth, segmentation=seg)


def render_static(spec: RenderSpec, geom_xpos, geom_xmat, cam_xpos, cam_xmat, params: RenderParams) -> StaticLayer:
    """The static geoms as each fixed camera sees them, for `render(..., static=)`: once per episode
    (the geoms and cameras it covers never move, and the params are the episode's). Arguments as
    `render`; an empty layer ([0, H, W]) when the spec has no static cache."""
    if not spec.static_cache:
        H, W = spec.height, spec.width
        return StaticLayer(jnp.zeros((0, H, W), jnp.float32), jnp.zeros((0, H, W), jnp.int32))
    geom_pos, geom_mat, cam_pos, cam_mat, _ = _world_inputs(spec, geom_xpos, geom_xmat, cam_xpos, cam_xmat, params)
    u, v, tiles = _rays(spec)
    layers = []
    for c in spec.fixed_cams:
        tile = None if tiles is None else tuple(t[c] for t in tiles)
        layers.append(_hits(spec, geom_pos, geom_mat, cam_pos[c], cam_mat[c], u[c], v[c], tile, spec.static,
                            _no_hits(spec))[0])
    depth, seg = (jnp.stack(x) for x in zip(*layers))
    return StaticLayer(depth=depth, segmentation=seg)
