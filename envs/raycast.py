"""Ray / primitive intersection and surface normals for envs.render, in each geom's local frame.

A ray is o + t d with o a tuple of three arrays broadcastable to the ray grid (one origin per
camera and geom) and d a tuple of three arrays of the ray grid. d is NOT normalised: its
camera-frame z is -1, so t is the z-depth directly. Each `_HIT` function returns t of the entry
point, +inf on a miss. `bounding_radius` gives a sphere about the geom's origin that holds every
point these functions can report, and `half_extents` a box about it that does; envs.render_cull
culls with both.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.batching import batched_like

PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
SUPPORTED_TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)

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


HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule,
        ELLIPSOID: _hit_ellipsoid, CYLINDER: _hit_cylinder, BOX: _hit_box}


def normal_local(gtype: int, p, size):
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


def bounding_radius(gtype: int, size) -> float:
    """Radius of a sphere about the geom's origin holding the whole geom, metres; inf for a plane
    that is infinite along either axis."""
    s = [float(x) for x in size]
    if gtype == PLANE:
        return float(np.hypot(s[0], s[1])) if s[0] > 0.0 and s[1] > 0.0 else float("inf")
    if gtype == SPHERE:
        return s[0]
    if gtype == CAPSULE:
        return s[0] + s[1]
    if gtype == ELLIPSOID:
        return max(s)
    if gtype == CYLINDER:
        return float(np.hypot(s[0], s[1]))
    if gtype == BOX:
        return float(np.linalg.norm(s))
    raise AssertionError(gtype)


def half_extents(gtype: int, size) -> tuple[float, float, float]:
    """Half-extents of the box about the geom's origin, along its local axes, that holds the whole
    geom, metres; inf along an axis on which a plane is infinite."""
    s = [float(x) for x in size]
    if gtype == PLANE:
        return (s[0] if s[0] > 0.0 else float("inf"), s[1] if s[1] > 0.0 else float("inf"), 0.0)
    if gtype == SPHERE:
        return (s[0], s[0], s[0])
    if gtype == CAPSULE:
        return (s[0], s[0], s[0] + s[1])
    if gtype == CYLINDER:
        return (s[0], s[0], s[1])
    if gtype in (ELLIPSOID, BOX):
        return (s[0], s[1], s[2])
    raise AssertionError(gtype)


def pixel_grid(fovy_deg, height: int, width: int, n_rows: int, n_cols: int):
    """Camera-frame ray directions (u, v, -1) as u [C, 1, n_cols], v [C, n_rows, 1] (NumPy float32)
    for cameras of vertical field of view `fovy_deg` [C] and an image of height x width pixels;
    row 0 is the top. n_rows >= height and n_cols >= width extend the grid past the image with the
    same spacing (the padding of a tiled image); the image's own pixels are the same numbers."""
    tan_half = np.tan(np.deg2rad(np.asarray(fovy_deg, np.float64)) / 2.0)[:, None, None]
    aspect = width / height
    cols = (np.arange(n_cols) + 0.5) / width * 2.0 - 1.0
    rows = 1.0 - (np.arange(n_rows) + 0.5) / height * 2.0
    u = (cols[None, None, :] * tan_half * aspect).astype(np.float32)
    v = (rows[None, :, None] * tan_half).astype(np.float32)
    return u, v


def materialise_on_cpu(tree):
    """`tree` as it is, computed once into memory when the default backend is the CPU.

    XLA:CPU otherwise may fuse a value into each of its consumers and recompute it there (the
    renderer's shade into each colour channel: 5.2 instead of 5.6-5.8 ms of shading on
    libero_spatial/0, 16 worlds x 2 cameras, 128x128). The barrier changes no float operation, so
    the images stay the same. Other backends keep their fusion, which was measured (GPU) without it.
    (Inside a while loop's body XLA:CPU drops such barriers before fusion: no use there.)"""
    return jax.lax.optimization_barrier(tree) if jax.default_backend() == "cpu" else tree


def nearest_step(hit, rays, carry, o, M, size, gid, znear):
    """One geom against a grid of rays: keeps, per ray, the nearer of the carried hit and this one.

    rays = (u [1, W], v [H, 1], dd, inv_dd [H, W]); carry = (t_best, id_best) [H, W]; o [3] the
    camera origin and M [3, 3] the camera-to-local rotation in the geom's frame, size [3], gid [].
    The uncull and the culled loops both call this, so they run the same float32 operations.
    """
    u, v, dd, inv_dd = rays
    d = tuple(u * M[i, 0] + v * M[i, 1] - M[i, 2] for i in range(3))   # 3 x [H, W]
    t = hit(tuple(o[i] for i in range(3)), d, tuple(size[i] for i in range(3)), dd, inv_dd)
    t_best, id_best = carry
    better = (t > znear) & (t < t_best)
    return jnp.where(better, t, t_best), jnp.where(better, gid, id_best)


def scan_group(hit, rays, geoms, carry, ids, znear, unroll: int = 1):
    """Every geom of `ids` (one type, ascending) against every ray of `rays`, in one lax.scan.

    geoms = (origin_local [G, 3], cam_to_local [G, 3, 3], geom_size [G, 3]); carry as nearest_step.
    """
    origin_local, cam_to_local, geom_size = geoms
    idx = np.asarray(ids)

    def body(carry, xs):
        o, M, size, gid = xs
        return nearest_step(hit, rays, carry, o, M, size, gid, znear), None

    xs = (origin_local[idx], cam_to_local[idx], geom_size[idx], jnp.asarray(idx, jnp.int32))
    carry = batched_like(carry, origin_local)  # per world once the geoms are (envs.batching)
    carry, _ = jax.lax.scan(body, carry, xs, unroll=min(unroll, len(ids)))
    return carry
