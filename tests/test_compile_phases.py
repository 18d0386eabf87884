"""`bench.compile_phases`: JAX's own per-phase compile durations, summed inside a block. The
phases of one `lower(...).compile()` must lie within its measured wall time, and nothing may be
counted after the block ends."""

import time

import jax
import jax.numpy as jnp

from arvla_jax.experiments.bench import compile_phases


def _fresh_program(n: int):
    return jax.jit(lambda x: jnp.tanh(x @ x.T) * n)  # a new function each time: no in-memory cache hit


def test_phases_lie_within_the_compile_and_stop_with_the_block():
    x = jnp.ones((32, 32))
    with compile_phases() as phases:
        t0 = time.perf_counter()
        _fresh_program(1).lower(x).compile()
        wall = time.perf_counter() - t0
    assert {"trace", "to_mlir", "backend_compile"} <= set(phases)
    assert all(v > 0 for v in phases.values())
    assert phases["trace"] + phases["to_mlir"] + phases["backend_compile"] <= wall
    before = dict(phases)
    _fresh_program(2).lower(x).compile()  # outside the block: not counted
    assert phases == before

