"""envs.batching.take_rows: the values of plain indexing, in and out of vmap, as a plain gather."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.batching import take_rows


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    table = rng.normal(size=(4, 7, 3)).astype(np.float32)     # 4 worlds, 7 rows of 3
    idx = rng.integers(0, 7, size=(4, 5, 6)).astype(np.int32)  # per world, a 5x6 image of row ids
    return jnp.asarray(table), jnp.asarray(idx)


def test_unbatched_is_indexing(data):
    table, idx = data
    np.testing.assert_array_equal(take_rows(table[0], idx[0]), np.asarray(table[0])[np.asarray(idx[0])])
    np.testing.assert_array_equal(take_rows(table[0, :, 1], idx[0]), np.asarray(table[0, :, 1])[np.asarray(idx[0])])


@pytest.mark.parametrize("axes", [(0, 0), (0, None), (None, 0)])
def test_vmap_gives_each_worlds_rows(data, axes):
    table, idx = data
    t_ax, i_ax = axes
    got = jax.jit(jax.vmap(take_rows, in_axes=axes))(table if t_ax == 0 else table[0], idx if i_ax == 0 else idx[0])
    tn, inn = np.asarray(table), np.asarray(idx)
    want = np.stack([(tn[b] if t_ax == 0 else tn[0])[inn[b] if i_ax == 0 else inn[0]] for b in range(4)])
    np.testing.assert_array_equal(got, want)


def test_nested_vmap_and_no_batched_gather(data):
    table, idx = data
    tables = jnp.stack([table, table + 1.0])            # [2, 4, 7, 3]
    idxs = jnp.stack([idx, 6 - idx])                     # [2, 4, 5, 6]
    fn = jax.jit(jax.vmap(jax.vmap(take_rows)))
    got = np.asarray(fn(tables, idxs))
    for a in range(2):
        for b in range(4):
            np.testing.assert_array_equal(got[a, b], np.asarray(tables[a, b])[np.asarray(idxs[a, b])])
    # The rule folds the worlds into the rows: the lowered gather has no batching dimensions.
    text = fn.lower(tables, idxs).as_text()
    assert "gather" in text and "operand_batching_dims = [" not in text.replace("operand_batching_dims = []", "")
