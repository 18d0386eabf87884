"""Turning parsed flags into the explicit values the library takes (shared by the commands)."""

from __future__ import annotations

import jax

from arvla_jax.presets import TASK_EXPERT_NOISE
from envs.errors import ArvlaError


def given(value, default):
    """`value` when the flag was given, else `default` (an explicit 0 stays 0)."""
    return default if value is None else value


def resolve_backend(name: str) -> str:
    """"auto" is MuJoCo C ("c") on a CPU and MJX on an accelerator; other names pass through."""
    if name != "auto":
        return name
    return "c" if jax.default_backend() == "cpu" else "mjx"


def expert_noise(value: float | None, default: float = TASK_EXPERT_NOISE) -> float:
    return given(value, default)


def names(text: str) -> tuple[str, ...]:
    """The non-empty items of a comma list, stripped."""
    return tuple(item.strip() for item in text.split(",") if item.strip())


def ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ArvlaError(f"expected a comma list of integers, got {text!r}") from None


def floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ArvlaError(f"expected a comma list of numbers, got {text!r}") from None


def policy_overrides(args) -> dict:
    """The ARVLATConfig fields the chunk and recursion flags (`flags.chunks`, `flags.recursion`) set, for
    `presets.policy_config`."""
    fields = {"action_horizon": args.action_horizon, "chunk_exec": args.chunk_exec, "chunk_steps": args.chunk_steps,
              "n_rec": args.n_rec}
    return {k: v for k, v in fields.items() if v is not None}
