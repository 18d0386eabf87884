"""One physics step function, two backends: MJX (accelerators) and MuJoCo C (CPU).

Both advance a `PhysState` by one control period (`n_substeps` physics steps with the control held)
and return the quantities that the controller, renderer and predicates read, computed at the
*end* of the period: body/geom/site/camera poses, the TCP Jacobian and a body-contact matrix.

* ``"mjx"``: `mjx.step` under `lax.scan`, then the part of `mjx.forward` that the derived
  quantities need (`mjx_derived`: no mass matrix, constraints or solver).
  This is the backend for GPUs/TPUs.
* ``"c"``: MuJoCo C, called from inside the jitted program through `jax.pure_callback`.
  The callback receives the whole batch of worlds at once (``vmap_method="broadcast_all"``),
  steps them with `mujoco.rollout` on a thread pool and fills the derived quantities of each
  result with the same part of `mj_forward` (`c_derived`).
  On a CPU this is thousands of times faster than MJX for a 7-link arm (see DEVICE.md), and the
  jitted program around it (renderer, policy, expert) does not change.

The state carries no backend-specific fields, so a trajectory can start on one backend and be
compared with the other (tests/test_physics.py).

Solver warm start: not carried. Every control period starts the constraint solver from a zero
`qacc_warmstart` on both backends (MJX: a fresh `mjx.make_data`; C: `mujoco.rollout` zeroes it
when no `initial_warmstart` is passed), and the substeps inside a period warm-start each other as
usual. Both backends therefore start a period from the same thing, which keeps them comparable,
and `PhysState` stays the backend-neutral (time, qpos, qvel, ctrl) plus derived quantities.
What carrying it would buy was measured (benchmarks/bench_warmstart.py, MuJoCo C 4.0.1 on the
2-core CPU, the expert's controls replayed on libero_spatial/0 and libero_goal/0, 8 worlds x 150
control steps x 10 substeps): 7.79 against 7.76-7.78 Newton iterations per physics step (0.1-0.4 %
fewer with the warm start), 3-5 % less host time per step (within the run-to-run noise of the
shared host), and trajectories that differ by under 4e-10 rad at the arm joints. Not worth a
backend-specific field in the state. (The MJX side, a zeroed `mjx.make_data` per period inside
the compiled step, has not been timed on a GPU yet.)
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np
from mujoco import mjx

from envs.batching import batched_like
from envs.errors import ArvlaError

BACKENDS = ("c", "mjx")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PhysState:
    """Simulator state of ONE world plus what is derived from it (all at the same instant)."""

    time: jax.Array  # []
    qpos: jax.Array  # [nq]
    qvel: jax.Array  # [nv]
    ctrl: jax.Array  # [nu] control held over the last period
    xpos: jax.Array  # [nbody, 3] body frame origins, world
    xquat: jax.Array  # [nbody, 4] (w, x, y, z)
    geom_xpos: jax.Array  # [ngeom, 3]
    geom_xmat: jax.Array  # [ngeom, 3, 3]
    site_xpos: jax.Array  # [nsite, 3]
    site_xmat: jax.Array  # [nsite, 3, 3]
    cam_xpos: jax.Array  # [ncam, 3]
    cam_xmat: jax.Array  # [ncam, 3, 3]
    tcp_jac: jax.Array  # [6, nv] rows: linear (3) then angular (3) velocity of the TCP site
    qfrc_bias: jax.Array  # [nv] Coriolis + gravity (+ gravcomp removed), for feed-forward terms
    body_contact: jax.Array  # bool [nbody, nbody], symmetric: any active contact between the bodies

    def replace(self, **kw) -> "PhysState":
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True, eq=False)
class Physics:
    """A compiled scene and how to step it. Hashable by identity, so it can be a static argument."""

    mj_model: mujoco.MjModel
    backend: str
    n_substeps: int
    tcp_site: int
    mjx_model: object = None  # mjx.Model when backend == "mjx"
    _c: object = None  # _CStepper when backend == "c"
    _jitted: dict = dataclasses.field(default_factory=dict, repr=False)  # MJX pieces traced once (`_traced_once`)

    @property
    def control_dt(self) -> float:
        return float(self.mj_model.opt.timestep) * self.n_substeps


def make_physics(mj_model: mujoco.MjModel, *, backend: str, n_substeps: int, tcp_site: int,
                 n_threads: int | None = None) -> Physics:
    """Wraps a compiled MjModel for one of `BACKENDS`."""
    if backend not in BACKENDS:
        raise ArvlaError(f"unknown physics backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    if n_substeps < 1:
        raise ArvlaError(f"n_substeps must be >= 1, got {n_substeps}")
    if backend == "mjx":
        return Physics(mj_model, backend, n_substeps, tcp_site, mjx_model=mjx.put_model(mj_model))
    return Physics(mj_model, backend, n_substeps, tcp_site, _c=_CStepper(mj_model, n_substeps, tcp_site, n_threads))


def initial_state(physics: Physics, qpos: jax.Array, ctrl: jax.Array) -> PhysState:
    """State at rest at `qpos` [nq] holding `ctrl` [nu], with derived quantities filled in."""
    qvel = jnp.zeros(physics.mj_model.nv, jnp.float32)
    return _forward(physics, jnp.zeros((), jnp.float32), jnp.asarray(qpos, jnp.float32), qvel,
                    jnp.asarray(ctrl, jnp.float32))


def step(physics: Physics, state: PhysState, ctrl: jax.Array) -> PhysState:
    """Advances one control period with `ctrl` [nu] held. Works under jit and vmap."""
    ctrl = jnp.asarray(ctrl, jnp.float32)
    if physics.backend == "mjx":
        return _traced_once(physics, "step", lambda: partial(_mjx_step, physics))(state, ctrl)
    return _c_call(physics, state.time, state.qpos, state.qvel, ctrl, n_substeps=physics.n_substeps)


def _forward(physics: Physics, time, qpos, qvel, ctrl) -> PhysState:
    if physics.backend == "mjx":
        return _traced_once(physics, "forward", lambda: partial(_mjx_forward, physics))(time, qpos, qvel, ctrl)
    return _c_call(physics, time, qpos, qvel, ctrl, n_substeps=0)


# ----------------------------------------------------------------------------------------- MJX


def _traced_once(physics: Physics, name: str, make: Callable[[], Callable]) -> Callable:
    """`jax.jit(make())`, made once per `physics` and kept on it. Inside a bigger program each is
    a call that JAX traces once per argument shapes and reuses at every call site (the settle
    steps and the control loop both step the physics): tracing MJX's Python is most of the time
    it takes to trace an evaluation program. XLA inlines the calls, so the compiled program is
    the same computation."""
    fns = physics._jitted
    if name not in fns:
        fns[name] = jax.jit(make())
    return fns[name]


def _mjx_forward(physics: Physics, time, qpos, qvel, ctrl) -> PhysState:
    d = _mjx_data(physics, time, qpos, qvel, ctrl)
    return _from_mjx(physics, _mjx_derived_of(physics, d), ctrl)


def _mjx_derived_of(physics: Physics, d):
    """`mjx_derived` of `physics`' model, traced once per data shapes (`_traced_once`)."""
    m = physics.mjx_model
    return _traced_once(physics, "derived", lambda: partial(mjx_derived, m))(d)


