"""A task's goal as an ARRAY table, so the goal itself can be traced (one row per world).

`envs.libero.predicates.goal_holds` takes a goal whose ids are static Python ints: one compiled program
per goal. Here the same conjuncts become fixed-size arrays -- up to MAX_CONJUNCTS conjuncts of
(predicate id, bodies, site, half-extents, contact bodies, joint qpos addresses, bound,
direction) -- and `holds(phys, row)` evaluates a row with jnp ops and `lax.switch`, so a vmapped
rollout can give every world its own task. Unused conjuncts are TRUE. The definitions are those
of `envs.libero.predicates` (LIBERO's, facts C.4-C.5) and agree with `goal_holds` exactly
(tests/test_libero_tasks.py).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.errors import ArvlaError
from envs.libero import predicates as P
from envs.physics import PhysState

MAX_CONJUNCTS = 3       # LIBERO-10 task 8 has three
MAX_JOINTS = 3          # joints one Open/Close/TurnOn/TurnOff may test (a cabinet has three drawers)

PRED_TRUE, PRED_FALSE, PRED_ON, PRED_ON_SITE, PRED_IN, PRED_OPEN, PRED_CLOSE, PRED_TURNON, PRED_TURNOFF, \
    PRED_UP, PRED_IN_CONTACT = range(11)
PREDICATE_IDS = {"true": PRED_TRUE, "false": PRED_FALSE, "on": PRED_ON, "on_site": PRED_ON_SITE, "in": PRED_IN,
                 "open": PRED_OPEN, "close": PRED_CLOSE, "turnon": PRED_TURNON, "turnoff": PRED_TURNOFF,
                 "up": PRED_UP, "in_contact": PRED_IN_CONTACT}


class GoalTable(NamedTuple):
    """Conjuncts of one goal (leading axes [..., G] for stacked tables)."""

    pred: jax.Array          # int32 [G] PRED_* id
    body_a: jax.Array        # int32 [G] the object the predicate is about
    body_b: jax.Array        # int32 [G] On(a, b): b; InContact: b
    site: jax.Array          # int32 [G] On/In(a, region): the region site
    half_extents: jax.Array  # float32 [G, 3] the site's half-extents
    contact: jax.Array       # bool [G, nbody] bodies whose contact with a counts (On)
    need_contact: jax.Array  # bool [G] On(a, region): the region belongs to an object
    qpos_adr: jax.Array      # int32 [G, J] joints of Open/Close/TurnOn/TurnOff
    qpos_mask: jax.Array     # bool [G, J]
    bound: jax.Array         # float32 [G] joint threshold
    above: jax.Array         # bool [G] Open/Close: the test is q > bound (else q < bound)


def build(mj_model: mujoco.MjModel, resolved: Sequence[tuple], max_conjuncts: int = MAX_CONJUNCTS) -> GoalTable:
    """The table of a goal resolved by `predicates.resolve_goal` (numpy arrays, host side)."""
    if len(resolved) > max_conjuncts:
        raise ArvlaError(f"goal has {len(resolved)} conjuncts; the goal table holds at most {max_conjuncts}")
    G, J, nbody = max_conjuncts, MAX_JOINTS, mj_model.nbody
    t = dict(pred=np.full(G, PRED_TRUE, np.int32), body_a=np.zeros(G, np.int32), body_b=np.zeros(G, np.int32),
             site=np.zeros(G, np.int32), half_extents=np.zeros((G, 3), np.float32),
             contact=np.zeros((G, nbody), bool), need_contact=np.zeros(G, bool),
             qpos_adr=np.zeros((G, J), np.int32), qpos_mask=np.zeros((G, J), bool),
             bound=np.zeros(G, np.float32), above=np.zeros(G, bool))
    for g, (name, *args) in enumerate(resolved):
        if name not in PREDICATE_IDS:
            raise ArvlaError(f"unknown resolved predicate {name!r}; valid: {', '.join(PREDICATE_IDS)}")
        t["pred"][g] = PREDICATE_IDS[name]
        if name == "on":
            body_a, body_b, *rest = args
            t["body_a"][g], t["body_b"][g] = body_a, body_b
            t["contact"][g, [body_b, *(rest[0] if rest else ())]] = True
        elif name == "on_site":
            body_a, site, half, parents = args
            t["body_a"][g], t["site"][g], t["half_extents"][g] = body_a, site, half
            t["contact"][g, list(parents)] = True
            t["need_contact"][g] = bool(parents)
        elif name == "in":
            body_a, site, half = args
            t["body_a"][g], t["site"][g], t["half_extents"][g] = body_a, site, half
        elif name in ("open", "close", "turnon", "turnoff"):
            qpos_adr, bound, *direction = args
            if len(qpos_adr) > J:
                raise ArvlaError(f"{name} tests {len(qpos_adr)} joints; the goal table holds at most {J}")
            t["qpos_adr"][g, :len(qpos_adr)] = qpos_adr
            t["qpos_mask"][g, :len(qpos_adr)] = True
            t["bound"][g] = bound
            # open_below -> q < bound; close_above -> q > bound
            t["above"][g] = (not direction[0]) if name == "open" else (bool(direction[0]) if direction else False)
        elif name == "up":
            t["body_a"][g] = args[0]
        elif name == "in_contact":
            t["body_a"][g], t["body_b"][g] = args
    return GoalTable(**t)


def stack(tables: Sequence[GoalTable]) -> GoalTable:
    """[T, ...] table of several goals over the same model."""
    return GoalTable(*(np.stack(parts) for parts in zip(*tables)))


def _on(phys: PhysState, row):
    pa, pb = phys.xpos[row["a"]], phys.xpos[row["b"]]
    touching = jnp.any(phys.body_contact[row["a"]] & row["contact"])
    return (pb[2] <= pa[2]) & (jnp.linalg.norm(pa[:2] - pb[:2]) < P.ON_XY_TOLERANCE_M) & touching


def _on_site(phys: PhysState, row):
    size = row["half"]
    delta = phys.site_xmat[row["site"]] @ (phys.xpos[row["a"]] - phys.site_xpos[row["site"]])
    in_z = (size[2] - P.ON_SITE_BELOW_M < delta[2]) & (delta[2] < size[2] + P.ON_SITE_ABOVE_M)
    in_xy = jnp.all(jnp.abs(delta[:2]) < size[:2])
    touching = jnp.any(phys.body_contact[row["a"]] & row["contact"])
    return in_z & in_xy & (touching | ~row["need_contact"])


def _in(phys: PhysState, row):
    extent = jnp.abs(phys.site_xmat[row["site"]] @ row["half"])
    p, centre = phys.xpos[row["a"]], phys.site_xpos[row["site"]]
    lower = (centre - extent).at[2].add(-P.IN_SITE_LOWER_Z_M)
    return jnp.all(p > lower) & jnp.all(p < centre + extent)


def _q(phys: PhysState, row):
    return phys.qpos[row["qpos_adr"]], row["qpos_mask"]


def _open(phys: PhysState, row):
    q, mask = _q(phys, row)
    past = jnp.where(row["above"], q > row["bound"], q < row["bound"])
    return jnp.any(past & mask)


def _close(phys: PhysState, row):
    q, mask = _q(phys, row)
    past = jnp.where(row["above"], q > row["bound"], q < row["bound"])
    return jnp.all(past | ~mask)


def _turnon(phys: PhysState, row):
    q, mask = _q(phys, row)
    return jnp.any((q >= row["bound"]) & mask)


def _turnoff(phys: PhysState, row):
    q, mask = _q(phys, row)
    return jnp.all((q < row["bound"]) | ~mask)


_BRANCHES = (
    lambda phys, row: jnp.bool_(True),                              # PRED_TRUE
    lambda phys, row: jnp.bool_(False),                             # PRED_FALSE
    _on, _on_site, _in, _open, _close, _turnon, _turnoff,
    lambda phys, row: phys.xpos[row["a"], 2] >= P.UP_HEIGHT_M,      # PRED_UP
    lambda phys, row: phys.body_contact[row["a"], row["b"]],        # PRED_IN_CONTACT
)


def conjuncts_hold(phys: PhysState, table: GoalTable) -> jax.Array:
    """bool [G]: each conjunct of ONE goal row (traced) in `phys`."""
    def one(pred, a, b, site, half, contact, need_contact, qpos_adr, qpos_mask, bound, above):
        row = dict(a=a, b=b, site=site, half=half, contact=contact, need_contact=need_contact,
                   qpos_adr=qpos_adr, qpos_mask=qpos_mask, bound=bound, above=above)
        return jax.lax.switch(pred, _BRANCHES, phys, row)

    return jax.vmap(one)(table.pred, table.body_a, table.body_b, table.site,
                         jnp.asarray(table.half_extents, jnp.float32), table.contact, table.need_contact,
                         table.qpos_adr, table.qpos_mask, jnp.asarray(table.bound, jnp.float32), table.above)


def holds(phys: PhysState, table: GoalTable) -> jax.Array:
    """bool []: the whole goal (AND of its conjuncts), LIBERO's `_check_success`."""
    return jnp.all(conjuncts_hold(phys, table))
