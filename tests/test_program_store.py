"""program_store: a program is traced once, then loaded serialized, with the same results; a
corrupt file, a new shape or a host callback fall back to tracing, and the key follows the name."""

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import program_store
from arvla_jax.evaluate import compile_rollout

TRACES = []


def _rollout(params, table, ids):  # a batched "rollout": a dict of per-world results, like the suite's
    TRACES.append(ids.shape)
    out = jnp.tanh(table[ids] @ params["w"] + params["b"])  # [B, 3]
    return {"success": out[:, 0] > 0, "length": jnp.sum(out > 0, -1), "nan_action": jnp.isnan(out[:, 1])}


def _args(n_worlds=5):
    rng = np.random.default_rng(0)
    params = {"w": jnp.asarray(rng.normal(size=(4, 3)), jnp.float32), "b": jnp.zeros(3)}
    return params, jnp.asarray(rng.normal(size=(6, 4)), jnp.float32), jnp.arange(n_worlds, dtype=jnp.int32) % 6


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setattr(program_store, "store_dir", lambda: str(tmp_path / "exported"))
    TRACES.clear()
    return tmp_path / "exported"


def _check_same(result, args):
    want = jax.jit(_rollout)(*args)
    for key in want:
        np.testing.assert_array_equal(np.asarray(result[key]), np.asarray(want[key]))


def test_a_program_is_traced_once_then_loaded(store):
    args = _args()
    result, timing = compile_rollout(_rollout, store_as="toy")(*args)
    assert timing["stored"] is False and TRACES == [(5,)] and len(os.listdir(store)) == 1
    _check_same(result, args)
    TRACES.clear()
    run = compile_rollout(_rollout, store_as="toy")  # a new run: nothing compiled in this process
    result, timing = run(*args)
    assert timing["stored"] is True and TRACES == []  # loaded, not traced
    _check_same(result, args)
    result, timing = run(*args)  # later calls reuse the compiled program
    assert "stored" not in timing
    _check_same(result, args)


def test_another_shape_or_name_is_another_program(store):
    compile_rollout(_rollout, store_as="toy")(*_args(5))
    compile_rollout(_rollout, store_as="toy")(*_args(7))
    compile_rollout(_rollout, store_as="toy, other settings")(*_args(5))
    assert TRACES == [(5,), (7,), (5,)] and len(os.listdir(store)) == 3
    assert program_store.program_key("a", _args()) != program_store.program_key("b", _args())


def test_a_corrupt_file_is_traced_anew_and_replaced(store):
    args = _args()
    compile_rollout(_rollout, store_as="toy")(*args)
    (path,) = store.iterdir()
    path.write_bytes(path.read_bytes()[:100])  # truncated
    with pytest.warns(UserWarning, match="could not be read"):
        result, timing = compile_rollout(_rollout, store_as="toy")(*args)
    assert timing["stored"] is False and len(TRACES) == 2
    _check_same(result, args)
    _, timing = compile_rollout(_rollout, store_as="toy")(*args)
    assert timing["stored"] is True  # the replacement reads back


def test_a_host_callback_is_compiled_without_the_store(store):
    def with_callback(params, table, ids):
        out = _rollout(params, table, ids)
        host = jax.pure_callback(lambda x: np.asarray(x) * 2, jax.ShapeDtypeStruct(ids.shape, ids.dtype), ids)
        return {**out, "length": out["length"] + host - 2 * ids}

    args = _args()
    with pytest.warns(UserWarning, match="not stored"):
        result, timing = compile_rollout(with_callback, store_as="cb")(*args)
    assert timing["stored"] is False and (not store.exists() or not os.listdir(store))
    _check_same(result, args)


def test_no_store_without_a_cache_directory(monkeypatch):
    monkeypatch.setattr(program_store, "_compilation_cache_dir", lambda: "/tmp/xla")
    assert program_store.store_dir() == os.path.join("/tmp/xla", "exported")
    monkeypatch.setenv("ARVLA_JAX_EXPORT", "0")
    assert program_store.store_dir() is None
    monkeypatch.delenv("ARVLA_JAX_EXPORT")
    monkeypatch.setattr(program_store, "_compilation_cache_dir", lambda: None)
    assert program_store.store_dir() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, timing = compile_rollout(_rollout, store_as="toy")(*_args())
    assert "stored" not in timing
