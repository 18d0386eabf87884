"""TensorBoard scalars beside a run's JSONL logs, through tensorboardX, and a reader of them.

`arvla_jax.train.train_loop` writes every log point of a JSONL log `<dir>/<name>.jsonl` also to
TensorBoard under `<dir>/tensorboard/<name>/` (the same step and values: losses, learning rate,
grad norm; a stacked run's list-valued metric `m` becomes one tag `m/<i>` per run). Evaluations
add their success rates with `log_scalars(run_dir, "eval", step, {...})`. Open them with
`tensorboard --logdir RUN_DIR/tensorboard`.

`read_scalars(logdir)` parses the event files back (TFRecord framing, `Event` protos from
tensorboardX's own bindings): {tag: [(step, value), ...]}.
"""

from __future__ import annotations

import glob
import os
import struct

import numpy as np
from tensorboardX import SummaryWriter
from tensorboardX.proto import event_pb2

TB_DIR = "tensorboard"


def tb_dir_for(jsonl_path: str) -> str:
    """The TensorBoard directory of a JSONL log: `<dir>/tensorboard/<stem>`."""
    directory, name = os.path.split(os.path.abspath(jsonl_path))
    return os.path.join(directory, TB_DIR, os.path.splitext(name)[0])


def scalar_items(metrics: dict) -> list[tuple[str, float]]:
    """(tag, value) of every numeric metric: scalars as they are, lists (stacked runs) as
    `<name>/<i>`; other values (strings, None, flags) are left out."""
    items = []
    for name, value in metrics.items():
        if value is None or isinstance(value, (str, bool)):
            continue
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if arr.ndim == 0:
            items.append((name, float(arr)))
        else:
            items.extend((f"{name}/{i}", float(v)) for i, v in enumerate(arr.reshape(-1)))
    return items


class ScalarLog:
    """A tensorboardX writer of scalars at `logdir` (created on first use), flushed after each write."""

    def __init__(self, logdir: str):
        self.logdir = logdir
        self._writer = None

    def write(self, step: int, metrics: dict) -> None:
        if self._writer is None:
            self._writer = SummaryWriter(self.logdir, flush_secs=5)
        for tag, value in scalar_items(metrics):
            self._writer.add_scalar(tag, value, global_step=int(step))
        self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def log_scalars(run_dir: str, name: str, step: int, metrics: dict) -> None:
    """Appends `metrics` at `step` to `run_dir/tensorboard/<name>/` (e.g. an evaluation's success)."""
    log = ScalarLog(os.path.join(run_dir, TB_DIR, name))
    log.write(step, metrics)
    log.close()


def _records(path: str):
    """The payloads of a TFRecord file: [uint64 length][uint32 crc][data][uint32 crc] each."""
    with open(path, "rb") as f:
        while True:
            header = f.read(12)
            if len(header) < 12:
                return
            (length,) = struct.unpack("<Q", header[:8])
            data = f.read(length)
            f.read(4)
            if len(data) < length:
                return
            yield data


def read_scalars(logdir: str) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...] in file order} of every event file under `logdir`."""
    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(glob.glob(os.path.join(logdir, "**", "events.out.tfevents.*"), recursive=True)):
        for data in _records(path):
            event = event_pb2.Event()
            event.ParseFromString(data)
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    out.setdefault(value.tag, []).append((int(event.step), float(value.simple_value)))
    return out
