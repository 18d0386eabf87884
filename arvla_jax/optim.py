"""Optimizers as `(init, update)` pairs of pure functions over pytrees.

The same contract as optax, so an optax transform and one of these can stand in for each other:
`init(params) -> state`, `update(updates, state, params=None) -> (updates, state)`. Updates are
what gets *added* to the parameters (`apply_updates`), so a learning rate enters as a negative
scale. A full optimizer is a `chain` of small transforms, e.g. the paper's (§4.4) recipe:

    tx = chain(clip_by_global_norm(1.0),
               adamw(warmup_cosine_decay_schedule(0.0, 3e-4, 500, 50_000, 3e-6), weight_decay=1e-4))
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Union

import jax
import jax.numpy as jnp

from envs.errors import ArvlaError

PyTree = Any
Schedule = Callable[[jax.Array], jax.Array]  # int step count [] -> scalar value []
ScalarOrSchedule = Union[float, Schedule]
MaskOrFn = Union[None, PyTree, Callable[[PyTree], PyTree]]


class GradientTransformation(NamedTuple):
    """A pair of pure functions; `update` may ignore `params` unless it needs them (weight decay)."""

    init: Callable[[PyTree], Any]
    update: Callable[..., tuple[PyTree, Any]]


class EmptyState(NamedTuple):
    """State of a transform that keeps none."""


class ScaleByAdamState(NamedTuple):
    count: jax.Array  # int32 [], number of updates taken so far
    mu: PyTree  # like params: first moment (EMA of gradients)
    nu: PyTree  # like params: second moment (EMA of squared gradients)


class ScaleByScheduleState(NamedTuple):
    count: jax.Array  # int32 [], step at which the schedule is evaluated next


class AddDecayedWeightsState(NamedTuple):
    """Weight decay keeps no state."""


# ---------------------------------------------------------------------------------------------
# tree helpers


def global_norm(tree: PyTree) -> jax.Array:
    """sqrt of the sum of squares of every element of every leaf; float32 [] for float32 trees."""
    leaves = jax.tree.leaves(tree)
    if not leaves:
        return jnp.zeros((), jnp.float32)
    return jnp.sqrt(sum(jnp.sum(jnp.square(leaf)) for leaf in leaves))


def apply_updates(params: PyTree, updates: PyTree) -> PyTree:
    """`params + updates`, leaf by leaf, keeping each parameter's dtype."""
    return jax.tree.map(lambda p, u: jnp.asarray(p + u).astype(jnp.asarray(p).dtype), params, updates)


def _safe_increment(count: jax.Array) -> jax.Array:
    # saturate rather than wrap around after 2**31 - 1 steps
    max_count = jnp.iinfo(count.dtype).max
    return jnp.where(count < max_count, count + 1, max_count)


def _resolve_mask(mask: MaskOrFn, params: PyTree) -> PyTree | None:
    if mask is None:
        return None
    return mask(params) if callable(mask) else mask


def weight_decay_mask(params: PyTree) -> PyTree:
    """True for matrices and conv kernels (ndim >= 2), False for biases and norm scales.

    The usual choice of what to decay; pass as `mask=weight_decay_mask`.
    """
    return jax.tree.map(lambda p: jnp.ndim(p) >= 2, params)


# ---------------------------------------------------------------------------------------------
# schedules


def constant_schedule(value: float) -> Schedule:
    """The same `value` at every step."""

    def schedule(count):
        del count
        return jnp.asarray(value, jnp.float32)

    return schedule


def warmup_cosine_decay_schedule(
    init_value: float,
    peak_value: float,
    warmup_steps: int,
    decay_steps: int,
    end_value: float = 0.0,
) -> Schedule:
    """Linear ramp `init_value -> peak_value` over `warmup_steps`, then half a cosine down to
    `end_value`, reached at step `decay_steps` (a total that includes the warm-up) and held after.

    Same values as `optax.warmup_cosine_decay_schedule` (with its default exponent 1).
    """
    if warmup_steps < 0:
        raise ArvlaError(f"warmup_steps must be >= 0, got {warmup_steps}")
    if decay_steps <= warmup_steps:
        raise ArvlaError(
            f"decay_steps ({decay_steps}) must exceed warmup_steps ({warmup_steps}): "
            "decay_steps counts the warm-up too"
        )
    cosine_steps = float(decay_steps - warmup_steps)
    # the floor as a fraction of the peak; the arithmetic below follows optax's order of
    # operations so the two agree to the last float32 bit, not just to rounding
    floor_frac = 0.0 if peak_value == 0.0 else end_value / peak_value

    def schedule(count):
        step = jnp.asarray(count, jnp.float32)
        if warmup_steps > 0:
            ramp_left = 1.0 - jnp.clip(step, 0.0, warmup_steps) / warmup_steps  # 1 -> 0
            warm = (init_value - peak_value) * ramp_left + peak_value
        else:
            warm = jnp.asarray(peak_value, jnp.float32)
        decay_t = jnp.minimum(step - warmup_steps, cosine_steps)
        cosine = 0.5 * (1.0 + jnp.cos(jnp.pi * decay_t / cosine_steps))  # 1 -> 0
        decayed = peak_value * ((1.0 - floor_frac) * cosine + floor_frac)
        return jnp.where(step < warmup_steps, warm, decayed)

    return schedule


# ---------------------------------------------------------------------------------------------
# transforms


