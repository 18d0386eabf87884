"""DAgger (arvla_jax.dagger, arvla_jax.experiments.dagger): the buffer holds exactly what was
appended in FIFO-by-round order, labels are the expert's action at the state the world is in,
rounds after the first compile nothing, a killed run resumes without collecting a round twice,
and `load_run` opens the result like any trained run."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from arvla_jax import dagger as dagger_lib
from arvla_jax import normalize as norm_lib
from arvla_jax import train as train_lib
from arvla_jax.data import WindowedDataset, demo_set_digest, sample_batch
from arvla_jax.demos import Episode
from arvla_jax.experiments import dagger as dagger_run
from arvla_jax.language import get_encoder
from arvla_jax.policy import ARVLATConfig
from arvla_jax.presets import get_preset
from arvla_jax.runs import DemoSet, load_run
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.expert_resume import expert_label, stateless_expert_agent
from envs.libero.experts import expert_agent, task_expert
from envs.rollout import Agent, constant_agent, rollout, unit_clip

TASK = "libero_spatial/0"
IMAGE = 16
CFG = dataclasses.replace(ARVLATConfig.tiny(), image_size=IMAGE, conv_channels=(8,), vision_dim=16, d_model=32,
                          n_layers=1, n_heads=2, proprio_hidden=16, flow_hidden=16)


# ------------------------------------------------------------------------------------------------
# the buffer, on synthetic frames


def _frames(round_index: int, worlds: int, steps: int) -> dagger_lib.RoundFrames:
    """Frames whose every field encodes (round, world, step), valid for steps < 2 + world."""
    n = worlds * steps
    f = np.arange(n)
    code = 1000 * round_index + f
    return dagger_lib.RoundFrames(
        images=jnp.asarray(np.broadcast_to((code % 251)[:, None, None, None, None], (n, 2, 2, 2, 3)), jnp.uint8),
        proprio=jnp.asarray(np.repeat(code[:, None], 8, 1), jnp.float32),
        actions=jnp.asarray(np.repeat(code[:, None], 7, 1), jnp.float32),
        task_id=jnp.asarray(f // steps, jnp.int32),
        valid=jnp.asarray(f % steps < 2 + f // steps))


def test_buffer_holds_the_last_rounds_in_fifo_blocks_with_episode_windows():
    worlds, steps, k, cap = 2, 4, 3, 2
    buf = dagger_lib.empty_buffer(cap, worlds * steps, (2, 2, 2, 3), k)
    assert not bool(buf.valid.any())
    append = jax.jit(dagger_lib.append_round, static_argnums=3)
    for r in range(3):  # round 2 overwrites round 0's block
        buf = append(buf, jnp.int32(r % cap), _frames(r, worlds, steps), steps)
    actions = np.asarray(buf.actions[:, 0])
    np.testing.assert_array_equal(actions[:8], 2000 + np.arange(8))  # block 0: round 2
    np.testing.assert_array_equal(actions[8:], 1000 + np.arange(8))  # block 1: round 1
    np.testing.assert_array_equal(np.asarray(buf.valid[:8]), np.asarray(_frames(2, worlds, steps).valid))
    win = np.asarray(buf.window_idx)
    # world 1 of block 1 starts at slot 12: its windows repeat the episode's first frame, never reach back
    np.testing.assert_array_equal(win[12], [12, 12, 12])
    np.testing.assert_array_equal(win[13], [12, 12, 13])
    np.testing.assert_array_equal(win[15], [13, 14, 15])
    np.testing.assert_array_equal(win[2], [0, 1, 2])


def _prefix(n: int, k: int) -> WindowedDataset:
    """n frames coded -1 - f, one episode of n frames with its K-frame windows, as demonstrations."""
    code = -1.0 - np.arange(n)
    t = np.arange(n)[:, None] + np.arange(-k + 1, 1)[None, :]
    return WindowedDataset(images=np.full((n, 2, 2, 2, 3), 7, np.uint8), proprio=np.repeat(code[:, None], 8, 1),
                           actions=np.repeat(code[:, None], 7, 1), window_idx=np.maximum(t, 0).astype(np.int32),
                           task_id=np.zeros(n, np.int32), episode_last=np.full(n, n - 1, np.int32))


def test_demonstrations_come_first_always_valid_and_are_never_evicted():
    worlds, steps, k, cap, n = 2, 4, 3, 2, 5
    prefix = _prefix(n, k)
    buf = dagger_lib.empty_buffer(cap, worlds * steps, (2, 2, 2, 3), k, prefix=prefix)
    assert dagger_lib.prefix_frames(prefix) == n and buf.valid.shape == (n + cap * worlds * steps,)
    append = jax.jit(dagger_lib.append_round, static_argnums=(3, 4))
    for r in range(3):  # round 2 overwrites round 0's block, never the demonstrations
        buf = append(buf, jnp.int32(r % cap), _frames(r, worlds, steps), steps, n)
    actions = np.asarray(buf.actions[:, 0])
    np.testing.assert_array_equal(actions[:n], -1.0 - np.arange(n))
    np.testing.assert_array_equal(actions[n:n + 8], 2000 + np.arange(8))  # block 0: round 2
    np.testing.assert_array_equal(actions[n + 8:], 1000 + np.arange(8))  # block 1: round 1
    valid = np.asarray(buf.valid)
    assert valid[:n].all()
    np.testing.assert_array_equal(valid[n:n + 8], np.asarray(_frames(2, worlds, steps).valid))
    win, last = np.asarray(buf.window_idx), np.asarray(buf.episode_last)
    np.testing.assert_array_equal(win[:n], prefix.window_idx)
    np.testing.assert_array_equal(last[:n], n - 1)
    np.testing.assert_array_equal(win[n + 12], [n + 12] * 3)  # block 1's world 1: windows start at its episode
    np.testing.assert_array_equal(win[n + 13], [n + 12, n + 12, n + 13])
    # a chunk drawn at a demonstration's frame stops at the demonstration's end, never in a block
    batch = sample_batch(buf, jax.random.PRNGKey(1), 256, horizon=4)
    in_prefix = np.asarray(batch["frame"]) < n
    assert in_prefix.any() and (np.asarray(batch["actions"])[in_prefix, :, 0] < 0).all()


def test_a_prefix_of_other_frames_is_refused():
    with pytest.raises(ArvlaError, match="do not fit"):
        dagger_lib.empty_buffer(2, 8, (2, 4, 4, 3), 3, prefix=_prefix(5, 3))


def test_batches_draw_only_valid_windows():
    buf = dagger_lib.empty_buffer(2, 8, (2, 2, 2, 3), 2)
    buf = dagger_lib.append_round(buf, jnp.int32(1), _frames(0, 2, 4), 4)
    batch = sample_batch(buf, jax.random.PRNGKey(0), 512)
    frames = np.asarray(batch["frame"])
    valid = np.flatnonzero(np.asarray(buf.valid))
    assert set(frames.tolist()) == set(valid.tolist())  # every valid one drawn, nothing else


class _Line:
    """x += action[0]; never succeeds."""

    def step(self, state, action):
        return state.replace(pipeline_state=state.pipeline_state + action[0])


def test_mixture_executes_the_expert_with_probability_beta_and_always_labels_with_it():
    policy = constant_agent(jnp.full(7, -0.5))
    expert = constant_agent(jnp.full(7, 2.0))  # labels are unit-clipped: 1.0
    s0 = State(pipeline_state=jnp.float32(0), obs={}, reward=jnp.float32(0), done=jnp.float32(0), metrics={},
               info={"success": jnp.bool_(False)})

    def record(state, action, aux, next_state):
        return {"a": action[0], "label": aux["label"], "drove": aux["expert_drove"]}

    for beta in (0.0, 0.3, 1.0):
        agent = dagger_lib.mixture_agent(policy, expert, jnp.float32(beta), jnp.float32(0.0))
        steps = jax.jit(lambda k: rollout(_Line(), agent, s0, 400, key=k, record=record).steps)(jax.random.PRNGKey(3))
        drove = np.asarray(steps["drove"])
        np.testing.assert_array_equal(np.asarray(steps["label"]), 1.0)
        np.testing.assert_array_equal(np.asarray(steps["a"]), np.where(drove, 1.0, -0.5))
        assert abs(drove.mean() - beta) < 0.08
    # per episode: one coin for the whole episode, so the expert drives all of it or none
    agent = dagger_lib.mixture_agent(policy, expert, jnp.float32(0.5), jnp.float32(0.0), per_episode=True)
    run = jax.jit(jax.vmap(lambda k: rollout(_Line(), agent, s0, 50, key=k, record=record).steps["drove"]))
    drove = np.asarray(run(jax.random.split(jax.random.PRNGKey(0), 64)))  # [episodes, steps]
    assert np.all(drove.all(1) | ~drove.any(1))
    assert abs(drove[:, 0].mean() - 0.5) < 0.2


def test_the_gate_hands_the_expert_the_wheel_for_takeover_steps_where_the_policy_strays():
    """The policy agrees with the expert (0.1) except at steps 5 and 7 (-0.9, 1.0 away) and, by
    0.3 only, at step 20. With takeover 0.5 for 3 steps the expert drives steps 5-7 (step 7's
    stray falls inside the takeover, so it starts none) and nothing else; the labels stay the
    expert's everywhere."""
    stray = jnp.zeros(40).at[5].set(-1.0).at[7].set(-1.0).at[20].set(-0.3)
    policy = Agent(lambda s: jnp.int32(0),
                   lambda c, s, k: (jnp.full(7, 0.1) + stray[c], c + 1, {}))
    expert = constant_agent(jnp.full(7, 0.1))
    s0 = State(pipeline_state=jnp.float32(0), obs={}, reward=jnp.float32(0), done=jnp.float32(0), metrics={},
               info={"success": jnp.bool_(False)})

    def record(state, action, aux, next_state):
        return {"a": action[0], "label": aux["label"], "drove": aux["expert_drove"]}

    agent = dagger_lib.mixture_agent(policy, expert, jnp.float32(0.0), jnp.float32(0.0), takeover=0.5,
                                     takeover_steps=3)
    steps = jax.jit(lambda k: rollout(_Line(), agent, s0, 40, key=k, record=record).steps)(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(steps["drove"])), [5, 6, 7])
    np.testing.assert_allclose(np.asarray(steps["label"]), 0.1, rtol=1e-6)
    want = np.array(0.1 + stray)
    want[5:8] = 0.1
    np.testing.assert_allclose(np.asarray(steps["a"]), want, rtol=1e-6)
    assert float(dagger_lib.discrepancy(jnp.asarray([3.0, 0, 0, 0, 0, 0, -1]), jnp.asarray([1.0, 0, 0, 0, 0, 0, 1]))) == 2.0


