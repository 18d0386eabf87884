"""DAgger on the device: the policy drives, the scripted expert labels every state it visits.

A round is two compiled programs, each compiled once for all rounds:

* the round's rollout (`make_round_rollout`): N LIBERO worlds run the one rollout of
  `envs.rollout` with a mixture agent (`mixture_agent`): at every step the expert's action is
  executed with probability `beta` (DAgger's beta-mixture; beta decays per round), the policy's
  otherwise, plus optional executed-motion noise. The expert runs alongside in every world,
  whoever drives, and its action at the state the world is in is the step's label. The rollout
  returns each world's frames (both cameras, proprioception), labels and which steps count
  (those up to the first success, in healthy worlds). By default the expert keeps no memory of
  its own (`envs.libero.expert_resume.stateless_expert_agent`): its label at a state is what it would do taking over there, the
  same whoever drove the world to it.
* a training step (`arvla_jax.train.make_train_step`, the same step behaviour cloning uses),
  run K times per round by `train.train_loop` on the buffer below.

The buffer (`empty_buffer`, `append_round`) is a `data.WindowedDataset` of fixed capacity on
the device: `buffer_rounds` blocks of one round's frames each. Round r writes block
r mod buffer_rounds, so the oldest round is evicted first (FIFO by round). Every frame's K-frame
window is built when it is appended (frames of one world's episode are contiguous in a block,
and a window never reaches before its episode's first frame, as in `data.make_windowed_dataset`);
`valid` marks the frames a batch may draw: counted steps of rounds appended so far, and
`episode_last` each frame's episode's last counted frame, where an action chunk stops (with the
expert's gate, `DaggerConfig.takeover`, the last frame of the expert's takeover it belongs to).

The gate is the other way to collect (HG-DAgger, Kelly et al. 2019; LazyDAgger, Hoque et al.
2021): the policy drives, and where its action strays from the expert's by more than `takeover`,
the expert takes over for `takeover_steps` steps; only the steps it drove are labelled frames.
Plain DAgger labels every state the policy visits, also those where the policy does fine in its
own way, and the expert's action there can differ a lot from the demonstrations' (on
libero_spatial/0 the BC policy's own successful episodes differ from the labels by 0.43 in z on
average, in LIBERO's action units): trained on, such labels took a 100 % policy to 0 % in one
round. A takeover's frames are the expert's own trajectory from the state the policy reached, so
their action chunks are the expert's own plan, not labels of states the policy went on to.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import normalize as norm_lib
from arvla_jax.agents import libero_frame, policy_agent
from arvla_jax.data import WindowedDataset
from envs.errors import ArvlaError
from envs.libero.expert_resume import stateless_expert_agent
from envs.libero.experts import expert_agent, task_expert
from envs.rollout import Agent, rollout, unit_clip


@dataclasses.dataclass(frozen=True)
class DaggerConfig:
    rounds: int = 8  # rollout + train rounds
    worlds: int = 16  # worlds rolled out per round, spread over the tasks and their initial states
    train_steps: int = 300  # optimizer steps per round
    buffer_rounds: int = 8  # capacity in rounds; the oldest round's block is overwritten first
    beta0: float = 1.0  # probability that a step executes the expert's action, in round 0
    beta_decay: float = 0.5  # beta of round r = beta0 * beta_decay ** r
    motion_noise: float = 0.05  # std of the noise added to every executed action (labels stay clean)
    horizon: int | None = None  # control steps per rollout (None: the tasks' longest max_steps)
    labels: str = "rebuilt"  # the expert's memory: "rebuilt" from each state | "carried" along the episode
    mixing: str = "step"  # who drives, drawn with probability beta: per "step" or per "episode"
    init_steps: int = 0  # behaviour-cloning steps on the given demonstrations before round 0 (0: none)
    action_bounds: str = "symmetric"  # the normalised actions' bounds: ACTION_BOUNDS
    takeover: float = 0.0  # the expert's gate (module docstring): takes over above this discrepancy; 0: off
    takeover_steps: int = 10  # steps the expert drives once it takes over

    def beta(self, round_index: int) -> float:
        return float(self.beta0 * self.beta_decay ** round_index)

    def check(self) -> None:
        for name in ("rounds", "worlds", "train_steps", "buffer_rounds", "takeover_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ArvlaError(f"DaggerConfig.{name}={value!r}: must be an integer >= 1")
        for name in ("beta0", "beta_decay"):
            value = getattr(self, name)
            if not np.isfinite(value) or not 0.0 <= value <= 1.0:
                raise ArvlaError(f"DaggerConfig.{name}={value!r}: must be in [0, 1]")
        if not np.isfinite(self.takeover) or self.takeover < 0:
            raise ArvlaError(f"DaggerConfig.takeover={self.takeover!r}: must be a finite number >= 0 (0: no gate)")
        if not np.isfinite(self.motion_noise) or self.motion_noise < 0:
            raise ArvlaError(f"DaggerConfig.motion_noise={self.motion_noise!r}: must be a finite number >= 0")
        if self.mixing not in MIXING:
            raise ArvlaError(f"DaggerConfig.mixing={self.mixing!r}; valid: {', '.join(MIXING)}")
        if self.action_bounds not in ACTION_BOUNDS:
            raise ArvlaError(f"DaggerConfig.action_bounds={self.action_bounds!r}; valid: {', '.join(ACTION_BOUNDS)}")
        if self.labels not in LABELS:
            raise ArvlaError(f"DaggerConfig.labels={self.labels!r}; valid: {', '.join(LABELS)}")
        if not isinstance(self.init_steps, int) or self.init_steps < 0:
            raise ArvlaError(f"DaggerConfig.init_steps={self.init_steps!r}: must be an integer >= 0")
        if self.horizon is not None and self.horizon < 1:
            raise ArvlaError(f"DaggerConfig.horizon={self.horizon!r}: must be >= 1 (or None)")


LABELS = {
    "rebuilt": "the expert's memory (plan row, phase) rebuilt from every state it labels "
               "(envs.libero.expert_resume): its action is what it would do taking over there",
    "carried": "the expert's memory carried along the episode, advanced on the states the world went through",
}


MIXING = ("step", "episode")  # DaggerConfig.mixing

ACTION_BOUNDS = {  # DaggerConfig.action_bounds
    "symmetric": "+-max(|p1|, |p99|) of the first data's actions per dimension (normalize.symmetric), so the "
                 "policy can follow the expert's corrections against the demos' direction of motion",
    "percentile": "the 1st and 99th percentiles, as `arvla train` uses: a label beyond them is clipped to them",
}


IDENTITY_STATS = norm_lib.ActionStats(p01=-jnp.ones(7, jnp.float32), p99=jnp.ones(7, jnp.float32),
                                      passthrough=jnp.asarray(np.eye(7, dtype=bool)[6]))
"""LIBERO's action space as it is ([-1, 1] per dimension): the statistics a policy acts with
before any have been fitted (round 0, which the expert drives when beta0 = 1)."""


def mixture_agent(policy: Agent, expert: Agent, beta: jax.Array, motion_noise: jax.Array, *,
                  per_episode: bool = False, takeover: float = 0.0, takeover_steps: int = 1) -> Agent:
    """Executes the expert's action with probability `beta` per step (or, with `per_episode`, for
    the whole episode, the coin drawn at its first step), the policy's otherwise, plus
    `motion_noise * N(0, 1)` (drawn from the step key); `aux["label"]` is the expert's action
    (unit-clipped) at the state the world is in. Both agents' carries advance every step.

    With `takeover` > 0 the expert also takes over by itself (a gate, as in HG-DAgger and
    LazyDAgger): where the policy's action differs from the label by more than `takeover` in some
    dimension (`discrepancy`), the expert drives that step and the next `takeover_steps` - 1,
    then hands back. `aux["expert_drove"]` says who drove."""

    def init(state):
        # the episode's coin (drawn at step 0), the steps left of the expert's takeover
        return policy.init(state), expert.init(state), jnp.float32(-1.0), jnp.int32(0)

    def act(carry, state, key):
        coin_key, noise_key, policy_key = jax.random.split(key, 3)
        a_policy, policy_carry, _ = policy.act(carry[0], state, policy_key)
        a_expert, expert_carry, _ = expert.act(carry[1], state, key)
        label = unit_clip(a_expert)
        coin = jax.random.uniform(coin_key)
        episode_coin = jnp.where(carry[2] < 0, coin, carry[2])
        use_expert = (episode_coin if per_episode else coin) < beta
        left = carry[3]
        if takeover > 0:
            start = (left == 0) & (discrepancy(a_policy, label) > takeover)
            use_expert = use_expert | start | (left > 0)
            left = jnp.where(start, jnp.int32(takeover_steps - 1), jnp.maximum(left - 1, 0))
        action = jnp.where(use_expert, label, a_policy)
        action = action + motion_noise * jax.random.normal(noise_key, action.shape)
        return action, (policy_carry, expert_carry, episode_coin, left), {"label": label, "expert_drove": use_expert}

    return Agent(init, act)


def discrepancy(a_policy: jax.Array, label: jax.Array) -> jax.Array:
    """The gate's measure: the largest absolute difference over the action's dimensions between
    the policy's action (unit-clipped, as it would execute) and the expert's label, in LIBERO's
    action units. The gripper's is about 2 where they disagree on open or closed."""
    return jnp.max(jnp.abs(unit_clip(a_policy) - label))