def scale_by_adam(b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> GradientTransformation:
    """Adam's direction `m_hat / (sqrt(v_hat) + eps)` with bias-corrected moments (Kingma & Ba)."""

    def init(params):
        # two separate trees of zeros: one shared buffer would break buffer donation of the state
        mu = jax.tree.map(jnp.zeros_like, params)
        nu = jax.tree.map(jnp.zeros_like, params)
        return ScaleByAdamState(count=jnp.zeros((), jnp.int32), mu=mu, nu=nu)

    def update(updates, state, params=None):
        del params
        mu = jax.tree.map(lambda g, m: (1 - b1) * g + b1 * m, updates, state.mu)
        nu = jax.tree.map(lambda g, v: (1 - b2) * jnp.square(g) + b2 * v, updates, state.nu)
        count = _safe_increment(state.count)
        mu_corr = 1 - b1**count
        nu_corr = 1 - b2**count
        direction = jax.tree.map(
            lambda m, v: (m / mu_corr.astype(m.dtype)) / (jnp.sqrt(v / nu_corr.astype(v.dtype)) + eps),
            mu,
            nu,
        )
        return direction, ScaleByAdamState(count=count, mu=mu, nu=nu)

    return GradientTransformation(init, update)


def add_decayed_weights(weight_decay: float, mask: MaskOrFn = None) -> GradientTransformation:
    """Add `weight_decay * params` to the updates: decoupled weight decay (Loshchilov & Hutter).

    `mask` is a pytree of bools like params, or a function params -> such a tree; leaves where it
    is False are not decayed. Placed before the learning-rate scale, as in AdamW.
    """

    def init(params):
        del params
        return AddDecayedWeightsState()

    def update(updates, state, params=None):
        if params is None:
            raise ArvlaError("add_decayed_weights needs params: call update(updates, state, params)")
        leaf_mask = _resolve_mask(mask, params)
        if leaf_mask is None:
            new = jax.tree.map(lambda u, p: u + weight_decay * p, updates, params)
        else:
            new = jax.tree.map(
                lambda u, p, m: jnp.where(m, u + weight_decay * p, u), updates, params, leaf_mask
            )
        return new, state

    return GradientTransformation(init, update)


def frozen_mask(params: PyTree) -> PyTree:
    """True for every leaf under a dict key named "frozen" (e.g. a pretrained tower kept in the
    parameter tree so that checkpoints hold it), False elsewhere."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: any(getattr(k, "key", None) == "frozen" for k in path), params)


def decay_mask(params: PyTree) -> PyTree:
    """`frozen_mask` negated: what the trainer's AdamW decays. A frozen leaf gets a zero gradient
    (stop_gradient), hence an Adam direction of exactly 0, so leaving it out of the decay keeps it
    as loaded with no extra optimizer state."""
    return jax.tree.map(lambda m: not m, frozen_mask(params))


def scale_by_learning_rate(learning_rate: ScalarOrSchedule) -> GradientTransformation:
    """Multiply by `-learning_rate`; a schedule is evaluated at an internal step count (0 first)."""
    if not callable(learning_rate):
        lr_value = float(learning_rate)

        def init(params):
            del params
            return EmptyState()

        def update(updates, state, params=None):
            del params
            return jax.tree.map(lambda u: u * jnp.asarray(-lr_value, u.dtype), updates), state

        return GradientTransformation(init, update)

    def init_sched(params):
        del params
        return ScaleByScheduleState(count=jnp.zeros((), jnp.int32))

    def update_sched(updates, state, params=None):
        del params
        step_size = -learning_rate(state.count)
        new = jax.tree.map(lambda u: u * jnp.asarray(step_size, u.dtype), updates)
        return new, ScaleByScheduleState(count=_safe_increment(state.count))

    return GradientTransformation(init_sched, update_sched)


def clip_by_global_norm(max_norm: float) -> GradientTransformation:
    """Rescale the whole update tree so its global norm is at most `max_norm`."""

    def init(params):
        del params
        return EmptyState()

    def update(updates, state, params=None):
        del params
        norm = global_norm(updates)
        keep = norm < max_norm
        clipped = jax.tree.map(
            lambda u: jnp.where(keep, u, (u / norm.astype(u.dtype)) * max_norm), updates
        )
        return clipped, state

    return GradientTransformation(init, update)


def chain(*transforms: GradientTransformation) -> GradientTransformation:
    """Apply `transforms` in order; the state is the tuple of their states."""

    def init(params):
        return tuple(t.init(params) for t in transforms)

    def update(updates, state, params=None):
        if len(state) != len(transforms):
            raise ArvlaError(f"chain of {len(transforms)} transforms got a state of {len(state)} parts")
        new_state = []
        for t, s in zip(transforms, state):
            updates, s = t.update(updates, s, params)
            new_state.append(s)
        return updates, tuple(new_state)

    return GradientTransformation(init, update)


def adamw(
    learning_rate: ScalarOrSchedule,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    weight_decay: float = 1e-4,
    mask: MaskOrFn = None,
) -> GradientTransformation:
    """Adam with decoupled weight decay: `-lr * (adam_direction + weight_decay * params)`."""
    return chain(
        scale_by_adam(b1=b1, b2=b2, eps=eps),
        add_decayed_weights(weight_decay, mask),
        scale_by_learning_rate(learning_rate),
    )
