"""The SO-101 expert's memory rebuilt from the simulator state alone, so it can label ANY state.

`envs.so101.experts.expert_step` carries an `ExpertState` (primitive, phase, timer). At a state
another policy reached (DAgger) `expert_state_from` rebuilds it from the `PhysState` (and the
episode's goal vector, which the env keeps in `state.info["goal"]`):

* primitive: the first one whose goal does not hold -- PickPlace: its `placed` predicate (the
  object in the bin or cup), else the object released and resting at its release point; Push:
  its stop test. A placed object with the jaws still low beside it keeps the primitive, in RETREAT.
* phase, timer 0. PickPlace: both jaws touch the object and the gripper is commanded closed ->
  LIFT, CARRY once at the carry height, LOWER once over the release point (and its gate open);
  both jaws touch but the gripper is open, or the open jaws sit at the grasp point with the
  right roll -> CLOSE; otherwise APPROACH (a dropped or knocked object is grasped again). Push:
  with the jaws below the hover height LIFTOFF (lift, then approach), otherwise APPROACH.

The expert plans its next joint targets from the previous command (`phys.ctrl`). A policy that
pressed the arm into the table or an object leaves commands the arm never reached (measured:
0.6-0.7 rad apart after random joint walks), and planning from those turned shoulder_pan to its
range end; so at a state it takes over, each arm joint whose command is more than `RESYNC_RAD`
from the measured joint is planned from the measured one (`resynced`). Along the expert's own
motion the servos follow within that, and at reset command and joints agree, so nothing changes.

At a reset state the rebuild is `expert_init()`: from reset the resumed expert runs exactly as
the expert does. `resumed_expert_agent` is the expert as an `envs.rollout.Agent` whose `init`
rebuilds; `expert_label` is the action at one state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.physics import PhysState
from envs.rollout import Agent
from envs.so101 import experts as ex
from envs.so101 import robot as so101
from envs.so101 import scene as sc
from envs.so101.expert_plans import PickPlace, grasp_of
from envs.so101.experts import ExpertConfig, ExpertState, expert_step

__all__ = ["expert_label", "expert_state_from", "primitive_state", "resumed_expert_agent"]

PLACED_XY_M = 0.02      # default `placed`: origin within this of the release point, horizontally ...
PLACED_Z_M = 0.01       # ... and vertically
HAND_CLEAR_M = 0.06     # the TCP this far from a placed object (or up at the carry height): the primitive is left
RESYNC_RAD = 0.15       # an arm joint's command this far from the measured joint: plan from the measured one


def resynced(info: sc.So101SceneInfo, phys: PhysState) -> PhysState:
    """`phys` with each arm joint's command (`ctrl`, the expert's planning start) that is more than
    `RESYNC_RAD` from the measured joint position replaced by the measured one."""
    act, adr = jnp.asarray(info.robot_actuators[:5]), jnp.asarray(info.robot_qpos_adr[:5])
    cmd, q = phys.ctrl[act], phys.qpos[adr]
    return phys.replace(ctrl=phys.ctrl.at[act].set(jnp.where(jnp.abs(cmd - q) > RESYNC_RAD, q, cmd)))


def _jaws_touch(info: sc.So101SceneInfo, phys: PhysState, body: int) -> tuple[jax.Array, jax.Array]:
    """(both jaws touch body [], either does [])."""
    fixed = phys.body_contact[body, info.gripper_body]
    moving = phys.body_contact[body, info.moving_jaw_body]
    return fixed & moving, fixed | moving


def _pick_state(cfg: ExpertConfig, prim: PickPlace, info, phys: PhysState, goal):
    """(primitive done [] bool, phase [] int32) of a PickPlace."""
    grasp = grasp_of(prim.obj)
    body = info.body(prim.obj)
    obj, tcp = phys.xpos[body], ex._tcp(info, phys)
    face, grasp_pt = ex._grasp_point(cfg, prim, info, phys)
    place = prim.place(info, phys, goal)
    carry_z = ex._carry_z(cfg, prim, info, place)
    both, either = _jaws_touch(info, phys, body)
    grip_cmd = phys.ctrl[info.robot_actuators[5]]
    closed = grip_cmd < 0.5 * (ex.GRIP_CLOSED_RAD + grasp.open_rad)
    centre = obj + jnp.array([0.0, 0.0, grasp.height_m])
    in_jaws = both & (jnp.linalg.norm(tcp - centre) <= grasp.half_width_m + 0.03)   # not "lost"
    gate_place = True if prim.gate_place is None else prim.gate_place(info, phys, goal)
    place_tol = cfg.pos_tol_m if prim.place_tol_m is None else prim.place_tol_m
    over_place = (jnp.linalg.norm((place - obj)[:2]) < place_tol) & gate_place   # release point - TCP
    lifted = tcp[2] > carry_z - 0.012
    held_phase = jnp.where(over_place, ex.LOWER, jnp.where(lifted, ex.CARRY, ex.LIFT))
    q_cmd = phys.ctrl[jnp.asarray(info.robot_actuators[:5])]
    roll_ok = jnp.abs(ex._roll_error(so101.forward_kinematics(q_cmd), face)) < cfg.roll_tol_rad
    at_grasp = (jnp.linalg.norm(grasp_pt - tcp) < cfg.pos_tol_m) & roll_ok
    phase = jnp.where(in_jaws & closed, held_phase, jnp.where(in_jaws | at_grasp, ex.CLOSE, ex.APPROACH))
    if prim.placed is None:
        rests = ((jnp.linalg.norm((obj - place)[:2]) < PLACED_XY_M) & (jnp.abs(obj[2] - place[2]) < PLACED_Z_M))
        placed = rests & ~either
    else:
        placed = prim.placed(info, phys, goal)
    phase = jnp.where(placed, ex.RETREAT, phase)
    clear = (jnp.linalg.norm(tcp - obj) > HAND_CLEAR_M) | lifted   # lifted: RETREAT's own end
    return placed & clear, phase


def _push_state(cfg: ExpertConfig, prim, info, phys: PhysState, goal):
    """(primitive done, phase) of a Push."""
    low = ex._tcp(info, phys)[2] < info.table_top_z + cfg.push_height_m + cfg.hover_m - cfg.pos_tol_m
    return prim.done(info, phys, goal), jnp.where(low, ex.P_LIFTOFF, ex.P_APPROACH)


def primitive_state(cfg: ExpertConfig, prim, info: sc.So101SceneInfo, phys: PhysState, goal: jax.Array):
    """(done bool [], phase int32 []) of ONE plan primitive at `phys`."""
    fn = _pick_state if isinstance(prim, PickPlace) else _push_state
    done, phase = fn(cfg, prim, info, phys, goal)
    return jnp.asarray(done, bool), jnp.asarray(phase, jnp.int32)


def expert_state_from(cfg: ExpertConfig, plan: tuple, info: sc.So101SceneInfo, phys: PhysState,
                      goal: jax.Array) -> ExpertState:
    """The expert's memory rebuilt from `phys` (ONE world; `plan` static, `goal` the episode's goal
    vector): the first primitive whose goal does not hold, its phase from the state, timer 0."""
    rows = [primitive_state(cfg, prim, info, phys, goal) for prim in plan]
    done = jnp.stack([d for d, _ in rows])
    phases = jnp.stack([p for _, p in rows])
    n = len(plan)
    step = jnp.where(jnp.all(done), n, jnp.argmax(~done)).astype(jnp.int32)
    phase = jnp.where(step < n, phases[jnp.minimum(step, n - 1)], 0).astype(jnp.int32)
    return ExpertState(step, phase, jnp.int32(0))


def expert_label(cfg: ExpertConfig, plan: tuple, info: sc.So101SceneInfo, phys: PhysState, goal: jax.Array,
                 est: ExpertState | None = None) -> jax.Array:
    """The expert's joint targets [6] at `phys`, with memory `est` (rebuilt from `phys` when None),
    planned from the measured joints where the command has run away from them (`resynced`)."""
    phys = resynced(info, phys)
    est = expert_state_from(cfg, plan, info, phys, goal) if est is None else est
    return expert_step(cfg, plan, info, phys, goal, est)[0]


def resumed_expert_agent(cfg: ExpertConfig, plan: tuple, info: sc.So101SceneInfo) -> Agent:
    """`envs.rollout.Agent` of the expert (as `experts.expert_agent`) whose `init` rebuilds its
    memory from the state (goal from `state.info["goal"]`): it may start at any state. Its first
    step plans from the measured joints where the command ran away from them (`resynced`)."""

    def init(state):
        phys = resynced(info, state.pipeline_state)
        return expert_state_from(cfg, plan, info, phys, state.info["goal"]), jnp.bool_(True)

    def act(carry, state, key):
        est, first = carry
        phys = state.pipeline_state
        phys = jax.tree.map(lambda a, b: jnp.where(first, a, b), resynced(info, phys), phys)
        action, est = expert_step(cfg, plan, info, phys, state.info["goal"], est)
        return action, (est, jnp.bool_(False)), {}

    return Agent(init, act)
