"""Checkpoints: exact round trip, config checks, and that an interrupted save never becomes `latest`."""

import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import checkpoint as ckpt
from envs.errors import ArvlaError

REPO = Path(__file__).resolve().parents[1]


class AdamState(NamedTuple):
    count: int  # steps taken
    mu: dict  # first moments, like params
    nu: dict  # second moments, like params


def make_params(seed: int = 0) -> dict:
    k1, k2 = jax.random.split(jax.random.key(seed))
    return {
        "encoder": {"w": jax.random.normal(k1, (4, 3)), "b": jnp.zeros(3)},
        "head": {"w": jax.random.normal(k2, (3, 7)).astype(jnp.bfloat16)},
        "layers": [jnp.arange(5, dtype=jnp.int32), jnp.ones((2, 2))],
    }


def make_opt_state(params, count=11) -> AdamState:
    return AdamState(
        count=count,
        mu=jax.tree.map(lambda p: jnp.full_like(p, 0.5), params),
        nu=jax.tree.map(lambda p: jnp.full_like(p, 2), params),
    )


CONFIG = {"model": {"d_model": 64, "n_rec": 3}, "lr": 3e-4, "cameras": ("agentview", "eye_in_hand")}


def assert_trees_equal(got, want):
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        assert type(g) is type(w) or (isinstance(g, jax.Array) and isinstance(w, jax.Array)), (type(g), type(w))
        if isinstance(w, (int, float)):
            assert g == w
        else:
            assert g.dtype == w.dtype and g.shape == w.shape
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_round_trip_with_namedtuple_state(tmp_path):
    params = make_params()
    opt_state = make_opt_state(params)
    extras = {"action_mean": np.linspace(-1, 1, 7, dtype=np.float32), "instructions": ["open the drawer"]}
    ckpt.save_checkpoint(tmp_path, 100, params=params, opt_state=opt_state, config=CONFIG, extras=extras)
    assert ckpt.latest_step(tmp_path) == 100

    templ_params = make_params(seed=1)  # same structure, other values
    step, p, o, config, got_extras = ckpt.load_checkpoint(
        tmp_path, expected_config=CONFIG, params_template=templ_params, opt_state_template=make_opt_state(templ_params, 0)
    )
    assert step == 100
    assert_trees_equal(p, params)
    assert isinstance(o, AdamState) and o.count == 11 and isinstance(o.count, int)
    assert_trees_equal(o, opt_state)
    assert config == {"model": {"d_model": 64, "n_rec": 3}, "lr": 3e-4, "cameras": ["agentview", "eye_in_hand"]}
    assert got_extras == {"action_mean": extras["action_mean"].tolist(), "instructions": ["open the drawer"]}


def test_abstract_templates_and_no_templates(tmp_path):
    params = make_params()
    opt_state = make_opt_state(params)
    ckpt.save_checkpoint(tmp_path, 1, params=params, opt_state=opt_state, config={})
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), params)
    _, p, _, _, _ = ckpt.load_checkpoint(tmp_path, params_template=abstract)
    assert_trees_equal(p, params)
    # without templates: nested containers of arrays on the default device, same values
    _, p, o, _, _ = ckpt.load_checkpoint(tmp_path)
    np.testing.assert_array_equal(np.asarray(p["encoder"]["w"]), np.asarray(params["encoder"]["w"]))
    assert p["head"]["w"].dtype == jnp.bfloat16
    assert p["encoder"]["w"].sharding == jax.sharding.SingleDeviceSharding(jax.devices()[0])
    assert o["count"] == 11
    np.testing.assert_array_equal(np.asarray(o["nu"]["layers"][0]), np.full(5, 2))


def test_sharded_save_restore(tmp_path):
    assert len(jax.devices()) >= 2, "conftest forces several host devices"
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("data",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("data"))
    w = jax.device_put(jnp.arange(8 * len(jax.devices()), dtype=jnp.float32).reshape(-1, 2), sharding)
    ckpt.save_checkpoint(tmp_path, 3, params={"w": w}, opt_state={"count": 0}, config={})
    template = {"w": jax.ShapeDtypeStruct(w.shape, w.dtype, sharding=sharding)}
    _, p, _, _, _ = ckpt.load_checkpoint(tmp_path, params_template=template)
    assert p["w"].sharding == sharding
    np.testing.assert_array_equal(np.asarray(p["w"]), np.asarray(w))


def test_config_mismatch_lists_keys_and_values(tmp_path):
    params = make_params()
    ckpt.save_checkpoint(tmp_path, 5, params=params, opt_state=make_opt_state(params), config=CONFIG)
    other = {"model": {"d_model": 128, "n_rec": 3}, "lr": 3e-4, "cameras": ["agentview", "eye_in_hand"], "seed": 7}
    with pytest.raises(ArvlaError) as err:
        ckpt.load_checkpoint(tmp_path, expected_config=other)
    msg = str(err.value)
    assert "model.d_model: expected 128, checkpoint has 64" in msg
    assert "seed: expected 7, checkpoint has no such key" in msg
    assert "lr" not in msg and "n_rec" not in msg and "cameras" not in msg


