"""Spectral decomposition bank (SpinVLA §3.4): DTW affinity of successful demos, normalised
Laplacian, k* eigen-components, and the projection operator onto demonstrated action patterns.

Stages, each a pure jnp function that a caller may jit (`build_bank` chains them on the host):

    pairwise_dtw -> affinity -> normalized_laplacian -> eigh -> choose_k -> basis -> project

**DTW.** `dtw_distance` is exact dynamic time warping restricted to a Sakoe-Chiba band, on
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

**Affinity.** Eq. (3) as printed: W_ij = s_i s_j exp(-d_ij / (2 sigma^2)) + eps delta_ij, with the
Gaussian applied to d, not d^2, and sigma the median of the non-zero DTW distances between
successful demos. As printed the kernel is not scale invariant: d / (2 sigma^2) ~ 1 / (2 sigma) for a
typical pair, so for DTW distances much larger than 1 (hundreds of 7-D frames) every affinity is
close to 1: W ~ 1 - d / (2 sigma^2), one eigenvalue of the normalised affinity near 1 and the rest
near 0. The cluster structure then survives only in small gaps between Laplacian eigenvalues near 1
(about 1e-3 in the tests, well above float32 rounding, and k* still came out right there).
`kernel="squared"` gives the usual exp(-d^2 / (2 sigma^2)), whose exponent does not depend on the
scale of d.

**k*.** See `choose_k`. **Projection.** See `build_bank`: an orthonormal basis of the span of the
mean demo and k* "eigen-trajectories", time-resampled demos weighted by the leading eigenvectors.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from envs.errors import ArvlaError
from envs.fileio import atomic_write

DTW_COSTS = ("euclidean", "sqeuclidean_sqrt", "cityblock")
DTW_METHODS = ("wavefront", "rows")
KERNELS = ("paper", "squared")
BANK_FORMAT = "arvla-spectral-bank"
BANK_VERSION = 1


# ----------------------------------------------------------------------------- DTW


def _frame_cost(a, b, cost: str):
    """Cost between frames a [..., d, P] and b [..., d, P] -> [..., P] (before the final sqrt)."""
    diff = a - b
    if cost == "euclidean":
        return jnp.sqrt(jnp.sum(diff * diff, axis=-2))
    if cost == "sqeuclidean_sqrt":
        return jnp.sum(diff * diff, axis=-2)
    return jnp.sum(jnp.abs(diff), axis=-2)  # cityblock


def _check_dtw_args(radius, cost, method, max_len_diff):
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


def _compact(x, mask):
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


def _float_dtype(*arrays):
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
    _check_dtw_args(radius, cost, method, max_len_diff)
    x, y = jnp.asarray(x), jnp.asarray(y)
    _check_traj("x", x, mask_x)
    _check_traj("y", y, mask_y)
    if x.shape[1] != y.shape[1]:
        raise ArvlaError(f"x and y need the same frame size d, got x {tuple(x.shape)} and y {tuple(y.shape)}")
    dtype = _float_dtype(x, y)
    if max_len_diff is None:
        masked = mask_x is not None or mask_y is not None
        max_len_diff = max(x.shape[0], y.shape[0]) - 1 if masked else abs(x.shape[0] - y.shape[0])
    x, n = _compact(x.astype(dtype), mask_x)
    y, m = _compact(y.astype(dtype), mask_y)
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
    _check_dtw_args(radius, cost, method, max_len_diff)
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
    trajs = trajs.astype(_float_dtype(trajs))
    if masks is None:
        lengths = jnp.full((n_traj,), t, jnp.int32)
    else:
        trajs, lengths = jax.vmap(_compact)(trajs, jnp.asarray(masks, bool))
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


# ----------------------------------------------------------------------------- affinity, spectrum


def median_bandwidth(dist, success):
    """sigma: the median of the non-zero distances dist [N, N] between pairs i < j that both
    succeeded (success [N] bool) -> []. NaN if there is no such pair."""
    dist = jnp.asarray(dist)
    rows, cols = np.triu_indices(dist.shape[0], 1)
    success = jnp.asarray(success, bool)
    d = dist[rows, cols]
    ok = success[rows] & success[cols] & (d > 0)
    return jnp.nanmedian(jnp.where(ok, d, jnp.nan))


def affinity(dist, success, eps: float = 1e-6, sigma=None, kernel: str = "paper"):
    """Regularised affinity W [N, N] from DTW distances dist [N, N] and success [N] (eq. 3).

    kernel "paper": W_ij = s_i s_j exp(-d_ij / (2 sigma^2)) + eps delta_ij, as eq. (3) is printed;
    "squared": exp(-d_ij^2 / (2 sigma^2)) instead. sigma None: `median_bandwidth(dist, success)`.
    Failed demos get a row and column of zeros plus eps on the diagonal.
    """
    if kernel not in KERNELS:
        raise ArvlaError(f"unknown affinity kernel {kernel!r}; valid kernels: {', '.join(KERNELS)}")
    dist = jnp.asarray(dist)
    if dist.ndim != 2 or dist.shape[0] != dist.shape[1]:
        raise ArvlaError(f"dist must be a square [N, N] matrix, got shape {tuple(dist.shape)}")
    dist = dist.astype(_float_dtype(dist))
    s = jnp.asarray(success, bool).astype(dist.dtype)
    if sigma is None:
        sigma = median_bandwidth(dist, success)
    scaled = dist if kernel == "paper" else dist * dist
    gauss = jnp.exp(-scaled / (2.0 * jnp.square(sigma)))
    return s[:, None] * s[None, :] * gauss + eps * jnp.eye(dist.shape[0], dtype=dist.dtype)


def select_trajectories(key, success, max_n: int = 100):
    """Up to max_n successful demos drawn uniformly without replacement.

    success [N] bool -> (indices [M] int32, valid [M] bool) with M = min(max_n, N) static: the
    chosen successful demos come first in increasing index order, then (valid False) fillers.
    """
    if not isinstance(max_n, (int, np.integer)) or max_n < 1:
        raise ArvlaError(f"max_n must be an int >= 1, got {max_n!r}")
    success = jnp.asarray(success, bool)
    n = success.shape[0]
    m = min(int(max_n), n)
    priority = jnp.where(success, jax.random.uniform(key, (n,)), 2.0)  # failures last
    chosen = jnp.argsort(priority)[:m]
    valid = success[chosen]
    chosen = chosen[jnp.argsort(jnp.where(valid, chosen, chosen + n))]  # valid first, by index
    return chosen.astype(jnp.int32), success[chosen]


def normalized_laplacian(w):
    """L = I - D^-1/2 W D^-1/2 for an affinity w [N, N], D = diag(row sums) -> [N, N]."""
    w = jnp.asarray(w)
    inv_sqrt_deg = lax.rsqrt(jnp.sum(w, axis=1))
    return jnp.eye(w.shape[0], dtype=w.dtype) - inv_sqrt_deg[:, None] * w * inv_sqrt_deg[None, :]


def laplacian_spectrum(laplacian):
    """eigh of a symmetric Laplacian [N, N] -> (eigvals [N] ascending, eigvecs [N, N] as columns).

    The first columns, smallest Laplacian eigenvalues, are the leading eigenvectors of
    D^-1/2 W D^-1/2 (eigenvalue 1 - lambda)."""
    laplacian = jnp.asarray(laplacian)
    return jnp.linalg.eigh(0.5 * (laplacian + laplacian.T))


class KChoice(NamedTuple):
    k: jax.Array  # int32 [], k* = clip(max(k_variance, k_gap), min(min_k, N), max_k)
    k_variance: jax.Array  # int32 [], fewest leading components holding >= `variance` of the eigen-mass
    k_gap: jax.Array  # int32 [], components before the largest eigen-gap in the searched range


def choose_k(eigvals, variance: float = 0.85, gap_fraction: float = 1.0 / 3.0, min_k: int = 3, max_k=None):
    """The paper's dual criterion for k* from Laplacian eigenvalues eigvals [N], ascending.

    Variance: mu_i = max(1 - lambda_i, 0) are the eigenvalues of the normalised affinity
    D^-1/2 W D^-1/2 in decreasing order (clipped at 0: eq. 3's kernel need not be PSD). Read as
    kernel PCA, mu_i is the variance along the i-th principal direction of the demos in the kernel's
    feature space, so k_variance is the least k with sum_{i<=k} mu_i >= variance * sum_i mu_i.

    Gap: k_gap is the k of the largest gap lambda_{k+1} - lambda_k (the first on ties) for k from
    min_k to G = max(min_k, floor(gap_fraction * N)), never past N - 1: the components before the
    largest gap within the first third of the spectrum. The minimum of components is applied to
    the search, not only to its result: lambda_1 = 0 for any connected graph, and with the median
    bandwidth the step from 0 to lambda_2 was the largest gap in every clustered test set, which
    would make the criterion always say 1.

    "At least 85%" makes the variance share a floor, so k* = max(k_variance, k_gap), then at least
    min_k and at most max_k (default N); with N <= min_k demos, k* = N.
    """
    eigvals = jnp.asarray(eigvals)
    if eigvals.ndim != 1 or eigvals.shape[0] == 0:
        raise ArvlaError(f"eigvals must be a non-empty vector [N], got shape {tuple(eigvals.shape)}")
    if not 0.0 < variance <= 1.0:
        raise ArvlaError(f"variance must be in (0, 1], got {variance!r}")
    if not 0.0 < gap_fraction <= 1.0:
        raise ArvlaError(f"gap_fraction must be in (0, 1], got {gap_fraction!r}")
    n = eigvals.shape[0]
    max_k = n if max_k is None else max_k
    if isinstance(min_k, bool) or not isinstance(min_k, (int, np.integer)) or min_k < 1:
        raise ArvlaError(f"min_k must be an int >= 1, got {min_k!r}")
    if isinstance(max_k, bool) or not isinstance(max_k, (int, np.integer)) or not 1 <= max_k <= n:
        raise ArvlaError(f"max_k must be None or an int in [1, N = {n}], got {max_k!r}")
    mu = jnp.maximum(1.0 - eigvals, 0.0)
    share = jnp.cumsum(mu) / jnp.sum(mu)
    reached = (share >= variance) | (jnp.arange(n) == n - 1)  # the last always counts (rounding)
    k_variance = jnp.argmax(reached).astype(jnp.int32) + 1
    first = min(min_k, n)
    last = min(max(min_k, int(math.floor(gap_fraction * n))), n - 1)
    if first <= last:
        gaps = jnp.diff(eigvals)[first - 1 : last]  # gaps after lambda_first .. lambda_last
        k_gap = (jnp.argmax(gaps) + first).astype(jnp.int32)
    else:
        k_gap = jnp.int32(first)
    low = min(min_k, max_k)
    k = jnp.clip(jnp.maximum(k_variance, k_gap), low, max_k).astype(jnp.int32)
    return KChoice(k=k, k_variance=k_variance, k_gap=k_gap)


# ----------------------------------------------------------------------------- projection bank


def resample(trajs, masks, t: int):
    """Linear interpolation of the valid frames of trajs [N, T_max, d] (masks [N, T_max] or None)
    to t frames, first and last valid frames kept -> [N, t, d]."""
    if not isinstance(t, (int, np.integer)) or t < 2:
        raise ArvlaError(f"resample length T must be an int >= 2, got {t!r}")
    trajs = jnp.asarray(trajs)
    if masks is None:
        masks = jnp.ones(trajs.shape[:2], bool)

    def one(x, mask):
        x, n = _compact(x, mask)
        pos = jnp.linspace(0.0, 1.0, t) * (jnp.maximum(n, 1) - 1).astype(jnp.float32)
        lo = jnp.floor(pos).astype(jnp.int32)
        hi = jnp.minimum(lo + 1, n - 1)
        frac = (pos - lo)[:, None].astype(x.dtype)
        return (1.0 - frac) * x[lo] + frac * x[hi]

    return jax.vmap(one)(trajs, jnp.asarray(masks, bool))


def eigen_trajectories(resampled, eigvecs, k: int):
    """The k leading eigenvectors eigvecs [N, >=k] as weights on the demos resampled [N, T, d]
    -> [k, T * d]: row c is sum_i eigvecs[i, c] vec(demo_i)."""
    flat = jnp.reshape(resampled, (resampled.shape[0], -1))
    return jnp.matmul(eigvecs[:, :k].T, flat, precision=lax.Precision.HIGHEST)


@dataclasses.dataclass(frozen=True)
class SpectralConfig:
    max_n: int = 100  # demos drawn at random for the decomposition (paper B.4)
    cost: str = "euclidean"  # DTW frame cost, one of DTW_COSTS
    method: str = "wavefront"  # DTW recurrence, one of DTW_METHODS (same result; wavefront measured faster)
    eps: float = 1e-6  # ridge on the affinity's diagonal (eq. 3, paper B.4)
    kernel: str = "paper"  # "paper": exp(-d / 2 sigma^2) as eq. 3 is printed; "squared": exp(-d^2 / 2 sigma^2)
    variance: float = 0.85  # share of the normalised affinity's eigen-mass that k* must hold (B.4)
    gap_fraction: float = 1.0 / 3.0  # the eigen-gap is looked for in this leading share of the spectrum (B.4)
    min_k: int = 3  # least k* (B.4), capped at the number of demos
    include_mean: bool = True  # the mean demo joins the eigen-trajectories before orthonormalising
    rank_rtol: float = 1e-6  # directions with singular value below rtol * largest are dropped

    @classmethod
    def tiny(cls) -> "SpectralConfig":
        return cls(max_n=16)


class SpectralBank(NamedTuple):
    """The precomputed projection. Sizes are read from array shapes in `project`, so a bank can be
    passed through jit as an argument (its int fields then trace as scalars)."""

    basis: jax.Array  # float32 [T * d, k], orthonormal columns spanning the demonstrated patterns
    mean: jax.Array  # float32 [T, d], mean of the resampled demos used
    eigvals: jax.Array  # float32 [n], Laplacian eigenvalues of the demos used, ascending
    indices: jax.Array  # int32 [n], which of the given demos were used
    sigma: jax.Array  # float32 [], kernel bandwidth (median DTW distance)
    k_star: int  # components chosen by the dual criterion
    k_variance: int  # the variance criterion's k
    k_gap: int  # the eigen-gap criterion's k
    k: int  # basis columns: rank of the eigen-trajectories (+ mean), <= k_star + 1
    T: int  # frames per trajectory (resample length)
    d: int  # action size per frame
    radius: int  # DTW band radius used


def _prepare_demos(actions, masks):
    """Host: list of [T_i, d] or array [N, T, d] (+ masks) -> float32 [N, T_max, d], bool [N, T_max]."""
    if isinstance(actions, (list, tuple)):
        if masks is not None:
            raise ArvlaError("masks must be None when actions is a list of [T_i, d] arrays (lengths are known)")
        if not actions:
            raise ArvlaError("actions is an empty list; need at least 2 demos")
        demos = [np.asarray(a, np.float32) for a in actions]
        for i, a in enumerate(demos):
            if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] != demos[0].shape[1]:
                raise ArvlaError(
                    f"demo {i} has shape {a.shape}; every demo must be [T_i >= 1, d] with the same d "
                    f"(demo 0: {demos[0].shape})"
                )
        t_max = max(a.shape[0] for a in demos)
        padded = np.zeros((len(demos), t_max, demos[0].shape[1]), np.float32)
        mask = np.zeros((len(demos), t_max), bool)
        for i, a in enumerate(demos):
            padded[i, : a.shape[0]] = a
            mask[i, : a.shape[0]] = True
    else:
        padded = np.asarray(actions, np.float32)
        if padded.ndim != 3 or padded.shape[1] == 0:
            raise ArvlaError(f"actions must be [N, T, d] (or a list of [T_i, d]), got shape {padded.shape}")
        mask = np.ones(padded.shape[:2], bool) if masks is None else np.asarray(masks, bool)
        if mask.shape != padded.shape[:2]:
            raise ArvlaError(f"masks must be [N, T] = {list(padded.shape[:2])}, got shape {list(mask.shape)}")
    if not np.all(np.isfinite(padded[mask])):
        bad = np.argwhere(~np.isfinite(padded) & mask[..., None])[0]
        raise ArvlaError(f"actions contain a non-finite value at [demo, frame, dim] = {bad.tolist()}")
    empty = np.flatnonzero(mask.sum(1) == 0)
    if empty.size:
        raise ArvlaError(f"demo {int(empty[0])} has no valid frames")
    return padded, mask


def _key_bytes(key) -> bytes:
    if key is None:
        return b"no-key"
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.asarray(key).tobytes()


def bank_cache_key(actions, masks, success, T, radius, key, cfg: SpectralConfig) -> str:
    """BLAKE2b hex digest of everything `build_bank` reads (demos, masks, success, T, radius, key, cfg)."""
    padded, mask = _prepare_demos(actions, masks)
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{BANK_FORMAT}-{BANK_VERSION}|{padded.shape}|{T}|{radius}|{dataclasses.asdict(cfg)}".encode())
    h.update(np.where(mask[..., None], padded, 0.0).tobytes())
    h.update(mask.tobytes())
    h.update(b"all" if success is None else np.asarray(success, bool).tobytes())
    h.update(_key_bytes(key))
    return h.hexdigest()


def spectral_decomposition(demos, masks, radius: int, cfg: SpectralConfig, max_len_diff: int | None = None):
    """DTW -> sigma -> W -> L -> eigh -> k* for demos [n, T, d] with masks [n, T], all successful.

    -> (dist [n, n], sigma [], eigvals [n] ascending, eigvecs [n, n], KChoice). radius, cfg and
    max_len_diff are static. sigma is NaN (and W with it) when no two demos differ."""
    dist = pairwise_dtw(demos, masks, radius, cfg.cost, cfg.method, max_len_diff)
    everyone = jnp.ones(dist.shape[0], bool)
    sigma = median_bandwidth(dist, everyone)
    w = affinity(dist, everyone, cfg.eps, sigma, cfg.kernel)
    eigvals, eigvecs = laplacian_spectrum(normalized_laplacian(w))
    return dist, sigma, eigvals, eigvecs, choose_k(eigvals, cfg.variance, cfg.gap_fraction, cfg.min_k)


def _span_inputs(demos, masks, eigvecs, T: int, k: int):
    resampled = resample(demos, masks, T)  # [n, T, d]
    return jnp.mean(resampled, axis=0), eigen_trajectories(resampled, eigvecs, k)


# build_bank is an entry point run once on the host (like a train step), so it jits its stages here.
_decompose_jit = jax.jit(spectral_decomposition, static_argnames=("radius", "cfg", "max_len_diff"))
_span_jit = jax.jit(_span_inputs, static_argnames=("T", "k"))


def build_bank(
    actions,
    masks=None,
    T: int = 64,
    radius: int = 10,
    key=None,
    *,
    success=None,
    cfg: SpectralConfig = SpectralConfig(),
    cache_dir: str | os.PathLike | None = None,
) -> SpectralBank:
    """Spectral decomposition bank from demos: a list of [T_i, d] arrays, or [N, T_max, d] with
    masks [N, T_max]; success [N] bool (None: all succeeded). Host-level, run once before training;
    its stages are the jnp functions above (run eagerly; `lax.scan` compiles the DTW loop anyway).

    1. up to cfg.max_n successful demos drawn with `key` (needed only when there are more);
    2. DTW between the raw, variable-length demos (band `radius`), sigma, W (eq. 3), L, eigh, k*;
    3. each demo resampled to T frames by linear interpolation, flattened to vec in R^(T d);
       eigen-trajectory c = sum_i u_c[i] vec(demo_i) for the k* leading eigenvectors u_c of
       D^-1/2 W D^-1/2 (smallest Laplacian eigenvalues), plus the mean demo;
    4. an orthonormal basis of their span (SVD in float64, rank-truncated at cfg.rank_rtol).

    Why this span: the leading eigenvectors of the normalised affinity vary slowly over the DTW
    similarity graph; for demos that fall into c modes they are (nearly) spanned by the modes'
    indicator vectors scaled by sqrt(degree). Weighting the demos by them therefore spans the
    (degree-weighted) mean trajectories of the modes of successful behaviour: what the demos share,
    while a demo's own deviations from its mode (timing jitter, noise, collection artifacts) fall
    outside the span and are what `residual` measures. The mean keeps the common motion in the span
    even where the eigenvectors are near-degenerate.

    cache_dir: if given, the bank is stored as `spectral_bank_<hash>.npz` there, keyed by
    `bank_cache_key` of all inputs, and reloaded on a later call with the same inputs.
    """
    if not isinstance(T, (int, np.integer)) or T < 2:
        raise ArvlaError(f"T (resample length) must be an int >= 2, got {T!r}")
    _check_dtw_args(radius, cfg.cost, cfg.method, None)
    cache_path = None
    if cache_dir is not None:
        digest = bank_cache_key(actions, masks, success, T, radius, key, cfg)
        cache_path = Path(cache_dir) / f"spectral_bank_{digest}.npz"
        if cache_path.exists():
            try:
                return load_bank(cache_path, T=T)
            except ArvlaError as err:
                warnings.warn(f"rebuilding the spectral bank: cached file unusable ({err})")

    padded, mask = _prepare_demos(actions, masks)
    n_demos, _, d = padded.shape
    ok = np.ones(n_demos, bool) if success is None else np.asarray(success, bool)
    if ok.shape != (n_demos,):
        raise ArvlaError(f"success must be [{n_demos}] like the demos, got shape {ok.shape}")
    if ok.sum() < 2:
        raise ArvlaError(f"need at least 2 successful demos for the spectral bank, got {int(ok.sum())}")
    if ok.sum() > cfg.max_n:
        if key is None:
            raise ArvlaError(f"{int(ok.sum())} successful demos > max_n={cfg.max_n}: pass a PRNG key to draw them")
        idx, valid = select_trajectories(key, ok, cfg.max_n)
        chosen = np.asarray(idx)[np.asarray(valid)]
    else:
        chosen = np.flatnonzero(ok)
    demos, demo_mask = padded[chosen], mask[chosen]
    lengths = demo_mask.sum(1)
    t_used = int(lengths.max())
    demos, demo_mask = demos[:, :t_used], demo_mask[:, :t_used]

    dist, sigma, eigvals, eigvecs, choice = _decompose_jit(
        demos, demo_mask, radius=radius, cfg=cfg, max_len_diff=int(lengths.max() - lengths.min())
    )
    if not bool(jnp.isfinite(sigma)) or float(sigma) <= 0.0:
        raise ArvlaError("every pair of selected demos has DTW distance 0 (or NaN): the bandwidth sigma is undefined")
    k_star = int(choice.k)
    mean, eigen = _span_jit(demos, demo_mask, eigvecs, T=int(T), k=k_star)
    rows = [np.asarray(eigen, np.float64)]
    if cfg.include_mean:
        rows.append(np.asarray(mean, np.float64).reshape(1, -1))
    u, sv, _ = np.linalg.svd(np.concatenate(rows).T, full_matrices=False)
    rank = int(np.sum(sv > cfg.rank_rtol * sv[0])) if sv[0] > 0 else 0
    if rank == 0:
        raise ArvlaError("the eigen-trajectories are all zero (demos of zero actions?): no subspace to project on")
    bank = SpectralBank(
        basis=jnp.asarray(u[:, :rank], jnp.float32),
        mean=jnp.asarray(mean, jnp.float32),
        eigvals=jnp.asarray(eigvals, jnp.float32),
        indices=jnp.asarray(chosen, jnp.int32),
        sigma=jnp.asarray(sigma, jnp.float32),
        k_star=k_star,
        k_variance=int(choice.k_variance),
        k_gap=int(choice.k_gap),
        k=rank,
        T=int(T),
        d=int(d),
        radius=int(radius),
    )
    if cache_path is not None:
        save_bank(cache_path, bank)
    return bank


def _flat(bank: SpectralBank, tau):
    tau = jnp.asarray(tau)
    size = bank.basis.shape[0]
    if tau.ndim < 2 or tau.shape[-2] * tau.shape[-1] != size:
        raise ArvlaError(
            f"trajectory shape {tuple(tau.shape)} does not match the bank: need [..., T, d] with T * d = {size}"
        )
    return tau, jnp.reshape(tau, tau.shape[:-2] + (size,))


def coefficients(bank: SpectralBank, tau):
    """The paper's Pi_k*: R^(T x d) -> R^k, coordinates of vec(tau [..., T, d]) in the basis -> [..., k]."""
    _, v = _flat(bank, tau)
    return jnp.matmul(v, bank.basis, precision=lax.Precision.HIGHEST)


def project(bank: SpectralBank, tau):
    """Orthogonal projection of tau [..., T, d] onto the bank's subspace, B B^T vec(tau) -> [..., T, d]."""
    tau, v = _flat(bank, tau)
    coeff = jnp.matmul(v, bank.basis, precision=lax.Precision.HIGHEST)
    return jnp.reshape(jnp.matmul(coeff, bank.basis.T, precision=lax.Precision.HIGHEST), tau.shape)


def residual(bank: SpectralBank, tau):
    """tau - project(bank, tau), the part outside the demonstrated patterns -> [..., T, d];
    eq. (4)'s consistency loss is its squared norm."""
    return jnp.asarray(tau) - project(bank, tau)


# ----------------------------------------------------------------------------- files

_INT_FIELDS = ("k_star", "k_variance", "k_gap", "k", "T", "d", "radius")


def save_bank(path: str | os.PathLike, bank: SpectralBank) -> None:
    """Write the bank to an .npz file atomically (a reader never sees a half-written file)."""
    arrays = {name: np.asarray(getattr(bank, name)) for name in ("basis", "mean", "eigvals", "indices", "sigma")}
    arrays.update({name: np.int64(getattr(bank, name)) for name in _INT_FIELDS})
    arrays["format"] = np.array(json.dumps({"format": BANK_FORMAT, "version": BANK_VERSION}))
    with atomic_write(path, suffix=".tmp.npz") as tmp:
        np.savez(tmp, **arrays)


def load_bank(path: str | os.PathLike, T: int | None = None, d: int | None = None) -> SpectralBank:
    """Read a bank written by `save_bank`; ArvlaError if the file is missing, corrupt, of another
    format or version, internally inconsistent, or not for trajectories of T frames of size d."""
    path = Path(path)
    if not path.is_file():
        raise ArvlaError(f"spectral bank file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            fields = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise ArvlaError(f"spectral bank file {str(path)!r} is not a readable .npz file ({err})") from None
    needed = ("format", "basis", "mean", "eigvals", "indices", "sigma") + _INT_FIELDS
    missing = [name for name in needed if name not in fields]
    if missing:
        raise ArvlaError(f"spectral bank file {str(path)!r} lacks {', '.join(missing)}")
    try:
        header = json.loads(str(fields["format"]))
    except ValueError:
        header = {}
    if header != {"format": BANK_FORMAT, "version": BANK_VERSION}:
        raise ArvlaError(
            f"spectral bank file {str(path)!r} has header {header!r}; "
            f"expected format {BANK_FORMAT!r} version {BANK_VERSION}"
        )
    ints = {name: int(fields[name]) for name in _INT_FIELDS}
    basis = np.asarray(fields["basis"], np.float64)
    if basis.shape != (ints["T"] * ints["d"], ints["k"]) or fields["mean"].shape != (ints["T"], ints["d"]):
        raise ArvlaError(
            f"spectral bank file {str(path)!r} is inconsistent: basis {basis.shape}, mean "
            f"{fields['mean'].shape} for T={ints['T']}, d={ints['d']}, k={ints['k']}"
        )
    gram_err = float(np.max(np.abs(basis.T @ basis - np.eye(ints["k"])))) if np.all(np.isfinite(basis)) else np.inf
    if gram_err > 1e-4:
        raise ArvlaError(
            f"spectral bank file {str(path)!r}: basis columns are not orthonormal (max |B^T B - I| = {gram_err:.3g})"
        )
    for name, want in (("T", T), ("d", d)):
        if want is not None and ints[name] != want:
            raise ArvlaError(
                f"spectral bank file {str(path)!r} is for {name}={ints[name]}, but {name}={want} was asked for"
            )
    return SpectralBank(
        basis=jnp.asarray(fields["basis"], jnp.float32),
        mean=jnp.asarray(fields["mean"], jnp.float32),
        eigvals=jnp.asarray(fields["eigvals"], jnp.float32),
        indices=jnp.asarray(fields["indices"], jnp.int32),
        sigma=jnp.asarray(fields["sigma"], jnp.float32),
        **ints,
    )
