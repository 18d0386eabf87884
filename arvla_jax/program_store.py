"""Evaluation programs kept serialized, so a rerun skips their trace.

JAX's persistent compilation cache (`ARVLA_JAX_CACHE`) saves XLA's compile on a rerun, but not
the trace and lowering before it: for one LIBERO scene's program (MJX physics, the renderer and a
policy inside one scan) that is 10-40 s of Python per program and per run, one program at a time.
Here the lowered program is exported (`jax.export`) the first time and written beside the
compilation cache; a later run with the same program deserializes it in milliseconds, lowers
its call in under a second, and XLA's cache supplies the compiled executable.

A stored program is found again by a key over everything it was built from: the caller's name
for it (which must say what it closes over: scene, env and policy configs, step count), the
arguments' tree structure, shapes and dtypes, the platform, the versions of jax, jaxlib,
mujoco and numpy, and every file of this package's `arvla_jax/`, `envs/` and `robots/`. So a
code change, an upgrade or another argument shape makes a new program, never a stale one.

Only programs without host callbacks can be exported (the C physics backend and progress bars
call back into Python), so callers name only MJX programs; one that fails to export anyway is
traced as usual. `ARVLA_JAX_EXPORT=0` turns the store off.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import pathlib
import warnings
from typing import Callable

import jax
from jax import export

_ROOT = pathlib.Path(__file__).resolve().parent.parent
_SOURCES = ("arvla_jax", "envs", "robots")
_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")
SUFFIX = ".jaxexport"


def store_dir() -> str | None:
    """Where programs are kept: `exported/` in JAX's compilation cache directory; None (no store)
    when no cache directory is set, `ARVLA_JAX_EXPORT=0`, or `flatbuffers` (which jax.export
    serializes with) is missing."""
    cache = _compilation_cache_dir()
    if not cache or os.environ.get("ARVLA_JAX_EXPORT", "1") == "0" or importlib.util.find_spec("flatbuffers") is None:
        return None
    return os.path.join(cache, "exported")


def _compilation_cache_dir() -> str | None:
    return jax.config.jax_compilation_cache_dir


@functools.cache
def source_fingerprint() -> str:
    """sha256 over this package's source and data files and the versions that shape a program."""
    h = hashlib.sha256()
    for sub in _SOURCES:
        for path in sorted((_ROOT / sub).rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(_ROOT)).encode() + b"\0" + path.read_bytes())
    for name in _PACKAGES:
        try:
            h.update(f"{name}={importlib.metadata.version(name)}".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{name}=none".encode())
    return h.hexdigest()


def program_key(name: str, args: tuple) -> str:
    """The store's key for the program `name` on arguments shaped like `args`."""
    leaves, treedef = jax.tree.flatten(args)
    avals = [(tuple(getattr(x, "shape", ())), str(getattr(x, "dtype", type(x).__name__))) for x in leaves]
    text = repr((name, str(treedef), avals, jax.default_backend(), source_fingerprint()))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _load(path: str):
    try:
        with open(path, "rb") as f:
            return export.deserialize(bytearray(f.read()))
    except FileNotFoundError:
        return None
    except Exception as e:  # a truncated or corrupt file: say so, trace anew and replace it
        warnings.warn(f"stored program {path} could not be read ({type(e).__name__}: {e}); tracing it anew",
                      stacklevel=3)
        return None


def _save(path: str, exported) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        f.write(exported.serialize())
    os.replace(tmp, path)  # atomic: a reader sees the whole file or none


def compile_stored(fn: Callable, args: tuple, name: str, directory: str,
                   lock=contextlib.nullcontext()) -> tuple[Callable, bool]:
    """`(call(*args) -> fn(*args), loaded)`: `jax.jit(fn)` compiled for `args`' shapes through the
    store in `directory`; `loaded` says the program came from the store (no trace). `fn` is traced
    and exported when the store lacks it; if it cannot be exported (a host callback), it is
    compiled without the store. `lock` is held over the trace (or load) and lowering, not over
    XLA's compile, so other threads' programs trace while this one compiles."""
    leaves, treedef = jax.tree.flatten(args)
    path = os.path.join(directory, program_key(name, args) + SUFFIX)
    with lock:
        exported = _load(path)
        loaded = exported is not None
        if not loaded:
            try:
                exported = export.export(jax.jit(lambda *xs: fn(*jax.tree.unflatten(treedef, xs))))(*leaves)
                _save(path, exported)
            except Exception as e:  # what export refuses, e.g. host callbacks: compiled as usual
                warnings.warn(f"program {name!r} is not stored ({type(e).__name__}: {str(e)[:200]})", stacklevel=2)
                exported = None
                lowered = jax.jit(fn).lower(*args)
        if exported is not None:
            lowered = jax.jit(exported.call).lower(*leaves)  # its output: fn's own tree
    compiled = lowered.compile()
    if exported is None:
        return compiled, False
    return (lambda *call_args: compiled(*jax.tree.leaves(call_args))), loaded
