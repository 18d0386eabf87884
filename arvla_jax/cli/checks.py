"""Checking `arvla`'s arguments before any work starts: names, lists, counts and paths.

Two kinds: argparse types (`one_of`, `list_of`, ...) refuse a bad value of one flag while the
command line is parsed; a command's `check(args)` then looks at what needs several flags or the
file system (a trained run directory, demonstration files). Both run before JAX, MuJoCo or a
command module is imported, so a mistake is reported in about a second instead of after the
imports and compiles. The names come from `arvla_jax.cli.names`.
"""

from __future__ import annotations

import argparse
import glob
import os
from typing import Sequence

from arvla_jax.cli import names as known
from arvla_jax.demos import resolve_demo_paths
from arvla_jax.mesh_spec import parse_mesh
from arvla_jax.openpi_protocol import parse_address
from envs.errors import ArvlaError


def _unknown(kind: str, text: str, valid: Sequence[str]) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"unknown {kind} {text!r}; valid {kind}s: {', '.join(sorted(valid))}")


def _items(text: str, what: str) -> list[str]:
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma list of {what}, got {text!r}")
    return items


def mesh(text: str) -> str:
    """argparse type: a `--mesh` text such as `data=4` (`arvla_jax.mesh_spec`); kept as given."""
    try:
        parse_mesh(text)
    except ArvlaError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def one_of(valid: Sequence[str], kind: str):
    """argparse type: one of the names `valid` (the text is kept as given)."""
    def parse(text: str) -> str:
        if text not in valid:
            raise _unknown(kind, text, valid)
        return text

    return parse


def list_of(valid: Sequence[str], kind: str):
    """argparse type: a comma list of names in `valid` (the text is kept; the command splits it)."""
    def parse(text: str) -> str:
        for item in _items(text, f"{kind}s"):
            if item not in valid:
                raise _unknown(kind, item, valid)
        return text

    return parse


def int_list(minimum: int):
    """argparse type: a comma list of integers >= `minimum` (the text is kept)."""
    def parse(text: str) -> str:
        for item in _items(text, f"integers >= {minimum}"):
            try:
                value = int(item)
            except ValueError:
                value = None
            if value is None or value < minimum:
                raise argparse.ArgumentTypeError(f"expected a comma list of integers >= {minimum}, got {text!r}")
        return text

    return parse


def fraction_list(text: str) -> str:
    """argparse type: a comma list of numbers in [0, 1] (the text is kept)."""
    for item in _items(text, "numbers in [0, 1]"):
        try:
            value = float(item)
        except ValueError:
            value = None
        if value is None or not 0.0 <= value <= 1.0:
            raise argparse.ArgumentTypeError(f"expected a comma list of numbers in [0, 1], got {text!r}")
    return text


def non_negative_list(text: str) -> str:
    """argparse type: a comma list of finite numbers >= 0 (the text is kept)."""
    for item in _items(text, "numbers >= 0"):
        try:
            value = float(item)
        except ValueError:
            value = None
        if value is None or not 0.0 <= value < float("inf"):
            raise argparse.ArgumentTypeError(f"expected a comma list of finite numbers >= 0, got {text!r}")
    return text


def so101_tasks(text: str) -> str:
    """argparse type of `so101-collect --tasks`: a task set (all, table2, downstream) or a comma
    list of HeteroMotion task names."""
    if text in known.SO101_TASK_SETS:
        return text
    for item in _items(text, "tasks"):
        if item not in known.SO101_TASKS:
            raise argparse.ArgumentTypeError(
                f"unknown HeteroMotion task {item!r}; give {', '.join(known.SO101_TASK_SETS)} or a comma list of: "
                f"{', '.join(sorted(known.SO101_TASKS))}")
    return text


def named_globs(text: str) -> str:
    """argparse type of `joint-variance --set`: NAME=GLOB[,GLOB...]."""
    label, _, patterns = text.partition("=")
    if not label or not patterns.strip(","):
        raise argparse.ArgumentTypeError(f"expected NAME=GLOB[,GLOB...], got {text!r}")
    return text


# ---------------------------------------------------------------- checks that need several flags or files


def nothing(args) -> None:
    """A command whose flags are all checked while parsing."""


def trained_run(run_dir: str) -> None:
    """`run_dir` holds a trained run (its run_config.json)."""
    if not os.path.isfile(os.path.join(run_dir, "run_config.json")):
        what = "does not exist" if not os.path.isdir(run_dir) else "has no run_config.json"
        raise ArvlaError(f"run directory {run_dir!r} {what}: train there first (`arvla train --run-dir {run_dir}`)")


def collect(args) -> None:
    if args.suite and args.task:
        raise ArvlaError(f"give either --suite ({args.suite!r}: every task of the suite, one file each) or "
                         f"--task ({args.task!r}: one task, one file), not both")


def train(args) -> None:
    resolve_demo_paths(args.demos if args.demos is not None else os.path.join(args.run_dir, "demos.hdf5"))


def evaluate(args) -> None:
    if args.policy_server:
        parse_address(args.policy_server)
    else:
        trained_run(args.run_dir)


def retrieval_eval(args) -> None:
    trained_run(args.run_dir)
    if args.suite and args.task:
        raise ArvlaError(f"give either --suite ({args.suite!r}) or --task ({args.task!r}), not both")
    if args.memory is None or not os.path.isfile(args.memory):
        if args.demos is None:
            raise ArvlaError("name the demonstrations the retrieval memory is built from (--demos) or a built "
                             "memory (--memory)")
        resolve_demo_paths(args.demos)


def serve(args) -> None:
    trained_run(args.run_dir)
    if args.port > 65535:
        raise ArvlaError(f"--port {args.port} is not a port (1..65535)")


def ablation(args) -> None:
    if args.report and not os.path.isdir(args.run_dir):
        raise ArvlaError(f"run directory {args.run_dir!r} does not exist: --report tabulates the evaluations an "
                         f"earlier `arvla ablation --run-dir {args.run_dir}` left there")


def adapt(args) -> None:
    trained_run(args.base_run if args.base_run is not None else os.path.join(args.run_dir, "no_reg", "seed0"))


def joint_variance(args) -> None:
    if not args.set:
        raise ArvlaError("give at least one --set NAME=GLOB")
    for item in args.set:
        for pattern in item.partition("=")[2].split(","):
            if pattern and not glob.glob(pattern):
                raise ArvlaError(f"--set {item!r}: no file matches {pattern!r}")


def pretrain_scale(args) -> None:
    if not os.path.isdir(args.demos):
        raise ArvlaError(f"demo directory {args.demos!r} does not exist (make it with `arvla so101-collect --out ...`)")