def _record(state, action, aux, next_state) -> dict:
    images, proprio = libero_frame(state.obs)
    return {"images": images, "proprio": proprio, "label": aux["label"], "expert_drove": aux["expert_drove"]}


def make_round_rollout(env, policy_cfg, horizon: int, *, labels: str = "rebuilt", mixing: str = "step",
                       takeover: float = 0.0, takeover_steps: int = 1, on_step=None):
    """`rollout(params, stats, lang_table [L, Dl], task_ids [N], init_indices [N], beta [], noise [],
    keys [N, 2]) -> dict` over N worlds of `env` (a LiberoEnv over the tasks of one scene; world n
    runs task `task_ids[n]` from initial state `init_indices[n]`, fed `lang_table[task_ids[n]]`).

    Returns images uint8 [N, T, 2, H, W, 3], proprio [N, T, 8], label [N, T, 7] (the expert's
    action at each step's state), valid [N, T] (steps up to and including the first success, in
    healthy worlds; with `takeover` > 0 only the steps the expert drove), expert_drove [N, T], success,
    length, healthy, nan_action [N] (un-jitted: `evaluate.compile_rollout` compiles it once). `labels`
    picks the expert (`LABELS`), `mixing` whether beta's coin is drawn per step or per episode,
    `takeover` and `takeover_steps` the expert's gate (`mixture_agent`); `on_step`: envs.rollout's
    per-step host hook."""
    if not env.cfg.render:
        raise ArvlaError("DAgger's rollout needs the cameras: build the env with render=True")
    expert_cfg, plans = task_expert(env)

    def one_world(params, stats, lang_table, task_id, init_index, beta, noise, key):
        state = env.reset_to(init_index, None, task_index=task_id)
        policy = policy_agent(params, policy_cfg, stats, lang_table[task_id], libero_frame)
        row = jax.tree.map(lambda x: x[task_id], plans)
        expert = stateless_expert_agent(expert_cfg, row) if labels == "rebuilt" else expert_agent(expert_cfg, row)
        agent = mixture_agent(policy, expert, beta, noise, per_episode=mixing == "episode", takeover=takeover,
                              takeover_steps=takeover_steps)
        traj = rollout(env, agent, state, horizon, key=key,
                       stop_on_success=True, sanitize=unit_clip, record=_record, on_step=on_step)
        valid = counted_steps(traj.length, traj.healthy, traj.steps["expert_drove"], gated=takeover > 0)
        return {**traj.steps, "valid": valid, "success": traj.success, "length": traj.length,
                "healthy": traj.healthy, "nan_action": traj.nan_action}

    def run(params, stats, lang_table, task_ids, init_indices, beta, noise, keys):
        return jax.vmap(one_world, in_axes=(None, None, None, 0, 0, None, None, 0))(
            params, stats, lang_table, task_ids, init_indices, beta, noise, keys)

    return run


