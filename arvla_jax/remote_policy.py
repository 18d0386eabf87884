"""A policy behind an openpi-protocol websocket server, as a policy of the one evaluator.

`RemotePolicy` takes the place of a policy config (`agents.policy_agent` asks it for its agent),
so `arvla eval --policy-server HOST:PORT` runs the same rollout as an in-process policy: the same
physics, renderer, predicates, world health, perturbations, tables, JSON and videos. Its agent
calls the server from inside the compiled scan through `jax.pure_callback`
(`vmap_method="broadcast_all"`: one host call receives every world of the batch), and only every
`replan_steps` control steps (a `lax.cond` on the step counter, which is the same in every
world): each world's observation goes out in openpi's LIBERO layout (`openpi_protocol`) over its
own connection, all worlds' requests at once from a thread pool, and the first `replan_steps`
actions of each returned chunk are executed in order, as openpi's LIBERO example does.

Prompts: strings cannot enter a compiled program, so the instruction "embedding" a RemotePolicy
gets is the index of the instruction in its prompt table (`RemotePolicy.encoder`, used where the
evaluator takes an instruction encoder); the host looks the text up. Episodes: the first request
of a world in each call of the program starts an episode; when the server's metadata names a
"reset_key" (`arvla serve` does), that request carries it set to True. A world whose goal already
held (frozen by the rollout) is not sent again. The host also times every round: the wall time of
the batched request (what the simulator waits) and each request's round trip, with the server's
own inference time when its reply carries openpi's "server_timing" (`take_timing`, `summary`).

A server error, a lost connection or a malformed reply raises inside the callback (JAX reports it
as a runtime error); the ArvlaError describing it is kept in `error` for the caller to raise.
"""

from __future__ import annotations

import concurrent.futures
import json
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import openpi_protocol as proto
from envs.errors import ArvlaError
from envs.rollout import Agent

try:  # openpi-client is installed without its dependencies (its numpy<2 pin): see pyproject.toml
    from openpi_client import websocket_client_policy
except ImportError:
    websocket_client_policy = None

MAX_THREADS = 128  # concurrent requests at most (worlds beyond it queue for a thread)


class PromptTable:
    """The instruction encoder of a RemotePolicy: each text's "embedding" is its index in the table
    (float32, as the evaluator casts embeddings), the same text always the same index."""

    name = "policy-server prompts"

    def __init__(self):
        self.texts: list[str] = []
        self._index: dict[str, int] = {}

    def encode(self, texts) -> np.ndarray:
        for text in texts:
            if text not in self._index:
                self._index[text] = len(self.texts)
                self.texts.append(text)
        return np.asarray([self._index[t] for t in texts], np.float32)