def _mjx_data(physics: Physics, time, qpos, qvel, ctrl):
    d = mjx.make_data(physics.mjx_model)
    return d.replace(time=time, qpos=qpos, qvel=qvel, ctrl=ctrl)


def _mjx_step(physics: Physics, state: PhysState, ctrl: jax.Array) -> PhysState:
    m = physics.mjx_model
    d = _mjx_data(physics, state.time, state.qpos, state.qvel, ctrl)

    def substep(d, _):
        return mjx.step(m, d), None

    d, _ = jax.lax.scan(substep, batched_like(d, state.qpos), None, length=physics.n_substeps)
    return _from_mjx(physics, _mjx_derived_of(physics, d), ctrl)


def mjx_derived(m, d):
    """`d` with what `PhysState` reads filled in for its qpos / qvel: the part of `mjx.forward`
    they depend on (kinematics, centres of mass, cameras, collision, body velocities and the bias
    forces), without the mass matrix, the constraint rows, the actuation or the solver, none of
    which a derived quantity reads. Same values as `mjx.forward` (tests/test_physics.py)."""
    for stage in (mjx.kinematics, mjx.com_pos, mjx.camlight, mjx.collision, mjx.com_vel, mjx.rne):
        d = stage(m, d)
    return d


def _from_mjx(physics: Physics, d, ctrl) -> PhysState:
    m = physics.mj_model
    jacp, jacr = mjx._src.support.jac(physics.mjx_model, d, d.site_xpos[physics.tcp_site],
                                      int(m.site_bodyid[physics.tcp_site]))
    nbody = m.nbody
    body_contact = jnp.zeros((nbody, nbody), bool)
    contact = d._impl.contact if hasattr(d, "_impl") else d.contact
    if contact.dist.shape[0]:
        geom_body = jnp.asarray(m.geom_bodyid)
        b1, b2 = geom_body[contact.geom1], geom_body[contact.geom2]
        active = contact.dist < 0
        body_contact = body_contact.at[b1, b2].max(active).at[b2, b1].max(active)
    return PhysState(
        time=d.time, qpos=d.qpos, qvel=d.qvel, ctrl=ctrl, xpos=d.xpos, xquat=d.xquat,
        geom_xpos=d.geom_xpos, geom_xmat=d.geom_xmat, site_xpos=d.site_xpos, site_xmat=d.site_xmat,
        cam_xpos=d.cam_xpos, cam_xmat=d.cam_xmat, tcp_jac=jnp.concatenate([jacp.T, jacr.T], 0),
        qfrc_bias=d.qfrc_bias, body_contact=body_contact)


