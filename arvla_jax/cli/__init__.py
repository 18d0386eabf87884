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

from arvla_jax.cli.parsers import COMMANDS
from envs.errors import ArvlaError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arvla", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add_command in COMMANDS:
        add_command(sub)
    return parser


def setup_jax() -> None:
    """XLA's persistent compilation cache, so a rerun skips the compiles (ARVLA_JAX_CACHE moves it).

    Set through JAX's environment variables, which JAX reads when it is imported: the command line
    imports JAX only after it has checked its arguments. A caller that imported JAX already (a
    test, a notebook) gets JAX's config updated instead.
    """
    cache = os.environ.get("ARVLA_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "arvla_jax", "xla"))
    jax = sys.modules.get("jax")
    for name, value in (("jax_compilation_cache_dir", cache), ("jax_persistent_cache_min_compile_time_secs", 1.0)):
        if jax is None:
            os.environ[name.upper()] = str(value)
        else:
            jax.config.update(name, value)


def main(argv=None) -> None:
    """Runs one command; a mistake the user can fix (ArvlaError, or a flag argparse refuses) exits 2
    with its message, before anything slow is imported or run."""
    args = build_parser().parse_args(argv)
    setup_jax()
    try:
        args.fn(args)
    except ArvlaError as e:
        print(f"arvla {args.command}: error: {e}", file=sys.stderr)
        sys.exit(2)
