"""LoRA adapters for the ARVLAT policy, and SpinVLA's spectrally projected LoRA (paper §3.6, B.1).

LoRA parameters are a separate pytree keyed by the dotted path of the weight they adapt in the
policy params (list indices as path segments)::

    lora = {"encoder.layers.0.attn.query.w": {"A": [r, in], "B": [out, r]}, ...}

The adapted weight is `W = W_0 + (alpha / r) (B A)^T`; the transpose is there because this
project stores linear weights as `w [in, out]` (`y = x w`) while LoRA's factors follow Hu et
al.'s `[out, in]` convention. `A` starts small and random, `B` at zero, so the adapted policy
starts out equal to the frozen one. The paper's settings are the defaults: rank 32, alpha 64,
dropout 0.1, on the attention query and value projections and the feed-forward matrices of the
policy's transformer encoder. The encoder is weight-tied across its recursive passes, so one
adapter per weight serves every pass.

One adapter may cover several weights that read the same input: its key joins their paths with
`+` and its `B` rows are their output columns, concatenated in that order. `ACTION_HEAD` is
such an adapter over the three action heads, one `[d_model, 7]` map from the final feature to
the action (pre-tanh), which is what spectral LoRA needs to see as a single layer.

The policy applies plain weights (`nn.linear`), so LoRA is applied by merging: `apply_lora`
returns policy params with the low-rank update added, and `policy.apply` runs unchanged.

Dropout: LoRA drops the branch's input, `y = x W_0 + s B A dropout(x)`. With merged weights the
mask has to live in the weights: `apply_lora(..., train=True)` drops columns of `A` (input
features of the branch) with inverted scaling, `W = W_0 + s (B A diag(m / (1 - p)))^T`. That is
exactly input dropout on the branch with one mask per input feature shared by every row the
merged weight is applied to in that forward pass (all samples, tokens and recursive passes),
so its expectation matches LoRA's and each feature is kept with probability 1 - p, but the
noise is correlated across the batch. For independent masks per sample, `jax.vmap` the merge
and the policy call over the batch with one key per sample.

Spectral LoRA. The paper projects the gradient of the LoRA parameters with the trajectory
projector `Pi_k*` of §3.4, an operator on action trajectories `R^{T*d}`, without saying how
it acts on a weight gradient. Here it acts through the action head, the one adapted layer
whose output *is* the action:

1. `action_subspace` turns the trajectory basis `U_traj [T*d, k]` (time-major `vec`) into a
   per-step action basis `U_act [d, k_d]`: the leading left singular vectors of `U_traj`
   reshaped `[T, d, k] -> [d, T*k]`, i.e. the eigenvectors of `sum_t Pi_tt`, the d x d
   diagonal blocks of `Pi = U_traj U_traj^T`. These are the action directions the demonstrated
   trajectory subspace uses at any step; `k_d` keeps `energy` of that sum's trace (by analogy
   with the paper's 85% variance rule) unless given. (An exact version would need a subspace
   `S` with `vec(Delta tau)` in span(Pi) for *every* sequence of per-step changes in `S`, i.e.
   all of `R^T (x) S` inside span(Pi), so `k >= T dim S`; for a basis computed from
   demonstrations that `S` is generically `{0}`. A weight shared across time steps cannot be
   held to the trajectory subspace exactly.)
2. `spectral_projector` replaces the `B` factor of the action-head adapter (its output side,
   rows = action dims) by `U_act U_act^T B`. The head's update is `Delta z = s B A h` for any
   feature h, so once every update of `B` lies in span(U_act), so does every change the adapter
   makes to the predicted (pre-tanh) action, at every step, for every input. `A` acts on the
   hidden feature, which has no action-space meaning, and is left free.
3. Hidden-layer adapters (attention, feed-forward) have no action space to project onto; their
   gradients pass unchanged. So with hidden adapters on, the policy's *total* action change is
   not confined to span(U_act), only the head adapter's share of it; adapt the head alone
   (`targets=(), action_head=True`) to confine all of it. A Jacobian pullback would constrain
   hidden layers to first order only, at a per-step cost far above the paper's "one matrix
   multiplication"; it is not done.

`spectral_projection(projector_fn)` is the transform. Put it *after* adamw: Adam rescales each
coordinate by its own second moment, which rotates a projected gradient out of the subspace,
so projecting only before adamw (the paper's wording, exact for SGD) does not keep the weights
in it. Projecting both before and after also keeps Adam's first moment in the subspace::

    P = spectral_projector(action_subspace(bank_basis, horizon, 7))
    tx = optim.chain(optim.clip_by_global_norm(1.0), spectral_projection(P),
                     optim.adamw(5e-4, weight_decay=0.01), spectral_projection(P))
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import nn
from envs.errors import ArvlaError
from arvla_jax.optim import EmptyState, GradientTransformation

PyTree = Any

ATTENTION_QV = r"encoder\.layers\.\d+\.attn\.(query|value)\.w"  # query and value projections
ATTENTION_ALL = r"encoder\.layers\.\d+\.attn\.(query|key|value|out)\.w"  # every attention matrix
FEED_FORWARD = r"encoder\.layers\.\d+\.ff\.layers\.\d+\.w"  # both feed-forward matrices
ACTION_HEAD = "head_pos.w+head_rot.w+head_grip.w"  # the three heads as one [d_model, 7] map
_JOIN = "+"


@dataclasses.dataclass(frozen=True)
class LoRAConfig:
    rank: int = 32  # r; an adapter's rank is min(r, in, out) (ACTION_HEAD: at most 7)
    alpha: float = 64.0  # the update is scaled by alpha / r (r = `rank`, also where clamped)
    dropout: float = 0.1  # drop rate of the branch's input features when train=True
    targets: tuple[str, ...] = (ATTENTION_QV, FEED_FORWARD)  # regexes, full-matched on dotted paths of matrices
    action_head: bool = False  # also adapt the joint action head (spectral LoRA constrains it)
    a_init_scale: float = 1.0  # A ~ truncated normal with variance a_init_scale / in

    def __post_init__(self):
        if self.rank < 1:
            raise ArvlaError(f"LoRA rank must be >= 1, got {self.rank}")
        if not 0.0 <= self.dropout < 1.0:
            raise ArvlaError(f"LoRA dropout must be in [0, 1), got {self.dropout}")
        for pattern in self.targets:
            try:
                re.compile(pattern)
            except re.error as err:
                raise ArvlaError(f"LoRA target {pattern!r} is not a valid regex: {err}") from None

    @property
    def scale(self) -> float:
        return self.alpha / self.rank

    @classmethod
    def tiny(cls) -> "LoRAConfig":
        """Rank 4 (same alpha / r = 2 as the paper's 64 / 32) for CPU tests."""
        return cls(rank=4, alpha=8.0)


# ---------------------------------------------------------------------------------------------
# paths into the policy params


def _path_str(path) -> str:
    parts = []
    for entry in path:
        if isinstance(entry, jax.tree_util.DictKey):
            parts.append(str(entry.key))
        elif isinstance(entry, jax.tree_util.SequenceKey):
            parts.append(str(entry.idx))
        else:
            parts.append(str(getattr(entry, "name", entry)))
    return ".".join(parts)


def _matrices(params: PyTree) -> dict[str, jax.Array]:
    """Dotted path -> leaf, for every 2-D leaf (linear weights `[in, out]`)."""
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    return {_path_str(path): leaf for path, leaf in flat if jnp.ndim(leaf) == 2}


def _get(tree, parts):
    for part in parts:
        tree = tree[int(part)] if isinstance(tree, (list, tuple)) else tree[part]
    return tree


def _set(tree, parts, value):
    """A copy of `tree` with the leaf at `parts` replaced (containers along the path copied)."""
    if not parts:
        return value
    head, rest = parts[0], parts[1:]
    if isinstance(tree, (list, tuple)):
        items = list(tree)
        items[int(head)] = _set(items[int(head)], rest, value)
        return type(tree)(items)
    out = dict(tree)
    out[head] = _set(tree[head], rest, value)
    return out


def lora_targets(policy_params: PyTree, cfg: LoRAConfig) -> dict[str, tuple[str, ...]]:
    """Adapter key -> the dotted paths of the weights it adapts, sorted by key.

    Raises ArvlaError (listing the matrices there are) when a target pattern matches nothing.
    """
    matrices = _matrices(policy_params)
    found: dict[str, tuple[str, ...]] = {}
    for pattern in cfg.targets:
        hits = [path for path in matrices if re.fullmatch(pattern, path)]
        if not hits:
            raise ArvlaError(f"LoRA target {pattern!r} matches no weight matrix; matrices: {', '.join(matrices)}")
        found.update({path: (path,) for path in hits})
    if cfg.action_head:
        members = tuple(ACTION_HEAD.split(_JOIN))
        missing = [m for m in members if m not in matrices]
        if missing:
            raise ArvlaError(f"action_head=True but the policy has no {missing}; matrices: {', '.join(matrices)}")
        if any(m in found for m in members):
            raise ArvlaError(f"targets also match an action-head weight of {ACTION_HEAD!r}; adapt it once")
        found[ACTION_HEAD] = members
    return dict(sorted(found.items()))


def _members(key: str) -> tuple[str, ...]:
    return tuple(key.split(_JOIN))


def _in_out(policy_params: PyTree, key: str) -> tuple[int, list[int]]:
    shapes = [jnp.shape(_get(policy_params, m.split("."))) for m in _members(key)]
    if len({s[0] for s in shapes}) != 1:
        raise ArvlaError(f"LoRA adapter {key!r} joins weights with different input sizes: {shapes}")
    return shapes[0][0], [s[1] for s in shapes]


# ---------------------------------------------------------------------------------------------
# init / merge


def lora_init(key: jax.Array, policy_params: PyTree, cfg: LoRAConfig) -> dict:
    """`{path: {"A": [r, in], "B": [out, r]}}` for every target; `B = 0` (no change at init)."""
    targets = lora_targets(policy_params, cfg)
    lora = {}
    for adapter_key, k in zip(targets, jax.random.split(key, max(len(targets), 1))):
        in_dim, outs = _in_out(policy_params, adapter_key)
        rank = min(cfg.rank, in_dim, sum(outs))
        lora[adapter_key] = {
            "A": nn.variance_scaling(k, (rank, in_dim), in_dim, cfg.a_init_scale),
            "B": jnp.zeros((sum(outs), rank), jnp.float32),
        }
    return lora


def _check_lora(policy_params: PyTree, lora_params: dict) -> None:
    for adapter_key, factors in lora_params.items():
        if set(factors) != {"A", "B"}:
            raise ArvlaError(f"LoRA entry {adapter_key!r} must hold exactly 'A' and 'B', got {sorted(factors)}")
        try:
            in_dim, outs = _in_out(policy_params, adapter_key)
        except (KeyError, IndexError, TypeError):
            raise ArvlaError(f"LoRA entry {adapter_key!r} names no weight of the policy params") from None
        a_shape, b_shape = jnp.shape(factors["A"]), jnp.shape(factors["B"])
        if len(a_shape) != 2 or len(b_shape) != 2 or a_shape[1] != in_dim or b_shape != (sum(outs), a_shape[0]):
            raise ArvlaError(
                f"LoRA entry {adapter_key!r}: A must be [r, {in_dim}] and B [{sum(outs)}, r]; "
                f"got A {a_shape}, B {b_shape}"
            )


def _add_deltas(policy_params: PyTree, lora_params: dict, cfg: LoRAConfig, sign: float, keep=None) -> PyTree:
    """`W + sign * scale * (B A diag(keep))^T` for every adapter; `keep[key]`: `[in]` or None."""
    _check_lora(policy_params, lora_params)
    out = policy_params
    for adapter_key, factors in lora_params.items():
        a = factors["A"]
        if keep is not None:
            a = a * keep[adapter_key][None, :]  # [r, in]
        # full float32: a TF32 product would round B off the spectral subspace
        delta = (sign * cfg.scale) * jnp.matmul(factors["B"], a, precision=jax.lax.Precision.HIGHEST).T  # [in, out]
        start = 0
        for member in _members(adapter_key):
            parts = member.split(".")
            weight = _get(out, parts)
            width = jnp.shape(weight)[1]
            out = _set(out, parts, weight + delta[:, start : start + width].astype(weight.dtype))
            start += width
    return out


def merge(policy_params: PyTree, lora_params: dict, cfg: LoRAConfig) -> PyTree:
    """Policy params with every adapted weight replaced by `W + (alpha / r) (B A)^T`."""
    return _add_deltas(policy_params, lora_params, cfg, 1.0)


def unmerge(merged_params: PyTree, lora_params: dict, cfg: LoRAConfig) -> PyTree:
    """The inverse of `merge`: subtract `(alpha / r) (B A)^T` again (exact up to rounding)."""
    return _add_deltas(merged_params, lora_params, cfg, -1.0)


def apply_lora(
    policy_params: PyTree,
    lora_params: dict,
    cfg: LoRAConfig,
    key: jax.Array | None = None,
    train: bool = False,
) -> PyTree:
    """Merged params for one forward pass; `train=True` with `cfg.dropout > 0` needs `key`.

    In training each adapter's input features are dropped with rate `cfg.dropout` (one mask per
    feature for the whole pass, inverted scaling; see the module docstring). Otherwise `merge`.
    """
    if not train or cfg.dropout == 0.0:
        return merge(policy_params, lora_params, cfg)
    if key is None:
        raise ArvlaError(f"apply_lora(train=True) with dropout={cfg.dropout} needs a PRNG key")
    keep = {}
    for adapter_key, k in zip(lora_params, jax.random.split(key, max(len(lora_params), 1))):
        in_dim = jnp.shape(lora_params[adapter_key]["A"])[1]
        mask = jax.random.bernoulli(k, 1.0 - cfg.dropout, (in_dim,))
        keep[adapter_key] = mask.astype(jnp.float32) / (1.0 - cfg.dropout)  # [in]
    return _add_deltas(policy_params, lora_params, cfg, 1.0, keep)


def make_lora_loss(loss_fn: Callable[..., Any], cfg: LoRAConfig) -> Callable[..., Any]:
    """Wrap `loss_fn(policy_params, *args, **kwargs)` into
    `lora_loss(lora_params, frozen_policy_params, *args, lora_key=None, **kwargs)`.

    The frozen params pass through `stop_gradient`, so `jax.grad(lora_loss)` (argument 0)
    differentiates the LoRA factors only and JAX never builds the frozen weights' backward pass
    (e.g. the vision encoder, which sits before every adapter). `lora_key` turns on LoRA dropout
    (`apply_lora(train=True)`); other keywords go to `loss_fn` (e.g. the policy's dropout `key`).
    """

    def lora_loss(lora_params, frozen_policy_params, *args, lora_key=None, **kwargs):
        frozen = jax.lax.stop_gradient(frozen_policy_params)
        merged = apply_lora(frozen, lora_params, cfg, key=lora_key, train=lora_key is not None)
        return loss_fn(merged, *args, **kwargs)

    return lora_loss


# ---------------------------------------------------------------------------------------------
# spectral LoRA


def action_subspace(
    basis, horizon: int, action_dim: int, *, energy: float = 0.85, rank: int | None = None
) -> np.ndarray:
    """Host-side: the per-step action basis `U_act` float32 `[d, k_d]` of a trajectory basis.

    basis: `[T*d, k]` orthonormal, trajectories flattened time-major (`[T, d] -> [T*d]`).
    Left singular vectors of the basis reshaped `[d, T*k]`, largest first; `k_d = rank` if
    given, else the fewest whose squared singular values reach `energy` of their sum (= k).
    """
    basis = np.asarray(basis, np.float64)
    if basis.ndim != 2 or basis.shape[0] != horizon * action_dim:
        raise ArvlaError(f"basis must be [T*d={horizon * action_dim}, k]; got shape {basis.shape}")
    if not 0.0 < energy <= 1.0:
        raise ArvlaError(f"energy must be in (0, 1], got {energy}")
    k = basis.shape[1]
    blocks = basis.reshape(horizon, action_dim, k).transpose(1, 0, 2).reshape(action_dim, horizon * k)
    u, s, _ = np.linalg.svd(blocks, full_matrices=False)
    if rank is None:
        share = np.cumsum(s**2) / np.sum(s**2)
        rank = int(np.searchsorted(share, energy - 1e-12) + 1)
    if not 1 <= rank <= u.shape[1]:
        raise ArvlaError(f"action subspace rank must be in [1, {u.shape[1]}], got {rank}")
    return u[:, :rank].astype(np.float32)


def chunk_action_basis(action_basis, horizon: int, head_widths: Sequence[int] = (3, 3, 1)) -> np.ndarray:
    """Host-side: the per-step basis `U_act [d, k_d]` as a basis `[d*H, k_d*H]` of the joint head's
    outputs for a policy predicting `horizon` = H actions per chunk.

    The joint head (`ACTION_HEAD`) concatenates its heads' outputs, each laid out step-major: head
    `j` of width `w_j` puts step t's dimension i at row `H * sum(w[:j]) + t * w_j + i`. Column
    `t * k_d + c` is `U_act[:, c]` placed on step t's rows, so the projector `U U^T` applies
    `U_act U_act^T` to every step's action and never mixes steps; with H = 1 it is `U_act`.
    """
    basis = np.asarray(action_basis, np.float32)
    widths = tuple(int(w) for w in head_widths)
    if basis.ndim != 2 or basis.shape[0] != sum(widths):
        raise ArvlaError(f"action_basis must be [d={sum(widths)}, k_d] for heads {widths}; got {basis.shape}")
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ArvlaError(f"horizon must be an int >= 1, got {horizon!r}")
    d, k = basis.shape
    out = np.zeros((d * horizon, k * horizon), np.float32)
    starts = np.cumsum((0,) + widths[:-1])  # each head's first dimension in the per-step action
    for t in range(horizon):
        for start, width in zip(starts, widths):
            rows = horizon * start + t * width + np.arange(width)
            out[rows, t * k:(t + 1) * k] = basis[start:start + width]
    return out


def spectral_projector(action_basis, keys: Sequence[str] = (ACTION_HEAD,)) -> Callable[[dict], dict]:
    """`projector_fn(tree) -> tree` for LoRA-shaped trees (gradients, updates or params).

    action_basis: `[d, k_d]` orthonormal (`action_subspace`). For each adapter in `keys`, `B`
    `[d, r]` becomes `U U^T B`; `A` and every other adapter pass unchanged.
    """
    basis = jnp.asarray(action_basis, jnp.float32)
    if basis.ndim != 2:
        raise ArvlaError(f"action_basis must be [d, k_d]; got shape {tuple(basis.shape)}")
    projector = jnp.matmul(basis, basis.T, precision=jax.lax.Precision.HIGHEST)  # [d, d]
    keys = tuple(keys)

    def projector_fn(tree: dict) -> dict:
        missing = [k for k in keys if k not in tree]
        if missing:
            raise ArvlaError(
                f"spectral projection needs LoRA entries {missing} (LoRAConfig(action_head=True) adds "
                f"{ACTION_HEAD!r}); entries: {', '.join(tree) or '(none)'}"
            )
        out = dict(tree)
        for k in keys:
            b = tree[k]["B"]
            if jnp.shape(b)[0] != projector.shape[0]:
                raise ArvlaError(
                    f"LoRA entry {k!r} has B {jnp.shape(b)}; the action basis is for d={projector.shape[0]}"
                )
            projected = jnp.matmul(projector, b, precision=jax.lax.Precision.HIGHEST)  # [d, r]
            out[k] = dict(tree[k], B=projected.astype(b.dtype))
        return out

    return projector_fn


def spectral_projection(projector_fn: Callable[[dict], dict]) -> GradientTransformation:
    """A stateless transform applying `projector_fn` to the updates (chain it after adamw)."""

    def init(params):
        del params
        return EmptyState()

    def update(updates, state, params=None):
        del params
        return projector_fn(updates), state

    return GradientTransformation(init, update)