def counted_steps(length: jax.Array, healthy: jax.Array, expert_drove: jax.Array, *, gated: bool) -> jax.Array:
    """bool [T]: the steps of one world's round rollout that become frames: those up to and
    including its first success (`length` steps), if the world stayed healthy; with the expert's
    gate (`gated`) only those the expert drove."""
    valid = (jnp.arange(expert_drove.shape[-1]) < length) & healthy
    return valid & expert_drove if gated else valid


def empty_buffer(capacity_rounds: int, round_frames: int, image_shape: tuple[int, ...], n_frames: int,
                 proprio_dim: int = 8, action_dim: int = 7, prefix: WindowedDataset | None = None) -> WindowedDataset:
    """An all-invalid buffer of `capacity_rounds` blocks of `round_frames` frames each (on the
    device). With `prefix` (a WindowedDataset, e.g. expert demonstrations, actions normalised),
    its frames come first, every one valid and never evicted; the blocks follow it (pass
    `prefix_frames(prefix)` as `append_round`'s `offset`)."""
    cap = capacity_rounds * round_frames
    blocks = WindowedDataset(
        images=jnp.zeros((cap, *image_shape), jnp.uint8), proprio=jnp.zeros((cap, proprio_dim), jnp.float32),
        actions=jnp.zeros((cap, action_dim), jnp.float32), window_idx=jnp.zeros((cap, n_frames), jnp.int32),
        task_id=jnp.zeros((cap,), jnp.int32), valid=jnp.zeros((cap,), bool),
        episode_last=jnp.zeros((cap,), jnp.int32))
    if prefix is not None:
        n = prefix_frames(prefix)
        if prefix.images.shape[1:] != tuple(image_shape) or prefix.window_idx.shape[1] != n_frames:
            raise ArvlaError(f"the demonstrations' frames {prefix.images.shape[1:]} with {prefix.window_idx.shape[1]}-frame "
                             f"windows do not fit a buffer of {tuple(image_shape)} frames with {n_frames}-frame windows")
        head = prefix._replace(valid=jnp.ones((n,), bool), actions=jnp.asarray(prefix.actions, jnp.float32))
        blocks = WindowedDataset(*(jnp.concatenate([jnp.asarray(a).astype(b.dtype), b]) for a, b in zip(head, blocks)))
    return jax.device_put(blocks)


