"""openpi's policy-server protocol both ways: `arvla serve` answers openpi_client like the in-process
policy, and the evaluator driving that server through `--policy-server` gives the in-process table."""

import dataclasses
import json
import os
import socket
import subprocess
import sys
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State
from openpi_client import image_tools, msgpack_numpy, websocket_client_policy
from websockets.sync import server as ws_server

from arvla_jax import checkpoint as ckpt_lib
from arvla_jax import normalize as norm_lib
from arvla_jax import openpi_protocol as proto
from arvla_jax import policy as policy_lib
from arvla_jax import rotations
from arvla_jax.agents import policy_chunk
from arvla_jax.cli import main as cli_main
from arvla_jax.evaluate import make_evaluator
from arvla_jax.language import get_encoder
from arvla_jax.remote_policy import RemotePolicy
from arvla_jax.runs import TrainedRun
from arvla_jax.serve import ServedPolicy, Session
from arvla_jax.train import run_config
from envs.env import proprio_from_obs
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE = 32
# a 2-frame window and 2-action chunks, the first action of each executed: the window and the
# chunk both reach the server's reply
CFG = dataclasses.replace(policy_lib.ARVLATConfig.tiny(), image_size=IMAGE, n_frames=2, action_horizon=2,
                          chunk_steps=1, conv_channels=(8, 16), vision_dim=32, d_model=32, n_layers=1)
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"
STEPS, EPISODES = 5, 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory as `arvla train` leaves it, holding random weights in the policy's parameter
    tree (`policy.init`'s shapes; drawn with NumPy, which is faster than compiling the init on a
    CPU) and unit action statistics."""
    path = tmp_path_factory.mktemp("served_run")
    rng = np.random.default_rng(3)
    shapes = jax.eval_shape(lambda key: policy_lib.init(key, CFG), jax.random.PRNGKey(0))
    params = jax.tree.map(lambda x: (rng.normal(size=x.shape) / np.sqrt(x.shape[0]) if len(x.shape) > 1 else
                                     1.0 + 0.1 * rng.normal(size=x.shape)).astype(np.float32), shapes)
    stats = {"p01": [-1.0] * 7, "p99": [1.0] * 7, "passthrough": [6]}
    config = run_config(CFG, ["libero_spatial/0"], "hash")
    ckpt_lib.save_checkpoint(path / "checkpoints", 1, params=params, opt_state={}, config=config,
                             extras={"action_stats": stats, "instructions": [INSTRUCTION]})
    with open(path / "run_config.json", "w") as f:
        json.dump(config, f)
    return path, params, norm_lib.from_dict(stats)


@pytest.fixture(scope="module")
def window_policy(run_dir):
    """The in-process policy on a window of env observations, the oldest first: its chunk [H, 7]."""
    _, params, stats = run_dir
    lang = jnp.asarray(get_encoder("hash").encode([INSTRUCTION])[0], jnp.float32)
    chunk = jax.jit(lambda images, proprio: policy_chunk(params, CFG, stats, images, proprio, lang))

    def in_process(*worlds):
        images = np.stack([np.stack([w["agentview_rgb"], w["eye_in_hand_rgb"]]) for w in worlds])
        proprio = np.stack([proprio_from_obs(w["ee_pos"], w["ee_ori"], w["gripper_states"]) for w in worlds])
        return np.asarray(chunk(images, proprio))

    return in_process


class Server:
    """`arvla serve` on a free port in a subprocess, started at once; `port()` waits until it listens."""

    def __init__(self, run_dir):
        self._port = _free_port()
        env = dict(os.environ, JAX_PLATFORMS="cpu", ARVLA_JAX_CACHE=jax.config.jax_compilation_cache_dir or "")
        self.proc = subprocess.Popen([sys.executable, "-m", "arvla_jax.cli", "serve", "--run-dir", str(run_dir),
                                      "--port", str(self._port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=ROOT, env=env)
        self.ready = False

    def port(self) -> int:
        if not self.ready:
            line = self.proc.stdout.readline()
            assert line.startswith("serving"), line + (self.proc.stdout.read() if self.proc.poll() is not None else "")
            self.ready = True
        return self._port


@pytest.fixture(scope="module")
def server(run_dir):
    served = Server(run_dir[0])
    yield served
    served.proc.terminate()
    served.proc.wait(timeout=10)


def _obs(rng, size=IMAGE):
    """A world's observation in the env's layout, and the same in openpi's LIBERO layout."""
    quat = rng.normal(size=4)
    world = {"agentview_rgb": rng.integers(0, 256, (size, size, 3), np.uint8),
             "eye_in_hand_rgb": rng.integers(0, 256, (size, size, 3), np.uint8),
             "ee_pos": rng.normal(size=3).astype(np.float32),
             "ee_ori": (quat / np.linalg.norm(quat)).astype(np.float32),
             "gripper_states": np.array([0.03, 0.028], np.float32)}
    sent = proto.to_openpi_obs(world["agentview_rgb"], world["eye_in_hand_rgb"], world["ee_pos"], world["ee_ori"],
                               world["gripper_states"], INSTRUCTION, size)
    return world, sent


