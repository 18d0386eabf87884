"""The LIBERO expert's memory rebuilt from the simulator state alone, so it can label ANY state.

`expert_step` (envs.libero.experts) carries a three-integer `ExpertState` (plan row, phase,
timer). A state that another policy reached (DAgger) comes without it; `expert_state_from`
rebuilds it from the `PhysState`:

* plan row: the first row whose sub-goal does not hold yet -- pick_place: the object rests at
  its target point, out of the fingers; open / close drawer, turn_on, close_door: the joint is
  past the row's goal (the test that ends the expert's own pull / turn / push, a little beyond
  LIBERO's threshold); push: the object is at its target. A row done but with the hand still at it (the object just
  released, the handle just let go) stays the current row, in the phase that backs the hand away.
* phase within the row, timer 0. pick_place: the object pinched between the fingers (the fingers
  stopped by it short of their command, at its width) and the grip commanded -> LIFT, or CARRY
  once at the carry height, LOWER once over the target, SLIDE inside an opening; pinched but the
  grip not (yet) commanded, or the open fingers at the grasp point -> CLOSE; within
  `CONVERGE_XY_M` of the grasp point horizontally and between it and the approach height ->
  DESCEND (which centres and turns the hand at its height before coming down); otherwise
  APPROACH (also for a knocked-off or dropped object: grasp it again); held at the place point, or
  the fingers opening round it there -> RELEASE; let go on the target -> BACKOUT out of an opening,
  then RETREAT (up, until the hand is clear and the row done). Drawers and the knob:
  the handle / bar pinched -> pull / turn; otherwise approach.

The rebuild at a reset state is `expert_init()` (row 0, APPROACH), so an expert started with it
from reset runs exactly as the expert always did. `resumed_expert_agent` is the expert as an
`envs.rollout.Agent` whose `init` rebuilds; `expert_label` is the action at one state and
`stateless_expert_agent` the expert acting with it at every step;
`switched_agent` runs one agent for a number of steps and then another, started (its `init`)
at the switch state -- a disturbed prefix, then the resumed expert.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs.libero import experts as ex
from envs.libero.expert_plans import (CLOSE_DOOR, CLOSE_DRAWER, KINDS, NONE, OPEN_DRAWER, PICK_PLACE, PUSH, TURN_ON,
                                      ExpertConfig, ExpertPlan)
from envs.libero.experts import ExpertState, expert_step
from envs.physics import PhysState
from envs.rollout import Agent

__all__ = ["expert_label", "expert_state_from", "resumed_expert_agent", "row_state", "stateless_expert_agent",
           "switched_agent"]

PLACED_XY_M = 0.05        # object origin within this of its target point (horizontally) ...
PLACED_BELOW_M = 0.10     # ... and at most this far below its release point (it drops when let go)
HAND_CLEAR_M = 0.06       # the hand this far from a finished row's object / handle: the row is left
PINCH_SLACK_M = 0.004     # finger opening up to this over the object's half-width: it is pinched
CONVERGE_XY_M = 0.03      # the TCP this near the grasp point horizontally, below the approach height: descend from there
SETTLED_MPS = 0.02        # fingers closing slower than this have stopped: the grip is as firm as it gets


def _fingers(cfg: ExpertConfig, phys: PhysState):
    """(finger opening [] m, commanded opening [] m)."""
    return jnp.mean(phys.qpos[jnp.asarray(cfg.finger_qpos_adr)]), phys.ctrl[cfg.gripper_actuator]


def _stopped_fingers(cfg: ExpertConfig, phys: PhysState, half_width) -> jax.Array:
    """bool []: the fingers stand open short of their command, at about `half_width` (something is
    between them; fingers still closing through free space stand wider)."""
    opening, command = _fingers(cfg, phys)
    return (opening > command + 0.001) & (opening < half_width + PINCH_SLACK_M)


def _settled(cfg: ExpertConfig, phys: PhysState) -> jax.Array:
    """bool []: the fingers no longer close (always, where the config does not know their
    velocities; an opening is a finger's joint position, so closing is a negative velocity)."""
    if cfg.finger_dof_adr is None:
        return jnp.bool_(True)
    return jnp.mean(phys.qvel[jnp.asarray(cfg.finger_dof_adr)]) > -SETTLED_MPS


def _on_segment(p, a, b) -> jax.Array:
    """Horizontal distance [] of point p from the segment a-b."""
    ab = (b - a)[:2]
    t = jnp.clip(jnp.dot((p - a)[:2], ab) / jnp.maximum(jnp.dot(ab, ab), 1e-9), 0.0, 1.0)
    return jnp.linalg.norm((a + t * jnp.concatenate([ab, jnp.zeros(1)]) - p)[:2])


def _to_segment(p, a, b) -> jax.Array:
    """Distance [] of point p from the segment a-b (3-D)."""
    ab = b - a
    t = jnp.clip(jnp.dot(p - a, ab) / jnp.maximum(jnp.dot(ab, ab), 1e-9), 0.0, 1.0)
    return jnp.linalg.norm(a + t * ab - p)


def _pick_place_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(row done [] bool, phase [] int32) of a pick_place row."""
    tcp, tcp_rot = phys.site_xpos[cfg.tcp_site], phys.site_xmat[cfg.tcp_site]
    obj = phys.xpos[row.obj]
    place = ex._target_point(row, phys)
    grasp, rot_des = ex._grasp_frame(cfg, row, phys, tcp_rot[:, 1])
    _, rot_err = ex._rot_action(cfg, rot_des, tcp_rot)
    reach = jnp.hypot(row.grasp_radius, row.grasp_height)
    near = jnp.linalg.norm(tcp - obj) < reach + 0.03          # the expert's own "holding" test
    pinched = near & _stopped_fingers(cfg, phys, row.pinch_half)
    _, command = _fingers(cfg, phys)
    grip_opening = 0.02 * (1.0 - row.grip)                    # the row's grip action as a finger opening
    # the grip commanded and the fingers come to rest on the object (lifting while they still
    # close, the grip not yet built, lets a flat box slip out)
    firm = pinched & (command <= grip_opening + 0.002) & _settled(cfg, phys)
    tcp_minus_obj = tcp - obj
    lifted = jnp.abs(row.carry_z + tcp_minus_obj[2] - tcp[2]) < 0.015
    carry_xy = place[:2] + row.entry[:2] + tcp_minus_obj[:2]
    over_target = jnp.linalg.norm(carry_xy - tcp[:2]) < cfg.pos_tol_m
    has_entry = jnp.linalg.norm(row.entry) > 0
    in_slide = has_entry & (jnp.abs(obj[2] - place[2]) < 0.02) & (_on_segment(obj, place + row.entry, place) < 0.02)
    held_phase = jnp.where(in_slide, ex.SLIDE, jnp.where(over_target, ex.LOWER,
                                                          jnp.where(lifted, ex.CARRY, ex.LIFT)))
    at_grasp = (jnp.linalg.norm(grasp - tcp) < cfg.pos_tol_m) & (rot_err < ex.DESCEND_ROT_TOL)
    # Near the grasp point and below the approach height the expert converges from where the hand
    # is (DESCEND corrects sideways and turns at the current height, then comes down) instead of
    # going back up to its hover point: as a label at every step of a policy that descends a little
    # off the expert's line, the return to the hover point teaches it to rise over the object.
    converging = ((jnp.linalg.norm((grasp - tcp)[:2]) < CONVERGE_XY_M) & (tcp[2] >= grasp[2] - 0.01)
                  & (tcp[2] <= obj[2] + row.approach_dz + cfg.pos_tol_m))
    free_phase = jnp.where(at_grasp, ex.CLOSE, jnp.where(converging, ex.DESCEND, ex.APPROACH))
    phase = jnp.where(firm, held_phase, jnp.where(pinched, ex.CLOSE, free_phase))
    # At the place point (the end of LOWER, or of SLIDE into an opening) the held object is let go:
    # RELEASE, while the fingers still grip it and while they open round it.
    at_place = jnp.linalg.norm(obj - place) < cfg.pos_tol_m
    opening, _ = _fingers(cfg, phys)
    letting_go = at_place & near & (command > grip_opening + 0.002) & (opening < command - 0.002)
    phase = jnp.where((firm & at_place) | letting_go, ex.RELEASE, phase)
    rests = ((jnp.linalg.norm((obj - place)[:2]) < PLACED_XY_M) & (obj[2] < place[2] + cfg.pos_tol_m + 0.005)
             & (obj[2] > place[2] - PLACED_BELOW_M))
    placed = rests & ~pinched & ~letting_go
    # let go: back out of an opening (until the hand stands |entry| further from the object), then up
    backed_out = jnp.linalg.norm(tcp_minus_obj[:2]) > row.grasp_radius + 0.5 * jnp.linalg.norm(row.entry[:2])
    phase = jnp.where(placed, jnp.where(has_entry & ~backed_out, ex.BACKOUT, ex.RETREAT), phase)
    return placed & (jnp.linalg.norm(tcp - obj) > reach + HAND_CLEAR_M), phase


def _drawer_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(row done, phase) of open_drawer / close_drawer."""
    opening = row.kind == OPEN_DRAWER
    q = phys.qpos[row.joint_adr]
    gap = jnp.linalg.norm(phys.geom_xpos[row.handle_geom] - phys.site_xpos[cfg.tcp_site])
    holds = jnp.where(opening, q < row.joint_goal, q > row.joint_goal)   # the expert's own end of D_MOVE
    _, command = _fingers(cfg, phys)
    pinched = opening & (gap < 0.04) & (command < 0.005) & _stopped_fingers(cfg, phys, 0.02)
    handle, standoff, insert, rot_des = ex.drawer_frame(cfg, row, phys)
    tcp = phys.site_xpos[cfg.tcp_site]
    _, rot_err = ex._rot_action(cfg, rot_des, phys.site_xmat[cfg.tcp_site])
    at = handle + jnp.where(row.from_above, 0.0, insert) * row.axis   # where D_INSERT ends
    turned = rot_err < ex.DESCEND_ROT_TOL
    # turned, on the line from the standoff point to the handle: going in; at its end: closing
    # the fingers round the bar (opening), or pushing it (closing the drawer)
    going_in = turned & (_to_segment(tcp, at + standoff, at) < 0.012)
    at_handle = turned & (jnp.linalg.norm(at - tcp) < cfg.pos_tol_m)
    phase = jnp.where(at_handle, jnp.where(opening, ex.D_CLOSE, ex.D_MOVE),
                      jnp.where(going_in, ex.D_INSERT, ex.D_APPROACH))
    phase = jnp.where(pinched, ex.D_MOVE, phase)
    # let go and away from the handle, a drawer that slid back by less than the expert's overshoot
    # still counts as moved (the hand backing away may drag it a little)
    kept = jnp.where(opening, q < row.joint_goal + ex.DRAWER_OVERSHOOT_M, q > row.joint_goal - ex.DRAWER_OVERSHOOT_M)
    holds = holds | (kept & ~pinched & (gap > 0.02))
    phase = jnp.where(holds, jnp.where(pinched, ex.D_RELEASE, ex.D_RETREAT), phase)
    return holds & (gap > HAND_CLEAR_M), phase


def _knob_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(row done, phase) of turn_on."""
    q = phys.qpos[row.joint_adr]
    axis_xy, bar = phys.xpos[row.obj], phys.geom_xpos[row.handle_geom]
    grasp = jnp.array([axis_xy[0], axis_xy[1], bar[2]])
    gap = jnp.linalg.norm(grasp - phys.site_xpos[cfg.tcp_site])
    holds = q >= row.joint_goal   # the expert's own end of K_TURN
    _, command = _fingers(cfg, phys)
    pinched = (gap < 0.01) & (command < 0.005) & _stopped_fingers(cfg, phys, 0.02)
    _, rot_des = ex.knob_frame(cfg, row, phys)
    _, rot_err = ex._rot_action(cfg, rot_des, phys.site_xmat[cfg.tcp_site])
    turned = rot_err < ex.DESCEND_ROT_TOL
    # turned, on the way down from the point above the bar: descending; at the bar: closing
    coming_down = turned & (_to_segment(phys.site_xpos[cfg.tcp_site], grasp + jnp.array([0.0, 0.0, 0.08]), grasp) < 0.01)
    phase = jnp.where(turned & (gap < cfg.pos_tol_m), ex.K_CLOSE, jnp.where(coming_down, ex.K_DESCEND, ex.K_APPROACH))
    phase = jnp.where(pinched, ex.K_TURN, phase)
    phase = jnp.where(holds, jnp.where(pinched, ex.K_RELEASE, ex.K_RETREAT), phase)
    return holds & (gap > HAND_CLEAR_M), phase


def _push_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(row done, phase) of push."""
    obj = phys.xpos[row.obj]
    remaining = jnp.linalg.norm((ex._target_point(row, phys) - obj)[:2])
    return remaining < ex.PUSH_TOL_M, jnp.int32(ex.P_APPROACH)


def _door_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(row done, phase) of close_door."""
    return phys.qpos[row.joint_adr] > row.joint_goal, jnp.int32(ex.C_APPROACH)


def _none_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    return jnp.bool_(True), jnp.int32(0)


_REBUILDS = {NONE: _none_state, PICK_PLACE: _pick_place_state, OPEN_DRAWER: _drawer_state,
             CLOSE_DRAWER: _drawer_state, TURN_ON: _knob_state, PUSH: _push_state, CLOSE_DOOR: _door_state}


def row_state(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState) -> tuple[jax.Array, jax.Array]:
    """(done bool [], phase int32 []) of ONE plan row (`row` unbatched) at `phys`."""
    def branch(fn):
        def rebuild(r, p):
            done, phase = fn(cfg, r, p)
            return jnp.asarray(done, bool), jnp.asarray(phase, jnp.int32)
        return rebuild

    return jax.lax.switch(row.kind, tuple(branch(_REBUILDS.get(k, _none_state)) for k in range(len(KINDS))),
                          row, phys)


def expert_state_from(cfg: ExpertConfig, plan: ExpertPlan, phys: PhysState) -> ExpertState:
    """The expert's memory rebuilt from `phys` alone (ONE world; `plan` [S, ...]): the first plan
    row whose sub-goal does not hold, its phase from the state, timer 0 (module docstring)."""
    n_rows = plan.kind.shape[0]
    rows = [row_state(cfg, ex._row(plan, s), phys) for s in range(n_rows)]   # S is static (3)
    done = jnp.stack([d for d, _ in rows])
    phases = jnp.stack([p for _, p in rows])
    step = jnp.where(jnp.all(done), n_rows, jnp.argmax(~done)).astype(jnp.int32)
    phase = jnp.where(step < n_rows, phases[jnp.minimum(step, n_rows - 1)], 0).astype(jnp.int32)
    return ExpertState(step, phase, jnp.int32(0))


def expert_label(cfg: ExpertConfig, plan: ExpertPlan, phys: PhysState, est: ExpertState | None = None) -> jax.Array:
    """The expert's action [7] at `phys` (ONE world), with memory `est` (rebuilt from `phys` when None)."""
    est = expert_state_from(cfg, plan, phys) if est is None else est
    return expert_step(cfg, plan, phys, est)[0]


def resumed_expert_agent(cfg: ExpertConfig, plan_row: ExpertPlan) -> Agent:
    """`envs.rollout.Agent` of the expert (as `experts.expert_agent`) whose `init` rebuilds its
    memory from the state: it may start at any state. Carry: the `ExpertState`."""
    return Agent(lambda state: expert_state_from(cfg, plan_row, state.pipeline_state),
                 lambda est, state, key: (*expert_step(cfg, plan_row, state.pipeline_state, est), {}))


def stateless_expert_agent(cfg: ExpertConfig, plan_row: ExpertPlan) -> Agent:
    """The expert with no memory of its own: every step's action is `expert_label` at that state,
    its memory rebuilt from the state alone (DAgger's rebuilt labels), so its action at a state
    never depends on who drove the world there. Its carry is only a record: the memory rebuilt at
    the last state it acted at (at the first state, by `init`); no action reads it."""

    def act(carry, state, key):
        est = expert_state_from(cfg, plan_row, state.pipeline_state)
        return expert_step(cfg, plan_row, state.pipeline_state, est)[0], est, {}

    return Agent(lambda state: expert_state_from(cfg, plan_row, state.pipeline_state), act)


def switched_agent(first: Agent, then: Agent, switch_step: jax.Array | int) -> Agent:
    """An agent that is `first` for the steps before `switch_step` (traced) and `then` from it on,
    `then`'s carry made by `then.init` at the state of the switch step (robot-agnostic). Both act
    every step (a vmapped world cannot skip one); aux: {"switched": bool [] `then` acted, and the
    carries each agent acted with, "first_carry" and "then_carry"}."""

    def init(state) -> tuple[jax.Array, Any, Any]:
        return jnp.int32(0), first.init(state), then.init(state)

    def act(carry, state, key):
        t, first_carry, then_carry = carry
        at_switch = t == switch_step
        then_carry = jax.tree.map(lambda fresh, old: jnp.where(at_switch, fresh, old), then.init(state), then_carry)
        first_action, next_first, _ = first.act(first_carry, state, key)
        then_action, next_then, _ = then.act(then_carry, state, key)
        switched = t >= switch_step
        action = jnp.where(switched, then_action, first_action)
        aux = {"switched": switched, "first_carry": first_carry, "then_carry": then_carry}
        return action, (t + 1, next_first, next_then), aux

    return Agent(init, act)