def test_counted_steps_keep_only_the_experts_takeovers_with_the_gate():
    drove = jnp.asarray([0, 1, 1, 0, 1, 1, 0, 1], bool)
    np.testing.assert_array_equal(dagger_lib.counted_steps(jnp.int32(6), jnp.bool_(True), drove, gated=False),
                                  [1, 1, 1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(dagger_lib.counted_steps(jnp.int32(6), jnp.bool_(True), drove, gated=True),
                                  [0, 1, 1, 0, 1, 1, 0, 0])
    assert not dagger_lib.counted_steps(jnp.int32(6), jnp.bool_(False), drove, gated=True).any()


def test_a_chunk_stops_at_the_end_of_its_takeover():
    """Counted frames in runs (takeovers): a chunk drawn in a run takes the run's labels and then
    repeats its last one, never a label of the policy-driven steps after it."""
    valid = jnp.asarray([1, 1, 0, 1, 1, 1, 0, 1], bool)
    frames = dagger_lib.RoundFrames(images=jnp.zeros((8, 2, 2, 2, 3), jnp.uint8), proprio=jnp.zeros((8, 8)),
                                    actions=jnp.arange(8, dtype=jnp.float32)[:, None] * jnp.ones(7),
                                    task_id=jnp.zeros(8, jnp.int32), valid=valid)
    buf = dagger_lib.append_round(dagger_lib.empty_buffer(1, 8, (2, 2, 2, 3), 2), jnp.int32(0), frames, 8)
    last = np.asarray(buf.episode_last)
    np.testing.assert_array_equal(last[np.asarray(valid)], [1, 1, 5, 5, 5, 7])
    batch = sample_batch(buf, jax.random.PRNGKey(0), 256, horizon=4)
    first = np.asarray(batch["frame"])
    chunks = np.asarray(batch["actions"])[:, :, 0]
    ends = np.where(first < 2, 1, np.where(first < 6, 5, 7))
    np.testing.assert_array_equal(chunks, np.minimum(first[:, None] + np.arange(4), ends[:, None]))
    assert set(first.tolist()) == {0, 1, 3, 4, 5, 7}


def test_a_negative_takeover_is_refused():
    with pytest.raises(ArvlaError, match="takeover=-1"):
        dagger_lib.DaggerConfig(takeover=-1.0).check()
    with pytest.raises(ArvlaError, match="takeover_steps=0"):
        dagger_lib.DaggerConfig(takeover=1.0, takeover_steps=0).check()


# ------------------------------------------------------------------------------------------------
# on the LIBERO env


@pytest.fixture(scope="module")
def env():
    return LiberoEnv(EnvConfig(task=TASK, backend="c", image_size=IMAGE, render=True))


@pytest.mark.parametrize("labels", ["rebuilt", "carried"])
def test_labels_are_the_experts_action_at_the_state_the_policy_reached(env, labels):
    """A random policy drives; at every step the label equals a fresh call of the expert on that
    step's simulator state: with its memory rebuilt from the state alone ("rebuilt"), or with
    the memory carried to it along the states visited ("carried")."""
    cfg, plans = task_expert(env)
    row = jax.tree.map(lambda x: x[0], plans)
    expert = stateless_expert_agent(cfg, row) if labels == "rebuilt" else expert_agent(cfg, row)
    wander = Agent(lambda s: (), lambda c, s, k: (jax.random.uniform(k, (7,), minval=-1, maxval=1), c, {}))

    def rec(state, action, aux, nxt):
        return {"phys": state.pipeline_state, "label": aux["label"]}

    def go(key):
        state = env.reset_to(3)
        agent = dagger_lib.mixture_agent(wander, expert, jnp.float32(0.0), jnp.float32(0.0))
        traj = rollout(env, agent, state, 8, key=key, sanitize=unit_clip, record=rec)
        if labels == "rebuilt":
            again = jax.vmap(lambda phys: unit_clip(expert_label(cfg, row, phys)))(traj.steps["phys"])
        else:  # the expert's memory along the way: replay it on the recorded states
            def replay(est, phys):
                action, est = expert.act(est, state.replace(pipeline_state=phys), None)[:2]
                return est, unit_clip(action)
            _, again = jax.lax.scan(replay, expert.init(state), traj.steps["phys"])
        return traj.steps["label"], again, traj.steps["phys"].qpos

    labels_got, again, qpos = jax.jit(go)(jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(labels_got), np.asarray(again), atol=1e-6)
    assert float(jnp.abs(qpos[-1] - qpos[0]).max()) > 1e-3  # the random policy did move the world


# ------------------------------------------------------------------------------------------------
# the whole loop: two rounds, killed after round 1's frames were written, resumed


class _Stop(Exception):
    pass


COMPILES = []  # traces and backend compiles of this process, in order
_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/backend_compile_duration")
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **_: COMPILES.append(name) if name in _EVENTS else None)


@pytest.fixture(scope="module")
def resumed(tmp_path_factory, env):
    """Round 0 runs whole; the run is killed as round 1's training starts (its frames are on disk),
    then resumed. Returns (run_dir, summary, round 1's file bytes, rounds collected on resume,
    compiles during round 1's collection, cfg)."""
    run_dir = str(tmp_path_factory.mktemp("dagger"))
    cfg = dagger_lib.DaggerConfig(rounds=2, worlds=2, train_steps=3, buffer_rounds=2, beta0=1.0, beta_decay=0.5,
                                  motion_noise=0.0, horizon=10)
    kw = dict(backend="c", preset=get_preset("tiny"), cfg=cfg, encoder=get_encoder("hash"), batch_size=4,
              policy_cfg=CFG, progress=False)
    train_round, marks = dagger_run._train_round, {}

    def killed(run, r, *a, **k):
        marks[r] = len(COMPILES)
        if r == 1:
            raise _Stop
        out = train_round(run, r, *a, **k)
        marks["after0"] = len(COMPILES)
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dagger_run, "_train_round", killed)
        with pytest.raises(_Stop):
            dagger_run.run_dagger(run_dir, [TASK], **kw)
    round1 = open(os.path.join(run_dir, "dagger", "round_001.npz"), "rb").read()
    collects = []
    collect = dagger_run._collect_round
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dagger_run, "_collect_round", lambda *a, **k: collects.append(a[1]) or collect(*a, **k))
        summary = dagger_run.run_dagger(run_dir, [TASK], **kw)
    assert marks[0] > 0  # the listener does see compiles (round 0 compiled its programs)
    return run_dir, summary, round1, collects, marks[1] - marks["after0"], cfg