def test_observation_layout_is_openpis_libero_example():
    rng = np.random.default_rng(0)
    world, sent = _obs(rng)
    # the example: LIBERO's raw frame (ours upside down) rotated 180 degrees, then resized
    raw = world["agentview_rgb"][::-1]
    np.testing.assert_array_equal(sent[proto.IMAGE_KEY], raw[::-1, ::-1])
    big = proto.to_openpi_obs(world["agentview_rgb"], world["eye_in_hand_rgb"], world["ee_pos"], world["ee_ori"],
                              world["gripper_states"], INSTRUCTION)
    np.testing.assert_array_equal(big[proto.WRIST_KEY],
                                  image_tools.resize_with_pad(world["eye_in_hand_rgb"][::-1][::-1, ::-1], 224, 224))
    # robosuite's quat2axisangle, as the example copies it, on the (x, y, z, w) quaternion
    q = world["ee_ori"].astype(np.float64)
    axis_angle = q[:3] * 2.0 * np.arccos(q[3]) / np.sqrt(1.0 - q[3] ** 2)
    # and robot0_gripper_qpos's signs (robosuite's second finger joint runs over -0.04 .. 0)
    np.testing.assert_allclose(sent[proto.STATE_KEY], np.concatenate([world["ee_pos"], axis_angle, [0.03, -0.028]]),
                               rtol=1e-6)
    assert sent[proto.PROMPT_KEY] == INSTRUCTION and sent[proto.STATE_KEY].shape == (8,)
    np.testing.assert_array_equal(proto.quat_to_axis_angle(np.array([0.0, 0.0, 0.0, 1.0])), np.zeros(3))
    # and back: the images exactly, the policy's proprio up to float32 rounding of the axis-angle
    images, proprio, prompt = proto.from_openpi_obs(msgpack_numpy.unpackb(msgpack_numpy.packb(sent)), IMAGE)
    np.testing.assert_array_equal(images, np.stack([world["agentview_rgb"], world["eye_in_hand_rgb"]]))
    expected = proprio_from_obs(world["ee_pos"], world["ee_ori"], world["gripper_states"])
    np.testing.assert_allclose(proprio, expected, atol=2e-6)
    assert prompt == INSTRUCTION
    with pytest.raises(ArvlaError, match="observation/state"):
        proto.from_openpi_obs({k: v for k, v in sent.items() if k != proto.STATE_KEY}, IMAGE)


@pytest.mark.parametrize("text", ["localhost", "host:", ":8000", "host:port", "host:0", "host:70000", "a b:1"])
def test_a_bad_address_is_refused_by_name(text):
    with pytest.raises(ArvlaError, match="is not HOST:PORT") as err:
        RemotePolicy(text)
    assert repr(text) in str(err.value)


