"""Per-dimension percentile normalisation of actions to [-1, 1] (ARVLAT paper §4.4).

    a_n = clip(2 (a - p01) / (p99 - p01) - 1, -1, 1)        a = (a_n + 1) / 2 (p99 - p01) + p01

Statistics are fitted once on the training demos in NumPy float64 and stored; `normalize` and
`denormalize` are jnp and run under jit. A dimension with p99 == p01 (constant in the data)
normalises to 0 and denormalises to p01.

Pass-through dimensions are left exactly as they are in both directions, unclipped. LIBERO's
7-D action is (delta pos 3, delta axis-angle rot 3, gripper 1) with the gripper command already
-1 (open) / +1 (close), so the default passes dimension 6 through: percentile scaling of a
two-valued signal would be at best the identity and, with a skewed open/close ratio, could map
one of the two values off ±1.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.errors import ArvlaError

LIBERO_PASSTHROUGH = (6,)  # gripper command of a 7-D LIBERO action, already ±1


class ActionStats(NamedTuple):
    p01: jax.Array  # float32 [D], lower percentile per dimension
    p99: jax.Array  # float32 [D], upper percentile per dimension
    passthrough: jax.Array  # bool [D], True where the dimension is not normalised


def fit_action_stats(
    actions,
    passthrough: Sequence[int] = LIBERO_PASSTHROUGH,
    lower: float = 1.0,
    upper: float = 99.0,
) -> ActionStats:
    """Percentile statistics of demo `actions [N, D]` (NumPy, float64 percentiles).

    `passthrough`: dimensions left as they are (default: LIBERO's gripper, dim 6 of 7; pass `()`
    for none or for actions of another size).
    """
    actions = np.asarray(actions, np.float64)
    if actions.ndim != 2 or actions.shape[0] == 0:
        raise ArvlaError(f"actions must be [N, D] with N >= 1, got shape {actions.shape}")
    if not np.all(np.isfinite(actions)):
        bad = np.argwhere(~np.isfinite(actions))[0]
        raise ArvlaError(f"actions contain a non-finite value at [row, dim] = {bad.tolist()}")
    if not 0.0 <= lower < upper <= 100.0:
        raise ArvlaError(f"need 0 <= lower < upper <= 100, got lower={lower}, upper={upper}")
    dim = actions.shape[1]
    mask = _passthrough_mask(passthrough, dim)
    p01, p99 = np.percentile(actions, [lower, upper], axis=0)  # [D] each, float64
    return ActionStats(
        p01=jnp.asarray(p01, jnp.float32), p99=jnp.asarray(p99, jnp.float32), passthrough=jnp.asarray(mask)
    )


def symmetric(stats: ActionStats) -> ActionStats:
    """`stats` with each normalised dimension's bounds made +-max(|p01|, |p99|): the range a policy
    can command then reaches as far against the demos' usual direction of motion as along it (a
    correction back towards where they came from), at the cost of resolution where they were
    one-sided. Pass-through dimensions are unchanged."""
    bound = jnp.maximum(jnp.abs(stats.p01), jnp.abs(stats.p99))
    return stats._replace(p01=jnp.where(stats.passthrough, stats.p01, -bound),
                          p99=jnp.where(stats.passthrough, stats.p99, bound))


def _passthrough_mask(passthrough: Sequence[int], dim: int) -> np.ndarray:
    mask = np.zeros(dim, bool)
    for i in passthrough:
        if not isinstance(i, (int, np.integer)) or not 0 <= i < dim:
            raise ArvlaError(f"passthrough dimension {i!r} is not one of 0..{dim - 1} (actions have D={dim})")
        mask[i] = True
    return mask


def _check_last_dim(stats: ActionStats, a, name: str):
    dim = np.shape(stats.p01)[0]
    if np.ndim(a) < 1 or np.shape(a)[-1] != dim:
        raise ArvlaError(f"{name} must be [..., D={dim}] to match the stats; got shape {tuple(np.shape(a))}")


def _range(stats: ActionStats) -> tuple[jax.Array, jax.Array]:
    span = stats.p99 - stats.p01  # [D]
    spread = span > 0
    return jnp.where(spread, span, 1.0), spread


def normalize(stats: ActionStats, a: jax.Array) -> jax.Array:
    """Physical actions `[..., D]` -> normalised `[..., D]` in [-1, 1] (pass-through dims as given)."""
    _check_last_dim(stats, a, "actions")
    a = jnp.asarray(a, jnp.float32)
    span, spread = _range(stats)
    scaled = jnp.clip(2.0 * (a - stats.p01) / span - 1.0, -1.0, 1.0)
    scaled = jnp.where(spread, scaled, 0.0)
    return jnp.where(stats.passthrough, a, scaled)


def denormalize(stats: ActionStats, a_n: jax.Array) -> jax.Array:
    """Normalised actions `[..., D]` -> physical units; inputs are used as given (not clipped)."""
    _check_last_dim(stats, a_n, "normalised actions")
    a_n = jnp.asarray(a_n, jnp.float32)
    physical = (a_n + 1.0) * 0.5 * (stats.p99 - stats.p01) + stats.p01
    return jnp.where(stats.passthrough, a_n, physical)


def to_dict(stats: ActionStats) -> dict:
    """JSON-ready: `{"p01": [D floats], "p99": [D floats], "passthrough": [dim indices]}`."""
    return {
        "p01": np.asarray(stats.p01, np.float64).tolist(),
        "p99": np.asarray(stats.p99, np.float64).tolist(),
        "passthrough": np.flatnonzero(np.asarray(stats.passthrough)).tolist(),
    }


def from_dict(d: dict) -> ActionStats:
    """Inverse of `to_dict`; a missing "passthrough" means none."""
    missing = [k for k in ("p01", "p99") if k not in d]
    if missing:
        raise ArvlaError(f"action stats dict lacks {missing}; keys found: {sorted(d)}")
    p01, p99 = np.asarray(d["p01"], np.float64), np.asarray(d["p99"], np.float64)
    if p01.ndim != 1 or p01.shape != p99.shape:
        raise ArvlaError(f"p01 and p99 must be [D] of equal length, got {p01.shape} and {p99.shape}")
    if np.any(p99 < p01):
        raise ArvlaError(f"p99 < p01 in dimensions {np.flatnonzero(p99 < p01).tolist()}")
    mask = _passthrough_mask(d.get("passthrough", ()), p01.shape[0])
    return ActionStats(jnp.asarray(p01, jnp.float32), jnp.asarray(p99, jnp.float32), jnp.asarray(mask))
