"""openpi's policy-server protocol as this project speaks it: addresses, LIBERO's observation layout.

Wire format (openpi's `openpi_client`): websocket binary messages, each a msgpack map whose NumPy
arrays are packed by `openpi_client.msgpack_numpy`. On connect the server sends its metadata (a
map); then every client message is one observation and every reply a map holding "actions"
`[H, A]` (a chunk of H actions); a text message in place of a reply is the server's error.

Observation layout of openpi's LIBERO example (`examples/libero/main.py`), one world per message:

  "observation/image"        uint8 [R, R, 3]  agentview camera
  "observation/wrist_image"  uint8 [R, R, 3]  wrist camera
  "observation/state"        float [8]        eef position 3, axis-angle 3 (robosuite's
                                              quat2axisangle of the x, y, z, w quaternion), the
                                              two finger joint positions 2
  "prompt"                   str              the instruction

Images. robosuite renders in OpenGL's convention, so LIBERO's raw frames are upside down (row 0
is the bottom of the picture); the example rotates each frame 180 degrees (`[::-1, ::-1]`) and
resizes it with `openpi_client.image_tools.resize_with_pad` (PIL bilinear, zero padding) to
R = `resize_size`, 224. This project's renderer puts row 0 at the top (mujoco.Renderer's
convention, envs/render.py), so LIBERO's raw frame is ours flipped vertically, and the image sent
is that raw frame rotated as the example rotates it: `frame[::-1][::-1, ::-1]`, i.e.
`frame[:, ::-1]` - the picture a policy trained through openpi's LIBERO pipeline was shown.
`from_openpi_obs` undoes it exactly (then resizes to the policy's size, when R differs).

The state's gripper part is robosuite's `robot0_gripper_qpos`: its PandaGripper's finger joints
range over 0 .. 0.04 and -0.04 .. 0 (open: about (0.04, -0.04)), while this env's two finger joints
(`gripper_states`) both range over 0 .. 0.04, so the second is sent negated. This project's
policies read the width instead, sum |q| (envs.env.proprio_from_obs), and the quaternion.
Nothing here imports JAX: the command line parses an address before importing anything slow.
"""

from __future__ import annotations

import socket

import numpy as np

from envs.errors import ArvlaError

try:  # openpi-client is installed without its dependencies (its numpy<2 pin): see pyproject.toml
    from openpi_client import image_tools
except ImportError:
    image_tools = None

IMAGE_KEY = "observation/image"
WRIST_KEY = "observation/wrist_image"
STATE_KEY = "observation/state"
PROMPT_KEY = "prompt"
ACTIONS_KEY = "actions"
RESET_KEY = "reset"  # what `arvla serve` advertises in its metadata ("reset_key") to clear a window
RESIZE_SIZE = 224  # openpi's LIBERO example: `resize_size`
REPLAN_STEPS = 5  # openpi's LIBERO example: `replan_steps`, actions executed per returned chunk
RENDER_SIZE = 256  # openpi's LIBERO example renders at 256 x 256 (LIBERO_ENV_RESOLUTION)
OPENPI_CLIENT = "openpi-client==0.1.2"
OPENPI_CLIENT_INSTALL = f"pip install --no-deps {OPENPI_CLIENT}"


def require_openpi_client() -> None:
    """ArvlaError saying how to install openpi-client when it is missing."""
    if image_tools is None:
        raise ArvlaError(f"the policy-server protocol needs the openpi-client package: `{OPENPI_CLIENT_INSTALL}` "
                         "(--no-deps: it pins numpy<2, which JAX >= 0.10 cannot use; its client code runs on "
                         "numpy 2; `python3 dev.py` installs it)")


def parse_address(text: str) -> tuple[str, int]:
    """(host, port) of "HOST:PORT" ("[::1]:8000" for an IPv6 host); ArvlaError otherwise."""
    host, sep, port = str(text).strip().rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535 or any(c in host for c in "/ "):
        raise ArvlaError(f"policy server address {text!r} is not HOST:PORT (e.g. 127.0.0.1:8000; the port "
                         "1..65535)")
    return host, int(port)


