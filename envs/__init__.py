"""Batched robot-arm environments: scene assembly, physics backends, renderer, tasks, experts.

Importing the package itself is cheap: the command line reads `envs.errors` before it has checked
its arguments, and only the modules that simulate import JAX and MuJoCo-MJX.
"""

import contextlib as _contextlib
import importlib.abc as _importlib_abc
import io as _io
import sys as _sys

# mujoco.mjx prints a notice ("Failed to import warp: ...") when its optional Warp backend is not
# installed; this project never uses that backend. MJX is imported by several modules here and by
# brax, so instead of importing it now (seconds) the one module that prints runs with its stdout
# captured whenever it is first imported.
_NOISY_MODULE = "mujoco.mjx.warp"


class _QuietLoader(_importlib_abc.Loader):
    """Runs a module through `loader` with its stdout captured."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        with _contextlib.redirect_stdout(_io.StringIO()):
            self._loader.exec_module(module)


class _QuietMjxWarpFinder(_importlib_abc.MetaPathFinder):
    """Finds `mujoco.mjx.warp` with the other finders and gives it a `_QuietLoader`."""

    def find_spec(self, name, path, target=None):
        if name != _NOISY_MODULE:
            return None
        for finder in _sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                spec.loader = _QuietLoader(spec.loader)
                return spec
        return None


if not any(type(f).__name__ == _QuietMjxWarpFinder.__name__ for f in _sys.meta_path):
    _sys.meta_path.insert(0, _QuietMjxWarpFinder())
