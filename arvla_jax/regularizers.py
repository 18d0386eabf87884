"""SpinVLA's training-time regularizers (paper §3.3, §3.5, §3.7): InfoNCE, spectral consistency,
temporal smoothness, and their weighted sum with the BC loss.

    L = L_BC + lambda_1 L_InfoNCE + lambda_2 L_consist + lambda_3 L_temporal          (eq. 6)

Every term is a pure function of arrays; none of them changes the policy at inference. The
contrastive projection heads (`contrastive_head_init` / `contrastive_head`) exist only in
training, as in the paper's Fig. 2.

Readings of the paper's formulas, where it leaves a choice:

- eq. 4: the paper calls `Pi_k*` a map `R^{T x d} -> R^{k*}` yet subtracts its output from
  `vec(tau_hat)`, so it is read as the orthogonal projector onto the span of the bank's basis,
  `Pi v = U U^T v` with `U [T*d, k]` orthonormal. The squared norm is summed over the `T*d`
  entries (not divided by them) and averaged over trajectories.
- eq. 5: summed over the `T - 1` steps as written, averaged over trajectories.
- eq. 2: the denominator sums over the whole batch row, positive included (Oord et al.'s
  InfoNCE: cross-entropy of picking the positive among B candidates), so the loss is >= 0 and
  about log(B) for unrelated embeddings; a sum over negatives only would be unbounded below.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import jax
import jax.numpy as jnp

from arvla_jax import nn
from envs.errors import ArvlaError

_EXACT = jax.lax.Precision.HIGHEST  # full float32 matmuls (no TF32/bf16 passes on GPUs) for the projections
TERMS = ("infonce", "consist", "temporal")  # the keys `total_loss` accepts in `terms`
_RIDGE = 1e-6  # Tikhonov term of the masked least-squares fit in `consistency_loss`


# ---------------------------------------------------------------------------------------------
# config


@dataclasses.dataclass(frozen=True)
class SpinVLAConfig:
    lambda_infonce: float = 0.2  # lambda_1 of eq. 6 (appendix B.2)
    lambda_consist: float = 0.1  # lambda_2 of eq. 6, spectral consistency (appendix B.2)
    lambda_temporal: float = 0.07  # lambda_3 of eq. 6, temporal smoothness (appendix B.2)
    temperature: float = 0.07  # InfoNCE tau of eq. 2 (appendix B.2)
    symmetric_infonce: bool = False  # average the a->b and b->a directions of eq. 2
    use_infonce: bool = True  # include the InfoNCE term (False: contributes exactly 0)
    use_consist: bool = True  # include the consistency term (False: contributes exactly 0)
    use_temporal: bool = True  # include the temporal term (False: contributes exactly 0)
    head_hidden: int = 256  # hidden width of the contrastive projection heads
    head_dim: int = 128  # output (embedding) size of the contrastive projection heads

    def __post_init__(self):
        if not self.temperature > 0.0:
            raise ArvlaError(f"temperature must be > 0, got {self.temperature}")
        for name in ("lambda_infonce", "lambda_consist", "lambda_temporal"):
            if getattr(self, name) < 0.0:
                raise ArvlaError(f"{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def tiny(cls) -> "SpinVLAConfig":
        """Paper weights with CPU-sized heads, for tests."""
        return cls(head_hidden=32, head_dim=16)


# ---------------------------------------------------------------------------------------------
# shape checks (trace time)


def _check_actions(pred_actions, name="pred_actions") -> tuple[int, int, int]:
    shape = jnp.shape(pred_actions)
    if len(shape) != 3:
        raise ArvlaError(f"{name} must be [B, T, d]; got shape {tuple(shape)}")
    return shape


def _check_mask(mask, batch: int, horizon: int, name="mask") -> jax.Array:
    if mask is None:
        return jnp.ones((batch, horizon), bool)
    if tuple(jnp.shape(mask)) != (batch, horizon):
        raise ArvlaError(f"{name} must be bool [B={batch}, T={horizon}]; got shape {tuple(jnp.shape(mask))}")
    return jnp.asarray(mask).astype(bool)


def _mean_over_valid(per_traj: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of `per_traj [B]` over trajectories with `valid [B]`; 0 when none is valid."""
    count = jnp.sum(valid)
    return jnp.sum(jnp.where(valid, per_traj, 0.0)) / jnp.maximum(count, 1)


# ---------------------------------------------------------------------------------------------
# eq. 4: spectral consistency


