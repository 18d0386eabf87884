"""Rollout videos: camera tiling, episode grids with captions, and MP4 files (OpenCV, host side).

MP4s are H.264 ("avc1") where the installed OpenCV can encode it, else VP9 ("vp09"), else MPEG-4
Part 2 ("mp4v"). Browsers play the first two; few play mp4v. The pip wheels of OpenCV carry no
H.264 encoder (its licence), so there VP9 it is, said once per process on stderr.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from envs.fileio import atomic_write
from envs.errors import ArvlaError

CAPTION_HEIGHT = 14  # px of caption strip above each tile at scale 1
CODECS = ("avc1", "vp09", "mp4v")  # MP4 codecs (FourCC) in order of preference
CODEC_NAMES = {"avc1": "H.264", "vp09": "VP9", "mp4v": "MPEG-4 Part 2"}


@contextlib.contextmanager
def _quiet_stderr():
    """Silences the C-level stderr (FFmpeg and OpenCV log there) while a codec is probed."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _can_write(fourcc: str) -> bool:
    with tempfile.TemporaryDirectory() as tmp, _quiet_stderr():
        writer = cv2.VideoWriter(os.path.join(tmp, "probe.mp4"), cv2.VideoWriter_fourcc(*fourcc), 20.0, (16, 16))
        ok = writer.isOpened()
        if ok:
            writer.write(np.zeros((16, 16, 3), np.uint8))
        writer.release()
    return ok


@functools.cache
def mp4_codec() -> str:
    """The first of CODECS this OpenCV can write (probed once per process); a one-line notice on
    stderr when it is not H.264."""
    codec = next((c for c in CODECS if _can_write(c)), None)
    if codec is None:
        raise ArvlaError(f"this OpenCV ({cv2.__version__}) can write none of the MP4 codecs {', '.join(CODECS)}")
    if codec != CODECS[0]:
        print(f"note: this OpenCV ({cv2.__version__}) has no H.264 encoder; videos are {CODEC_NAMES[codec]} "
              f"({codec}) MP4s", file=sys.stderr, flush=True)
    return codec


def _check_frames(frames, name: str) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.dtype != np.uint8:
        raise ArvlaError(f"{name} has dtype {frames.dtype}; expected uint8 [T, H, W, 3] (RGB, 0..255)")
    if frames.ndim != 4 or frames.shape[-1] != 3 or 0 in frames.shape:
        raise ArvlaError(f"{name} has shape {frames.shape}; expected uint8 [T, H, W, 3] with T, H, W > 0")
    return frames


def write_mp4(path: str | os.PathLike, frames, fps: int = 20, scale: int = 1) -> Path:
    """Write RGB `frames` uint8 [T, H, W, 3] to an MP4 (codec `mp4_codec()`) at `path`, atomically;
    returns the path.

    `scale` enlarges each pixel to scale x scale (nearest neighbour). Odd sizes are padded by one
    black row/column, as the codec needs even dimensions.
    """
    path = Path(path)
    frames = _check_frames(frames, "frames")
    if int(scale) != scale or scale < 1:
        raise ArvlaError(f"scale={scale!r}; expected a positive integer")
    if fps <= 0:
        raise ArvlaError(f"fps={fps!r}; expected a positive number")
    if path.suffix.lower() != ".mp4":
        raise ArvlaError(f"video path {str(path)!r} must end in .mp4")
    scale = int(scale)
    if scale > 1:
        frames = np.repeat(np.repeat(frames, scale, axis=1), scale, axis=2)
    _, h, w, _ = frames.shape
    if h % 2 or w % 2:
        frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))
        h, w = h + h % 2, w + w % 2

    codec = mp4_codec()
    with atomic_write(path, suffix=".tmp.mp4") as tmp_name:
        writer = cv2.VideoWriter(tmp_name, cv2.VideoWriter_fourcc(*codec), float(fps), (w, h))
        if not writer.isOpened():
            raise ArvlaError(f"OpenCV cannot open a {codec} writer for {str(path)!r} ({w}x{h} at {fps} fps)")
        try:
            for frame in frames:  # host loop over frames
                writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        finally:
            writer.release()
    return path


def tile_cameras(agentview, wrist) -> np.ndarray:
    """Side by side: agentview [T, H, W, 3] and wrist [T, H, W, 3] -> [T, H, 2W, 3]."""
    agentview = _check_frames(agentview, "agentview")
    wrist = _check_frames(wrist, "wrist")
    if agentview.shape != wrist.shape:
        raise ArvlaError(f"agentview {agentview.shape} and wrist {wrist.shape} must have the same [T, H, W, 3] shape")
    return np.concatenate([agentview, wrist], axis=2)


def _caption_strip(text: str, width: int, height: int) -> np.ndarray:
    strip = np.zeros((height, width, 3), np.uint8)
    font_scale = height / 30.0
    thickness = 1
    (tw, th), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thickness)
    while tw > width - 4 and font_scale > 0.1:  # shrink long captions to fit the tile
        font_scale *= 0.9 * (width - 4) / tw
        (tw, th), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thickness)
    origin = (2, (height + th) // 2)
    cv2.putText(strip, text, origin, cv2.FONT_HERSHEY_SIMPLEX, font_scale, (255, 255, 255), thickness, cv2.LINE_AA)
    return strip


def grid(
    episodes: Sequence,
    captions: Sequence[str] | None = None,
    cols: int | None = None,
    caption_height: int = CAPTION_HEIGHT,
) -> np.ndarray:
    """Tile episodes of different lengths into one video: list of [T_i, H, W, 3] -> [T_max, R*(H+c), C*W, 3].

    Shorter episodes hold their last frame until the longest ends. `captions[i]` (e.g.
    "ep 3 success") is drawn in a strip of `caption_height` px above tile i; with no captions
    there is no strip. `cols` defaults to ceil(sqrt(n)); unused slots stay black.
    """
    if len(episodes) == 0:
        raise ArvlaError("grid: no episodes given; need at least one [T, H, W, 3] array")
    eps = [_check_frames(e, f"episodes[{i}]") for i, e in enumerate(episodes)]
    tile_shape = eps[0].shape[1:]
    for i, e in enumerate(eps):
        if e.shape[1:] != tile_shape:
            raise ArvlaError(f"grid: episodes[{i}] frames are {e.shape[1:]}, episodes[0] frames are {tile_shape}; all must match")
    if captions is not None and len(captions) != len(eps):
        raise ArvlaError(f"grid: {len(captions)} captions for {len(eps)} episodes; need one per episode")
    n = len(eps)
    cols = cols or math.ceil(math.sqrt(n))
    if cols < 1:
        raise ArvlaError(f"grid: cols={cols}; expected a positive integer")
    rows = math.ceil(n / cols)
    h, w, _ = tile_shape
    strip = caption_height if captions is not None else 0
    t_max = max(e.shape[0] for e in eps)
    out = np.zeros((t_max, rows * (h + strip), cols * w, 3), np.uint8)
    for i, e in enumerate(eps):
        r, c = divmod(i, cols)
        y, x = r * (h + strip), c * w
        if strip:
            out[:, y : y + strip, x : x + w] = _caption_strip(str(captions[i]), w, strip)
        out[: e.shape[0], y + strip : y + strip + h, x : x + w] = e
        out[e.shape[0] :, y + strip : y + strip + h, x : x + w] = e[-1]
    return out
