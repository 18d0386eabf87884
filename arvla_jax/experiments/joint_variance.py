"""Per-joint variance across episodes over normalised episode time (HeteroMotion, section 4.3, Fig. 3).

Each episode's joint trajectory `[T_i, J]` is resampled by linear interpolation onto `n_bins`
points of normalised time s = t / (T_i - 1) in [0, 1]; at every s the variance across episodes
(population variance, ddof = 0) is taken per joint. A dataset of mostly pick-and-place motion
shows variance concentrated in a few joints and phases; a motion-diverse one spreads it over
joints and time. `summary` gives the scalars a table can hold: mean variance per joint and the
share of the episode during which a joint's variance exceeds a fraction of its peak.
"""

from __future__ import annotations

import glob
import os
from typing import Mapping, Sequence

import numpy as np

from arvla_jax.demos import read_demos
from envs.errors import ArvlaError
from envs.fileio import atomic_write


def resample_normalised(traj: np.ndarray, n_bins: int) -> np.ndarray:
    """[T, J] -> [n_bins, J] at evenly spaced normalised times, first and last frames kept."""
    traj = np.asarray(traj, np.float64)
    if traj.ndim != 2 or traj.shape[0] < 1:
        raise ArvlaError(f"a joint trajectory must be [T >= 1, J], got shape {traj.shape}")
    if traj.shape[0] == 1:
        return np.repeat(traj, n_bins, axis=0)
    src = np.linspace(0.0, 1.0, traj.shape[0])
    dst = np.linspace(0.0, 1.0, n_bins)
    return np.stack([np.interp(dst, src, traj[:, j]) for j in range(traj.shape[1])], axis=1)


def joint_variance(trajs: Sequence[np.ndarray], n_bins: int = 100) -> np.ndarray:
    """Variance across episodes at each normalised time: float64 [n_bins, J]."""
    if len(trajs) < 2:
        raise ArvlaError(f"joint variance needs at least 2 episodes, got {len(trajs)}")
    if n_bins < 2:
        raise ArvlaError(f"n_bins must be >= 2, got {n_bins}")
    dims = {np.shape(t)[-1] for t in trajs}
    if len(dims) != 1:
        raise ArvlaError(f"episodes have different joint counts {sorted(dims)}; compare one robot at a time")
    stacked = np.stack([resample_normalised(t, n_bins) for t in trajs])  # [N, n_bins, J]
    if not np.all(np.isfinite(stacked)):
        raise ArvlaError("joint trajectories contain NaN or inf")
    return stacked.var(axis=0)


def summary(variance: np.ndarray, joint_names: Sequence[str], active_fraction: float = 0.25) -> dict:
    """Per joint: mean variance over time, peak, and the share of time above `active_fraction` x peak."""
    out = {}
    for j, name in enumerate(joint_names):
        v = variance[:, j]
        peak = float(v.max())
        out[name] = {"mean_variance": float(v.mean()), "peak_variance": peak,
                     "active_time_share": float(np.mean(v > active_fraction * peak)) if peak > 0 else 0.0}
    return out


def load_joint_states(patterns: Sequence[str]) -> tuple[list[np.ndarray], list[str], list[str]]:
    """Joint trajectories from LIBERO-layout HDF5 files: (trajectories, joint names, files read).

    Joint names come from the file's env_args ("joint_names") when present, else j0, j1, ...
    """
    files = sorted({f for p in patterns for f in (glob.glob(p) or [p])})
    if not files:
        raise ArvlaError(f"no demonstration files match {list(patterns)}")
    trajs, names = [], None
    for path in files:
        if not os.path.exists(path):
            raise ArvlaError(f"demonstration file {path!r} does not exist")
        demos = read_demos(path)
        trajs.extend(np.asarray(e.joint_states, np.float64) for e in demos.episodes)
        file_names = (demos.env_args or {}).get("joint_names")
        if file_names is not None:
            names = names or list(file_names)
    n_joints = trajs[0].shape[1]
    return trajs, names or [f"j{i}" for i in range(n_joints)], files


def plot(curves: Mapping[str, np.ndarray], joint_names: Sequence[str], path: str, title: str = "") -> str:
    """One panel per dataset: variance of each joint over normalised time, shared y axis. PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(5.2 * len(curves), 3.6), sharey=True, squeeze=False)
    top = max(float(v.max()) for v in curves.values()) * 1.05 or 1.0
    for ax, (name, var) in zip(axes[0], curves.items()):
        s = np.linspace(0.0, 1.0, var.shape[0])
        for j, joint in enumerate(joint_names):
            ax.plot(s, var[:, j], label=joint, linewidth=1.6)
        ax.set_title(name)
        ax.set_xlabel("normalised episode time")
        ax.set_ylim(0.0, top)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("variance across episodes (rad²)")
    axes[0][-1].legend(fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path