def test_a_server_that_cannot_be_reached_is_named(capsys):
    port = _free_port()  # nothing listens there
    with pytest.raises(ArvlaError, match=f"no policy server answers at 127.0.0.1:{port}"):
        RemotePolicy(f"127.0.0.1:{port}")
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["eval", "--policy-server", "127.0.0.1", "--task", "libero_spatial/0"])
    assert exit_info.value.code == 2 and "'127.0.0.1' is not HOST:PORT" in capsys.readouterr().err


def test_the_evaluator_through_the_server_gives_the_in_process_table(server, run_dir):
    _, params, stats = run_dir
    env = LiberoEnv(EnvConfig(render=True, image_size=IMAGE))
    env.task = dataclasses.replace(env.task, max_steps=STEPS)
    local = make_evaluator(env, CFG, get_encoder("hash"), EPISODES, record=True)
    conditions = ("none", "light")  # a second call of the program: every world starts a new episode
    expected = [local(params, stats, c) for c in conditions]  # (compiles while the server starts)
    remote = RemotePolicy(f"127.0.0.1:{server.port()}", image_size=IMAGE, resize_size=IMAGE, replan_steps=1)
    served = make_evaluator(env, remote, remote.encoder, EPISODES, record=True)
    for condition, (row, result) in zip(conditions, expected):
        remote_row, remote_result = served(remote.fingerprint_params, None, condition, policy_name="server")
        for key in ("successes", "episodes", "mean_length", "unhealthy", "success_rate"):
            assert remote_row[key] == row[key], key
        np.testing.assert_array_equal(remote_result["length"], result["length"])
        np.testing.assert_array_equal(remote_result["success"], result["success"])
        # the same trajectories: the frames agree up to the float32 rounding of the sent state
        diff = np.abs(remote_result["agentview_rgb"].astype(int) - np.asarray(result["agentview_rgb"]).astype(int))
        assert diff.mean() < 0.05 and not np.array_equal(result["agentview_rgb"][:, 0], result["agentview_rgb"][:, -1])
    timing = remote.take_timing()
    assert timing["requests"] == 2 * EPISODES * STEPS and timing["rounds"] == 2 * STEPS
    assert timing["server_infer_ms"] > 0 and timing["round_trip_ms"] >= timing["server_infer_ms"]
    remote.close()


def test_served_actions_equal_the_in_process_policy(server, window_policy):
    rng = np.random.default_rng(1)
    (w1, o1), (w2, o2), (w3, o3) = (_obs(rng) for _ in range(3))
    in_process = window_policy
    client = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", server.port())
    meta = client.get_server_metadata()
    assert (meta["action_horizon"], meta["n_frames"], meta["reset_key"]) == (2, 2, "reset")
    first = client.infer(o1)["actions"]
    assert first.shape == (2, 7)
    np.testing.assert_allclose(first, in_process(w1, w1), atol=1e-5)  # the first call fills the window
    np.testing.assert_allclose(client.infer(o2)["actions"], in_process(w1, w2), atol=1e-5)
    np.testing.assert_allclose(client.infer({**o3, "reset": True})["actions"], in_process(w3, w3), atol=1e-5)
    fresh = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", server.port())  # a new connection, a new window
    np.testing.assert_allclose(fresh.infer(o2)["actions"], in_process(w2, w2), atol=1e-5)
    assert not np.allclose(in_process(w1, w2), in_process(w2, w2), atol=1e-4)  # the window matters
    with pytest.raises(RuntimeError, match="observation/wrist_image"):
        fresh.infer({k: v for k, v in o1.items() if k != proto.WRIST_KEY})


