"""The flags several `arvla` commands share, each declared once here.

A helper adds one flag; a command passes `help=` (and `default=`) where its wording differs.
Counts go through `count(minimum)`, so `--episodes 0` is refused at parse time with the flag, the
value and the valid range instead of silently meaning "the preset's value".
"""

from __future__ import annotations

import argparse
import math

from arvla_jax.cli import checks
from arvla_jax.cli.names import (ACTION_SPACES, BACKENDS, CHUNK_EXECS, ENCODERS, LIBERO_SUITES, LIBERO_TASKS,
                                  PERTURBATIONS, PRESETS, SUITE_EXPERT_NOISE, TASK_EXPERT_NOISE)

TASK_HELP = "task name (see envs.libero.tasks.TASKS)"
SUITE_BATCH_WORLDS_HELP = "with --suite: run the worlds in calls of this many (bounds device memory)"
PERTURB_SEED_HELP = "seed of the per-episode perturbation draws"
PRESET_HELP = f"size preset: {', '.join(PRESETS)}"


def count(minimum: int = 1):
    """argparse type: an integer >= `minimum` (1 for counts, 0 where 0 means "none")."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    return parse


POSITIVE = count(1)
NON_NEGATIVE = count(0)


def std(text: str) -> float:
    """argparse type: a finite float >= 0 (a noise standard deviation; "nan" and "inf" are refused)."""
    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1] (a probability or a decay factor)."""
    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def task(parser, *, help: str | None = TASK_HELP) -> None:
    parser.add_argument("--task", default="libero_spatial/0", type=checks.one_of(LIBERO_TASKS, "task"), help=help)


def preset(parser, *, default: str = "tiny", help: str = PRESET_HELP, valid=PRESETS) -> None:
    parser.add_argument("--preset", default=default, type=checks.one_of(valid, "preset"), help=help)


def backend(parser, *, default: str | None = "auto", help: str = "physics backend: auto, c, mjx",
            valid=BACKENDS) -> None:
    parser.add_argument("--backend", default=default, type=checks.one_of(valid, "backend"), help=help)


def image_size(parser, *, default: int | None = None) -> None:
    parser.add_argument("--image-size", type=POSITIVE, default=default)


def libero(parser, *, run_dir: str = "runs/latest") -> None:
    """The flags of every LIBERO command: task, preset, backend, run dir, image size, encoder,
    expert noise."""
    task(parser)
    preset(parser)
    backend(parser)
    parser.add_argument("--run-dir", default=run_dir, help="where outputs go")
    image_size(parser)
    parser.add_argument("--encoder", default=None, type=checks.one_of(ENCODERS, "instruction encoder"),
                        help="instruction encoder: minilm (all-MiniLM-L6-v2, the default for training) or hash "
                             "(weight-free); a trained run is evaluated with the one it was trained with")
    parser.add_argument("--expert-noise", type=std, default=None,
                        help="std of the noise added to executed expert motions while collecting (labels stay "
                             f"clean; default {TASK_EXPERT_NOISE}, with collect --suite {SUITE_EXPERT_NOISE})")


def suite(parser, *, help: str) -> None:
    parser.add_argument("--suite", default=None, type=checks.list_of(LIBERO_SUITES, "suite"), help=help)


def episodes(parser, *, default: int | None = None, help: str | None = None) -> None:
    parser.add_argument("--episodes", type=POSITIVE, default=default, help=help)


def n_demos(parser, *, default: int | None = None, help: str | None = None) -> None:
    parser.add_argument("--n-demos", type=POSITIVE, default=default, help=help)


def batch_worlds(parser, *, help: str = SUITE_BATCH_WORLDS_HELP) -> None:
    parser.add_argument("--batch-worlds", type=POSITIVE, default=None, help=help)


def mesh(parser) -> None:
    parser.add_argument("--mesh", default=None, type=checks.mesh, metavar="data=N[,fsdp=M]",
                        help="split the worlds (and training batches) over N devices, jax.sharding.Mesh axis "
                             "'data' (default: every GPU/TPU; one device on a CPU); fsdp=M also splits the "
                             "parameters and optimizer state over M devices (FSDP-style); many hosts: set "
                             "JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID (or run under SLURM)")


def steps(parser, *, help: str | None = None) -> None:
    parser.add_argument("--steps", type=POSITIVE, default=None, help=help)


def batch_size(parser) -> None:
    parser.add_argument("--batch-size", type=POSITIVE, default=None)


def video(parser, *, help: str | None = None) -> None:
    """Episodes written to the MP4; 0 writes none."""
    parser.add_argument("--video", type=NON_NEGATIVE, default=None, help=help)


def perturb(parser, *, help: str) -> None:
    parser.add_argument("--perturb", default="none", type=checks.list_of(PERTURBATIONS, "perturbation"), help=help)


def perturb_seed(parser) -> None:
    parser.add_argument("--perturb-seed", type=int, default=0, help=PERTURB_SEED_HELP)


def seed(parser, *, default: int | None = 0, help: str | None = None) -> None:
    parser.add_argument("--seed", type=int, default=default, help=help)


def seeds(parser) -> None:
    parser.add_argument("--seeds", default="0,1,2", type=checks.int_list(0))


def policy_server(parser) -> None:
    """`eval`: a policy behind an openpi-protocol websocket server instead of RUN_DIR's checkpoint."""
    parser.add_argument("--policy-server", default=None, metavar="HOST:PORT",
                        help="evaluate the policy an openpi-protocol server serves there (openpi's serve_policy.py, "
                             "`arvla serve`) instead of RUN_DIR's; outputs still go to RUN_DIR, and --image-size is "
                             "the cameras' render size (default 256, openpi's LIBERO example)")
    parser.add_argument("--replan-steps", type=POSITIVE, default=None,
                        help="with --policy-server: actions executed from each returned chunk (default 5)")
    parser.add_argument("--resize-size", type=POSITIVE, default=None,
                        help="with --policy-server: images are resized to this before sending (default 224)")


def action_space(parser) -> None:
    """`train`: how the policy predicts rotation (arvla_jax.policy.ACTION_SPACES)."""
    parser.add_argument("--action-space", default=None, type=checks.one_of(ACTION_SPACES, "action space"),
                        help="axis_angle (default: LIBERO's 3-D rotation delta) or rot6d (the step's target "
                             "orientation as 6 numbers, 10-D actions, turned back into LIBERO's 7-D action "
                             "where the policy acts)")


def recursion(parser) -> None:
    """The policy's recursion depth (ARVLAT's N_rec: passes of the tied encoder)."""
    parser.add_argument("--n-rec", type=POSITIVE, default=None,
                        help="passes of the weight-tied encoder (default: the preset's 2; 1 = non-recursive)")


def chunks(parser) -> None:
    """The policy's action chunks: H actions per prediction and how they are executed."""
    parser.add_argument("--action-horizon", type=POSITIVE, default=None,
                        help="actions per predicted chunk (default 1: one action per step, the paper's policy)")
    parser.add_argument("--chunk-exec", default=None, type=checks.one_of(CHUNK_EXECS, "chunk execution"),
                        help="with --action-horizon > 1: receding (the first --chunk-steps of each chunk) or "
                             "ensemble (ACT's temporal ensembling; default receding)")
    parser.add_argument("--chunk-steps", type=NON_NEGATIVE, default=None,
                        help="receding: actions executed per chunk (default 0: the whole chunk)")
