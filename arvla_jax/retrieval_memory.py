"""Retrieval-VLA's memory: per demonstration its instruction embedding, per frame its object
keypoints and action, built offline from the project's LIBERO-layout HDF5 demos (sec. 3).

Keypoints come from re-rendering the recorded simulator states: `arvla collect` writes each
frame's MuJoCo qpos (`sim_qpos`, arvla_jax.demos); the builder puts every frame's qpos through
the physics' forward kinematics (envs.physics.initial_state), renders the keypoint camera's
segmentation and depth (envs.render) and clusters each object of interest (arvla_jax.keypoints).
Demo files without `sim_qpos` (older files, LIBERO's own) are refused: their object poses were
never recorded.

The memory is one .npz file (`memory_path`: next to the demos), written atomically, holding
arrays and a JSON `meta` (the instruction encoder, the keypoint camera and settings, the object
names, the source files). `load_memory` refuses a memory built with another encoder or another
keypoint camera set than the caller's.

Arrays (N demos, T the longest demo, M object slots, K keypoints per object, Dl embedding width):
  lang [N, Dl] unit instruction embeddings, keypoints [N, T, M, K, 3], kp_valid [N, T, M, K],
  actions [N, T, A], length [N], object_ids [N, M] (into meta["objects"], -1 unused).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import keypoints as kp_lib
from arvla_jax.demos import read_demos, resolve_demo_paths
from envs import physics as phys_lib
from envs.errors import ArvlaError
from envs.fileio import atomic_write
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.tasks import get_task

MEMORY_FILE = "retrieval_memory.npz"
MEMORY_VERSION = 1
DEFAULT_DEMOS_PER_TASK = 20  # the paper's LIBERO memory
FRAME_CHUNK = 32  # frames re-rendered per call of the builder's one compiled program
ARRAY_KEYS = ("lang", "keypoints", "kp_valid", "actions", "length", "object_ids")


@dataclasses.dataclass(frozen=True)
class Memory:
    arrays: dict  # ARRAY_KEYS -> np.ndarray (module docstring)
    meta: dict  # encoder, keypoint config, objects, tasks, instructions, sources

    @property
    def keypoint_cfg(self) -> kp_lib.KeypointConfig:
        return kp_lib.KeypointConfig(**self.meta["keypoint_cfg"])

    @property
    def objects(self) -> tuple[str, ...]:
        return tuple(self.meta["objects"])


def memory_path(demos: str | os.PathLike) -> Path:
    """Where the memory of a demo file or directory lives: beside it."""
    demos = Path(demos)
    return (demos if demos.is_dir() else demos.parent) / MEMORY_FILE


def _frame_fn(env: LiberoEnv, spec, cfg: kp_lib.KeypointConfig):
    """jitted `keypoints(qpos [F, nq], geom_masks [M, G]) -> Keypoints [F, ...]`."""
    ctrl = jnp.zeros(env.mj_model.nu, jnp.float32)

    def one(qpos, masks):
        phys = phys_lib.initial_state(env.physics, qpos, ctrl)
        return kp_lib.keypoints_from_physics(spec, phys, masks, cfg)

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def _chunked(fn, sim_qpos: np.ndarray, masks) -> kp_lib.Keypoints:
    """`fn` over the frames in chunks of FRAME_CHUNK (the last padded), so every demo length
    shares one compile. A host loop over the chunks."""
    t = sim_qpos.shape[0]
    n_chunks = -(-t // FRAME_CHUNK)
    padded = np.concatenate([sim_qpos, np.repeat(sim_qpos[-1:], n_chunks * FRAME_CHUNK - t, 0)])
    parts = [jax.device_get(fn(jnp.asarray(padded[i * FRAME_CHUNK:(i + 1) * FRAME_CHUNK]), masks))
             for i in range(n_chunks)]
    return jax.tree.map(lambda *x: np.concatenate(x)[:t], *parts)


def _file_entries(path: Path, n_per_task: int, cfg: kp_lib.KeypointConfig) -> list[dict]:
    """Keypoints and actions of the first `n_per_task` demos of one file (one task)."""
    demo_file = read_demos(path)
    task_name = demo_file.env_args.get("task") or demo_file.problem_info.get("problem_name")
    task = get_task(task_name)
    env = LiberoEnv(EnvConfig(task=task.name, backend="c", render=False))
    spec = kp_lib.camera_spec(env.mj_model, cfg)
    names = kp_lib.task_objects(task, env.scene.object_names, cfg)
    masks = jnp.asarray(kp_lib.object_geom_masks(env.mj_model, names))
    fn = _frame_fn(env, spec, cfg)
    entries = []
    for i, ep in enumerate(demo_file.episodes[:n_per_task]):  # host loop over demos
        if ep.sim_qpos is None:
            raise ArvlaError(f"demo file {str(path)!r}, demo_{i} has no 'sim_qpos' (the simulator state per "
                             "frame), so its keypoints cannot be re-rendered; collect the demos again with "
                             "`arvla collect` of this version")
        if ep.sim_qpos.shape[1] != env.mj_model.nq:
            raise ArvlaError(f"demo file {str(path)!r}, demo_{i}: sim_qpos has width {ep.sim_qpos.shape[1]}, "
                             f"task {task.name!r}'s scene has nq={env.mj_model.nq}")
        kps = _chunked(fn, ep.sim_qpos, masks)
        entries.append({"task": task.name, "instruction": demo_file.instruction, "objects": names,
                        "keypoints": kps.points, "kp_valid": kps.valid, "actions": ep.actions,
                        "source": f"{path}:demo_{i}"})
    return entries


def _stack(entries: list[dict], objects: list[str], lang: np.ndarray, cfg: kp_lib.KeypointConfig) -> dict:
    n, t_max = len(entries), max(e["actions"].shape[0] for e in entries)
    m, k, a = cfg.max_objects, cfg.max_keypoints, entries[0]["actions"].shape[1]
    out = {"lang": lang.astype(np.float32), "keypoints": np.zeros((n, t_max, m, k, 3), np.float32),
           "kp_valid": np.zeros((n, t_max, m, k), bool), "actions": np.zeros((n, t_max, a), np.float32),
           "length": np.zeros(n, np.int32), "object_ids": np.full((n, m), -1, np.int32)}
    for i, e in enumerate(entries):
        t, mo = e["actions"].shape[0], len(e["objects"])
        out["keypoints"][i, :t, :mo] = e["keypoints"][:, :mo]
        out["kp_valid"][i, :t, :mo] = e["kp_valid"][:, :mo]
        out["actions"][i, :t] = e["actions"]
        out["length"][i] = t
        out["object_ids"][i, :mo] = [objects.index(o) for o in e["objects"]]
    return out


def build_memory(demos: str | os.PathLike | Sequence, encoder, *, n_per_task: int = DEFAULT_DEMOS_PER_TASK,
                 cfg: kp_lib.KeypointConfig = kp_lib.KeypointConfig()) -> Memory:
    """The memory of the demo files `demos` (a file, a directory or a glob; any suite): the first
    `n_per_task` demos of each file, instructions embedded by `encoder` (unit rows, for cosine)."""
    if n_per_task < 1:
        raise ArvlaError(f"n_per_task must be >= 1, got {n_per_task}")
    paths = demos if isinstance(demos, (list, tuple)) else resolve_demo_paths(demos)
    entries = [e for p in paths for e in _file_entries(Path(p), n_per_task, cfg)]
    objects = sorted({o for e in entries for o in e["objects"]})
    instructions = sorted({e["instruction"] for e in entries})
    table = np.asarray(encoder.encode(instructions), np.float32)
    table /= np.maximum(np.linalg.norm(table, axis=1, keepdims=True), 1e-12)
    lang = table[[instructions.index(e["instruction"]) for e in entries]]
    meta = {"version": MEMORY_VERSION, "encoder": encoder.name, "encoder_dim": int(table.shape[1]),
            "keypoint_cfg": dataclasses.asdict(cfg), "objects": objects,
            "tasks": [e["task"] for e in entries], "instructions": [e["instruction"] for e in entries],
            "sources": [e["source"] for e in entries], "n_per_task": n_per_task}
    return Memory(arrays=_stack(entries, objects, lang, cfg), meta=meta)


def save_memory(memory: Memory, path: str | os.PathLike) -> Path:
    """Writes `memory` to `path` (.npz) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp_name:
        with open(tmp_name, "wb") as f:
            np.savez(f, meta=np.asarray(json.dumps(memory.meta)), **memory.arrays)
    return path


