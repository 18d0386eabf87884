"""Batched robot-arm environments: scene assembly, physics backends, renderer, tasks, experts."""

import contextlib as _contextlib
import io as _io

# mujoco.mjx prints a notice at import when its optional Warp backend is not installed; this
# project never uses that backend, so the notice is kept out of users' output.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401