def consistency_loss(pred_actions: jax.Array, basis: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Eq. 4: mean over trajectories of `||vec(tau_hat) - Pi vec(tau_hat)||^2`, float32 [].

    pred_actions: `[B, T, d]` predicted action sequences; `vec` flattens time-major
    (`[a_1; a_2; ...; a_T]`, the layout of a `[T, d]` array reshaped to `[T*d]`).
    basis: `[T*d, k]` orthonormal columns (the spectral bank's); `Pi = basis basis^T`.
    mask: optional bool `[B, T]`, False at padded steps. Without a mask (or with all True) the
    residual is exactly `v - U U^T v`. With padded steps the distance is taken from the observed
    entries to the subspace with the padded entries left free: `min_c ||M (v - U c)||^2`, a
    k x k ridge-regularised (1e-6) least squares per trajectory; padded values never matter.
    Trajectories with no valid step are left out of the mean.
    """
    batch, horizon, dim = _check_actions(pred_actions)
    if tuple(jnp.shape(basis))[:1] != (horizon * dim,) or jnp.ndim(basis) != 2:
        raise ArvlaError(f"basis must be [T*d={horizon * dim}, k]; got shape {tuple(jnp.shape(basis))}")
    vec = pred_actions.reshape(batch, horizon * dim).astype(jnp.float32)  # [B, T*d]
    basis = jnp.asarray(basis, jnp.float32)
    if mask is None:
        coords = jnp.matmul(vec, basis, precision=_EXACT)  # [B, k]
        residual = vec - jnp.matmul(coords, basis.T, precision=_EXACT)  # [B, T*d]
        return jnp.mean(jnp.sum(jnp.square(residual), axis=-1))
    step_mask = _check_mask(mask, batch, horizon)  # [B, T]
    entry_mask = jnp.repeat(step_mask, dim, axis=1).astype(jnp.float32)  # [B, T*d]
    masked_basis = entry_mask[:, :, None] * basis[None]  # [B, T*d, k]
    gram = jnp.einsum("bnk,bnj->bkj", masked_basis, masked_basis, precision=_EXACT)  # [B, k, k]
    gram = gram + _RIDGE * jnp.eye(basis.shape[1], dtype=jnp.float32)
    rhs = jnp.einsum("bnk,bn->bk", masked_basis, vec, precision=_EXACT)  # [B, k]
    coords = jnp.linalg.solve(gram, rhs[..., None])[..., 0]  # [B, k]
    residual = entry_mask * (vec - jnp.matmul(coords, basis.T, precision=_EXACT))  # [B, T*d]
    per_traj = jnp.sum(jnp.square(residual), axis=-1)  # [B]
    return _mean_over_valid(per_traj, jnp.any(step_mask, axis=1))


# ---------------------------------------------------------------------------------------------
# eq. 5: temporal smoothness


def mean_demo_velocity(demos: jax.Array, masks: jax.Array | None = None) -> jax.Array:
    """`v_bar_t` of eq. 5: the mean over demonstrations of `a_{t+1} - a_t`, float32 `[T-1, d]`.

    demos: `[N, T, d]` successful demonstrations aligned by index t (episode time, or position
    within an action chunk: whichever alignment the predictions use). masks: optional bool
    `[N, T]`, False at padded steps; a difference counts only where both of its steps are valid.
    Where no demonstration has a valid difference at t, `v_bar_t = 0`.
    """
    n_demos, horizon, _ = _check_actions(demos, "demos")
    step_mask = _check_mask(masks, n_demos, horizon, "masks")
    velocity = jnp.diff(jnp.asarray(demos, jnp.float32), axis=1)  # [N, T-1, d]
    pair_valid = (step_mask[:, 1:] & step_mask[:, :-1]).astype(jnp.float32)  # [N, T-1]
    total = jnp.einsum("nt,ntd->td", pair_valid, velocity)  # [T-1, d]
    return total / jnp.maximum(jnp.sum(pair_valid, axis=0), 1.0)[:, None]


def temporal_loss(
    pred_actions: jax.Array, demo_mean_velocity: jax.Array, mask: jax.Array | None = None
) -> jax.Array:
    """Eq. 5: mean over trajectories of `sum_t ||(a_{t+1} - a_t) - v_bar_t||^2`, float32 [].

    pred_actions: `[B, T, d]`; demo_mean_velocity: `[T-1, d]` (`mean_demo_velocity`).
    mask: optional bool `[B, T]`; step t of the sum counts only where steps t and t+1 are both
    valid. Trajectories without a valid pair are left out of the mean.
    """
    batch, horizon, dim = _check_actions(pred_actions)
    if tuple(jnp.shape(demo_mean_velocity)) != (horizon - 1, dim):
        raise ArvlaError(
            f"demo_mean_velocity must be [T-1={horizon - 1}, d={dim}]; got shape {tuple(jnp.shape(demo_mean_velocity))}"
        )
    step_mask = _check_mask(mask, batch, horizon)
    velocity = jnp.diff(pred_actions.astype(jnp.float32), axis=1)  # [B, T-1, d]
    sq_err = jnp.sum(jnp.square(velocity - demo_mean_velocity[None]), axis=-1)  # [B, T-1]
    pair_valid = step_mask[:, 1:] & step_mask[:, :-1]  # [B, T-1]
    per_traj = jnp.sum(jnp.where(pair_valid, sq_err, 0.0), axis=-1)  # [B]
    return _mean_over_valid(per_traj, jnp.any(pair_valid, axis=1))


# ---------------------------------------------------------------------------------------------
# eq. 2: InfoNCE and the contrastive heads


def l2_normalize(x: jax.Array, eps: float = 1e-12) -> jax.Array:
    """`x / max(||x||, eps)` over the last axis."""
    return x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), eps)


def info_nce(
    z_a: jax.Array,
    z_b: jax.Array,
    temperature: float = 0.07,
    *,
    symmetric: bool = False,
    candidates: jax.Array | None = None,
) -> jax.Array:
    """Eq. 2 over a batch of B demonstrations, float32 [].

    z_a, z_b: `[B, D]` embeddings of two augmented views; row i of `z_a` and row i of `z_b` are
    views of the same demonstration (the positive pair), every other row of `z_b` is a negative.
    Both are L2-normalised first, so `phi(x) . phi(x')` is a cosine similarity. Per anchor i:
    `-log(exp(s_ii / tau) / sum_j exp(s_ij / tau))` with `s = z_a z_b^T`, averaged over i and
    computed with logsumexp. `symmetric=True` averages this with the same loss with the roles
    of the two views swapped (anchors from `z_b`).

    candidates: optional bool `[B, B]`; entry (i, j) False drops pair (i, j) from the
    denominators (both directions), e.g. two windows of the same demonstration, which are
    neither a positive pair nor a negative one. The diagonal always counts.
    """
    if jnp.ndim(z_a) != 2 or jnp.shape(z_a) != jnp.shape(z_b):
        raise ArvlaError(
            "z_a and z_b must both be [B, D] with the same shape; "
            f"got {tuple(jnp.shape(z_a))} and {tuple(jnp.shape(z_b))}"
        )
    if not temperature > 0.0:
        raise ArvlaError(f"temperature must be > 0, got {temperature}")
    z_a = l2_normalize(z_a.astype(jnp.float32))
    z_b = l2_normalize(z_b.astype(jnp.float32))
    logits = (z_a @ z_b.T) / temperature  # [B, B]
    positives = jnp.diagonal(logits)  # [B]
    if candidates is not None:
        batch = jnp.shape(z_a)[0]
        if tuple(jnp.shape(candidates)) != (batch, batch):
            raise ArvlaError(f"candidates must be [B, B] = [{batch}, {batch}], got {tuple(jnp.shape(candidates))}")
        keep = jnp.asarray(candidates, bool) | jnp.eye(batch, dtype=bool)
        logits = jnp.where(keep, logits, -jnp.inf)
    a_to_b = jnp.mean(jax.nn.logsumexp(logits, axis=1) - positives)
    if not symmetric:
        return a_to_b
    b_to_a = jnp.mean(jax.nn.logsumexp(logits, axis=0) - positives)
    return 0.5 * (a_to_b + b_to_a)


def contrastive_head_init(key: jax.Array, in_dim: int, hidden: int, out_dim: int) -> dict:
    """A two-layer projection head `in_dim -> hidden -> out_dim` (training only)."""
    return nn.mlp_init(key, (in_dim, hidden, out_dim))


def contrastive_head(params: dict, x: jax.Array) -> jax.Array:
    """`x [..., in_dim] -> [..., out_dim]`, GELU between the layers; not normalised (info_nce does it)."""
    return nn.mlp(params, x, activation=jax.nn.gelu)


# ---------------------------------------------------------------------------------------------
# eq. 6


def total_loss(
    bc_loss: jax.Array,
    terms: Mapping[str, jax.Array],
    cfg: SpinVLAConfig,
    weights: Mapping[str, jax.Array] | None = None,
) -> tuple[jax.Array, dict]:
    """Eq. 6: `(loss [], metrics)`.

    weights: optional traced lambdas keyed like `terms`, in place of the config's (an ablation
    that varies them shares one compiled step); the `use_*` switches still apply.

    terms: raw (unweighted) scalar terms keyed by names in `TERMS`; a term that its `use_*`
    switch turns off may be missing, and is left out of the sum (not multiplied by 0, so a NaN
    in it cannot leak in). metrics: `loss`, `bc_loss`, and `<name>_loss` for each raw term given.
    """
    unknown = sorted(set(terms) - set(TERMS))
    if unknown:
        raise ArvlaError(f"unknown regularizer terms {unknown}; valid terms: {', '.join(TERMS)}")
    config_weights = {"infonce": cfg.lambda_infonce, "consist": cfg.lambda_consist, "temporal": cfg.lambda_temporal}
    weights = {**config_weights, **(weights or {})}
    switches = {"infonce": cfg.use_infonce, "consist": cfg.use_consist, "temporal": cfg.use_temporal}
    loss = jnp.asarray(bc_loss, jnp.float32)
    metrics = {"bc_loss": loss}
    for name in TERMS:
        if name in terms:
            metrics[f"{name}_loss"] = jnp.asarray(terms[name], jnp.float32)
        if not switches[name]:
            continue
        if name not in terms:
            given = ", ".join(sorted(terms)) or "(none)"
            raise ArvlaError(f"use_{name}=True but terms has no {name!r}; given: {given}")
        loss = loss + weights[name] * metrics[f"{name}_loss"]
    metrics["loss"] = loss
    return loss, metrics