def prefix_frames(prefix: WindowedDataset | None) -> int:
    """How many frames `empty_buffer`'s `prefix` puts before the round blocks (0 without one)."""
    return 0 if prefix is None else int(prefix.images.shape[0])


class RoundFrames(NamedTuple):
    """One round's frames in world-major order (world n's steps 0..T-1, then world n + 1's)."""

    images: jax.Array  # uint8 [N*T, 2, H, W, 3]
    proprio: jax.Array  # float32 [N*T, 8]
    actions: jax.Array  # float32 [N*T, 7], normalised labels
    task_id: jax.Array  # int32 [N*T]
    valid: jax.Array  # bool [N*T]


def round_frames(out: dict, task_ids: jax.Array, stats) -> RoundFrames:
    """A round rollout's result (`make_round_rollout`) as the frames `append_round` takes, labels
    normalised with `stats`."""
    n, t = out["valid"].shape
    flat = lambda x: x.reshape((n * t, *x.shape[2:]))  # noqa: E731
    return RoundFrames(flat(out["images"]), flat(out["proprio"]), norm_lib.normalize(stats, flat(out["label"])),
                       jnp.repeat(jnp.asarray(task_ids, jnp.int32), t), flat(out["valid"]))


def append_round(buffer: WindowedDataset, block: jax.Array, frames: RoundFrames, episode_steps: int,
                 offset: int = 0) -> WindowedDataset:
    """`buffer` with block `block` (an int32 [] index < capacity_rounds) replaced by `frames`, whose
    episodes are `episode_steps` frames each; the blocks start at frame `offset` (`prefix_frames`).
    Jit it (block may be traced; `episode_steps` and `offset` static)."""
    size = frames.valid.shape[0]
    if size % episode_steps:
        raise ArvlaError(f"a round of {size} frames is not whole episodes of {episode_steps} steps")
    base = offset + jnp.asarray(block, jnp.int32) * size
    k = buffer.window_idx.shape[1]
    f = jnp.arange(size, dtype=jnp.int32)
    t = f % episode_steps  # step within the episode
    back = jnp.minimum(jnp.arange(k - 1, -1, -1, dtype=jnp.int32)[None, :], t[:, None])  # [F, K], oldest first
    windows = base + f[:, None] - back
    # where a counted frame's chunk stops: the last frame of its run of counted frames (the
    # episode's last counted frame where they are a prefix, as without a gate); an uncounted
    # frame's is its episode's last counted frame (its first frame if none counts)
    valid = frames.valid
    run_end = valid & ~(jnp.concatenate([valid[1:], jnp.zeros((1,), bool)]) & (t < episode_steps - 1))
    ends = jax.lax.cummin(jnp.where(run_end, f, size), axis=0, reverse=True)
    start = f - t
    counted = valid.reshape(-1, episode_steps).sum(axis=1).astype(jnp.int32)  # [worlds]
    last = base + jnp.where(valid, ends, start + jnp.maximum(jnp.repeat(counted, episode_steps) - 1, 0))

    def put(dst, src):
        return jax.lax.dynamic_update_slice_in_dim(dst, src.astype(dst.dtype), base, axis=0)

    return WindowedDataset(images=put(buffer.images, frames.images), proprio=put(buffer.proprio, frames.proprio),
                           actions=put(buffer.actions, frames.actions), window_idx=put(buffer.window_idx, windows),
                           task_id=put(buffer.task_id, frames.task_id), valid=put(buffer.valid, frames.valid),
                           episode_last=put(buffer.episode_last, last))
