"""LIBERO's goal predicates (facts C.4) as jit-able functions of a `PhysState`.

Object arguments are body ids (static ints). Thresholds are LIBERO's own.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.physics import PhysState

ON_XY_TOLERANCE_M = 0.03  # ObjectState.check_ontop: horizontal distance between body origins
UP_HEIGHT_M = 1.0  # Up(a): z_a >= 1.0 m


def in_contact(phys: PhysState, body_a: int, body_b: int):
    return phys.body_contact[body_a, body_b]


def on(phys: PhysState, body_a: int, body_b: int):
    """On(a, b) for a movable object or fixture b: a above b, touching, origins within 3 cm in xy."""
    pa, pb = phys.xpos[body_a], phys.xpos[body_b]
    above = pb[2] <= pa[2]
    close = jnp.linalg.norm(pa[:2] - pb[:2]) < ON_XY_TOLERANCE_M
    return above & close & in_contact(phys, body_a, body_b)


def up(phys: PhysState, body_a: int):
    return phys.xpos[body_a, 2] >= UP_HEIGHT_M


PREDICATES = {"on": on, "up": up, "in_contact": in_contact}


def goal_holds(phys: PhysState, goal: tuple[tuple, ...]):
    """AND of the conjuncts in `goal`, each `(predicate_name, body_id, ...)` (static)."""
    result = jnp.bool_(True)
    for name, *args in goal:
        result = result & PREDICATES[name](phys, *args)
    return result
