"""Flow-matching action head: a velocity field over action chunks, trained by conditional flow
matching and sampled by Euler integration (HeteroMotion §3.2, after Lipman et al. 2022 and Liu's
rectified flow, the loss pi0 and SmolVLA use).

The paper's convention, kept here everywhere: **tau = 0 is pure noise, tau = 1 is data.**

    eps ~ N(0, I)                           [B, H, A]
    A_tau = tau A + (1 - tau) eps           the straight path from noise (tau=0) to data (tau=1)
    u = d A_tau / d tau = A - eps           the target velocity (the "denoising vector field")
    L = E_{A, eps, tau} ||v(A_tau, o, tau) - u||^2     squared norm over the chunk, batch mean
    sampling: A_0 = eps;  A_{tau+dt} = A_tau + dt v(A_tau, o, tau);  dt = 1 / n_steps, up to tau = 1

(Some implementations, e.g. LeRobot's SmolVLA code, run the opposite way, tau = 1 noise and
u = eps - A, and integrate with dt < 0; the two are the same model up to tau -> 1 - tau and v -> -v.)

Velocity network: one SiLU MLP over [flatten(A_tau) H*A; sincos(tau) time_dim; cond D] -> H*A.
Flattening the chunk lets every action see every other one (the chunk's actions are strongly
correlated) with nothing beyond `nn.mlp`; at the chunk sizes used here (H*A up to a few hundred)
the first layer stays small. A per-timestep network with attention over the chunk would scale
better to long chunks. The conditioning is an input like the others (concatenation is a learned
linear map of it in the first layer).

Library code never jits; shapes are checked in Python at trace time and raise ArvlaError.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import nn
from envs.errors import ArvlaError, lookup

# pi0's tau distribution in this convention: tau = s (1 - x), x ~ Beta(1.5, 1), s = 0.999, which
# puts more weight on the noisy end (tau near 0) and never trains exactly at the data end
_BETA_A, _BETA_B, _BETA_TAU_MAX = 1.5, 1.0, 0.999
# periods (in units of tau) of the sinusoidal time embedding, as in pi0: 4e-3 resolves the 1/n
# step of a sampler with hundreds of steps, 4.0 keeps the slowest channel monotone on [0, 1]
_MIN_PERIOD, _MAX_PERIOD = 4e-3, 4.0
_OUT_INIT_SCALE = 0.01  # variance scale of the output layer at init: velocities start near 0


def _tau_uniform(key: jax.Array, batch: int) -> jax.Array:
    return jax.random.uniform(key, (batch,), jnp.float32)  # U[0, 1)


def _tau_beta(key: jax.Array, batch: int) -> jax.Array:
    x = jax.random.beta(key, _BETA_A, _BETA_B, (batch,), jnp.float32)
    return _BETA_TAU_MAX * (1.0 - x)  # in [0, 0.999], density rising towards tau = 0


# tau distributions for training: name -> (key, batch) -> tau float32 [B]
TAU_DISTRIBUTIONS: dict[str, Callable[[jax.Array, int], jax.Array]] = {
    "uniform": _tau_uniform,  # the paper states no distribution; uniform is the plain CFM choice
    "beta": _tau_beta,  # pi0's, see _BETA_*
}


@dataclasses.dataclass(frozen=True)
class FlowHeadConfig:
    horizon: int = 1  # H, actions per chunk the head models jointly
    action_dim: int = 7  # A, size of one action (7: pos 3, axis-angle rot 3, gripper 1)
    hidden: int = 256  # width of each hidden layer of the velocity MLP
    n_layers: int = 3  # hidden layers of the velocity MLP (SiLU between layers)
    time_dim: int = 64  # size of the sinusoidal tau embedding (even: sin and cos halves)
    n_euler_steps: int = 10  # Euler steps from noise (tau=0) to data (tau=1) when sampling
    tau_dist: str = "uniform"  # training tau: "uniform" U[0,1) | "beta" (pi0's, noisy end weighted)

    def __post_init__(self):
        lookup(TAU_DISTRIBUTIONS, self.tau_dist, "tau distribution")
        for name in ("horizon", "action_dim", "hidden", "n_layers", "n_euler_steps"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ArvlaError(f"FlowHeadConfig.{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.time_dim, (int, np.integer)) or self.time_dim < 2 or self.time_dim % 2:
            raise ArvlaError(f"FlowHeadConfig.time_dim must be an even int >= 2, got {self.time_dim!r}")

    @property
    def chunk_size(self) -> int:
        """H * A, the length of a flattened chunk."""
        return self.horizon * self.action_dim

    @classmethod
    def tiny(cls) -> "FlowHeadConfig":
        """A CPU-sized preset for tests."""
        return cls(hidden=64, n_layers=2, time_dim=16)


# ---------------------------------------------------------------------------------------------
# init / velocity


def init(key: jax.Array, cfg: FlowHeadConfig, cond_dim: int) -> dict:
    """Velocity-MLP parameters `{"layers": [linear] * (n_layers + 1)}` for conditioning `[B, cond_dim]`."""
    if not isinstance(cond_dim, (int, np.integer)) or cond_dim < 0:
        raise ArvlaError(f"cond_dim must be an int >= 0, got {cond_dim!r}")
    dims = (cfg.chunk_size + cfg.time_dim + int(cond_dim),) + (cfg.hidden,) * cfg.n_layers
    keys = jax.random.split(key, cfg.n_layers + 1)
    layers = [nn.linear_init(k, d_in, d_out) for k, d_in, d_out in zip(keys, dims[:-1], dims[1:])]
    layers.append(nn.linear_init(keys[-1], cfg.hidden, cfg.chunk_size, scale=_OUT_INIT_SCALE))
    return {"layers": layers}


def time_embedding(tau: jax.Array, dim: int) -> jax.Array:
    """Sinusoidal code of the flow time: `tau [B] -> [B, dim]` = [sin(2 pi tau / p); cos(2 pi tau / p)]
    over `dim / 2` periods p geometric in [4e-3, 4]."""
    fraction = jnp.linspace(0.0, 1.0, dim // 2, dtype=jnp.float32)  # [dim/2]
    period = _MIN_PERIOD * (_MAX_PERIOD / _MIN_PERIOD) ** fraction  # [dim/2]
    angle = tau.astype(jnp.float32)[:, None] * (2.0 * math.pi / period)[None, :]  # [B, dim/2]
    return jnp.concatenate([jnp.sin(angle), jnp.cos(angle)], axis=-1)  # [B, dim]


def _shape_str(x) -> str:
    return f"shape {tuple(np.shape(x))}"


def cond_dim_of(params: dict, cfg: FlowHeadConfig) -> int:
    """The conditioning size `params` were built for (read off the first layer's shape)."""
    return int(np.shape(params["layers"][0]["w"])[0]) - cfg.chunk_size - cfg.time_dim


def _check_cond(params: dict, cfg: FlowHeadConfig, cond) -> int:
    layers = params["layers"]
    if len(layers) != cfg.n_layers + 1 or np.shape(layers[-1]["w"])[1] != cfg.chunk_size:
        raise ArvlaError(
            f"flow params have {len(layers) - 1} hidden layers and {np.shape(layers[-1]['w'])[1]} outputs; "
            f"cfg wants n_layers={cfg.n_layers} and H*A={cfg.chunk_size}: init them with this cfg"
        )
    cond_dim = cond_dim_of(params, cfg)
    shape = np.shape(cond)
    if len(shape) != 2 or shape[1] != cond_dim:
        raise ArvlaError(f"cond must be float32 [B, D={cond_dim}] (the size init was given); got {_shape_str(cond)}")
    return int(shape[0])


def _check_chunk(cfg: FlowHeadConfig, chunk, batch: int, what: str) -> None:
    expected = (batch, cfg.horizon, cfg.action_dim)
    if tuple(np.shape(chunk)) != expected:
        raise ArvlaError(
            f"{what} must be float32 [B={batch}, H={cfg.horizon}, A={cfg.action_dim}]; got {_shape_str(chunk)}"
        )


def _check_tau(tau, batch: int) -> jax.Array:
    shape = tuple(np.shape(tau))
    if shape not in ((), (batch,)):
        raise ArvlaError(f"tau must be float32 [B={batch}] (or a scalar, broadcast); got {_shape_str(tau)}")
    return jnp.broadcast_to(jnp.asarray(tau, jnp.float32), (batch,))


def velocity(params: dict, cfg: FlowHeadConfig, cond: jax.Array, noisy_actions: jax.Array, tau: jax.Array) -> jax.Array:
    """Predicted velocity d A_tau / d tau: `cond [B, D]`, `noisy_actions [B, H, A]`, `tau [B]` -> `[B, H, A]`."""
    batch = _check_cond(params, cfg, cond)
    _check_chunk(cfg, noisy_actions, batch, "noisy_actions")
    tau = _check_tau(tau, batch)
    x = jnp.concatenate(
        [
            noisy_actions.reshape(batch, cfg.chunk_size).astype(jnp.float32),  # [B, H*A]
            time_embedding(tau, cfg.time_dim),  # [B, T]
            cond.astype(jnp.float32),  # [B, D]
        ],
        axis=-1,
    )
    return nn.mlp(params, x, activation=jax.nn.silu).reshape(batch, cfg.horizon, cfg.action_dim)


# ---------------------------------------------------------------------------------------------
# training loss


def draw_noise_and_tau(key: jax.Array, cfg: FlowHeadConfig, batch: int) -> tuple[jax.Array, jax.Array]:
    """The draws `loss` makes from `key`: `(eps [B, H, A] ~ N(0, I), tau [B] ~ cfg.tau_dist)`."""
    k_noise, k_tau = jax.random.split(key)
    noise = jax.random.normal(k_noise, (batch, cfg.horizon, cfg.action_dim), jnp.float32)
    tau = lookup(TAU_DISTRIBUTIONS, cfg.tau_dist, "tau distribution")(k_tau, batch)
    return noise, tau


def loss(
    params: dict,
    cfg: FlowHeadConfig,
    cond: jax.Array,
    actions: jax.Array,
    key: jax.Array | None,
    *,
    noise: jax.Array | None = None,
    tau: jax.Array | None = None,
) -> tuple[jax.Array, dict]:
    """Flow-matching loss `(loss [], metrics)` for data chunks `actions [B, H, A]` given `cond [B, D]`.

    With tau = 0 noise and tau = 1 data: A_tau = tau A + (1 - tau) eps, target u = A - eps, and
    loss = mean over the batch of ||velocity(cond, A_tau, tau) - u||^2 (summed over the H*A chunk
    entries, the paper's squared norm). eps and tau come from `key` (`draw_noise_and_tau`) unless
    given as `noise [B, H, A]` / `tau [B]`. metrics: "loss" and "velocity_mse" (per-entry mean).
    """
    batch = _check_cond(params, cfg, cond)
    _check_chunk(cfg, actions, batch, "actions")
    if noise is None or tau is None:
        if key is None:
            raise ArvlaError("the flow-matching loss draws noise and tau: pass a PRNG key (or both noise and tau)")
        drawn_noise, drawn_tau = draw_noise_and_tau(key, cfg, batch)
        noise = drawn_noise if noise is None else noise
        tau = drawn_tau if tau is None else tau
    _check_chunk(cfg, noise, batch, "noise")
    tau = _check_tau(tau, batch)
    actions = actions.astype(jnp.float32)
    t = tau[:, None, None]  # [B, 1, 1]
    noisy = t * actions + (1.0 - t) * noise  # [B, H, A], noise at tau=0, data at tau=1
    target = actions - noise  # [B, H, A]
    pred = velocity(params, cfg, cond, noisy, tau)  # [B, H, A]
    value = jnp.mean(jnp.sum(jnp.square(pred - target), axis=(1, 2)))
    return value, {"loss": value, "velocity_mse": value / cfg.chunk_size}


# ---------------------------------------------------------------------------------------------
# sampling


def _resolve_steps(n_steps) -> int:
    if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 1:
        raise ArvlaError(f"n_steps must be a Python int >= 1 (it is static), got {n_steps!r}")
    return int(n_steps)


def euler_integrate(
    velocity_fn: Callable[[jax.Array, jax.Array], jax.Array], x0: jax.Array, n_steps: int
) -> jax.Array:
    """Integrate dx/dtau = velocity_fn(x, tau) from tau = 0 to 1 with `n_steps` forward-Euler steps.

    `x0 [B, ...]`; `velocity_fn(x [B, ...], tau [B]) -> [B, ...]` is evaluated at tau_k = k / n,
    k = 0 .. n-1 (never at tau = 1), so x_{k+1} = x_k + v(x_k, tau_k) / n. Returns x at tau = 1.
    """
    n_steps = _resolve_steps(n_steps)
    batch = np.shape(x0)[0]

    def step(x, k):
        tau = jnp.full((batch,), k.astype(jnp.float32) / n_steps)  # [B]
        return x + velocity_fn(x, tau) / n_steps, None

    x1, _ = jax.lax.scan(step, x0, jnp.arange(n_steps, dtype=jnp.int32))
    return x1


def sample(
    params: dict, cfg: FlowHeadConfig, cond: jax.Array, key: jax.Array, n_steps: int | None = None
) -> jax.Array:
    """Action chunks `[B, H, A]` for `cond [B, D]`: start from eps = N(0, I) drawn from `key`
    (`jax.random.normal(key, (B, H, A))`) at tau = 0 and Euler-integrate the learned velocity to
    tau = 1 in `n_steps` (static; default `cfg.n_euler_steps`). Samples are not clipped.
    """
    batch = _check_cond(params, cfg, cond)
    n_steps = _resolve_steps(cfg.n_euler_steps if n_steps is None else n_steps)
    if key is None:
        raise ArvlaError("sample needs a PRNG key for the starting noise")
    noise = jax.random.normal(key, (batch, cfg.horizon, cfg.action_dim), jnp.float32)
    return euler_integrate(lambda x, tau: velocity(params, cfg, cond, x, tau), noise, n_steps)