def test_template_mismatch_names_the_leaf(tmp_path):
    params = make_params()
    ckpt.save_checkpoint(tmp_path, 5, params=params, opt_state=make_opt_state(params), config={})
    bad = make_params()
    bad["encoder"]["w"] = jnp.zeros((4, 5))
    with pytest.raises(ArvlaError, match=r"encoder/w: checkpoint shape \(4, 3\), template shape \(4, 5\)"):
        ckpt.load_checkpoint(tmp_path, params_template=bad)
    del bad["head"]
    with pytest.raises(ArvlaError, match=r"in checkpoint but not in template: head/w"):
        ckpt.load_checkpoint(tmp_path, params_template=bad)


def test_keeps_most_recent_and_loads_older_step(tmp_path):
    params = make_params()
    for step in (10, 20, 30, 40):
        scaled = jax.tree.map(lambda x: x * step, params)
        ckpt.save_checkpoint(tmp_path, step, params=scaled, opt_state={"count": step}, config={}, max_to_keep=2)
    assert ckpt.all_steps(tmp_path) == [30, 40]
    step, p, o, _, _ = ckpt.load_checkpoint(tmp_path, step=30, params_template=params)
    assert step == 30 and o["count"] == 30
    np.testing.assert_allclose(np.asarray(p["layers"][1]), 30.0)
    with pytest.raises(ArvlaError, match=r"saved steps: \[30, 40\]"):
        ckpt.load_checkpoint(tmp_path, step=10)
    with pytest.raises(ArvlaError, match="steps must increase"):
        ckpt.save_checkpoint(tmp_path, 35, params=params, opt_state={}, config={})


def test_missing_or_empty_directory(tmp_path):
    with pytest.raises(ArvlaError, match="does not exist"):
        ckpt.load_checkpoint(tmp_path / "nope")
    assert ckpt.latest_step(tmp_path / "nope") is None
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArvlaError, match="no complete checkpoint"):
        ckpt.load_checkpoint(tmp_path / "empty")
    assert ckpt.latest_step(tmp_path / "empty") is None


def test_unfinished_step_directories_are_ignored(tmp_path):
    params = make_params()
    ckpt.save_checkpoint(tmp_path, 7, params=params, opt_state={"count": 7}, config={"a": 1})
    # what a killed orbax save leaves, and what a partial copy of a finished step looks like
    tmp_dir = tmp_path / "99.orbax-checkpoint-tmp-1712345678"
    shutil.copytree(tmp_path / "7", tmp_dir)
    (tmp_path / "120" / "params").mkdir(parents=True)
    assert ckpt.latest_step(tmp_path) == 7
    step, _, o, config, _ = ckpt.load_checkpoint(tmp_path)
    assert step == 7 and o["count"] == 7 and config == {"a": 1}
    # a save refuses to run next to the partial step instead of letting orbax count it
    with pytest.raises(ArvlaError, match="120"):
        ckpt.save_checkpoint(tmp_path, 8, params=params, opt_state={}, config={})
    shutil.rmtree(tmp_path / "120")
    ckpt.save_checkpoint(tmp_path, 8, params=params, opt_state={}, config={})
    assert ckpt.all_steps(tmp_path) == [7, 8]
    assert not tmp_dir.exists()  # the next save swept the dead temp directory


KILL_MID_SAVE = textwrap.dedent(
    """
    import os, signal, sys
    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax.numpy as jnp
    from arvla_jax import checkpoint as ckpt

    directory = sys.argv[1]
    params = {"w": jnp.ones((256, 256))}
    ckpt.save_checkpoint(directory, 1, params=params, opt_state={"count": 1}, config={"run": "a"})

    real_rename = os.rename
    def die_at_commit(src, dst):
        if "orbax-checkpoint-tmp" in str(src):  # everything is written; only the commit is left
            print("killing at commit", flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
        return real_rename(src, dst)
    os.rename = die_at_commit
    ckpt.save_checkpoint(directory, 2, params={"w": 2 * params["w"]}, opt_state={"count": 2}, config={"run": "a"})
    print("not reached", flush=True)
    """
)