def load_memory(path: str | os.PathLike, *, encoder_name: str | None = None,
                cfg: kp_lib.KeypointConfig | None = None) -> Memory:
    """The memory at `path`; ArvlaError if it is missing or malformed, or was built with an
    encoder other than `encoder_name` or a keypoint camera set other than `cfg`'s."""
    path = Path(path)
    if not path.is_file():
        raise ArvlaError(f"retrieval memory {str(path)!r} does not exist; build it with `arvla retrieval-eval "
                         "--demos DIR` (it is written next to the demos)")
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            arrays = {k: np.asarray(f[k]) for k in ARRAY_KEYS}
    except (OSError, ValueError, KeyError) as err:
        raise ArvlaError(f"retrieval memory {str(path)!r} is not readable: {err}") from None
    if meta.get("version") != MEMORY_VERSION:
        raise ArvlaError(f"retrieval memory {str(path)!r} has version {meta.get('version')}, this reader "
                         f"{MEMORY_VERSION}; rebuild it")
    if encoder_name is not None and meta["encoder"] != encoder_name:
        raise ArvlaError(f"retrieval memory {str(path)!r} was built with the instruction encoder "
                         f"{meta['encoder']!r}, not {encoder_name!r}; rebuild it or pass --encoder {meta['encoder']}")
    if cfg is not None:
        built = kp_lib.KeypointConfig(**meta["keypoint_cfg"])
        if built != cfg:
            diff = {k: (v, getattr(cfg, k)) for k, v in dataclasses.asdict(built).items() if getattr(cfg, k) != v}
            raise ArvlaError(f"retrieval memory {str(path)!r} was built with another keypoint camera set "
                             f"(memory vs asked: {diff}); rebuild it")
    return Memory(arrays=arrays, meta=meta)