def test_round_1_traces_and_compiles_nothing(resumed):
    """Round 0 compiled the rollout, the buffer append and the train step; round 1's rollout,
    labels and append reuse them without tracing anything again (the round log, the checkpoint
    save and the next round's start included)."""
    assert resumed[4] == 0


def test_resume_trains_the_written_round_without_collecting_it_again(resumed):
    run_dir, summary, round1, collects, _, cfg = resumed
    assert summary["start_round"] == 1 and collects == []  # round 1's frames were on disk
    assert open(os.path.join(run_dir, "dagger", "round_001.npz"), "rb").read() == round1
    rows = [json.loads(x) for x in open(os.path.join(run_dir, "dagger_log.jsonl"))]
    assert [r["round"] for r in rows] == [0, 1]
    assert rows[0]["beta"] == 1.0 and rows[1]["beta"] == 0.5
    assert rows[0]["expert_step_fraction"] == 1.0  # beta 1: the expert drove every counted step
    assert rows[0]["frames_appended"] >= 2  # at least the first step of each world counts
    assert summary["steps"] == 2 * cfg.train_steps


def test_the_result_opens_as_a_trained_run(resumed):
    run_dir = resumed[0]
    run = load_run(run_dir)
    assert run.run_cfg["dagger"]["rounds"] == 2 and run.extras["instructions"]
    assert run.policy_cfg.image_size == IMAGE


