"""SpinVLA training: behaviour cloning plus the three regularizers of eq. 6 in ONE jitted step.

    L = L_BC + lambda_1 L_InfoNCE + lambda_2 L_consist + lambda_3 L_temporal

What one step computes, from the dataset already on the device:

* a batch of B windows, drawn as in plain BC; two augmented views of each (random crop keeping
  90% of the area, brightness/contrast jitter 0.2; one crop per sample and camera, shared by the
  window's frames so a window stays coherent) and a random paraphrase of its instruction per view;
  label noise (std 0.01, normalised units) on the targets.
* L_BC on view a. L_InfoNCE between the contrastive-head embeddings of the two views' features
  (the last-step feature the action heads read): a window's other view is its positive, windows
  of OTHER demonstrations are the negatives, other windows of the same demonstration are left out
  of the denominator (they are neither).
* a trajectory batch: `traj_batch` demonstrations, each sampled at `traj_len` frames spread
  evenly over its length (the nearest frame to each of the bank's resampling positions). The
  policy's predictions there form tau_hat `[traj_batch, traj_len, 7]`, compared with the spectral
  bank (L_consist, eq. 4: distance to the span of the demonstrated patterns) and with the mean
  demonstrated velocity on the same grid (L_temporal, eq. 5). This is how a single-step policy gets
  the "predicted action sequence" the paper's losses are written for: the sequence it WOULD
  produce along a demonstration.

The lambdas enter as traced values (`RegInputs.weights`), so all rows of an ablation share one
compiled step; the static `use_*` switches of `SpinVLAConfig` decide what is computed at all
(an off term costs nothing and contributes exactly 0).

Trainable parameters are `{"policy": ..., "contrastive": ...}`; the contrastive head exists only
here and is dropped when the policy is evaluated.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import augment, optim, sharding
from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax import regularizers as reg_lib
from arvla_jax import spectral
from arvla_jax.data import sample_batch
from envs.errors import ArvlaError


@dataclasses.dataclass(frozen=True)
class SpinTrainConfig:
    reg: reg_lib.SpinVLAConfig = reg_lib.SpinVLAConfig()  # lambdas, switches, InfoNCE temperature, head sizes
    spectral: spectral.SpectralConfig = spectral.SpectralConfig()  # how the bank is built (paper B.4)
    traj_batch: int = 4  # demonstrations per step whose predicted trajectories feed L_consist / L_temporal
    traj_len: int = 32  # frames each trajectory is resampled to (the bank's T)
    dtw_radius: int = 10  # Sakoe-Chiba band of the bank's DTW (paper default)
    crop_area: float = 0.9  # share of the image area a random crop keeps (appendix A)
    brightness: float = 0.2  # colour-jitter strengths (appendix A)
    contrast: float = 0.2
    label_noise: float = 0.01  # std of Gaussian noise on normalised action labels (appendix A)

    def __post_init__(self):
        if self.traj_batch < 1 or self.traj_len < 2:
            raise ArvlaError(f"traj_batch must be >= 1 and traj_len >= 2, got {self.traj_batch}, {self.traj_len}")

    @classmethod
    def tiny(cls) -> "SpinTrainConfig":
        return cls(reg=reg_lib.SpinVLAConfig.tiny(), spectral=spectral.SpectralConfig.tiny(),
                   traj_batch=2, traj_len=16)

    @property
    def uses_trajectories(self) -> bool:
        return self.reg.use_consist or self.reg.use_temporal


class RegInputs(NamedTuple):
    """Traced inputs of the regularizers (device arrays; built once by `prepare`)."""

    basis: jax.Array  # float32 [traj_len * 7, k] the spectral bank's orthonormal basis
    mean_velocity: jax.Array  # float32 [traj_len - 1, 7] mean demonstrated velocity on the resampled grid
    weights: jax.Array  # float32 [3] lambdas of (infonce, consist, temporal); 0 switches a term off
    ep_start: jax.Array  # int32 [E] first frame of each demonstration in the flattened dataset
    ep_len: jax.Array  # int32 [E] frames per demonstration
    frame_episode: jax.Array  # int32 [N_frames] demonstration of each frame
    text_table: jax.Array  # int32 [n_tasks, V] rows of the text embeddings: an instruction's variants
    text_counts: jax.Array  # int32 [n_tasks] valid variants per instruction


def weights_of(cfg: reg_lib.SpinVLAConfig) -> np.ndarray:
    """The effective lambdas `[3]` (0 where a `use_*` switch is off)."""
    return np.array([cfg.lambda_infonce * cfg.use_infonce, cfg.lambda_consist * cfg.use_consist,
                     cfg.lambda_temporal * cfg.use_temporal], np.float32)


def prepare(episode_actions: Sequence[np.ndarray], text_table, text_counts, cfg: SpinTrainConfig, *,
            key=None, cache_dir=None) -> tuple[RegInputs, spectral.SpectralBank]:
    """Host, once before training: the spectral bank and the mean velocity of the demos.

    episode_actions: the demonstrations' NORMALISED actions, `[T_i, 7]` each, in the order the
    windowed dataset flattened them (all demos are successful expert runs). text_table /
    text_counts: `augment.paraphrase_table`'s, for the instructions the dataset's task ids index.
    """
    if len(episode_actions) < 2:
        raise ArvlaError(f"SpinVLA training needs at least 2 demonstrations, got {len(episode_actions)}")
    bank = spectral.build_bank([np.asarray(a, np.float32) for a in episode_actions], T=cfg.traj_len,
                               radius=cfg.dtw_radius, key=key, cfg=cfg.spectral, cache_dir=cache_dir)
    lengths = np.array([len(a) for a in episode_actions], np.int32)
    t_max = int(lengths.max())
    padded = np.zeros((len(lengths), t_max, 7), np.float32)
    mask = np.zeros((len(lengths), t_max), bool)
    for i, a in enumerate(episode_actions):
        padded[i, : len(a)] = a
        mask[i, : len(a)] = True
    resampled = spectral.resample(padded, mask, cfg.traj_len)  # [E, T, 7]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32)
    inputs = RegInputs(
        basis=jnp.asarray(bank.basis, jnp.float32),
        mean_velocity=reg_lib.mean_demo_velocity(resampled),
        weights=jnp.asarray(weights_of(cfg.reg)),
        ep_start=jnp.asarray(starts), ep_len=jnp.asarray(lengths),
        frame_episode=jnp.asarray(np.repeat(np.arange(len(lengths), dtype=np.int32), lengths)),
        text_table=jnp.asarray(text_table, jnp.int32), text_counts=jnp.asarray(text_counts, jnp.int32),
    )
    return inputs, bank


def prepare_inputs(cfg: SpinTrainConfig, episodes, stats, instructions: Sequence[str], encoder, *, key=None,
                   cache_dir=None) -> tuple[jax.Array, RegInputs, spectral.SpectralBank]:
    """Host, once per run: `(text_emb [n_texts, Dl], RegInputs, bank)` for `make_spin_train_step`.

    Every instruction's paraphrases are embedded once with `encoder`; the bank is built (`prepare`)
    from the `episodes`' actions normalised with `stats`, and cached in `cache_dir`.
    """
    texts, table, counts = augment.paraphrase_table(instructions)
    text_emb = jnp.asarray(encoder.encode(texts), jnp.float32)
    actions = [np.asarray(norm_lib.normalize(stats, jnp.asarray(e.actions, jnp.float32))) for e in episodes]
    reg, bank = prepare(actions, table, counts, cfg, key=key, cache_dir=cache_dir)
    return text_emb, reg, bank


def init_params(key: jax.Array, policy_cfg: policy_lib.ARVLATConfig, cfg: SpinTrainConfig) -> dict:
    """`{"policy": ARVLAT params, "contrastive": projection head}`."""
    if getattr(policy_cfg, "head", "tanh") != "tanh":
        raise ArvlaError(f"SpinVLA training supports the deterministic 'tanh' head, not {policy_cfg.head!r}")
    k_policy, k_head = jax.random.split(key)
    return {"policy": policy_lib.init(k_policy, policy_cfg),
            "contrastive": reg_lib.contrastive_head_init(k_head, policy_cfg.d_model, cfg.reg.head_hidden,
                                                         cfg.reg.head_dim)}


def _augment_view(key: jax.Array, images: jax.Array, cfg: SpinTrainConfig) -> jax.Array:
    """images uint8 [B, K, C, H, W, 3] -> same; one crop and jitter per (sample, camera)."""
    k_crop, k_jit = jax.random.split(key)
    sample_shape = (images.shape[0], 1, images.shape[2])
    images = augment.random_resized_crop(k_crop, images, cfg.crop_area, sample_shape=sample_shape)
    return augment.color_jitter(k_jit, images, cfg.brightness, cfg.contrast, sample_shape=sample_shape)


def trajectory_frames(reg: RegInputs, key: jax.Array, n_traj: int, traj_len: int) -> jax.Array:
    """int32 [n_traj, traj_len]: for random demos, the frames nearest the bank's resampling grid."""
    episodes = jax.random.randint(key, (n_traj,), 0, reg.ep_len.shape[0])  # [n]
    last = (reg.ep_len[episodes] - 1).astype(jnp.float32)  # [n]
    pos = jnp.linspace(0.0, 1.0, traj_len)[None, :] * last[:, None]  # [n, T]
    return reg.ep_start[episodes][:, None] + jnp.round(pos).astype(jnp.int32)


