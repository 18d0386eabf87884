"""A trained run served over openpi's policy-server protocol (`arvla serve`).

Any openpi client (`openpi_client.websocket_client_policy.WebsocketClientPolicy`, openpi's LIBERO
example, `arvla eval --policy-server`) can drive an ARVLAT or flow-head checkpoint: on connect the
server sends its metadata; each message is one observation in openpi's LIBERO layout
(`openpi_protocol`: 180-degree-rotated images of any size, the 8-D axis-angle state, the prompt)
and the reply is {"actions": float32 [H, 7], "server_timing": {"infer_ms": ...}}: the policy's
chunk in physical units (`agents.policy_chunk`; H = the run's action_horizon, 1 for the paper's
single-step policy), whatever the run's own chunk execution (receding or ensembling is the
client's choice). A rot6d run's 10-D chunk is sent as LIBERO's 7-D actions, each converted at the
observed orientation (`rotations.rot6d_to_actions`): exact for the chunk's first action, and for
the later ones as far as the orientation has not moved since the observation. Serialisation is openpi_client's msgpack_numpy, the server `websockets`'.

Observation window: each connection keeps the policy's K-frame window (K = n_frames). Its first
observation fills the window with K copies, as an in-process episode starts; every later one is
pushed in, so the window holds the last K observations received on that connection (one per
request: a client that replans every k steps gives the policy frames k steps apart). A client
starts a new episode with a new connection, or by sending "reset": True with the episode's first
observation (the metadata's "reset_key"). Prompts are encoded with the run's instruction encoder.
An observation the server cannot read gets a text reply naming the problem and the connection is
closed (openpi's convention: the client raises it); GET /healthz answers "OK".
"""

from __future__ import annotations

import dataclasses
import http
import threading
import time
import traceback

import jax
import jax.numpy as jnp
import numpy as np
from websockets.sync import server as ws_server

from arvla_jax import openpi_protocol as proto
from arvla_jax import rotations
from arvla_jax.agents import policy_chunk
from arvla_jax.runs import TrainedRun, run_encoder
from envs.errors import ArvlaError

try:  # openpi-client is installed without its dependencies (its numpy<2 pin): see pyproject.toml
    from openpi_client import msgpack_numpy
except ImportError:
    msgpack_numpy = None


@dataclasses.dataclass
class Session:
    """One connection's observation window (None until its first observation)."""

    images: np.ndarray | None = None  # uint8 [K, C, S, S, 3]
    proprio: np.ndarray | None = None  # float32 [K, P]
    requests: int = 0


class ServedPolicy:
    """The run's policy behind the protocol: `infer(session, obs) -> reply` (thread-safe)."""

    def __init__(self, run: TrainedRun, *, name: str = "arvlat"):
        self.cfg, self.name = run.policy_cfg, name
        self.encoder = run_encoder(run)
        self._lang: dict[str, jax.Array] = {}
        self._lock = threading.Lock()
        cfg, self._params, self._stats = run.policy_cfg, run.params, run.stats
        self._apply = jax.jit(lambda params, stats, images, proprio, lang:
                              policy_chunk(params, cfg, stats, images, proprio, lang))
        self.metadata = {"server": "arvla serve", "policy": name, "head": cfg.head,
                         "action_horizon": int(cfg.action_horizon), "action_dim": 7 if cfg.action_space == "rot6d"
                         else int(cfg.action_dim), "action_space": "axis_angle",
                         "n_frames": int(cfg.n_frames), "image_size": int(cfg.image_size),
                         "reset_key": proto.RESET_KEY, "observation_keys": [proto.IMAGE_KEY, proto.WRIST_KEY,
                                                                             proto.STATE_KEY, proto.PROMPT_KEY],
                         "instructions": list(run.extras.get("instructions") or [])}

    def warm_up(self) -> None:
        """Compiles the policy (the first client's request would otherwise wait for it)."""
        s, k = self.cfg.image_size, self.cfg.n_frames
        images = np.zeros((k, self.cfg.n_cameras, s, s, 3), np.uint8)
        jax.block_until_ready(self._chunk(images, np.zeros((k, self.cfg.proprio_dim), np.float32), self._embedding("")))

    def _chunk(self, images, proprio, lang) -> jax.Array:
        return self._apply(self._params, self._stats, images, proprio, lang)

    def _embedding(self, prompt: str) -> jax.Array:
        with self._lock:
            if prompt not in self._lang:
                self._lang[prompt] = jnp.asarray(self.encoder.encode([prompt])[0], jnp.float32)
            return self._lang[prompt]

    def infer(self, session: Session, obs: dict) -> dict:
        if not isinstance(obs, dict):
            raise ArvlaError(f"expected an observation map, got {type(obs).__name__}")
        t0 = time.perf_counter()
        images, proprio, prompt = proto.from_openpi_obs(obs, self.cfg.image_size)
        if session.images is None or bool(obs.get(proto.RESET_KEY, False)):
            k = self.cfg.n_frames
            session.images, session.proprio = np.repeat(images[None], k, 0), np.repeat(proprio[None], k, 0)
        else:
            session.images = np.concatenate([session.images[1:], images[None]], 0)
            session.proprio = np.concatenate([session.proprio[1:], proprio[None]], 0)
        session.requests += 1
        chunk = self._chunk(session.images, session.proprio, self._embedding(prompt))
        if self.cfg.action_space == "rot6d":  # LIBERO's 7-D action, every chunk step at the observed orientation
            chunk = rotations.rot6d_to_actions(chunk, jnp.asarray(proprio[3:7]))
        chunk = np.asarray(chunk, np.float32)
        return {proto.ACTIONS_KEY: chunk, "server_timing": {"infer_ms": 1e3 * (time.perf_counter() - t0)}}


def _handler(policy: ServedPolicy):
    def handle(connection) -> None:
        packer = msgpack_numpy.Packer()
        connection.send(packer.pack(policy.metadata))
        session = Session()
        for message in connection:
            try:
                reply = policy.infer(session, msgpack_numpy.unpackb(message))
            except ArvlaError as err:
                connection.send(str(err))
                connection.close(1003, "unreadable observation")  # 1003: unsupported data
                return
            except Exception:
                connection.send(traceback.format_exc())
                connection.close(1011, "internal error")
                return
            connection.send(packer.pack(reply))

    return handle


def _health(connection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


def make_server(policy: ServedPolicy, host: str, port: int):
    """The websockets server of `policy` on host:port (not yet serving; `serve_forever()` does).
    ArvlaError when the address cannot be bound."""
    proto.require_openpi_client()
    try:
        return ws_server.serve(_handler(policy), host, port, compression=None, max_size=None,
                               process_request=_health)
    except OSError as err:
        raise ArvlaError(f"cannot serve on {proto.format_address(host, port)}: {err}") from None