def format_address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def check_reachable(host: str, port: int, timeout_s: float = 5.0) -> None:
    """ArvlaError naming the address when nothing accepts a TCP connection there within `timeout_s`."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as err:
        raise ArvlaError(f"no policy server answers at {format_address(host, port)} ({err}); start one there "
                         f"(`arvla serve --run-dir RUN --port {port}`, or openpi's scripts/serve_policy.py) "
                         "or give another --policy-server HOST:PORT") from None


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """float [..., 3] from (x, y, z, w) quaternions [..., 4], as robosuite's quat2axisangle: w
    clipped to [-1, 1]; where sqrt(1 - w^2) is 0 (its math.isclose(den, 0.0), whose default
    tolerances hold only at 0), the zero rotation."""
    quat = np.asarray(quat, np.float64)
    w = np.clip(quat[..., 3], -1.0, 1.0)
    den = np.sqrt(1.0 - w * w)
    small = den == 0.0
    scale = np.where(small, 0.0, 2.0 * np.arccos(w) / np.where(small, 1.0, den))
    return quat[..., :3] * scale[..., None]


def axis_angle_to_quat(axis_angle: np.ndarray) -> np.ndarray:
    """The (x, y, z, w) quaternion [..., 4] that `quat_to_axis_angle` maps to `axis_angle` [..., 3]
    (angle in [0, 2 pi), so w keeps the sign it had: the round trip is exact up to rounding)."""
    aa = np.asarray(axis_angle, np.float64)
    angle = np.linalg.norm(aa, axis=-1)
    safe = np.where(angle > 0.0, angle, 1.0)
    xyz = aa * (np.sin(angle / 2.0) / safe)[..., None]
    return np.concatenate([xyz, np.cos(angle / 2.0)[..., None]], axis=-1)


def _resized(image: np.ndarray, size: int) -> np.ndarray:
    require_openpi_client()
    return image_tools.convert_to_uint8(image_tools.resize_with_pad(np.asarray(image), size, size))


def to_openpi_obs(agentview: np.ndarray, wrist: np.ndarray, ee_pos, ee_ori, gripper_states, prompt: str,
                  resize_size: int = RESIZE_SIZE) -> dict:
    """One world's observation in openpi's LIBERO layout (module docstring). agentview, wrist: uint8
    [S, S, 3] with row 0 at the top; ee_pos [3]; ee_ori [4] (x, y, z, w); gripper_states [2] (this
    env's finger joints, both >= 0)."""
    fingers = np.asarray(gripper_states, np.float64) * np.array([1.0, -1.0])  # robosuite's signs
    state = np.concatenate([np.asarray(ee_pos, np.float64), quat_to_axis_angle(ee_ori), fingers])
    return {IMAGE_KEY: _resized(np.ascontiguousarray(np.asarray(agentview)[:, ::-1]), resize_size),
            WRIST_KEY: _resized(np.ascontiguousarray(np.asarray(wrist)[:, ::-1]), resize_size),
            STATE_KEY: state.astype(np.float32), PROMPT_KEY: str(prompt)}


def _field(obs: dict, key: str, shape: tuple | None = None) -> np.ndarray:
    if key not in obs:
        raise ArvlaError(f"the observation has no {key!r} (keys: {sorted(obs)}); expected openpi's LIBERO layout "
                         f"{[IMAGE_KEY, WRIST_KEY, STATE_KEY, PROMPT_KEY]}")
    value = np.asarray(obs[key])
    ok = value.ndim == 3 and value.shape[-1] == 3 if shape is None else value.shape == shape
    if not ok:
        raise ArvlaError(f"observation {key!r} has shape {value.shape}; expected "
                         f"{'[H, W, 3]' if shape is None else list(shape)}")
    return value


def from_openpi_obs(obs: dict, image_size: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(images uint8 [2, S, S, 3] agentview then wrist with row 0 at the top, proprio float32 [8] =
    ee_pos, (x, y, z, w) quaternion, gripper width, prompt) of an observation in openpi's LIBERO
    layout; S = `image_size`. An image of another size is resized with resize_with_pad."""
    images = [np.ascontiguousarray(_resized(_field(obs, k), image_size)[:, ::-1]) for k in (IMAGE_KEY, WRIST_KEY)]
    state = np.asarray(_field(obs, STATE_KEY, (8,)), np.float64)
    quat = axis_angle_to_quat(state[3:6])
    quat = -quat if quat[0] < 0 else quat  # envs.env.proprio_from_obs's hemisphere, x >= 0
    width = np.abs(state[6]) + np.abs(state[7])
    proprio = np.concatenate([state[:3], quat, [width]]).astype(np.float32)
    if PROMPT_KEY not in obs:
        raise ArvlaError(f"the observation has no {PROMPT_KEY!r} (the instruction); keys: {sorted(obs)}")
    return np.stack(images).astype(np.uint8), proprio, str(obs[PROMPT_KEY])