def test_a_resume_with_other_round_settings_is_refused(resumed):
    run_dir, _, _, _, _, cfg = resumed
    with pytest.raises(ArvlaError, match="train_steps"):
        dagger_run.run_dagger(run_dir, [TASK], backend="c", preset=get_preset("tiny"),
                              cfg=dataclasses.replace(cfg, train_steps=4), encoder=get_encoder("hash"),
                              batch_size=4, policy_cfg=CFG, progress=False)


def _demos(n_episodes: int, steps: int) -> DemoSet:
    rng = np.random.default_rng(0)
    eps = [Episode(actions=rng.uniform(-1, 1, (steps, 7)).astype(np.float32),
                   agentview_rgb=rng.integers(0, 255, (steps, IMAGE, IMAGE, 3), dtype=np.uint8),
                   eye_in_hand_rgb=rng.integers(0, 255, (steps, IMAGE, IMAGE, 3), dtype=np.uint8),
                   ee_pos=rng.normal(size=(steps, 3)).astype(np.float32),
                   ee_ori=np.tile(np.array([0, 0, 0, 1], np.float32), (steps, 1)),
                   gripper_states=np.zeros((steps, 2), np.float32), joint_states=np.zeros((steps, 7), np.float32),
                   rewards=np.zeros(steps, np.float32), dones=np.zeros(steps, np.uint8), success=True)
           for _ in range(n_episodes)]
    return DemoSet(eps, ["pick up the black bowl"], [0] * n_episodes, [TASK])