# ------------------------------------------------------------------------------------ MuJoCo C


def c_derived(m: mujoco.MjModel, d: mujoco.MjData) -> None:
    """The C twin of `mjx_derived`: the stages of `mj_forward` whose outputs `PhysState` holds
    (kinematics, centres of mass, cameras, contacts, body velocities, then `qfrc_bias` by
    recursive Newton-Euler without the inertial term), in `mj_forward`'s order, so the values are
    the same bits; the mass matrix, constraint rows, actuation and solver are skipped."""
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_camlight(m, d)
    mujoco.mj_collision(m, d)
    mujoco.mj_comVel(m, d)
    mujoco.mj_rne(m, d, 0, d.qfrc_bias)


class _CStepper:
    """Host side of the C backend: a rollout thread pool plus per-thread MjData scratch."""

    def __init__(self, mj_model: mujoco.MjModel, n_substeps: int, tcp_site: int, n_threads: int | None):
        self.model = mj_model
        self.n_substeps = n_substeps
        self.tcp_site = tcp_site
        self.n_threads = n_threads or max(1, min(16, os.cpu_count() or 1))
        # MjData scratch owned by the stepper, handed out per call. (Not threading.local: XLA may
        # invoke the callback from its own worker threads, and an MjData freed at such a thread's
        # exit crashes the interpreter.)
        self._scratch: queue.SimpleQueue = queue.SimpleQueue()
        self._pool = ThreadPoolExecutor(self.n_threads) if self.n_threads > 1 else None
        self._rollout = None
        self._rollout_datas = None
        # XLA calls the callback from several threads at once when the worlds are split over
        # devices (one call per device under jax.pmap / shard_map, as brax's PPO does); the one
        # Rollout and its MjData serve one call at a time (sharing them crashed in mujoco.rollout).
        self._rollout_lock = threading.Lock()
        m = mj_model
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nstate = mujoco.mj_stateSize(m, self.spec)
        # Offsets of time/qpos/qvel inside the full-physics state vector (bits in increasing order).
        offset, self.slices = 0, {}
        bits = sorted((int(getattr(mujoco.mjtState, n)), n) for n in dir(mujoco.mjtState)
                      if n.startswith("mjSTATE_"))
        for b, name in bits:
            if b & int(self.spec) and b & (b - 1) == 0:
                size = mujoco.mj_stateSize(m, b)
                self.slices[name] = slice(offset, offset + size)
                offset += size
        assert offset == self.nstate, (offset, self.nstate)
        d = mujoco.MjData(m)
        self.template_state = np.zeros(self.nstate)
        mujoco.mj_getState(m, d, self.template_state, self.spec)
        self.geom_body = m.geom_bodyid.copy()

    def _acquire(self) -> mujoco.MjData:
        try:
            return self._scratch.get_nowait()
        except queue.Empty:
            return mujoco.MjData(self.model)

    def _advance(self, time, qpos, qvel, ctrl):
        """Rolls every world n_substeps forward; returns final (time, qpos, qvel)."""
        nworld = qpos.shape[0]
        state0 = np.repeat(self.template_state[None], nworld, 0)
        state0[:, self.slices["mjSTATE_TIME"]] = time[:, None]
        state0[:, self.slices["mjSTATE_QPOS"]] = qpos
        state0[:, self.slices["mjSTATE_QVEL"]] = qvel
        control = np.repeat(ctrl[:, None, :], self.n_substeps, 1)
        with self._rollout_lock:
            if self._rollout is None:
                self._rollout = mujoco.rollout.Rollout(nthread=self.n_threads)
                self._rollout_datas = [mujoco.MjData(self.model) for _ in range(self.n_threads)]
            states, _ = self._rollout.rollout(self.model, self._rollout_datas, state0, control,
                                              nstep=self.n_substeps)
        last = states[:, -1]
        return (last[:, self.slices["mjSTATE_TIME"]][:, 0], last[:, self.slices["mjSTATE_QPOS"]],
                last[:, self.slices["mjSTATE_QVEL"]])

    def _derive(self, i, time, qpos, qvel, ctrl, out):
        m, d = self.model, self._acquire()
        try:
            self._derive_into(m, d, i, time, qpos, qvel, ctrl, out)
        finally:
            self._scratch.put(d)

    def _derive_into(self, m, d, i, time, qpos, qvel, ctrl, out):
        d.time = time[i]
        d.qpos[:] = qpos[i]
        d.qvel[:] = qvel[i]
        d.ctrl[:] = ctrl[i]
        c_derived(m, d)
        out["xpos"][i] = d.xpos
        out["xquat"][i] = d.xquat
        out["geom_xpos"][i] = d.geom_xpos
        out["geom_xmat"][i] = d.geom_xmat.reshape(-1, 3, 3)
        out["site_xpos"][i] = d.site_xpos
        out["site_xmat"][i] = d.site_xmat.reshape(-1, 3, 3)
        out["cam_xpos"][i] = d.cam_xpos
        out["cam_xmat"][i] = d.cam_xmat.reshape(-1, 3, 3)
        jac = out["tcp_jac"][i]
        mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self.tcp_site)
        out["qfrc_bias"][i] = d.qfrc_bias
        if d.ncon:
            con = d.contact
            hit = con.dist < 0
            b1 = self.geom_body[con.geom1[hit]]
            b2 = self.geom_body[con.geom2[hit]]
            out["body_contact"][i, b1, b2] = True
            out["body_contact"][i, b2, b1] = True

    def __call__(self, time, qpos, qvel, ctrl, n_substeps):
        time, qpos, qvel, ctrl = (np.asarray(x, np.float64) for x in (time, qpos, qvel, ctrl))
        batch_shape = qpos.shape[:-1]
        time, qpos, qvel, ctrl = (time.reshape(-1), qpos.reshape(-1, qpos.shape[-1]),
                                  qvel.reshape(-1, qvel.shape[-1]), ctrl.reshape(-1, ctrl.shape[-1]))
        nworld = qpos.shape[0]
        if n_substeps:
            time, qpos, qvel = self._advance(time, qpos, qvel, ctrl)
        m = self.model
        out = {
            "xpos": np.zeros((nworld, m.nbody, 3)), "xquat": np.zeros((nworld, m.nbody, 4)),
            "geom_xpos": np.zeros((nworld, m.ngeom, 3)), "geom_xmat": np.zeros((nworld, m.ngeom, 3, 3)),
            "site_xpos": np.zeros((nworld, m.nsite, 3)), "site_xmat": np.zeros((nworld, m.nsite, 3, 3)),
            "cam_xpos": np.zeros((nworld, m.ncam, 3)), "cam_xmat": np.zeros((nworld, m.ncam, 3, 3)),
            "tcp_jac": np.zeros((nworld, 6, m.nv)), "qfrc_bias": np.zeros((nworld, m.nv)),
            "body_contact": np.zeros((nworld, m.nbody, m.nbody), bool),
        }
        if self._pool is not None and nworld > 1:
            list(self._pool.map(lambda i: self._derive(i, time, qpos, qvel, ctrl, out), range(nworld)))
        else:
            for i in range(nworld):
                self._derive(i, time, qpos, qvel, ctrl, out)
        result = {"time": time, "qpos": qpos, "qvel": qvel, "ctrl": ctrl, **out}
        return {k: (v.astype(np.float32) if v.dtype != bool else v).reshape(batch_shape + v.shape[1:])
                for k, v in result.items()}


