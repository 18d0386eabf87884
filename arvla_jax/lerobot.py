"""LeRobotDataset (v3.0) export of the project's HDF5 demonstrations, and import back.

`export_lerobot(demos, out_dir)` writes the demos of one robot (one or more shard files, one task
each) as a LeRobotDataset that LeRobot's `LeRobotDataset(repo_id, root=out_dir)` opens and trains
on; `import_lerobot(root, out_path)` reads a LeRobotDataset's episodes into one HDF5 shard of
`arvla_jax.demos`' layout. Export then import gives back every array exactly but the camera
frames, which pass through H.264 (near-lossless, `lerobot_io.VIDEO_CRF`).

What goes where (per frame t of an episode):
  observation.state     SO-101: joint_states [6], named as LeRobot's so101_follower
                        ("shoulder_pan.pos" ... "gripper.pos", envs.so101.env.STATE_NAMES; radians,
                        the env's "joint" action mode). Franka: joint_states [7] then gripper_states [2]
  action                the demo's actions (SO-101: absolute joint targets, rad, same names;
                        Franka: LIBERO's 7-D delta end effector)
  observation.images.<camera>   MP4 per camera and episode (SO-101: top, side; Franka: agentview,
                        eye_in_hand), the HDF5's agentview_rgb and eye_in_hand_rgb slots
  observation.ee_pos [3], observation.ee_ori [4] (x, y, z, w), observation.gripper_states [2]
                        (Franka: not exported apart, it is in the state), next.reward, next.done
fps is the env's control rate (`env_args["control_hz"]`: SO-101 30, LIBERO 20). `meta/arvla.json`
keeps what LeRobot has no field for (each shard's env_args and problem_info, each episode's
success and source shard), so the import restores them.

A LeRobotDataset recorded elsewhere imports too: observation.state becomes joint_states, its
first two cameras (in feature order) the two image slots (one camera fills both; none gives
blank 1 x 1 frames), and what it lacks gets a stated fallback (ee pose zero and identity,
gripper_states from the state's and action's last entries, reward 0, done on the last frame).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from arvla_jax import lerobot_io as lio
from arvla_jax.demos import Episode, read_demos, resolve_demo_paths, write_demos
from envs.errors import ArvlaError
from envs.fileio import write_json
from envs.so101.env import STATE_NAMES as SO101_STATE_NAMES

FRANKA_STATE_NAMES = tuple(f"joint{i}.pos" for i in range(1, 8)) + ("finger_joint1.pos", "finger_joint2.pos")
FRANKA_ACTION_NAMES = ("dx", "dy", "dz", "d_axis_angle_x", "d_axis_angle_y", "d_axis_angle_z", "gripper")
ROBOT_TYPES = {"so101": "so101_follower", "franka": "franka_panda"}
DEFAULT_CAMERAS = {"so101": ("top", "side"), "franka": ("agentview", "eye_in_hand")}
SLOTS = ("agentview_rgb", "eye_in_hand_rgb")
EXTRA_KEYS = {"observation.ee_pos": ("ee_pos", ["x", "y", "z"]), "observation.ee_ori": ("ee_ori", ["qx", "qy", "qz", "qw"]),
              "observation.gripper_states": ("gripper_states", ["position", "target"])}
ARVLA_META = "meta/arvla.json"


def _robot_of(demo_file) -> str:
    args = demo_file.env_args
    width = demo_file.episodes[0].actions.shape[1]
    if args.get("robot") == "so101" or width == 6:
        return "so101"
    if width == 7:
        return "franka"
    raise ArvlaError(f"{demo_file.path}: {width}-wide actions are neither the SO-101's (6) nor the Franka's (7)")


def _fps_of(files) -> int:
    rates = {float(f.env_args.get("control_hz", 0.0)) for f in files}
    if len(rates) != 1 or not next(iter(rates)) > 0:
        raise ArvlaError(f"the demo files' env_args give control rates {sorted(rates)} Hz; export needs one "
                         "control_hz, the same in every file")
    fps = next(iter(rates))
    if fps != int(fps):
        raise ArvlaError(f"control_hz {fps} is not a whole number of frames per second, which LeRobot's fps needs")
    return int(fps)


def _state(robot: str, ep: Episode) -> np.ndarray:
    return ep.joint_states if robot == "so101" else np.concatenate([ep.joint_states, ep.gripper_states], axis=1)


def _features(robot: str, cameras: tuple[str, ...], ep: Episode, video_info: dict) -> dict:
    names = SO101_STATE_NAMES if robot == "so101" else FRANKA_STATE_NAMES
    action_names = SO101_STATE_NAMES if robot == "so101" else FRANKA_ACTION_NAMES
    feats = {"observation.state": {"dtype": "float32", "shape": [len(names)], "names": list(names)},
             "action": {"dtype": "float32", "shape": [len(action_names)], "names": list(action_names)}}
    for cam, slot in zip(cameras, SLOTS):
        h, w = getattr(ep, slot).shape[1:3]
        feats[f"observation.images.{cam}"] = {"dtype": "video", "shape": [int(h), int(w), 3],
                                              "names": ["height", "width", "channels"], "info": video_info[cam]}
    for key, (_, names_) in EXTRA_KEYS.items():
        if not (robot == "franka" and key == "observation.gripper_states"):
            feats[key] = {"dtype": "float32", "shape": [len(names_)], "names": names_}
    feats["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
    feats["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    for key, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                       ("index", "int64"), ("task_index", "int64")):
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _frame_columns(robot: str, episodes, task_of, fps: int) -> dict:
    lengths = np.array([ep.num_steps for ep in episodes])
    frame_index = np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
    cols = {"observation.state": np.concatenate([_state(robot, ep) for ep in episodes]),
            "action": np.concatenate([ep.actions for ep in episodes])}
    for key, (attr, _) in EXTRA_KEYS.items():
        if not (robot == "franka" and key == "observation.gripper_states"):
            cols[key] = np.concatenate([getattr(ep, attr) for ep in episodes])
    cols["next.reward"] = np.concatenate([ep.rewards for ep in episodes]).astype(np.float32)
    cols["next.done"] = np.concatenate([ep.dones for ep in episodes]).astype(bool)
    cols["timestamp"] = (frame_index / fps).astype(np.float32)
    cols["frame_index"] = frame_index
    cols["episode_index"] = np.repeat(np.arange(len(episodes)), lengths).astype(np.int64)
    cols["index"] = np.arange(lengths.sum(), dtype=np.int64)
    cols["task_index"] = np.repeat(np.asarray(task_of, np.int64), lengths)
    return cols


def export_lerobot(demos: str | os.PathLike, out_dir: str | os.PathLike, *, repo_id: str | None = None,
                   overwrite: bool = False) -> dict:
    """Writes the demos of `demos` (a shard, a directory of shards or a comma list; one robot) as a
    LeRobotDataset v3.0 in `out_dir` (module docstring). Refuses a non-empty `out_dir` unless
    `overwrite`. Returns a summary: out_dir, repo_id, robot_type, fps, episodes, frames, tasks, cameras."""
    files = [read_demos(p) for p in resolve_demo_paths(demos)]
    robots = {_robot_of(f) for f in files}
    if len(robots) != 1:
        raise ArvlaError(f"the demo files hold demos of several robots ({sorted(robots)}); export one robot at a time")
    robot, fps = robots.pop(), _fps_of(files)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ArvlaError(f"output directory {str(out)!r} is not empty; give an empty or new directory")
        shutil.rmtree(out)
    cameras = tuple(files[0].env_args.get("cameras", {}).get(s, d) for s, d in zip(SLOTS, DEFAULT_CAMERAS[robot]))
    tasks = list(dict.fromkeys(f.instruction for f in files))
    episodes = [ep for f in files for ep in f.episodes]
    task_of = [tasks.index(f.instruction) for f in files for _ in f.episodes]
    if episodes[0].agentview_rgb.shape[1:3] == (1, 1):
        raise ArvlaError(f"{files[0].path} was collected without cameras (1 x 1 frames); collect with rendering on")
    video_info, bounds = {}, []
    for e, ep in enumerate(episodes):
        for cam, slot in zip(cameras, SLOTS):
            path = out / lio.VIDEO_PATH.format(video_key=f"observation.images.{cam}", **lio.chunk_file(e))
            video_info[cam] = lio.write_video(path, getattr(ep, slot), fps)
        bounds.append(ep.num_steps / fps)
    cols = _frame_columns(robot, episodes, task_of, fps)
    lio.write_table(out / lio.DATA_PATH.format(chunk_index=0, file_index=0), cols)
    _write_episodes(out, episodes, cameras, tasks, task_of, bounds)
    lio.write_tasks(out / lio.TASKS_PATH, tasks)
    stats = {k: lio.feature_stats(v) for k, v in cols.items()}
    for cam, slot in zip(cameras, SLOTS):
        stats[f"observation.images.{cam}"] = lio.feature_stats(np.concatenate([getattr(ep, slot) for ep in episodes]),
                                                               image=True)
    write_json(out / "meta" / "stats.json", stats)
    info = {"codebase_version": lio.CODEBASE_VERSION, "robot_type": ROBOT_TYPES[robot],
            "total_episodes": len(episodes), "total_frames": int(len(cols["index"])), "total_tasks": len(tasks),
            "chunks_size": lio.CHUNKS_SIZE, "data_files_size_in_mb": lio.DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": lio.VIDEO_FILES_SIZE_IN_MB, "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"}, "data_path": lio.DATA_PATH, "video_path": lio.VIDEO_PATH,
            "features": _features(robot, cameras, episodes[0], video_info)}
    write_json(out / "meta" / "info.json", info)
    write_json(out / ARVLA_META, {
        "robot": robot, "repo_id": repo_id, "cameras": dict(zip(SLOTS, cameras)),
        "shards": [{"source": str(f.path), "instruction": f.instruction, "env_args": f.env_args,
                    "problem_info": f.problem_info} for f in files],
        "episode_shard": [i for i, f in enumerate(files) for _ in f.episodes],
        "episode_success": [bool(ep.success) for ep in episodes]})
    return {"out_dir": str(out), "repo_id": repo_id or out.name, "robot_type": ROBOT_TYPES[robot], "fps": fps,
            "episodes": len(episodes), "frames": int(len(cols["index"])), "tasks": tasks,
            "cameras": [f"observation.images.{c}" for c in cameras]}


def _write_episodes(out: Path, episodes, cameras, tasks, task_of, durations) -> None:
    lengths = np.array([ep.num_steps for ep in episodes], np.int64)
    ends = np.cumsum(lengths)
    n = len(episodes)
    cols = {"episode_index": np.arange(n, dtype=np.int64),
            "tasks": lio.pa.array([[tasks[t]] for t in task_of], lio.pa.list_(lio.pa.string())),
            "length": lengths, "data/chunk_index": np.zeros(n, np.int64), "data/file_index": np.zeros(n, np.int64),
            "dataset_from_index": ends - lengths, "dataset_to_index": ends}
    for cam in cameras:
        key = f"videos/observation.images.{cam}"
        cols[f"{key}/chunk_index"] = np.arange(n, dtype=np.int64) // lio.CHUNKS_SIZE
        cols[f"{key}/file_index"] = np.arange(n, dtype=np.int64) % lio.CHUNKS_SIZE
        cols[f"{key}/from_timestamp"] = np.zeros(n, np.float64)
        cols[f"{key}/to_timestamp"] = np.asarray(durations, np.float64)
    cols["meta/episodes/chunk_index"] = np.zeros(n, np.int64)
    cols["meta/episodes/file_index"] = np.zeros(n, np.int64)
    lio.write_table(out / lio.EPISODES_PATH, cols)


# ------------------------------------------------------------------------------------ import


def _read_info(root: Path) -> dict:
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise ArvlaError(f"{str(root)!r} is not a LeRobotDataset: it has no meta/info.json")
    with open(path) as f:
        info = json.load(f)
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise ArvlaError(f"{str(root)!r} is a LeRobotDataset {version or '(no version)'}; this importer reads v3.0 "
                         "(LeRobot converts older ones with its convert_dataset_v21_to_v30 script)")
    feats = info.get("features", {})
    for key in ("observation.state", "action"):
        if key not in feats:
            raise ArvlaError(f"{str(root)!r}: meta/info.json has no feature {key!r} (features: {', '.join(feats)})")
    images = [k for k, v in feats.items() if v.get("dtype") == "image"]
    if images:
        raise ArvlaError(f"{str(root)!r}: features {images} are stored as images in parquet; only video cameras "
                         "are read")
    return info


def _episode_video(root: Path, info: dict, ep_row: dict, key: str, cache: dict) -> np.ndarray:
    path = root / info["video_path"].format(video_key=key, chunk_index=int(ep_row[f"videos/{key}/chunk_index"]),
                                            file_index=int(ep_row[f"videos/{key}/file_index"]))
    if path not in cache:
        cache.clear()  # one decoded file at a time
        cache[path] = lio.read_video(path)
    frames, times = cache[path]
    return lio.episode_frames(frames, times, float(ep_row[f"videos/{key}/from_timestamp"]),
                              float(ep_row[f"videos/{key}/to_timestamp"]), int(info["fps"]))


def _episode(root, info, meta, ep_row, data, video_keys, cache) -> Episode:
    rows = np.flatnonzero(data["episode_index"] == ep_row["episode_index"])
    rows = rows[np.argsort(data["frame_index"][rows], kind="stable")]
    if rows.size != int(ep_row["length"]):
        raise ArvlaError(f"{root}: episode {int(ep_row['episode_index'])} has {rows.size} rows in its data file; "
                         f"meta/episodes gives length {int(ep_row['length'])}")
    sel = rows
    n = rows.size
    state = data["observation.state"][sel].astype(np.float32)
    action = data["action"][sel].astype(np.float32)
    franka = meta.get("robot") == "franka"
    joints, grip = (state[:, :7], state[:, 7:9]) if franka else (state, None)
    gripper = data["observation.gripper_states"][sel] if "observation.gripper_states" in data else grip
    if gripper is None:
        gripper = np.stack([state[:, -1], action[:, -1]], axis=1)
    images = [_episode_video(root, info, ep_row, k, cache) for k in video_keys[:2]] or \
        [np.zeros((n, 1, 1, 3), np.uint8)]
    images = images + images[:1] if len(images) == 1 else images
    for key, frames in zip(video_keys, images):
        if frames.shape[0] != n:
            raise ArvlaError(f"{root}: episode {int(ep_row['episode_index'])} has {n} frames of data but "
                             f"{frames.shape[0]} of video {key!r}")
    dones = data["next.done"][sel].astype(np.uint8) if "next.done" in data else \
        (np.arange(n) == n - 1).astype(np.uint8)
    return Episode(
        actions=action, agentview_rgb=images[0], eye_in_hand_rgb=images[1],
        ee_pos=data["observation.ee_pos"][sel] if "observation.ee_pos" in data else np.zeros((n, 3), np.float32),
        ee_ori=data["observation.ee_ori"][sel] if "observation.ee_ori" in data else
        np.tile(np.float32([0, 0, 0, 1]), (n, 1)),
        gripper_states=np.asarray(gripper, np.float32), joint_states=joints,
        rewards=data["next.reward"][sel].astype(np.float32) if "next.reward" in data else np.zeros(n, np.float32),
        dones=dones, success=bool(dones.any()))


def import_lerobot(root: str | os.PathLike, out_path: str | os.PathLike, *, task_index: int | None = None) -> dict:
    """Reads the episodes of the LeRobotDataset at `root` (those of task `task_index`, or all when
    the dataset has one task) into one HDF5 shard at `out_path`. Returns a summary."""
    root = Path(root)
    info = _read_info(root)
    meta = json.loads((root / ARVLA_META).read_text()) if (root / ARVLA_META).is_file() else {}
    tasks = lio.read_tasks(root / lio.TASKS_PATH)
    if task_index is None and len(tasks) > 1:
        listed = "; ".join(f"{i}: {t}" for i, t in enumerate(tasks))
        raise ArvlaError(f"{str(root)!r} holds {len(tasks)} tasks; one HDF5 shard holds one: give task_index "
                         f"(--task-index) of: {listed}")
    task_index = 0 if task_index is None else task_index
    if not 0 <= task_index < len(tasks):
        raise ArvlaError(f"task_index {task_index}; the dataset's tasks are 0..{len(tasks) - 1}")
    episodes_meta = _read_episode_rows(root)
    video_keys = [k for k, v in info["features"].items() if v.get("dtype") == "video"]
    cache, episodes, picked = {}, [], []
    data_files = {}
    for row in episodes_meta:
        if tasks[task_index] not in row["tasks"]:
            continue
        where = (int(row["data/chunk_index"]), int(row["data/file_index"]))
        if where not in data_files:
            data_files[where] = lio.read_table(root / info["data_path"].format(chunk_index=where[0],
                                                                               file_index=where[1]))
        episodes.append(_episode(root, info, meta, row, data_files[where], video_keys, cache))
        picked.append(int(row["episode_index"]))
    if not episodes:
        raise ArvlaError(f"{str(root)!r}: no episode of task {task_index} ({tasks[task_index]!r})")
    return _write_imported(root, info, meta, tasks[task_index], episodes, picked, out_path)


def _read_episode_rows(root: Path) -> list[dict]:
    paths = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not paths:
        raise ArvlaError(f"{str(root)!r} has no meta/episodes/chunk-*/file-*.parquet")
    rows = []
    for path in paths:
        table = lio.read_table(path)
        rows += [{k: v[i] for k, v in table.items()} for i in range(len(table["episode_index"]))]
    return sorted(rows, key=lambda r: int(r["episode_index"]))


def _write_imported(root, info, meta, task, episodes, picked, out_path) -> dict:
    shards = meta.get("shards", [])
    shard = shards[meta["episode_shard"][picked[0]]] if shards else None
    if shard is not None:
        env_args, problem_info = shard["env_args"], shard["problem_info"]
        success = meta["episode_success"]
        for ep, index in zip(episodes, picked):
            ep.success = bool(success[index])
    else:
        env_args = {"source": "lerobot", "robot_type": info.get("robot_type"), "control_hz": float(info["fps"]),
                    "joint_names": info["features"]["observation.state"].get("names"),
                    "cameras": dict(zip(SLOTS, [k for k, v in info["features"].items() if v.get("dtype") == "video"]))}
        problem_info = {"problem_name": root.name, "domain_name": "lerobot"}
    write_demos(out_path, episodes, instruction=task, env_args=env_args,
                problem_name=problem_info.get("problem_name", root.name),
                domain_name=problem_info.get("domain_name", "lerobot"))
    return {"out": str(out_path), "episodes": len(episodes), "frames": int(sum(e.num_steps for e in episodes)),
            "task": task, "from": str(root)}