class ChunkServer:
    """An openpi-protocol server in a thread whose n-th reply on a connection is the chunk
    [[n, 0.1 k, ...] for k < 3] (so an executed action names its request and position); it keeps
    what it received."""

    def __init__(self):
        self.received = []
        self.server = ws_server.serve(self._handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.port = self.server.socket.getsockname()[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def _handle(self, connection):
        connection.send(msgpack_numpy.packb({"reset_key": "reset", "action_horizon": 3}))
        for n, message in enumerate(connection):
            self.received.append(msgpack_numpy.unpackb(message))
            chunk = np.zeros((3, 7), np.float32)
            chunk[:, 0], chunk[:, 1] = n, 0.1 * np.arange(3)
            connection.send(msgpack_numpy.packb({"actions": chunk}))


def test_the_agent_executes_the_first_replan_steps_of_each_chunk():
    chunks = ChunkServer()
    remote = RemotePolicy(f"127.0.0.1:{chunks.port}", image_size=8, resize_size=8, replan_steps=2)
    prompt = remote.encoder.encode(["stack the blocks"])
    agent = remote.make_agent(None, None, prompt[0], None)
    rng = np.random.default_rng(2)
    world, _ = _obs(rng, size=8)

    def episode(success):  # one world, 5 steps; a world whose goal held is not asked again
        state = State(pipeline_state=None, obs={k: jnp.asarray(v) for k, v in world.items()}, reward=jnp.float32(0),
                      done=jnp.float32(0), metrics={}, info={"success": success})

        def step(carry, _):
            action, carry, _ = agent.act(carry, state, None)
            return carry, action

        return jax.lax.scan(step, agent.init(state), None, length=5)[1]

    actions = np.asarray(jax.jit(jax.vmap(episode))(jnp.array([False, True])))
    # requests at steps 0, 2, 4, each chunk's first two actions in order
    np.testing.assert_allclose(actions[0, :, :2], [[0, 0], [0, 0.1], [1, 0], [1, 0.1], [2, 0]], atol=1e-6)
    assert np.all(actions[1] == 0) and len(chunks.received) == 3
    assert [bool(r.get("reset", False)) for r in chunks.received] == [True, False, False]
    assert all(r["prompt"] == "stack the blocks" for r in chunks.received)
    timing = remote.take_timing()
    assert (timing["rounds"], timing["requests"], timing["server_infer_ms"]) == (3, 3, None)
    remote.close()
    chunks.server.shutdown()


def test_a_rot6d_run_is_served_in_liberos_7d_actions():
    """A rot6d policy's 10-D chunk goes out as LIBERO's 7-D action, converted at the observed
    orientation (`rotations.rot6d_to_actions`), and the metadata says so."""
    cfg = dataclasses.replace(CFG, action_space="rot6d", action_dim=10)
    rng = np.random.default_rng(5)
    shapes = jax.eval_shape(lambda key: policy_lib.init(key, cfg), jax.random.PRNGKey(0))
    params = jax.tree.map(lambda x: (0.3 * rng.normal(size=x.shape)).astype(np.float32), shapes)
    stats = norm_lib.from_dict({"p01": [-1.0] * 10, "p99": [1.0] * 10, "passthrough": [9]})
    run = TrainedRun(params, stats, {"instructions": [INSTRUCTION]}, cfg, run_config(cfg, ["libero_spatial/0"], "hash"))
    served = ServedPolicy(run)
    assert served.metadata["action_dim"] == 7
    world, sent = _obs(rng)
    got = served.infer(Session(), sent)[proto.ACTIONS_KEY]
    images, proprio, _ = proto.from_openpi_obs(sent, IMAGE)
    lang = jnp.asarray(get_encoder("hash").encode([INSTRUCTION])[0], jnp.float32)
    window = np.repeat(images[None], cfg.n_frames, 0), np.repeat(proprio[None], cfg.n_frames, 0)
    chunk10 = policy_chunk(params, cfg, stats, *window, lang)
    want = np.asarray(rotations.rot6d_to_actions(chunk10, jnp.asarray(proprio[3:7])))
    assert got.shape == (cfg.action_horizon, 7)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got[:, 3:6], np.clip(got[:, 3:6], -1, 1))