def _c_result_shapes(m: mujoco.MjModel) -> dict:
    f32 = jnp.float32
    return {
        "time": ((), f32), "qpos": ((m.nq,), f32), "qvel": ((m.nv,), f32), "ctrl": ((m.nu,), f32),
        "xpos": ((m.nbody, 3), f32), "xquat": ((m.nbody, 4), f32),
        "geom_xpos": ((m.ngeom, 3), f32), "geom_xmat": ((m.ngeom, 3, 3), f32),
        "site_xpos": ((m.nsite, 3), f32), "site_xmat": ((m.nsite, 3, 3), f32),
        "cam_xpos": ((m.ncam, 3), f32), "cam_xmat": ((m.ncam, 3, 3), f32),
        "tcp_jac": ((6, m.nv), f32), "qfrc_bias": ((m.nv,), f32), "body_contact": ((m.nbody, m.nbody), bool),
    }


def _c_call(physics: Physics, time, qpos, qvel, ctrl, *, n_substeps: int) -> PhysState:
    shapes = _c_result_shapes(physics.mj_model)
    result_shape = {k: jax.ShapeDtypeStruct(s, dt) for k, (s, dt) in shapes.items()}
    stepper: Callable = physics._c

    def host(time, qpos, qvel, ctrl):
        return stepper(time, qpos, qvel, ctrl, n_substeps)

    # broadcast_all: under vmap the callback sees the whole batch [B, ...] in one call, so the
    # rollout thread pool steps all worlds together.
    out = jax.pure_callback(host, result_shape, time, qpos, qvel, ctrl, vmap_method="broadcast_all")
    return PhysState(**out)
