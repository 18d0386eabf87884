"""Banded dynamic time warping (DTW) between multivariate trajectories, in JAX: the distance
that the spectral bank (arvla_jax/spectral.py) builds its affinity from.

`dtw_distance` is exact dynamic time warping restricted to a Sakoe-Chiba band, on
multivariate frames. With valid lengths n (x) and m (y) and radius r, cell (i, j) is in the band iff

    -(r + max(0, n - m))  <=  j - i  <=  r + max(0, m - n)

i.e. the usual |i - j| <= r around the main diagonal, widened on the longer sequence's side by the
length difference so that the end cell (n-1, m-1) is always inside and a path always exists. The
band is the same with x and y swapped, so the distance is symmetric. It is the band of
`dtaidistance` with `window = r + 1` (there `window=1` means the diagonal only). With
r >= max(n, m) - 1 the band is the whole matrix: unconstrained DTW.

Frame costs (`cost=`): "euclidean" sums ||x_i - y_j||_2 along the path (the classic multivariate
DTW, and what `fastdtw(x, y, dist=euclidean)` approximates); "sqeuclidean_sqrt" is the square root
of the summed squared Euclidean costs, which is what `dtaidistance.dtw_ndim.distance` returns by
default (`inner_dist="squared euclidean"`); "cityblock" sums L1 costs, which is what `fastdtw` uses
for multivariate input when no `dist` is given. The paper (FastDTW, Salvador & Chan 2007) names no
frame cost; its DTW is a sum of frame costs along the path, so the default here is "euclidean".

FastDTW is a different algorithm: it approximates *unconstrained* DTW by solving it on a pyramid of
2x-coarsened series and refining the coarse path, and its `radius` is the width of the refinement
window around the projected path, not a Sakoe-Chiba band. The exact banded DTW computed here
minimises over a subset of the warping paths, so it is an upper bound on unconstrained DTW and equal
to it whenever an optimal unconstrained path stays inside the band. FastDTW's value is also an
upper bound on unconstrained DTW (any path it returns is a valid path), but neither of the two
bounds the other in general. "Radius 10" in the paper is therefore read here as a band half-width.

Two recurrences compute the same table (`method=`), both a `lax.scan` holding only the band:
"rows" scans the n rows; the horizontal dependency inside a row is removed with a prefix sum and a
cumulative min, D[i, j] = S_j + min_{k<=j} (a_k - S_k) with S the row's running cost and
a_k = c_ik + min(D[i-1, k-1], D[i-1, k]). "wavefront" scans the n + m - 1 anti-diagonals, each a
vector of the band's cells with one parity of j - i. The band's storage is static: 2r + 1 cells
plus the largest length difference allowed, `max_len_diff` (see `dtw_distance`). Measured on a
shared 2-core CPU for all 4950 pairs of 100 trajectories of 300 x 7 frames, radius 10, the
wavefront took 0.3-0.5 s and the rows scan 0.9-1.2 s (its two prefix scans per row cost more than
twice the steps save), so "wavefront" is the default; benchmarks/bench_dtw.py measures both. The
two agree to 1e-6 relative; the rows' prefix sums lose at most float32 eps times a row's cost sum.
Unequal lengths widen the band itself (by |n - m|) and, under jit, the storage of every pair (by
max_len_diff): 100 demos of 240-300 frames (max_len_diff 58) took about 3 s on that CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from envs.errors import ArvlaError

DTW_COSTS = ("euclidean", "sqeuclidean_sqrt", "cityblock")
DTW_METHODS = ("wavefront", "rows")


def _frame_cost(a, b, cost: str):
    """Cost between frames a [..., d, P] and b [..., d, P] -> [..., P] (before the final sqrt)."""
    diff = a - b
    if cost == "euclidean":
        return jnp.sqrt(jnp.sum(diff * diff, axis=-2))
    if cost == "sqeuclidean_sqrt":
        return jnp.sum(diff * diff, axis=-2)
    return jnp.sum(jnp.abs(diff), axis=-2)  # cityblock


def check_dtw_args(radius, cost, method, max_len_diff):
    """ArvlaError unless the static DTW arguments are valid (max_len_diff may be None)."""
    if isinstance(radius, bool) or not isinstance(radius, (int, np.integer)) or radius < 0:
        raise ArvlaError(f"radius must be a Python int >= 0 (band half-width in frames), got {radius!r}")
    if cost not in DTW_COSTS:
        raise ArvlaError(f"unknown DTW cost {cost!r}; valid costs: {', '.join(DTW_COSTS)}")
    if method not in DTW_METHODS:
        raise ArvlaError(f"unknown DTW method {method!r}; valid methods: {', '.join(DTW_METHODS)}")
    if max_len_diff is not None and (
        isinstance(max_len_diff, bool) or not isinstance(max_len_diff, (int, np.integer)) or max_len_diff < 0
    ):
        raise ArvlaError(f"max_len_diff must be None or a Python int >= 0, got {max_len_diff!r}")


def _check_traj(name, x, mask):
    if x.ndim != 2:
        raise ArvlaError(f"{name} must be [T, d], got shape {tuple(x.shape)}")
    if x.shape[0] == 0:
        raise ArvlaError(f"{name} has no frames (shape {tuple(x.shape)})")
    if mask is not None and tuple(np.shape(mask)) != (x.shape[0],):
        raise ArvlaError(f"mask for {name} must be [{x.shape[0]}], got shape {tuple(np.shape(mask))}")


def compact_frames(x, mask):
    """Valid frames of x [T, d] moved to the front, in order, and their count -> ([T, d], int32 [])."""
    if mask is None:
        return x, jnp.int32(x.shape[0])
    mask = jnp.asarray(mask, bool)
    order = jnp.argsort(~mask, stable=True)  # valid first, each group in time order
    return x[order], jnp.sum(mask, dtype=jnp.int32)


def _band_storage(t1: int, t2: int, radius: int, max_len_diff: int):
    """Static range [kl, kh] of offsets k = j - i that the band can ever reach."""
    half = radius + max_len_diff
    return -min(t1 - 1, half), min(t2 - 1, half)


# The two recurrences below work on P pairs at once with the pair axis last (x [T1, d, P],
# y [T2, d, P], lengths [P], band state [W, P]): every step's arithmetic then vectorises over
# pairs. On CPU this ran 2.8x faster than vmapping a one-pair scan, whose batch axis comes first.


def _dtw_rows(x, y, n, m, lo, hi, kl, kh, cost):
    t1, n_pairs = x.shape[0], x.shape[2]
    width = kh - kl + 1
    offs = jnp.arange(kl, kh + 1)[:, None]  # [W, 1], k = j - i of each stored cell
    in_band = (offs >= lo) & (offs <= hi)  # [W, P]
    # row j of y sits at j - kl; the tail pad keeps every row's window inside (no clamped start)
    y_pad = jnp.pad(y, ((-kl, kh + max(0, t1 - y.shape[0])), (0, 0), (0, 0)))
    inf1 = jnp.full((1, n_pairs), jnp.inf, x.dtype)
    end = jnp.clip(m - n - kl, 0, width - 1)[None]  # [1, P]

    def row(carry, inputs):
        prev, out = carry  # prev[k - kl] = D[i-1, i-1+k]
        i, x_i = inputs
        j = i + offs
        valid = in_band & (j >= 0) & (j < m) & (i < n)
        c = _frame_cost(x_i, lax.dynamic_slice_in_dim(y_pad, i, width), cost)  # [W, P]
        up = jnp.concatenate([prev[1:], inf1])  # D[i-1, j]
        a = jnp.where(valid, c + jnp.minimum(prev, up), jnp.inf)  # best entry into (i, j) from row i-1
        # lax.cumsum/cummin lower to an O(W^2) reduce_window on CPU; the scan is O(W log W)
        run = lax.associative_scan(jnp.add, jnp.where(valid, c, 0.0), axis=0)
        cur = jnp.where(valid, run + lax.associative_scan(jnp.minimum, a - run, axis=0), jnp.inf)
        out = jnp.where(i == n - 1, jnp.take_along_axis(cur, end, 0)[0], out)
        return (cur, out), None

    init = jnp.full((width, n_pairs), jnp.inf, x.dtype).at[-kl].set(0.0)  # D[-1, -1] = 0
    out = jnp.full((n_pairs,), jnp.inf, x.dtype)
    (_, out), _ = lax.scan(row, (init, out), (jnp.arange(t1), x))
    return out


def _dtw_wavefront(x, y, n, m, lo, hi, kl, kh, cost):
    t1, t2, n_pairs = x.shape[0], y.shape[0], x.shape[2]
    steps = t1 + t2 - 1
    width = (kh - kl) // 2 + 1
    p = jnp.arange(width)[:, None]  # [W, 1]
    inf1 = jnp.full((1, n_pairs), jnp.inf, x.dtype)
    # cell p of diagonal s is (i0 - p, j0 + p): x read backwards, y forwards, both as one
    # contiguous window; i0 and j0 are monotone in s, so the pads come from the end diagonals
    ends = [0, min(1, steps - 1), max(steps - 2, 0), steps - 1]
    i0s = [(s - kl - (s - kl) % 2) // 2 for s in ends]
    j0s = [(s + kl + (s - kl) % 2) // 2 for s in ends]
    x_front = max(0, max(i0s) - (t1 - 1))
    y_front = max(0, -min(j0s))
    x_rev = jnp.pad(x[::-1], ((x_front, max(0, width - 1 - min(i0s))), (0, 0), (0, 0)))
    y_pad = jnp.pad(y, ((y_front, max(0, max(j0s) + width - t2)), (0, 0), (0, 0)))

    def diagonal(carry, s):
        prev2, prev1, out = carry  # anti-diagonals s-2 and s-1, [W, P]
        par = (s - kl) % 2
        k = kl + par + 2 * p  # offsets j - i with the parity of s
        i0, j0 = (s - kl - par) // 2, (s + kl + par) // 2
        i, j = i0 - p, j0 + p
        valid = (k <= kh) & (k >= lo) & (k <= hi) & (i >= 0) & (i < n) & (j >= 0) & (j < m)
        x_win = lax.dynamic_slice_in_dim(x_rev, t1 - 1 - i0 + x_front, width)
        y_win = lax.dynamic_slice_in_dim(y_pad, j0 + y_front, width)
        c = _frame_cost(x_win, y_win, cost)  # [W, P]
        # on diagonal s-1, offsets k-1 and k+1 sit at p-1, p (par 0) or p, p+1 (par 1)
        side = jnp.where(par == 0, jnp.concatenate([inf1, prev1[:-1]]), jnp.concatenate([prev1[1:], inf1]))
        cur = jnp.where(valid, c + jnp.minimum(prev2, jnp.minimum(prev1, side)), jnp.inf)
        p_end = jnp.clip((m - n - kl - par) // 2, 0, width - 1)[None]
        out = jnp.where(s == n + m - 2, jnp.take_along_axis(cur, p_end, 0)[0], out)
        return (prev1, cur, out), None

    par0 = (-kl) % 2
    prev2 = jnp.full((width, n_pairs), jnp.inf, x.dtype).at[(-kl - par0) // 2].set(0.0)  # D[-1, -1] = 0
    prev1 = jnp.full((width, n_pairs), jnp.inf, x.dtype)
    out = jnp.full((n_pairs,), jnp.inf, x.dtype)
    (_, _, out), _ = lax.scan(diagonal, (prev2, prev1, out), jnp.arange(steps))
    return out


def _dtw_batch(x, y, n, m, radius, cost, method, max_len_diff):
    """Banded DTW of the first n[p] frames of x[:, :, p] and the first m[p] of y[:, :, p]:
    x [T1, d, P], y [T2, d, P], n, m int32 [P] -> [P]."""
    kl, kh = _band_storage(x.shape[0], y.shape[0], radius, max_len_diff)
    lo = -(radius + jnp.maximum(0, n - m))
    hi = radius + jnp.maximum(0, m - n)
    fn = _dtw_rows if method == "rows" else _dtw_wavefront
    total = fn(x, y, n, m, lo, hi, kl, kh, cost)
    if cost == "sqeuclidean_sqrt":
        total = jnp.sqrt(total)
    undefined = (n < 1) | (m < 1) | (jnp.abs(n - m) > max_len_diff)
    return jnp.where(undefined, jnp.nan, total)


def float_dtype(*arrays):
    """The floating dtype computations on `arrays` run in: float32, or float64 under x64."""
    return jnp.promote_types(jnp.result_type(*arrays), jnp.float32)


def dtw_distance(
    x,
    y,
    mask_x=None,
    mask_y=None,
    radius: int = 10,
    cost: str = "euclidean",
    method: str = "wavefront",
    max_len_diff: int | None = None,
):
    """Exact Sakoe-Chiba-banded DTW between the valid frames of x [T1, d] and y [T2, d] -> [].

    mask_x [T1], mask_y [T2] (bool, None = all valid) mark the valid frames; padded frames are
    dropped wherever they sit and the valid ones keep their order, so the result is the distance
    between the two unpadded sequences. `radius`, `cost`, `method`, `max_len_diff` are static.

    `max_len_diff` bounds |n - m| for the valid lengths and sets the band's static storage
    (2 radius + 1 + max_len_diff cells per row or anti-diagonal). None: exactly |T1 - T2| without
    masks, the padded bound max(T1, T2) - 1 with masks (always correct, but then the work is that
    of the full table). A pair whose length difference exceeds it, or an empty sequence, gives NaN.
    float32 unless the inputs are float64 under jax_enable_x64.
    """
    check_dtw_args(radius, cost, method, max_len_diff)
    x, y = jnp.asarray(x), jnp.asarray(y)
    _check_traj("x", x, mask_x)
    _check_traj("y", y, mask_y)
    if x.shape[1] != y.shape[1]:
        raise ArvlaError(f"x and y need the same frame size d, got x {tuple(x.shape)} and y {tuple(y.shape)}")
    dtype = float_dtype(x, y)
    if max_len_diff is None:
        masked = mask_x is not None or mask_y is not None
        max_len_diff = max(x.shape[0], y.shape[0]) - 1 if masked else abs(x.shape[0] - y.shape[0])
    x, n = compact_frames(x.astype(dtype), mask_x)
    y, m = compact_frames(y.astype(dtype), mask_y)
    return _dtw_batch(x[:, :, None], y[:, :, None], n[None], m[None], radius, cost, method, max_len_diff)[0]


def pairwise_dtw(
    trajs,
    masks=None,
    radius: int = 10,
    cost: str = "euclidean",
    method: str = "wavefront",
    max_len_diff: int | None = None,
    batch_size: int | None = None,
):
    """All-pairs banded DTW of trajs [N, T, d] with masks [N, T] (None = all valid) -> [N, N].

    Only the N (N - 1) / 2 pairs i < j are computed, all at once (batched along a trailing pair
    axis) or `lax.map`ped over chunks of `batch_size` pairs to bound memory, then mirrored: the
    result is exactly symmetric with a zero diagonal. Other arguments as in `dtw_distance`;
    without masks all lengths are T and max_len_diff defaults to 0.
    """
    check_dtw_args(radius, cost, method, max_len_diff)
    if batch_size is not None and (
        isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1
    ):
        raise ArvlaError(f"batch_size must be None or an int >= 1, got {batch_size!r}")
    trajs = jnp.asarray(trajs)
    if trajs.ndim != 3 or trajs.shape[1] == 0:
        raise ArvlaError(f"trajs must be [N, T, d] with T >= 1, got shape {tuple(trajs.shape)}")
    n_traj, t = trajs.shape[:2]
    if masks is not None and tuple(np.shape(masks)) != (n_traj, t):
        raise ArvlaError(f"masks must be [{n_traj}, {t}] like trajs, got shape {tuple(np.shape(masks))}")
    if max_len_diff is None:
        max_len_diff = 0 if masks is None else t - 1
    trajs = trajs.astype(float_dtype(trajs))
    if masks is None:
        lengths = jnp.full((n_traj,), t, jnp.int32)
    else:
        trajs, lengths = jax.vmap(compact_frames)(trajs, jnp.asarray(masks, bool))
    rows, cols = np.triu_indices(n_traj, 1)
    if rows.size == 0:
        return jnp.zeros((n_traj, n_traj), trajs.dtype)
    frames = jnp.transpose(trajs, (1, 2, 0))  # [T, d, N]

    def pairs(a, b):  # a, b int32 [P] -> [P]
        return _dtw_batch(frames[:, :, a], frames[:, :, b], lengths[a], lengths[b], radius, cost, method, max_len_diff)

    if batch_size is None or batch_size >= rows.size:
        vals = pairs(jnp.asarray(rows, jnp.int32), jnp.asarray(cols, jnp.int32))
    else:
        n_chunks = -(-rows.size // batch_size)
        fill = n_chunks * batch_size - rows.size  # padded with copies of pair (0, 1), dropped below
        a = np.concatenate([rows, np.zeros(fill, rows.dtype)]).reshape(n_chunks, batch_size)
        b = np.concatenate([cols, np.ones(fill, cols.dtype)]).reshape(n_chunks, batch_size)
        vals = lax.map(lambda ab: pairs(ab[0], ab[1]), jnp.asarray(np.stack([a, b], 1), jnp.int32))
        vals = vals.reshape(-1)[: rows.size]
    dist = jnp.zeros((n_traj, n_traj), vals.dtype)
    return dist.at[rows, cols].set(vals).at[cols, rows].set(vals)
