"""CLIP in JAX (arvla_jax/hf_clip.py) on a tiny random file in the Hugging Face naming, against a
float64 NumPy forward pass written here; the refusals of bad files; the frozen "clip_vit" backbone."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from safetensors.numpy import save_file

from arvla_jax import hf_clip, optim, policy
from arvla_jax.train import TrainConfig, make_optimizer
from envs.errors import ArvlaError

CFG = hf_clip.CLIPConfig.tiny()
ATOL = 1e-4  # float32 JAX against float64 NumPy


# ---------------------------------------------------------------------------------------------
# a tiny random CLIPModel file


def _tiny_weights(seed=0) -> dict:
    rng = np.random.default_rng(seed)
    weights = {}
    for key, shape in hf_clip.expected_shapes(CFG).items():
        if key.endswith(("layer_norm1.weight", "layer_norm2.weight", "layrnorm.weight", "layernorm.weight",
                         "final_layer_norm.weight")):
            value = 1.0 + 0.1 * rng.standard_normal(shape)
        else:  # weights, biases and embeddings alike: random, so every term shows in the output
            value = 0.2 * rng.standard_normal(shape)
        weights[key] = value.astype(np.float32)
    weights["logit_scale"] = np.asarray(np.log(1 / 0.07), np.float32)
    # a buffer older files hold: ignored
    weights["text_model.embeddings.position_ids"] = np.arange(CFG.context_length, dtype=np.int64)[None]
    return weights


def _write(directory, weights, heads=True):
    directory.mkdir(parents=True, exist_ok=True)
    save_file(weights, str(directory / "model.safetensors"))
    if heads:  # the head counts, as a Hugging Face repository's config.json holds them
        hf = {"vision_config": {"num_attention_heads": CFG.vision_heads},
              "text_config": {"num_attention_heads": CFG.text_heads}}
        (directory / "config.json").write_text(json.dumps(hf))
    return directory / "model.safetensors"


@pytest.fixture(scope="module")
def weights():
    return _tiny_weights()


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory, weights):
    return _write(tmp_path_factory.mktemp("clip"), weights)


@pytest.fixture(scope="module")
def loaded(clip_file):
    return hf_clip.load_clip(clip_file)


# ---------------------------------------------------------------------------------------------
# the float64 reference, straight from the torch-layout tensors


def _ln(x, w, prefix):
    mean = x.mean(-1, keepdims=True)
    var = ((x - mean) ** 2).mean(-1, keepdims=True)
    return (x - mean) / np.sqrt(var + 1e-5) * w[f"{prefix}.weight"] + w[f"{prefix}.bias"]


def _lin(x, w, prefix, bias=True):
    y = x @ w[f"{prefix}.weight"].T
    return y + w[f"{prefix}.bias"] if bias else y


def _ref_block(x, w, prefix, heads, causal):
    n, t, d = x.shape
    h = _ln(x, w, f"{prefix}.layer_norm1")
    q, k, v = (_lin(h, w, f"{prefix}.self_attn.{name}_proj").reshape(n, t, heads, d // heads) for name in "qkv")
    scores = np.einsum("nqhc,nkhc->nhqk", q, k) / np.sqrt(d // heads)
    if causal:
        scores = np.where(np.tril(np.ones((t, t), bool)), scores, -np.inf)
    probs = np.exp(scores - scores.max(-1, keepdims=True))
    probs /= probs.sum(-1, keepdims=True)
    mixed = np.einsum("nhqk,nkhc->nqhc", probs, v).reshape(n, t, d)
    x = x + _lin(mixed, w, f"{prefix}.self_attn.out_proj")
    h = _lin(_ln(x, w, f"{prefix}.layer_norm2"), w, f"{prefix}.mlp.fc1")
    return x + _lin(h / (1.0 + np.exp(-1.702 * h)), w, f"{prefix}.mlp.fc2")


def _ref_image(w, images_uint8):
    w = {k: np.asarray(v, np.float64) for k, v in w.items()}
    x = (images_uint8 / 255.0 - np.array(hf_clip.IMAGE_MEAN)) / np.array(hf_clip.IMAGE_STD)  # [N, S, S, 3]
    kernel, p, g = w["vision_model.embeddings.patch_embedding.weight"], CFG.patch_size, CFG.grid  # [D, 3, p, p]
    patches = [np.einsum("nhwc,dchw->nd", x[:, i * p:(i + 1) * p, j * p:(j + 1) * p], kernel)
               for i in range(g) for j in range(g)]
    cls = np.broadcast_to(w["vision_model.embeddings.class_embedding"], (len(x), CFG.vision_width))
    tokens = np.stack([cls] + patches, axis=1) + w["vision_model.embeddings.position_embedding.weight"]
    tokens = _ln(tokens, w, "vision_model.pre_layrnorm")
    for i in range(CFG.vision_layers):
        tokens = _ref_block(tokens, w, f"vision_model.encoder.layers.{i}", CFG.vision_heads, causal=False)
    return _lin(_ln(tokens[:, 0], w, "vision_model.post_layernorm"), w, "visual_projection", bias=False)


def _ref_text(w, ids):
    w = {k: np.asarray(v, np.float64) for k, v in w.items()}
    x = w["text_model.embeddings.token_embedding.weight"][ids]
    x = x + w["text_model.embeddings.position_embedding.weight"][:ids.shape[1]]
    for i in range(CFG.text_layers):
        x = _ref_block(x, w, f"text_model.encoder.layers.{i}", CFG.text_heads, causal=True)
    x = _ln(x, w, "text_model.final_layer_norm")
    eos = [list(row).index(CFG.vocab_size - 1) for row in ids]  # the first end-of-text token
    return _lin(x[np.arange(len(ids)), eos], w, "text_projection", bias=False)


def _images(n, height, width, seed=1):
    return np.random.default_rng(seed).integers(0, 256, (n, height, width, 3), dtype=np.uint8)


def _token_ids():
    eot = CFG.vocab_size - 1
    rng = np.random.default_rng(2)
    ids = rng.integers(1, eot, (4, 10))
    ids[0, 5:] = 0  # EOT then zero padding (OpenAI's tokeniser)
    ids[0, 4] = eot
    ids[1, 7:] = eot  # padded with EOT itself (Hugging Face's)
    ids[2, 9] = eot  # no padding
    ids[3, 1], ids[3, 2:] = eot, 0  # one token of text
    return ids


# ---------------------------------------------------------------------------------------------
# tests


def test_load_infers_the_config_and_gives_nn_layouts(loaded, clip_file, tmp_path, weights):
    params, cfg = loaded
    assert cfg == CFG == hf_clip.read_config(str(clip_file))
    vision, text = params["vision"], params["text"]
    assert vision["patch"]["w"].shape == (8 * 8 * 3, 32) and vision["pos"].shape == (17, 32)
    assert len(vision["layers"]) == 2 and vision["layers"][0]["attn"]["query"]["w"].shape == (32, 32)
    assert vision["proj"]["w"].shape == (32, 16) and "b" not in vision["proj"]
    assert text["token"].shape == (100, 32) and text["pos"].shape == (16, 32) and text["proj"]["w"].shape == (32, 16)
    np.testing.assert_allclose(float(params["logit_scale"]), np.log(1 / 0.07), rtol=1e-6)
    # without a config.json the heads are OpenAI's 64 wide (at least one); text=False skips the text tower
    bare = _write(tmp_path / "bare", weights, heads=False)
    assert hf_clip.read_config(str(bare)).vision_heads == 1
    vision_only, _ = hf_clip.load_clip(bare, CFG, text=False)
    assert set(vision_only) == {"vision"}


def test_encode_image_matches_the_numpy_reference(loaded, weights):
    params, cfg = loaded
    images = _images(3, 32, 32)
    emb = jax.jit(hf_clip.encode_image, static_argnums=1)(params, cfg, jnp.asarray(images))
    assert emb.shape == (3, 16) and emb.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(emb), _ref_image(weights, images), atol=ATOL, rtol=0)
    # a wider image is cropped to its centre square
    wide = np.concatenate([_images(3, 32, 8, seed=5), images, _images(3, 32, 8, seed=6)], axis=2)  # [3, 32, 48, 3]
    np.testing.assert_allclose(hf_clip.encode_image(params, cfg, jnp.asarray(wide)), emb, atol=1e-5)
    # resizing a flat colour keeps it: the normalisation of that colour, exactly
    flat = np.full((1, 64, 64, 3), (200, 30, 120), np.uint8)
    expected = (np.array([200, 30, 120]) / 255.0 - np.array(hf_clip.IMAGE_MEAN)) / np.array(hf_clip.IMAGE_STD)
    np.testing.assert_allclose(hf_clip.preprocess(cfg, jnp.asarray(flat))[0, 5, 7], expected, atol=1e-5)
    assert hf_clip.preprocess(cfg, jnp.asarray(flat)).shape == (1, 32, 32, 3)


def test_encode_text_matches_the_numpy_reference_and_pools_at_the_first_eot(loaded, weights):
    params, cfg = loaded
    ids = _token_ids()
    emb = jax.jit(hf_clip.encode_text, static_argnums=1)(params, cfg, jnp.asarray(ids, jnp.int32))
    assert emb.shape == (4, 16) and emb.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(emb), _ref_text(weights, ids), atol=ATOL, rtol=0)
    # what follows the end-of-text token changes nothing (causal mask); an explicit eos id pools the same
    other = ids.copy()
    other[0, 5:] = 7
    np.testing.assert_allclose(hf_clip.encode_text(params, cfg, jnp.asarray(other))[0], emb[0], atol=1e-5)
    by_id = hf_clip.encode_text(params, dataclasses.replace(cfg, eos_token_id=cfg.vocab_size - 1), jnp.asarray(ids))
    np.testing.assert_allclose(by_id, emb, atol=1e-5)
    with pytest.raises(ArvlaError, match=r"1 <= T <= 16.*\(4, 17\)"):
        hf_clip.encode_text(params, cfg, jnp.zeros((4, 17), jnp.int32))
    with pytest.raises(ArvlaError, match=r"uint8 images \[N, H, W, 3\].*float32"):
        hf_clip.encode_image(params, cfg, jnp.zeros((1, 32, 32, 3)))


def test_files_with_a_missing_or_misshaped_key_are_refused_by_name(tmp_path, weights):
    missing = {k: v for k, v in weights.items() if k != "vision_model.encoder.layers.1.mlp.fc2.bias"}
    with pytest.raises(ArvlaError, match=r"lack the key 'vision_model\.encoder\.layers\.1\.mlp\.fc2\.bias' "
                                         r"\(expected shape \(32,\)\)"):
        hf_clip.load_clip(_write(tmp_path / "missing", missing))
    bad = dict(weights, **{"text_projection.weight": np.zeros((16, 31), np.float32)})
    with pytest.raises(ArvlaError, match=r"'text_projection\.weight' has shape \(16, 31\), expected \(16, 32\)"):
        hf_clip.load_clip(_write(tmp_path / "bad", bad))
    no_patch = {k: v for k, v in weights.items() if "patch_embedding" not in k}
    with pytest.raises(ArvlaError, match=r"'vision_model\.embeddings\.patch_embedding\.weight'.*missing"):
        hf_clip.load_clip(_write(tmp_path / "no_patch", no_patch))
    wider = dataclasses.replace(CFG, projection_dim=8)  # a given config the file does not match
    with pytest.raises(ArvlaError, match=r"'visual_projection\.weight' has shape \(16, 32\), expected \(8, 32\)"):
        hf_clip.load_clip(_write(tmp_path / "ok", weights), wider)
    with pytest.raises(ArvlaError, match="no such file"):
        hf_clip.load_clip(tmp_path / "absent.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ArvlaError, match="not a readable safetensors file"):
        hf_clip.load_clip(tmp_path / "junk.safetensors")


def test_policy_config_names_clip_weights_when_it_is_missing(tmp_path):
    with pytest.raises(ArvlaError, match=r"vision_backbone='clip_vit' needs clip_weights"):
        dataclasses.replace(policy.ARVLATConfig.tiny(), vision_backbone="clip_vit")
    with pytest.raises(ArvlaError, match=r"clip_weights='.*nowhere\.safetensors': no such file"):
        dataclasses.replace(policy.ARVLATConfig.tiny(), vision_backbone="clip_vit",
                            clip_weights=str(tmp_path / "nowhere.safetensors"))


def test_clip_vit_policy_trains_its_projections_and_not_the_tower(clip_file, loaded):
    cfg = dataclasses.replace(policy.ARVLATConfig.tiny(), vision_backbone="clip_vit", clip_weights=str(clip_file))
    params = policy.init(jax.random.key(0), cfg)
    clip_params, clip_cfg = loaded
    tower = params["vision"]["frozen"]
    assert set(tower) == {"vision"}
    for got, want in zip(jax.tree.leaves(tower), jax.tree.leaves(clip_params["vision"])):
        np.testing.assert_array_equal(got, want)
    rng = np.random.default_rng(3)
    batch, s = 2, cfg.image_size  # 64-pixel frames, resized to the tower's 32
    images = jnp.asarray(rng.integers(0, 256, (batch, cfg.n_frames, cfg.n_cameras, s, s, 3), dtype=np.uint8))
    proprio = jnp.asarray(rng.standard_normal((batch, cfg.n_frames, cfg.proprio_dim)), jnp.float32)
    lang = jnp.asarray(rng.standard_normal((batch, cfg.lang_dim)), jnp.float32)
    target = jnp.asarray(rng.uniform(-0.8, 0.8, (batch, 7)), jnp.float32)

    features = policy.encode_images(params, cfg, images)  # [B, K, C*Dv]
    emb = hf_clip.encode_image(clip_params, clip_cfg, images[:, :, 1].reshape(-1, s, s, 3))
    emb = emb / jnp.linalg.norm(emb, axis=-1, keepdims=True)
    by_hand = emb @ params["vision"]["cameras"][1]["proj"]["w"] + params["vision"]["cameras"][1]["proj"]["b"]
    np.testing.assert_allclose(features[:, :, cfg.vision_dim:].reshape(-1, cfg.vision_dim), by_hand, atol=1e-5)

    grad_fn = jax.jit(jax.value_and_grad(lambda p: policy.loss_fn(p, cfg, images, proprio, lang, target)[0]))
    loss, grads = grad_fn(params)
    assert np.isfinite(float(loss))
    tower_grads = jax.tree.leaves(grads["vision"]["frozen"])
    assert tower_grads and all(not np.any(np.asarray(g)) for g in tower_grads)  # exactly zero
    for cam in grads["vision"]["cameras"]:
        assert float(jnp.abs(cam["proj"]["w"]).max()) > 0.0
    assert float(jnp.abs(grads["vision_lang"]["w"]).max()) > 0.0
    # one step of the trainer's optimizer (AdamW with weight decay, optim.decay_mask): the tower is
    # bit for bit as loaded, the projections moved
    optimizer = make_optimizer(TrainConfig(weight_decay=0.1, warmup_steps=1))
    stepped, opt_state = params, optimizer.init(params)
    for _ in range(2):  # the warm-up's first rate is 0
        updates, opt_state = optimizer.update(grads, opt_state, stepped)
        stepped = optim.apply_updates(stepped, updates)
    for got, want in zip(jax.tree.leaves(stepped["vision"]["frozen"]), jax.tree.leaves(clip_params["vision"])):
        np.testing.assert_array_equal(got, want)
    assert float(jnp.abs(stepped["vision"]["cameras"][0]["proj"]["w"] - params["vision"]["cameras"][0]["proj"]["w"]).max()) > 0
