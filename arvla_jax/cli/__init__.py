"""`arvla` command line: collect, train, eval, expert, bench, demo, ablation, adapt, init-states.

`eval` and `expert` take `--task T` (one task) or `--suite S` (every task of a LIBERO suite, one
compiled program per scene, reported per task and per suite in the layout of SpinVLA's Table 1).

Every command takes `--preset` (a named bundle of env, policy and training sizes) and flags that
override single fields. `arvla demo` runs the whole pipeline on the small embedded default.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax

from arvla_jax.cli.parsers import COMMANDS
from envs.errors import ArvlaError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arvla", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add_command in COMMANDS:
        add_command(sub)
    return parser


def setup_jax() -> None:
    """XLA's persistent compilation cache, so a rerun skips the compiles (ARVLA_JAX_CACHE moves it)."""
    cache = os.environ.get("ARVLA_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "arvla_jax", "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv=None) -> None:
    """Runs one command; a mistake the user can fix (ArvlaError) exits 2 with its message."""
    args = build_parser().parse_args(argv)
    setup_jax()
    try:
        args.fn(args)
    except ArvlaError as e:
        print(f"arvla {args.command}: error: {e}", file=sys.stderr)
        sys.exit(2)
