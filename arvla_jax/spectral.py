"""Spectral decomposition bank (SpinVLA §3.4): DTW affinity of successful demos, normalised
Laplacian, k* eigen-components, and the projection operator onto demonstrated action patterns.

Stages, each a pure jnp function that a caller may jit (`build_bank` chains them on the host):

    pairwise_dtw -> affinity -> normalized_laplacian -> eigh -> choose_k -> basis -> project

**DTW.** `arvla_jax.dtw`: exact dynamic time warping in a Sakoe-Chiba band (its docstring
compares it with dtaidistance and FastDTW).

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
The bank itself, its projection operators and its file format are in `arvla_jax.spectral_bank`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from arvla_jax.dtw import check_dtw_args, compact_frames, float_dtype, pairwise_dtw
from arvla_jax.spectral_bank import BANK_FORMAT, BANK_VERSION, SpectralBank, load_bank, save_bank
from envs.errors import ArvlaError

KERNELS = ("paper", "squared")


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
    dist = dist.astype(float_dtype(dist))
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
        x, n = compact_frames(x, mask)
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


def _load_cached(path: Path, T: int) -> SpectralBank | None:
    """The bank cached at `path`; None if there is none, or (with a warning) if it is unusable."""
    if not path.exists():
        return None
    try:
        return load_bank(path, T=T)
    except ArvlaError as err:
        warnings.warn(f"rebuilding the spectral bank: cached file unusable ({err})")
        return None


def _choose_demos(n_demos: int, success, key, max_n: int) -> np.ndarray:
    """Host: indices of the successful demos the bank uses (all, or max_n drawn with `key`)."""
    ok = np.ones(n_demos, bool) if success is None else np.asarray(success, bool)
    if ok.shape != (n_demos,):
        raise ArvlaError(f"success must be [{n_demos}] like the demos, got shape {ok.shape}")
    if ok.sum() < 2:
        raise ArvlaError(f"need at least 2 successful demos for the spectral bank, got {int(ok.sum())}")
    if ok.sum() <= max_n:
        return np.flatnonzero(ok)
    if key is None:
        raise ArvlaError(f"{int(ok.sum())} successful demos > max_n={max_n}: pass a PRNG key to draw them")
    idx, valid = select_trajectories(key, ok, max_n)
    return np.asarray(idx)[np.asarray(valid)]


def _orthonormal_span(eigen, mean, rank_rtol: float) -> np.ndarray:
    """Host, float64 SVD: orthonormal columns [T * d, k] spanning the eigen-trajectories eigen [k*, T * d]
    (and the mean demo [T, d] unless None), directions below rank_rtol * the largest dropped."""
    rows = [np.asarray(eigen, np.float64)]
    if mean is not None:
        rows.append(np.asarray(mean, np.float64).reshape(1, -1))
    u, sv, _ = np.linalg.svd(np.concatenate(rows).T, full_matrices=False)
    rank = int(np.sum(sv > rank_rtol * sv[0])) if sv[0] > 0 else 0
    if rank == 0:
        raise ArvlaError("the eigen-trajectories are all zero (demos of zero actions?): no subspace to project on")
    return u[:, :rank]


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
    check_dtw_args(radius, cfg.cost, cfg.method, None)
    cache_path = None
    if cache_dir is not None:
        digest = bank_cache_key(actions, masks, success, T, radius, key, cfg)
        cache_path = Path(cache_dir) / f"spectral_bank_{digest}.npz"
        cached = _load_cached(cache_path, T)
        if cached is not None:
            return cached

    padded, mask = _prepare_demos(actions, masks)
    d = padded.shape[2]
    chosen = _choose_demos(mask.shape[0], success, key, cfg.max_n)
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
    basis = _orthonormal_span(eigen, mean if cfg.include_mean else None, cfg.rank_rtol)
    bank = SpectralBank(
        basis=jnp.asarray(basis, jnp.float32),
        mean=jnp.asarray(mean, jnp.float32),
        eigvals=jnp.asarray(eigvals, jnp.float32),
        indices=jnp.asarray(chosen, jnp.int32),
        sigma=jnp.asarray(sigma, jnp.float32),
        k_star=k_star,
        k_variance=int(choice.k_variance),
        k_gap=int(choice.k_gap),
        k=int(basis.shape[1]),
        T=int(T),
        d=int(d),
        radius=int(radius),
    )
    if cache_path is not None:
        save_bank(cache_path, bank)
    return bank