class RemotePolicy:
    """The policy served at `address` ("HOST:PORT") for worlds rendered at `image_size`, sent at
    `resize_size`, executing `replan_steps` actions of each returned chunk (the first ones)."""

    def __init__(self, address: str, *, image_size: int = proto.RENDER_SIZE, resize_size: int = proto.RESIZE_SIZE,
                 replan_steps: int = proto.REPLAN_STEPS, action_dim: int = 7, connect_timeout_s: float = 5.0):
        host, port = proto.parse_address(address)
        self.address = proto.format_address(host, port)
        for name, value in (("image_size", image_size), ("resize_size", resize_size), ("replan_steps", replan_steps)):
            if int(value) < 1:
                raise ArvlaError(f"{name} must be >= 1, got {value}")
        self.image_size, self.resize_size, self.replan_steps = int(image_size), int(resize_size), int(replan_steps)
        self.action_dim = int(action_dim)
        self.encoder = PromptTable()
        self.error: ArvlaError | None = None
        self._host, self._port, self._timeout = host, port, connect_timeout_s
        self._rounds: list[tuple[float, int, float, float, int]] = []  # (wall_s, requests, rtt_s, infer_ms, n_infer)
        self._mark = 0
        self._lock = threading.Lock()
        proto.require_openpi_client()
        proto.check_reachable(host, port, connect_timeout_s)
        self._clients = [self._connect()]
        self.metadata = dict(self._clients[0].get_server_metadata() or {})
        self.reset_key = self.metadata.get("reset_key")
        horizon = self.metadata.get("action_horizon")
        if horizon is not None and int(horizon) < self.replan_steps:
            raise ArvlaError(f"the policy server at {self.address} predicts {int(horizon)} action(s) per request but "
                             f"replan_steps is {self.replan_steps}: give --replan-steps {int(horizon)} or fewer")
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=MAX_THREADS)

    def _connect(self):
        try:
            return websocket_client_policy.WebsocketClientPolicy(self._host, self._port)
        except Exception as err:  # refused, reset, not a websocket server, bad handshake
            raise ArvlaError(f"could not open a policy-server connection to {self.address}: {err}") from None

    @property
    def fingerprint_params(self) -> dict:
        """What stands for this policy's weights where the evaluator fingerprints them (a suite's
        resume files): its address and metadata."""
        text = repr((self.address, sorted((str(k), repr(v)) for k, v in self.metadata.items())))
        return {"policy_server": np.frombuffer(text.encode(), np.uint8).copy()}

    # ------------------------------------------------------------------------ the agent (traced)
    def make_agent(self, params, stats, lang_emb, frame) -> Agent:
        """The agent of one world: carry (plan [k, A], t); a request every k = replan_steps steps."""
        k, a = self.replan_steps, self.action_dim
        prompt_id = jnp.asarray(lang_emb).reshape(()).astype(jnp.int32)

        def init(state):
            return jnp.zeros((k, a), jnp.float32), jnp.int32(0)

        def act(carry, state, key):
            plan, t = carry
            obs = state.obs

            def request(_):
                return jax.pure_callback(self._infer_batch, jax.ShapeDtypeStruct((k, a), jnp.float32),
                                         obs["agentview_rgb"], obs["eye_in_hand_rgb"], obs["ee_pos"], obs["ee_ori"],
                                         obs["gripper_states"], prompt_id, t, state.info["success"],
                                         vmap_method="broadcast_all")

            plan = jax.lax.cond(t % k == 0, request, lambda _: plan, None)
            return plan[t % k], (plan, t + 1), {}

        return Agent(init, act)

    # ------------------------------------------------------------------------ the host side
    def _infer_batch(self, agentview, wrist, ee_pos, ee_ori, gripper, prompt_id, t, done) -> np.ndarray:
        """float32 [B, k, A] (or [k, A] for one unbatched world) from the worlds' observations."""
        batched = np.ndim(ee_pos) == 2
        if not batched:
            agentview, wrist, ee_pos, ee_ori, gripper, prompt_id, t, done = (
                np.asarray(x)[None] for x in (agentview, wrist, ee_pos, ee_ori, gripper, prompt_id, t, done))
        n = ee_pos.shape[0]
        actions = np.zeros((n, self.replan_steps, self.action_dim), np.float32)
        active = [b for b in range(n) if not bool(np.asarray(done)[b])]
        try:
            self._grow(n)  # (not timed: connecting is not a round trip)
            t0 = time.perf_counter()
            obs = {b: self._observation(agentview[b], wrist[b], ee_pos[b], ee_ori[b], gripper[b], int(prompt_id[b]),
                                        int(np.asarray(t)[b]) == 0) for b in active}
            replies = list(self._pool.map(lambda b: self._request(b, obs[b]), active))
        except ArvlaError as err:
            self.error = err
            raise
        for b, (chunk, _, _) in zip(active, replies):
            actions[b] = chunk
        with self._lock:
            infer = [ms for _, _, ms in replies if ms is not None]
            self._rounds.append((time.perf_counter() - t0, len(active), float(sum(r for _, r, _ in replies)),
                                 float(sum(infer)), len(infer)))
        return actions if batched else actions[0]

    def _grow(self, n: int) -> None:
        """One connection per world of the batch: opens the missing ones (in parallel)."""
        missing = n - len(self._clients)
        if missing > 0:
            self._clients += list(self._pool.map(lambda _: self._connect(), range(missing)))

    def _observation(self, agentview, wrist, ee_pos, ee_ori, gripper, prompt_id: int, first: bool) -> dict:
        obs = proto.to_openpi_obs(agentview, wrist, ee_pos, ee_ori, gripper, self.encoder.texts[prompt_id],
                                  self.resize_size)
        if first and self.reset_key:
            obs[self.reset_key] = True
        return obs

    def _request(self, world: int, obs: dict) -> tuple[np.ndarray, float, float | None]:
        """(the first replan_steps actions [k, A], round trip s, server inference ms or None)."""
        t0 = time.perf_counter()
        try:
            reply = self._clients[world].infer(obs)
        except Exception as err:  # a closed connection, or the server's error text (a RuntimeError)
            raise ArvlaError(f"the policy server at {self.address} failed on world {world}'s request: {err}") from None
        rtt = time.perf_counter() - t0
        chunk = np.asarray(reply.get(proto.ACTIONS_KEY) if isinstance(reply, dict) else None, np.float32)
        if chunk.ndim == 1 and chunk.shape[0] == self.action_dim:
            chunk = chunk[None]
        if chunk.ndim != 2 or chunk.shape[1] != self.action_dim or chunk.shape[0] < self.replan_steps:
            raise ArvlaError(f"the policy server at {self.address} replied actions of shape {chunk.shape}; expected "
                             f"[H >= replan_steps = {self.replan_steps}, {self.action_dim}]"
                             + (f" (pass --replan-steps {chunk.shape[0]} or fewer)" if chunk.ndim == 2 else ""))
        timing = reply.get("server_timing") if isinstance(reply, dict) else None
        infer_ms = float(timing["infer_ms"]) if isinstance(timing, dict) and "infer_ms" in timing else None
        return chunk[:self.replan_steps], rtt, infer_ms

    # ------------------------------------------------------------------------ timing
    def summary(self, start: int = 0) -> dict:
        """The request rounds from the `start`-th on: requests, mean round trip per request, the
        server's mean inference time (where reported) and what is left of the round trip (network,
        (de)serialisation, queueing), and the simulator's wait: the mean wall time of one batched
        round and that over the replan_steps control steps it serves."""
        rounds = self._rounds[start:]
        wall = sum(r[0] for r in rounds)
        requests = sum(r[1] for r in rounds)
        n_infer = sum(r[4] for r in rounds)
        rtt_ms = 1e3 * sum(r[2] for r in rounds) / requests if requests else None
        infer_ms = sum(r[3] for r in rounds) / n_infer if n_infer else None
        round_ms = 1e3 * wall / len(rounds) if rounds else None
        return {"address": self.address, "metadata": {str(k): _jsonable(v) for k, v in self.metadata.items()},
                "replan_steps": self.replan_steps, "resize_size": self.resize_size, "rounds": len(rounds),
                "requests": requests, "connections": len(self._clients), "round_trip_ms": rtt_ms,
                "server_infer_ms": infer_ms,
                "overhead_ms": None if rtt_ms is None or infer_ms is None else rtt_ms - infer_ms,
                "round_wall_ms": round_ms, "wait_ms_per_step": None if round_ms is None else round_ms / self.replan_steps,
                "wait_s": wall}

    def take_timing(self) -> dict:
        """`summary` of the rounds since the last call."""
        start, self._mark = self._mark, len(self._rounds)
        return self.summary(start)

    def close(self) -> None:
        self._pool.shutdown(wait=False)
        for client in self._clients:
            try:
                client._ws.close()
            except Exception:  # already closed by the server
                pass


def _jsonable(value):
    """`value` where JSON can hold it as it is, else its repr (metadata may hold arrays)."""
    try:
        json.dumps(value)
        return value
    except (TypeError, ValueError):
        return repr(value)


def format_timing(timing: dict) -> str:
    """One line of a `RemotePolicy.summary`."""
    def ms(x):
        return "-" if x is None else f"{x:.2f} ms"

    return (f"policy server {timing['address']}: {timing['requests']} requests in {timing['rounds']} rounds over "
            f"{timing['connections']} connections; round trip {ms(timing['round_trip_ms'])} per request (server "
            f"inference {ms(timing['server_infer_ms'])}, overhead {ms(timing['overhead_ms'])}); simulator waits "
            f"{ms(timing['round_wall_ms'])} per round = {ms(timing['wait_ms_per_step'])} per control step "
            f"(replan every {timing['replan_steps']})")
