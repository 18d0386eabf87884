"""The file pieces of a LeRobotDataset (format v3.0): MP4 videos through PyAV, parquet tables
through pyarrow, and the statistics of `meta/stats.json`.

Facts of the format this module follows (LeRobot's own documentation and its `lerobot.datasets`
package, release 0.4.4, `CODEBASE_VERSION = "v3.0"`):
  meta/info.json            codebase_version, robot_type, fps, totals, chunks_size, the path templates
                            `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet` and
                            `videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4`, features
  meta/tasks.parquet        a pandas frame: index = the task's text, column task_index
  meta/episodes/chunk-000/file-000.parquet
                            one row per episode: episode_index, tasks (list of strings), length,
                            data/chunk_index, data/file_index, dataset_from_index, dataset_to_index,
                            videos/<key>/chunk_index, file_index, from_timestamp, to_timestamp,
                            meta/episodes/chunk_index, meta/episodes/file_index
  meta/stats.json           per feature min, max, mean, std, count and the quantiles q01 q10 q50 q90 q99;
                            camera features per channel, [3, 1, 1], on pixel values scaled to [0, 1]
  data/...parquet           one row per frame: the features (vectors as fixed-size float32 lists, shape
                            [1] features as scalars), timestamp (s, float32), frame_index, episode_index,
                            index (over the dataset), task_index (int64)
"""

from __future__ import annotations

