"""Test set-up: CPU only, several host devices for the sharded paths, persistent compile cache."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "osmesa")
# The renderer's culling gives the same images as none (tests/test_render_cull.py checks every mode
# against "none" on real scenes) and costs 10-15 s more compile per renderer: most of the suite's
# renderers are compiled once and run for a few frames, so they are built unculled here.
os.environ.setdefault("ARVLA_RENDER_CULL", "none")
# Likewise the fixed cameras' static layer (tests/test_render_static.py checks it against drawing
# every geom): it splits the cameras into programs of their own and adds one at reset.
os.environ.setdefault("ARVLA_RENDER_STATIC", "0")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
# XLA's LLVM at -O0 (--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true) was
# measured and dropped: compile-bound tests ran 30-40 % faster, but the whole suite went from 30 min
# to over 55 min on the 2-core CPU, since the unoptimised programs of the run-bound tests crawl.

import jax  # noqa: E402

_CACHE = os.environ.get("ARVLA_JAX_CACHE", os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