def test_dagger_from_demonstrations_pretrains_on_them_and_keeps_them(tmp_path, resumed):
    """init_steps of BC on the demonstrations, then a round whose buffer holds them and the round's
    frames; the run records which demonstrations it started from, and a resume with others is refused."""
    cfg = dataclasses.replace(resumed[5], rounds=1, init_steps=2)
    demos = _demos(2, 6)
    kw = dict(backend="c", preset=get_preset("tiny"), encoder=get_encoder("hash"), batch_size=4, policy_cfg=CFG,
              progress=False)
    summary = dagger_run.run_dagger(str(tmp_path), [TASK], cfg=cfg, demos=demos, **kw)
    row = summary["rounds"][0]
    assert summary["steps"] == cfg.init_steps + cfg.train_steps
    assert row["buffer_frames"] == 12 + row["frames_appended"]
    steps = [json.loads(x)["step"] for x in open(tmp_path / "train_log.jsonl")]
    assert steps[0] <= cfg.init_steps and steps[-1] == summary["steps"]
    run = load_run(str(tmp_path))
    assert run.extras["dagger"]["demo_set"] == json.loads(json.dumps(demo_set_digest(demos.episodes, [0, 0])))
    # the action statistics: the demos' percentiles made symmetric (the default action_bounds)
    want = norm_lib.symmetric(norm_lib.fit_action_stats(np.concatenate([e.actions for e in demos.episodes])))
    np.testing.assert_array_equal(np.asarray(run.stats.p01), np.asarray(want.p01))
    np.testing.assert_array_equal(np.asarray(run.stats.p99), np.asarray(want.p99))
    assert np.all(np.asarray(run.stats.p01)[:6] == -np.asarray(run.stats.p99)[:6])
    with pytest.raises(ArvlaError, match="demo_set"):
        dagger_run.run_dagger(str(tmp_path), [TASK], cfg=cfg, demos=_demos(3, 6), **kw)
    with pytest.raises(ArvlaError, match="libero_spatial/1"):
        dagger_run.run_dagger(str(tmp_path / "other"), [TASK], cfg=cfg, demos=demos._replace(
            task_names=["libero_spatial/1"]), **kw)