def test_process_killed_mid_save(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["XLA_FLAGS"] = ""
    proc = subprocess.run(
        [sys.executable, "-c", KILL_MID_SAVE, str(tmp_path)], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == -9, proc.stdout + proc.stderr
    assert "killing at commit" in proc.stdout and "not reached" not in proc.stdout
    leftovers = sorted(p.name for p in tmp_path.iterdir())
    assert "1" in leftovers and "2" not in leftovers
    assert any(name.startswith("2.orbax-checkpoint-tmp") for name in leftovers), leftovers
    assert ckpt.latest_step(tmp_path) == 1
    step, p, o, _, _ = ckpt.load_checkpoint(tmp_path, expected_config={"run": "a"})
    assert step == 1 and o["count"] == 1
    np.testing.assert_array_equal(np.asarray(p["w"]), 1.0)
    # the run resumes and saves step 2 for real
    ckpt.save_checkpoint(tmp_path, 2, params={"w": jnp.zeros((256, 256))}, opt_state={"count": 2}, config={"run": "a"})
    assert ckpt.latest_step(tmp_path) == 2


class EmptyState(NamedTuple):
    pass


def test_leafless_optimizer_state(tmp_path):
    params = make_params()
    ckpt.save_checkpoint(tmp_path, 1, params=params, opt_state=EmptyState(), config={})
    _, p, o, _, _ = ckpt.load_checkpoint(tmp_path, params_template=params, opt_state_template=EmptyState())
    assert o == EmptyState()
    assert_trees_equal(p, params)
    _, _, o, _, _ = ckpt.load_checkpoint(tmp_path)
    assert o == {}


def _damage(step_dir: Path, how: str) -> None:
    """What a bad disk or an interrupted copy does to a finalised step."""
    item = "opt_state" if how.startswith("opt_state") else "params"
    if how.endswith("emptied _METADATA"):
        (step_dir / item / "_METADATA").write_text("")
        return
    arrays = [p for p in (step_dir / item).rglob("*") if p.is_file() and p.parent.name == "d"]  # OCDBT data
    biggest = max(arrays, key=lambda p: p.stat().st_size)
    with open(biggest, "r+b") as f:
        f.truncate(biggest.stat().st_size // 2)


def _two_steps(directory: Path):
    params = {**make_params(), "big": jax.random.normal(jax.random.key(3), (64, 64))}  # an array file of its own
    for step in (10, 20):
        scaled = jax.tree.map(lambda x: x * step, params)
        opt_state = AdamState(step, mu=scaled, nu=jax.tree.map(lambda x: x * x, scaled))  # incompressible, like Adam's
        ckpt.save_checkpoint(directory, step, params=scaled, opt_state=opt_state, config=CONFIG)
    return params


@pytest.mark.parametrize("how", ["params truncated", "params emptied _METADATA", "opt_state truncated"])
def test_a_damaged_latest_step_is_named_and_the_previous_one_used(tmp_path, how):
    params = _two_steps(tmp_path)
    _damage(tmp_path / "20", how)
    assert ckpt.latest_step(tmp_path) == 20  # finalised on disk; only reading it shows the damage
    with pytest.warns(ckpt.DamagedCheckpointWarning, match=r"step 20 .*could not be read back.*using step 10"):
        step, p, o, config, _ = ckpt.load_checkpoint(tmp_path, expected_config=CONFIG, params_template=params,
                                                     opt_state_template=make_opt_state(params, 0))
    assert step == 10 and o.count == 10
    np.testing.assert_array_equal(np.asarray(p["layers"][1]), 10.0)
    # parameters only (evaluation): a damaged optimizer state does not matter
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        step, p, o, _, _ = ckpt.load_checkpoint(tmp_path, params_template=params, with_opt_state=False)
    damaged = [w for w in record if issubclass(w.category, ckpt.DamagedCheckpointWarning)]
    assert o is None and (step, len(damaged)) == ((10, 1) if how.startswith("params") else (20, 0))
    np.testing.assert_array_equal(np.asarray(p["layers"][1]), float(step))
    with pytest.raises(ArvlaError, match=r"step 20 \(.*\)"):
        ckpt.load_checkpoint(tmp_path, step=20, params_template=params, opt_state_template=make_opt_state(params))


def test_no_readable_step_lists_every_step(tmp_path):
    params = _two_steps(tmp_path)
    for step in ("10", "20"):
        _damage(tmp_path / step, "params emptied _METADATA")
    with pytest.raises(ArvlaError, match=r"no step could be read back.*step 20 \(params metadata.*step 10 \("):
        ckpt.load_checkpoint(tmp_path, params_template=params)


def test_set_aside_steps_are_no_longer_listed(tmp_path):
    params = _two_steps(tmp_path)
    moved = ckpt.set_aside(tmp_path, [20])
    assert moved == [tmp_path / "20.damaged"] and ckpt.all_steps(tmp_path) == [10]
    ckpt.save_checkpoint(tmp_path, 20, params=params, opt_state={}, config={})  # the step can be saved again
    assert ckpt.all_steps(tmp_path) == [10, 20] and (tmp_path / "20.damaged").is_dir()
    assert ckpt.set_aside(tmp_path, [20]) == [tmp_path / "20.damaged-1"]