def make_spin_train_step(policy_cfg, cfg: SpinTrainConfig, optimizer: optim.GradientTransformation,
                         batch_size: int, mesh=None):
    """`step(params, opt_state, ds, text_emb [n_texts, Dl], reg: RegInputs, key) -> (params, opt_state, metrics)`.

    `params` as `init_params`; `ds` a normalised-action `WindowedDataset` on the device. With
    `mesh`, the sampled batch is split over its `data` axis (`sharding.constrain_batch`; under the
    ablation's `vmap` over runs the runs' axis stays whole).
    metrics: loss, bc_loss, one `<term>_loss` per computed regularizer (raw, unweighted), grad_norm.
    """
    sharding.check_batch(batch_size, mesh)
    rcfg = cfg.reg
    chunked = policy_cfg.action_horizon > 1  # targets [B, H, 7]; the regularizers still read first actions

    def step(params, opt_state, ds, text_emb, reg: RegInputs, key):
        k_batch, k_view_a, k_view_b, k_lang_a, k_lang_b, k_noise, k_traj, k_traj_lang = jax.random.split(key, 8)
        batch = sharding.constrain_batch(sample_batch(ds, k_batch, batch_size, policy_cfg.action_horizon), mesh)
        task = batch["task_id"]
        lang_a = text_emb[augment.paraphrase(k_lang_a, task, reg.text_table, reg.text_counts)]  # [B, Dl]
        view_a = _augment_view(k_view_a, batch["images"], cfg)
        targets = augment.action_noise(k_noise, batch["actions"], cfg.label_noise)  # [B, 7] or chunks [B, H, 7]
        if rcfg.use_infonce:
            lang_b = text_emb[augment.paraphrase(k_lang_b, task, reg.text_table, reg.text_counts)]
            view_b = _augment_view(k_view_b, batch["images"], cfg)
            demo = reg.frame_episode[batch["frame"]]  # [B]
            candidates = demo[:, None] != demo[None, :]  # [B, B]
        if cfg.uses_trajectories:
            frames = trajectory_frames(reg, k_traj, cfg.traj_batch, cfg.traj_len).reshape(-1)  # [n*T]
            windows = jnp.take(ds.window_idx, frames, axis=0)  # [n*T, K]
            traj_images = jnp.take(ds.images, windows, axis=0)  # [n*T, K, C, H, W, 3]
            traj_proprio = jnp.take(ds.proprio, windows, axis=0)  # [n*T, K, 8]
            traj_task = jnp.take(ds.task_id, frames, axis=0)
            traj_lang = text_emb[augment.paraphrase(k_traj_lang, traj_task, reg.text_table, reg.text_counts)]

        def loss(p):
            pol = p["policy"]
            pred_a, h_a = policy_lib.apply(pol, policy_cfg, view_a, batch["proprio"], lang_a, train=True,
                                           return_features=True, chunk=chunked)  # BC over the whole chunk
            bc, metrics = policy_lib.bc_loss(policy_cfg, pred_a, targets)
            terms = {}
            if rcfg.use_infonce:
                _, h_b = policy_lib.apply(pol, policy_cfg, view_b, batch["proprio"], lang_b, train=True,
                                          return_features=True)
                z_a = reg_lib.contrastive_head(p["contrastive"], h_a)
                z_b = reg_lib.contrastive_head(p["contrastive"], h_b)
                terms["infonce"] = reg_lib.info_nce(z_a, z_b, rcfg.temperature, symmetric=rcfg.symmetric_infonce,
                                                    candidates=candidates)
            if cfg.uses_trajectories:
                traj_pred = policy_lib.apply(pol, policy_cfg, traj_images, traj_proprio, traj_lang, train=True)
                traj_pred = traj_pred.reshape(cfg.traj_batch, cfg.traj_len, -1)  # [n, T, 7]
                if rcfg.use_consist:
                    terms["consist"] = reg_lib.consistency_loss(traj_pred, reg.basis)
                if rcfg.use_temporal:
                    terms["temporal"] = reg_lib.temporal_loss(traj_pred, reg.mean_velocity)
            weights = dict(zip(reg_lib.TERMS, reg.weights))
            total, reg_metrics = reg_lib.total_loss(bc, terms, rcfg, weights=weights)
            return total, {**{f"bc_{k}": v for k, v in metrics.items() if k != "loss"}, **reg_metrics}

        (value, metrics), grads = jax.value_and_grad(loss, has_aux=True)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optim.apply_updates(params, updates)
        return params, opt_state, dict(metrics, loss=value, grad_norm=optim.global_norm(grads))

    return step