def test_dagger_from_a_trained_run_starts_from_its_policy_with_the_gate(tmp_path, resumed):
    """`init_from`: round 0's rollout gets the trained run's parameters and action statistics
    (recorded by digest), and with the gate only the steps the expert drove become frames."""
    source = resumed[0]
    cfg = dataclasses.replace(resumed[5], rounds=1, beta0=0.0, takeover=0.5, takeover_steps=3)
    kw = dict(backend="c", preset=get_preset("tiny"), encoder=get_encoder("hash"), batch_size=4, policy_cfg=CFG,
              progress=False)
    seen, collect = {}, dagger_run._collect_round

    def spy(run, r, params, stats):
        outs, wall = collect(run, r, params, stats)
        seen.update(params=params, stats=stats, outs=outs)
        return outs, wall

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dagger_run, "_collect_round", spy)
        summary = dagger_run.run_dagger(str(tmp_path), [TASK], cfg=cfg, init_from=source, **kw)
    src = load_run(source)
    assert train_lib.params_digest(seen["params"]) == train_lib.params_digest(src.params)
    np.testing.assert_array_equal(np.asarray(seen["stats"].p99), np.asarray(src.stats.p99))
    assert load_run(str(tmp_path)).extras["dagger"]["init_from"] == {
        "step": resumed[1]["steps"], "params": train_lib.params_digest(src.params)}
    out = seen["outs"][0]
    assert out["valid"].any() and not (out["valid"] & ~out["expert_drove"]).any()
    assert summary["rounds"][0]["frames_appended"] == int(out["valid"].sum())
    with pytest.raises(ArvlaError, match="not both"):
        dagger_run.run_dagger(str(tmp_path / "b"), [TASK], cfg=dataclasses.replace(cfg, init_steps=2),
                              demos=_demos(2, 6), init_from=source, **kw)
    with pytest.raises(ArvlaError, match="no checkpoints"):
        dagger_run.run_dagger(str(tmp_path / "c"), [TASK], cfg=cfg, init_from=str(tmp_path / "nowhere"), **kw)


def test_bad_round_settings_name_the_field():
    with pytest.raises(ArvlaError, match="init_steps"):
        dagger_lib.DaggerConfig(init_steps=-1).check()
    with pytest.raises(ArvlaError, match="beta_decay"):
        dagger_lib.DaggerConfig(beta_decay=1.5).check()
    with pytest.raises(ArvlaError, match="worlds"):
        dagger_lib.DaggerConfig(worlds=0).check()
    with pytest.raises(ArvlaError, match="action_bounds='minmax'; valid: symmetric, percentile"):
        dagger_lib.DaggerConfig(action_bounds="minmax").check()


def test_the_demos_dagger_recipe_is_gated():
    from arvla_jax.experiments.pipeline import dagger_config
    preset = get_preset("tiny")
    cfg = dagger_config(preset, init_steps=7, motion_noise=0.05)
    cfg.check()
    assert (cfg.takeover, cfg.takeover_steps, cfg.beta0, cfg.init_steps) == (1.0, 10, 0.0, 7)
