"""The one exception type for mistakes a user can make, and registry lookup."""

from __future__ import annotations

from typing import Mapping, TypeVar

T = TypeVar("T")


class ArvlaError(ValueError):
    """A bad value from the user: unknown name, wrong shape, NaN action, corrupt file.

    The message always names the bad value and, where there is a closed set, the valid choices.
    """


def lookup(registry: Mapping[str, T], name: str, kind: str) -> T:
    """`registry[name]`, or an ArvlaError that lists the valid names of this `kind`."""
    try:
        return registry[name]
    except KeyError:
        valid = ", ".join(sorted(registry)) or "(none registered)"
        raise ArvlaError(f"unknown {kind} {name!r}; valid {kind}s: {valid}") from None