import json
import os
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from envs.errors import ArvlaError
from envs.fileio import atomic_write

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk directory (LeRobot's DEFAULT_CHUNK_SIZE)
DATA_FILES_SIZE_IN_MB = 100  # LeRobot's defaults, recorded in info.json
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
TASKS_PATH = "meta/tasks.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
VIDEO_CODEC = "libx264"  # H.264, yuv420p: what LeRobot's decoders (torchcodec, PyAV) read everywhere
VIDEO_CRF = 10  # near-lossless; LeRobot's own recordings use crf 30 (AV1)
VIDEO_GOP = 2  # a key frame every 2 frames, as LeRobot encodes for fast random access


def chunk_file(index: int) -> dict:
    """{chunk_index, file_index} of the index-th file of a kind (CHUNKS_SIZE files per chunk)."""
    return {"chunk_index": index // CHUNKS_SIZE, "file_index": index % CHUNKS_SIZE}


# ------------------------------------------------------------------------------------ video


def write_video(path: str | os.PathLike, frames: np.ndarray, fps: int) -> dict:
    """uint8 frames [T, H, W, 3] -> an H.264 MP4 at `path` (atomically); returns LeRobot's
    feature `info` of the stream. H and W must be even (yuv420p)."""
    n, height, width, _ = frames.shape
    if height % 2 or width % 2:
        raise ArvlaError(f"camera frames are {width} x {height}; H.264 video needs an even width and height")
    path = Path(path)
    with atomic_write(path, suffix=".mp4") as tmp:
        with av.open(tmp, "w", format="mp4") as container:
            stream = container.add_stream(VIDEO_CODEC, rate=Fraction(fps))
            stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
            stream.options = {"crf": str(VIDEO_CRF), "g": str(VIDEO_GOP)}
            for image in frames:
                for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
    return {"video.height": int(height), "video.width": int(width), "video.codec": "h264",
            "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": int(fps),
            "video.channels": 3, "has_audio": False}


def read_video(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(uint8 frames [T, H, W, 3], presentation times [T] in s) of the MP4 at `path`."""
    if not Path(path).is_file():
        raise ArvlaError(f"video file {str(path)!r} does not exist")
    frames, times = [], []
    try:
        with av.open(str(path), "r") as container:
            for frame in container.decode(video=0):
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(float(frame.time))
    except av.FFmpegError as err:
        raise ArvlaError(f"video file {str(path)!r} cannot be decoded: {err}") from None
    if not frames:
        raise ArvlaError(f"video file {str(path)!r} holds no frames")
    return np.stack(frames), np.asarray(times)


def episode_frames(frames: np.ndarray, times: np.ndarray, from_s: float, to_s: float, fps: int) -> np.ndarray:
    """The frames of one episode, [from_s, to_s) of a video that may hold several episodes."""
    keep = (times >= from_s - 0.5 / fps) & (times < to_s - 0.5 / fps)
    return frames[keep]


# ------------------------------------------------------------------------------------ parquet


def _column(values: np.ndarray) -> pa.Array:
    """A [N] array as a scalar column, a [N, D] array as fixed-size lists of D."""
    values = np.ascontiguousarray(values)
    if values.ndim == 1:
        return pa.array(values)
    flat = pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, type=pa.list_(flat.type, values.shape[1]))  # field "item", as HF datasets


def write_table(path: str | os.PathLike, columns: dict, metadata: dict | None = None) -> None:
    """Columns {name: NumPy array [N] or [N, D], or a pyarrow Array} as a parquet file at `path`, atomically."""
    table = pa.table({k: v if isinstance(v, pa.Array) else _column(v) for k, v in columns.items()})
    if metadata:
        table = table.replace_schema_metadata({k.encode(): json.dumps(v).encode() for k, v in metadata.items()})
    with atomic_write(path, suffix=".parquet") as tmp:
        pq.write_table(table, tmp)


def read_table(path: str | os.PathLike) -> dict[str, np.ndarray | list]:
    """A parquet file as {column: NumPy array [N] or [N, D]}; list columns of strings stay lists."""
    if not Path(path).is_file():
        raise ArvlaError(f"LeRobotDataset file {str(path)!r} does not exist")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise ArvlaError(f"LeRobotDataset file {str(path)!r} is not a readable parquet file: {err}") from None
    out = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            out[name] = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), col.type.list_size)
        elif pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            values = col.to_pylist()
            strings = pa.types.is_string(col.type.value_type) or pa.types.is_large_string(col.type.value_type)
            out[name] = values if strings else np.asarray(values, dtype=col.type.value_type.to_pandas_dtype())
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out[name] = col.to_pylist()
        else:
            out[name] = col.to_numpy(zero_copy_only=False)
    return out


def write_tasks(path: str | os.PathLike, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes `DataFrame({"task_index": ...}, index=tasks)` (LeRobot reads it
    with `pandas.read_parquet` and looks tasks up by the index), written here without pandas."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                     "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    write_table(path, {"task_index": np.arange(len(tasks), dtype=np.int64),
                       "__index_level_0__": pa.array(tasks, pa.string())}, metadata={"pandas": pandas_meta})


def read_tasks(path: str | os.PathLike) -> list[str]:
    """The task texts of meta/tasks.parquet, in task_index order."""
    table = read_table(path)
    text_col = next((k for k in ("__index_level_0__", "task") if k in table), None)
    if text_col is None or "task_index" not in table:
        raise ArvlaError(f"{str(path)!r} has columns {sorted(table)}; expected task_index and the task text")
    order = np.argsort(table["task_index"])
    return [table[text_col][i] for i in order]


# ------------------------------------------------------------------------------------ statistics


def feature_stats(values: np.ndarray, image: bool = False) -> dict:
    """LeRobot's stats of one feature over all frames: min, max, mean, std, count, quantiles. `values`
    [N, D] (vectors) or uint8 [N, H, W, 3] (images: per channel, scaled to [0, 1], shaped [3, 1, 1])."""
    if image:
        flat = values.reshape(-1, values.shape[-1]).astype(np.float64) / 255.0  # [N H W, 3]
    else:
        flat = values.reshape(values.shape[0], -1).astype(np.float64)
    stats = {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0)}
    stats.update({f"q{int(round(q * 100)):02d}": np.quantile(flat, q, axis=0) for q in QUANTILES})
    shaped = {k: (v.reshape(-1, 1, 1) if image else v).tolist() for k, v in stats.items()}
    return {**shaped, "count": [int(values.shape[0])]}
