"""arvla_jax.tb_log through the one trainer: TensorBoard scalars beside the JSONL log, read back from
the event files equal to the JSONL rows; and `arvla plot` drawing a run's logs to a PNG."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import cli, optim, tb_log
from arvla_jax.train import LogSpec, TrainConfig, TrainState, make_optimizer, make_schedule, train_loop


def _step_fn(optimizer):
    def step(params, opt_state, target, key):
        def loss(p):
            return jnp.sum((p["w"] - target) ** 2) + 0.01 * jax.random.normal(key)

        value, grads = jax.value_and_grad(loss)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optim.apply_updates(params, updates), opt_state, {"loss": value, "grad_norm": optim.global_norm(grads),
                                                                  "per_run": jnp.stack([value, 2 * value])}
    return jax.jit(step)


def test_train_loop_writes_tensorboard_scalars_equal_to_the_jsonl(tmp_path):
    cfg = TrainConfig(steps=12, warmup_steps=4, learning_rate=0.1)
    optimizer = make_optimizer(cfg)
    params = {"w": jnp.zeros(3)}
    log = LogSpec(3, str(tmp_path / "train_log.jsonl"), bar=None, learning_rate=make_schedule(cfg))
    train_loop(_step_fn(optimizer), TrainState(0, params, optimizer.init(params)), (jnp.ones(3),), steps=cfg.steps,
               key_for=lambda s: jax.random.fold_in(jax.random.PRNGKey(0), s), log=log, progress=False)
    rows = [json.loads(line) for line in open(tmp_path / "train_log.jsonl")]
    assert [r["step"] for r in rows] == [3, 6, 9, 12]
    # the rate of the step just taken: step 3 is the third warm-up step, 0.1 * 2 / 4
    np.testing.assert_allclose([r["learning_rate"] for r in rows],
                               [0.05] + [float(make_schedule(cfg)(s - 1)) for s in (6, 9, 12)], rtol=1e-6)
    logdir = tb_log.tb_dir_for(str(tmp_path / "train_log.jsonl"))
    assert logdir == str(tmp_path / "tensorboard" / "train_log")
    scalars = tb_log.read_scalars(logdir)
    assert set(scalars) == {"loss", "grad_norm", "learning_rate", "per_run/0", "per_run/1"}
    for tag, key, index in (("loss", "loss", None), ("grad_norm", "grad_norm", None),
                            ("learning_rate", "learning_rate", None), ("per_run/1", "per_run", 1)):
        want = [(r["step"], np.float32(r[key] if index is None else r[key][index])) for r in rows]
        assert [(s, np.float32(v)) for s, v in scalars[tag]] == want, tag


def test_log_scalars_and_plot_command(tmp_path):
    run = tmp_path / "run"
    os.makedirs(run / "checkpoints" / "40")
    with open(run / "train_log.jsonl", "w") as f:
        for step in range(10, 50, 10):
            f.write(json.dumps({"step": step, "loss": 1.0 / step, "learning_rate": 1e-3, "grad_norm": 0.5}) + "\n")
        f.write('{"step": 50, "lo')  # a torn last line, as a killed run leaves
    with open(run / "dagger_log.jsonl", "w") as f:
        f.write(json.dumps({"round": 0, "step": 20, "success_rate": 0.25}) + "\n")
        f.write(json.dumps({"round": 1, "step": 40, "success_rate": 0.5}) + "\n")
    with open(run / "eval_libero_spatial_0.json", "w") as f:
        json.dump({"success_rate": 0.4, "episodes": 10}, f)
    tb_log.log_scalars(str(run), "eval", 40, {"success_rate": 0.4, "note": "text is left out"})
    assert tb_log.read_scalars(str(run / "tensorboard" / "eval")) == {"success_rate": [(40, np.float32(0.4))]}
    out = tmp_path / "curves.png"
    cli.main(["plot", "--run-dir", str(run), "--out", str(out)])
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
