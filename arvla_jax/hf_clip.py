"""CLIP (Radford et al., 2021) in pure JAX: the ViT image tower and the text tower, read from a
local safetensors file in the Hugging Face `CLIPModel` naming.

The file is what `transformers` saves for a CLIPModel (or a CLIPVisionModelWithProjection, when
only the image tower is asked for): `vision_model.embeddings.{class_embedding,
patch_embedding.weight, position_embedding.weight}`, `vision_model.pre_layrnorm.*` (sic),
`vision_model.encoder.layers.{i}.{self_attn.{q,k,v,out}_proj, layer_norm1, layer_norm2,
mlp.fc1, mlp.fc2}.*`, `vision_model.post_layernorm.*`, `visual_projection.weight`, and the text
side's `text_model.embeddings.{token,position}_embedding.weight`, `text_model.encoder.layers.{i}...`,
`text_model.final_layer_norm.*`, `text_projection.weight`, plus the scalar `logit_scale` (read if
present; neither encoder uses it). Extra keys (older files' `position_ids` buffers) are ignored.
Every key is checked against the shape the config implies before a tensor is read, and a missing
or mis-shaped one is refused by name. Nothing of torch or transformers is imported: numpy and
safetensors read the file, JAX runs it, `nn.py`'s layer norm, attention and MLP do the work. (The
module is named for the file naming it reads: a name starting with `cli` would sit, by
tests/test_layout.py's prefix rule, in the `arvla_jax.cli` command layer.)

Forward, both towers pre-LN transformers (LayerNorm eps 1e-5, attention logits scaled by
1/sqrt(head width), quick_gelu(x) = x sigmoid(1.702 x) in the MLPs):

    image uint8 [N, H, W, 3] -> centre square, bicubic resize to S, clip to [0, 1],
        (x - mean) / std  with CLIP's mean (0.48145466, 0.4578275, 0.40821073),
                          std (0.26862954, 0.26130258, 0.27577711)           [N, S, S, 3]
    x = [cls; patches(x) W_patch] + pos_emb          (S/p)^2 + 1 tokens      [N, 1+g^2, D]
    x = LN_pre(x);  L x { x += Attn(LN1(x));  x += MLP(LN2(x)) }
    image_embed = LN_post(x[:, 0]) W_visual          (no bias)               [N, proj]

    token ids [N, T], T <= 77:
    x = tok_emb[ids] + pos_emb[:T];  L x { x += CausalAttn(LN1(x));  x += MLP(LN2(x)) }
    x = LN_final(x);  text_embed = x[n, eos_n] W_text   (no bias)            [N, proj]

The text feature is read at the end-of-text token: the position of the row's highest token id,
which is the first `<|endoftext|>` (49407, the vocabulary's last id) in OpenAI's tokenisation,
or with `eos_token_id` set the first position of that id. Under the causal mask nothing after it
changes it, so padding needs no mask. The embeddings come back unnormalised, as
`CLIPModel.get_image_features` / `get_text_features` return them; CLIP compares them by cosine.
CLIP's own preprocessing resizes the short side with PIL's bicubic filter and then crops the
centre; here the centre square is taken first and `jax.image.resize` (antialiased bicubic) does
the resize, which differs from PIL's by interpolation rounding only.

The attention-head count is not in the tensor shapes: it comes from a `config.json` beside the
file (the Hugging Face layout: `vision_config` / `text_config.num_attention_heads`), else from
OpenAI's 64-wide heads (width / 64: 12 for ViT-B/32's 768, 8 for its text tower's 512).

Weights: no PyPI package ships CLIP ViT-B/32 weights (checked 2026-12-24: `openai-clip` 1.0.1 is
OpenAI's code, which downloads `ViT-B-32.pt` at run time; `cinemaclip` 0.0.3 is a 32 kB wheel of
a fine-tune's code; no package named after `clip-vit-base-patch32` exists; a 605 MB float32 file
is also over PyPI's default upload limit). Bring the file yourself, e.g. `model.safetensors` of
the Hugging Face repository `openai/clip-vit-base-patch32`, and name it in `load_clip` or in the
policy's `clip_weights`. The tests check this port against a float64 NumPy forward pass on a
tiny random file, not against OpenAI's weights.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from safetensors import safe_open

from arvla_jax import nn
from envs.errors import ArvlaError

IMAGE_MEAN = (0.48145466, 0.4578275, 0.40821073)  # CLIP's per-channel RGB mean, pixels in [0, 1]
IMAGE_STD = (0.26862954, 0.26130258, 0.27577711)  # CLIP's per-channel RGB std
HEAD_WIDTH = 64  # OpenAI's attention-head width, for files without a config.json


@dataclasses.dataclass(frozen=True)
class CLIPConfig:
    image_size: int = 224  # S, square input of the image tower, pixels
    patch_size: int = 32  # p, pixels per patch side (a stride-p p x p conv without bias)
    vision_width: int = 768  # D of the image tower
    vision_layers: int = 12  # transformer blocks of the image tower
    vision_heads: int = 12  # attention heads of the image tower
    vision_mlp: int = 3072  # MLP hidden width of the image tower (4 D)
    text_width: int = 512  # D of the text tower
    text_layers: int = 12  # transformer blocks of the text tower
    text_heads: int = 8  # attention heads of the text tower
    text_mlp: int = 2048  # MLP hidden width of the text tower (4 D)
    context_length: int = 77  # text positions (longest token sequence)
    vocab_size: int = 49408  # BPE vocabulary of the text tower
    projection_dim: int = 512  # shared embedding size of both projections
    ln_eps: float = 1e-5  # LayerNorm epsilon of every norm
    eos_token_id: int | None = None  # None: pool at the highest id (OpenAI's EOT 49407); else this id's first position

    def __post_init__(self):
        if self.image_size % self.patch_size:
            raise ArvlaError(f"image_size {self.image_size} must be a multiple of patch_size {self.patch_size}")
        for tower in ("vision", "text"):
            width, heads = getattr(self, f"{tower}_width"), getattr(self, f"{tower}_heads")
            if heads < 1 or width % heads:
                raise ArvlaError(f"{tower}_width {width} must be divisible by {tower}_heads {heads} (>= 1)")

    @classmethod
    def tiny(cls) -> "CLIPConfig":
        """A CPU-sized CLIP for tests: 32-pixel images in 8-pixel patches, 32-wide towers."""
        return cls(image_size=32, patch_size=8, vision_width=32, vision_layers=2, vision_heads=2, vision_mlp=128,
                   text_width=32, text_layers=2, text_heads=2, text_mlp=128, context_length=16, vocab_size=100,
                   projection_dim=16)

    @property
    def grid(self) -> int:
        """Patches per image side, S / p."""
        return self.image_size // self.patch_size


# ---------------------------------------------------------------------------------------------
# the file: expected shapes, header, config inference


def _block_shapes(prefix: str, width: int, mlp: int) -> dict[str, tuple[int, ...]]:
    shapes = {}
    for proj in ("q_proj", "k_proj", "v_proj", "out_proj"):
        shapes[f"{prefix}.self_attn.{proj}.weight"] = (width, width)  # torch Linear: [out, in]
        shapes[f"{prefix}.self_attn.{proj}.bias"] = (width,)
    for norm in ("layer_norm1", "layer_norm2"):
        shapes[f"{prefix}.{norm}.weight"] = shapes[f"{prefix}.{norm}.bias"] = (width,)
    shapes.update({f"{prefix}.mlp.fc1.weight": (mlp, width), f"{prefix}.mlp.fc1.bias": (mlp,),
                   f"{prefix}.mlp.fc2.weight": (width, mlp), f"{prefix}.mlp.fc2.bias": (width,)})
    return shapes


def expected_shapes(cfg: CLIPConfig, *, text: bool = True) -> dict[str, tuple[int, ...]]:
    """`{key: shape}` of every tensor the towers read (the text tower's only with `text=True`)."""
    d, p = cfg.vision_width, cfg.patch_size
    shapes = {"vision_model.embeddings.class_embedding": (d,),
              "vision_model.embeddings.patch_embedding.weight": (d, 3, p, p),  # OIHW
              "vision_model.embeddings.position_embedding.weight": (cfg.grid ** 2 + 1, d),
              "vision_model.pre_layrnorm.weight": (d,), "vision_model.pre_layrnorm.bias": (d,)}
    for i in range(cfg.vision_layers):
        shapes.update(_block_shapes(f"vision_model.encoder.layers.{i}", d, cfg.vision_mlp))
    shapes.update({"vision_model.post_layernorm.weight": (d,), "vision_model.post_layernorm.bias": (d,),
                   "visual_projection.weight": (cfg.projection_dim, d)})
    if text:
        d = cfg.text_width
        shapes.update({"text_model.embeddings.token_embedding.weight": (cfg.vocab_size, d),
                       "text_model.embeddings.position_embedding.weight": (cfg.context_length, d)})
        for i in range(cfg.text_layers):
            shapes.update(_block_shapes(f"text_model.encoder.layers.{i}", d, cfg.text_mlp))
        shapes.update({"text_model.final_layer_norm.weight": (d,), "text_model.final_layer_norm.bias": (d,),
                       "text_projection.weight": (cfg.projection_dim, d)})
    return shapes


def _read_header(path) -> dict[str, tuple[int, ...]]:
    """`{key: shape}` of the file, without reading any tensor."""
    path = Path(path)
    if not path.is_file():
        raise ArvlaError(f"CLIP weights {str(path)!r}: no such file (a safetensors file in the CLIPModel naming)")
    try:
        with safe_open(str(path), framework="np") as f:
            return {key: tuple(f.get_slice(key).get_shape()) for key in f.keys()}
    except Exception as err:  # safetensors raises its own errors on a corrupt header
        raise ArvlaError(f"CLIP weights {str(path)!r} are not a readable safetensors file: {err}") from None


def _shape_of(header: dict, key: str, ndim: int) -> tuple[int, ...]:
    shape = header.get(key)
    if shape is None or len(shape) != ndim:
        found = "missing" if shape is None else f"shape {shape}"
        raise ArvlaError(f"CLIP weights: key {key!r} must be a {ndim}-D tensor; found {found}")
    return shape


def _n_layers(header: dict, tower: str) -> int:
    prefix = f"{tower}.encoder.layers."
    return 1 + max((int(k[len(prefix):].split(".")[0]) for k in header if k.startswith(prefix)), default=-1)


def _hf_config(path: Path) -> dict:
    side = path.parent / "config.json"
    if not side.is_file():
        return {}
    with open(side) as f:
        return json.load(f)


def _infer_config(header: dict, hf: dict) -> CLIPConfig:
    d, _, p, _ = _shape_of(header, "vision_model.embeddings.patch_embedding.weight", 4)
    n_pos, _ = _shape_of(header, "vision_model.embeddings.position_embedding.weight", 2)
    vis_hf, txt_hf = hf.get("vision_config", {}), hf.get("text_config", {})
    fields = dict(image_size=p * math.isqrt(n_pos - 1), patch_size=p, vision_width=d,
                  vision_layers=_n_layers(header, "vision_model"),
                  vision_heads=vis_hf.get("num_attention_heads", max(d // HEAD_WIDTH, 1)),
                  vision_mlp=_shape_of(header, "vision_model.encoder.layers.0.mlp.fc1.weight", 2)[0],
                  projection_dim=_shape_of(header, "visual_projection.weight", 2)[0],
                  ln_eps=float(vis_hf.get("layer_norm_eps", CLIPConfig.ln_eps)))
    if "text_model.embeddings.token_embedding.weight" in header:
        vocab, dt = _shape_of(header, "text_model.embeddings.token_embedding.weight", 2)
        fields.update(vocab_size=vocab, text_width=dt, text_layers=_n_layers(header, "text_model"),
                      text_heads=txt_hf.get("num_attention_heads", max(dt // HEAD_WIDTH, 1)),
                      text_mlp=_shape_of(header, "text_model.encoder.layers.0.mlp.fc1.weight", 2)[0],
                      context_length=_shape_of(header, "text_model.embeddings.position_embedding.weight", 2)[0])
    return CLIPConfig(**fields)


@functools.lru_cache(maxsize=8)
def read_config(path: str) -> CLIPConfig:
    """The config of the file at `path`, from its tensor shapes (and a `config.json` beside it for
    the head counts); reads the header only, and once per path."""
    return _infer_config(_read_header(path), _hf_config(Path(path)))


def _check(header: dict, expected: dict, path) -> None:
    for key, shape in expected.items():
        if key not in header:
            raise ArvlaError(f"CLIP weights {str(path)!r} lack the key {key!r} (expected shape {shape}); "
                             f"is this a CLIPModel file in the Hugging Face naming?")
        if header[key] != shape:
            raise ArvlaError(f"CLIP weights {str(path)!r}: key {key!r} has shape {header[key]}, expected {shape}")


# ---------------------------------------------------------------------------------------------
# loading: torch layouts to nn.py's


def _dense(w: dict, name: str, bias: bool = True) -> dict:
    out = {"w": jnp.asarray(w[f"{name}.weight"].T)}  # torch [out, in] -> [in, out]
    if bias:
        out["b"] = jnp.asarray(w[f"{name}.bias"])
    return out


def _norm(w: dict, name: str) -> dict:
    return {"scale": jnp.asarray(w[f"{name}.weight"]), "bias": jnp.asarray(w[f"{name}.bias"])}


def _blocks(w: dict, tower: str, n_layers: int) -> list:
    blocks = []
    for i in range(n_layers):
        p = f"{tower}.encoder.layers.{i}"
        attn = {role: _dense(w, f"{p}.self_attn.{name}")
                for role, name in (("query", "q_proj"), ("key", "k_proj"), ("value", "v_proj"), ("out", "out_proj"))}
        blocks.append({"norm1": _norm(w, f"{p}.layer_norm1"), "attn": attn, "norm2": _norm(w, f"{p}.layer_norm2"),
                       "mlp": {"layers": [_dense(w, f"{p}.mlp.fc1"), _dense(w, f"{p}.mlp.fc2")]}})
    return blocks


def load_clip(path, cfg: CLIPConfig | None = None, *, text: bool = True) -> tuple[dict, CLIPConfig]:
    """`(params, cfg)` from the safetensors file at `path`: float32 `{"vision": ..., "text": ...,
    "logit_scale": []}`; with `text=False` only `"vision"`, and `"logit_scale"` where the file has it.

    `cfg` defaults to the one the file's shapes imply (`read_config`); given, the file must match
    it. Every tensor the towers read is checked first: a missing or mis-shaped key raises
    ArvlaError naming the key, the expected and the found shape.
    """
    header = _read_header(path)
    cfg = _infer_config(header, _hf_config(Path(path))) if cfg is None else cfg
    expected = expected_shapes(cfg, text=text)
    _check(header, expected, path)
    with safe_open(str(path), framework="np") as f:
        wanted = list(expected) + (["logit_scale"] if text and "logit_scale" in header else [])
        w = {key: np.asarray(f.get_tensor(key), np.float32) for key in wanted}
    patch = w["vision_model.embeddings.patch_embedding.weight"]  # [D, 3, p, p]
    vision = {"class_emb": jnp.asarray(w["vision_model.embeddings.class_embedding"]),
              "patch": {"w": jnp.asarray(patch.transpose(2, 3, 1, 0).reshape(-1, patch.shape[0]))},  # [p*p*3, D]
              "pos": jnp.asarray(w["vision_model.embeddings.position_embedding.weight"]),
              "pre_norm": _norm(w, "vision_model.pre_layrnorm"),
              "layers": _blocks(w, "vision_model", cfg.vision_layers),
              "post_norm": _norm(w, "vision_model.post_layernorm"),
              "proj": _dense(w, "visual_projection", bias=False)}
    params = {"vision": vision}
    if text:
        params["text"] = {"token": jnp.asarray(w["text_model.embeddings.token_embedding.weight"]),
                          "pos": jnp.asarray(w["text_model.embeddings.position_embedding.weight"]),
                          "layers": _blocks(w, "text_model", cfg.text_layers),
                          "final_norm": _norm(w, "text_model.final_layer_norm"),
                          "proj": _dense(w, "text_projection", bias=False)}
    if "logit_scale" in w:
        params["logit_scale"] = jnp.asarray(w["logit_scale"]).reshape(())
    return params, cfg


# ---------------------------------------------------------------------------------------------
# forward


def quick_gelu(x: jax.Array) -> jax.Array:
    """CLIP's GELU approximation, x sigmoid(1.702 x)."""
    return x * jax.nn.sigmoid(1.702 * x)


def _block(p: dict, x: jax.Array, n_heads: int, eps: float, mask=None) -> jax.Array:
    """One pre-LN block: `x [N, T, D] -> [N, T, D]`."""
    x = x + nn.self_attention(p["attn"], nn.layer_norm(p["norm1"], x, eps), n_heads, mask=mask)
    return x + nn.mlp(p["mlp"], nn.layer_norm(p["norm2"], x, eps), activation=quick_gelu)


def preprocess(cfg: CLIPConfig, images: jax.Array) -> jax.Array:
    """uint8 `[N, H, W, 3]` -> CLIP-normalised float32 `[N, S, S, 3]`: the centre square, resized."""
    n, height, width, _ = images.shape
    side = min(height, width)
    top, left = (height - side) // 2, (width - side) // 2
    x = images[:, top:top + side, left:left + side].astype(jnp.float32) / 255.0  # [N, side, side, 3]
    size = cfg.image_size
    if side != size:
        x = jnp.clip(jax.image.resize(x, (n, size, size, 3), method="bicubic"), 0.0, 1.0)  # PIL saturates too
    return (x - jnp.asarray(IMAGE_MEAN)) / jnp.asarray(IMAGE_STD)


def encode_image(params: dict, cfg: CLIPConfig, images: jax.Array) -> jax.Array:
    """Projected image embeddings float32 `[N, projection_dim]` of uint8 images `[N, H, W, 3]`
    (any size: the centre square is resized to `cfg.image_size`)."""
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != jnp.uint8:
        raise ArvlaError(f"encode_image needs uint8 images [N, H, W, 3]; got shape {tuple(images.shape)} "
                         f"dtype {images.dtype}")
    vis, g, p = params["vision"], cfg.grid, cfg.patch_size
    x = preprocess(cfg, images)  # [N, S, S, 3]
    n = x.shape[0]
    patches = x.reshape(n, g, p, g, p, 3).transpose(0, 1, 3, 2, 4, 5).reshape(n, g * g, p * p * 3)
    tokens = nn.linear(vis["patch"], patches)  # [N, g*g, D], row-major over the patch grid
    cls = jnp.broadcast_to(vis["class_emb"], (n, 1, cfg.vision_width))
    x = jnp.concatenate([cls, tokens], axis=1) + vis["pos"]  # [N, 1+g*g, D]
    x = nn.layer_norm(vis["pre_norm"], x, cfg.ln_eps)
    for layer in vis["layers"]:  # separate weights, unrolled at trace time
        x = _block(layer, x, cfg.vision_heads, cfg.ln_eps)
    return nn.linear(vis["proj"], nn.layer_norm(vis["post_norm"], x[:, 0], cfg.ln_eps))  # [N, proj]


def encode_text(params: dict, cfg: CLIPConfig, token_ids: jax.Array) -> jax.Array:
    """Projected text embeddings float32 `[N, projection_dim]` of BPE token ids int `[N, T]`,
    T <= context_length, each row holding its end-of-text token (see the module docstring)."""
    if token_ids.ndim != 2 or not 1 <= token_ids.shape[1] <= cfg.context_length:
        raise ArvlaError(f"encode_text needs token ids [N, T] with 1 <= T <= {cfg.context_length}; "
                         f"got shape {tuple(token_ids.shape)}")
    txt, length = params["text"], token_ids.shape[1]
    x = txt["token"][token_ids] + txt["pos"][:length]  # [N, T, D]
    causal = jnp.tril(jnp.ones((length, length), bool))  # query t sees keys 0..t
    for layer in txt["layers"]:
        x = _block(layer, x, cfg.text_heads, cfg.ln_eps, mask=causal)
    x = nn.layer_norm(txt["final_norm"], x, cfg.ln_eps)
    marks = token_ids if cfg.eos_token_id is None else (token_ids == cfg.eos_token_id)
    eos = jnp.argmax(marks, axis=-1)  # the first maximum: the first EOT
    return nn.linear(txt["proj"], x[jnp.arange(x.shape[0]), eos])  # [N, proj]
