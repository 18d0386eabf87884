"""Augmentations that make SpinVLA's positive pairs (paper §3.3, appendix B.3), on the device.

Every function takes an explicit key and traces under `jit` and `vmap`; strengths and sizes are
Python floats (static). Images are uint8 `[..., H, W, 3]` in and out; each image (each index of
the leading axes) draws its own parameters unless `sample_shape` says otherwise, e.g.
`sample_shape=(B, 1, 1)` for `[B, K, C, H, W, 3]` windows gives every frame and camera of a
sample the same crop, so a window stays temporally coherent.

Paper values are the defaults: crops keeping 90% of the area, brightness and contrast jitter of
0.2, Gaussian action-label noise of std 0.01. Language augmentation picks one of several
precomputed paraphrases per instruction: the texts are embedded once on the host
(`paraphrase_table` then an instruction encoder), and `paraphrase` only draws row indices::

    texts, table, counts = paraphrase_table(instructions)
    text_emb = jnp.asarray(encoder.encode(texts))       # [n_texts, Dl], host, once
    lang_emb = text_emb[paraphrase(key, task_ids, table, counts)]   # [B, Dl], in the jitted step
"""

from __future__ import annotations

import math
from typing import Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.errors import ArvlaError
from envs.libero.tasks.paraphrases import TRAIN

# Luma weights (ITU-R BT.601) for the grey level that contrast jitter blends towards.
_LUMA = (0.299, 0.587, 0.114)


class CropBox(NamedTuple):
    """A crop window in source pixels (continuous; pixel centres at integer coordinates + 0.5)."""

    top: jax.Array  # float32 [...], distance from the top edge to the window's top edge
    left: jax.Array  # float32 [...], distance from the left edge to the window's left edge
    height: jax.Array  # float32 [...], window height
    width: jax.Array  # float32 [...], window width


def _check_images(images) -> tuple[int, int]:
    shape = jnp.shape(images)
    if len(shape) < 3 or shape[-1] != 3:
        raise ArvlaError(f"images must be uint8 [..., H, W, 3]; got shape {tuple(shape)}")
    if jnp.asarray(images).dtype != jnp.uint8:
        raise ArvlaError(f"images must be uint8 (0..255); got dtype {jnp.asarray(images).dtype}")
    return shape[-3], shape[-2]


def _leading(images, sample_shape) -> tuple[int, ...]:
    leading = tuple(jnp.shape(images)[:-3])
    if sample_shape is None:
        return leading
    sample_shape = tuple(sample_shape)
    try:
        if np.broadcast_shapes(sample_shape, leading) != leading:
            raise ValueError
    except ValueError:
        raise ArvlaError(
            f"sample_shape {sample_shape} must broadcast to the images' leading shape {leading}"
        ) from None
    return sample_shape


def _to_uint8(x: jax.Array) -> jax.Array:
    return jnp.clip(jnp.round(x), 0.0, 255.0).astype(jnp.uint8)


# ---------------------------------------------------------------------------------------------
# random resized crop


def sample_crop_box(key: jax.Array, shape: Sequence[int], height: int, width: int, area: float = 0.9) -> CropBox:
    """Crop windows keeping `area` of an `height x width` image with its aspect ratio.

    The window is `sqrt(area) * height` by `sqrt(area) * width` (sub-pixel sizes allowed), its
    top-left corner uniform over every position that keeps it inside the image. Arrays `[shape]`.
    """
    if not 0.0 < area <= 1.0:
        raise ArvlaError(f"crop area must be in (0, 1], got {area}")
    shape = tuple(shape)
    side = math.sqrt(area)
    crop_h, crop_w = side * height, side * width
    k_top, k_left = jax.random.split(key)
    top = jax.random.uniform(k_top, shape, jnp.float32) * (height - crop_h)
    left = jax.random.uniform(k_left, shape, jnp.float32) * (width - crop_w)
    return CropBox(top, left, jnp.full(shape, crop_h, jnp.float32), jnp.full(shape, crop_w, jnp.float32))


def _sample_coords(start, extent, n_out: int, n_src: int):
    """Source coordinates of `n_out` output pixel centres spread over `[start, start + extent]`."""
    centres = (jnp.arange(n_out, dtype=jnp.float32) + 0.5) * (extent / n_out)  # [n_out]
    coords = jnp.clip(start + centres - 0.5, 0.0, n_src - 1.0)
    low = jnp.floor(coords)
    frac = coords - low
    low = low.astype(jnp.int32)
    return low, jnp.minimum(low + 1, n_src - 1), frac


def _crop_one(image, top, left, crop_h, crop_w):
    """uint8 `[H, W, 3]` -> float32 `[H, W, 3]`: bilinear resample of one window (separable)."""
    height, width, _ = image.shape
    y0, y1, wy = _sample_coords(top, crop_h, height, height)
    x0, x1, wx = _sample_coords(left, crop_w, width, width)
    img = image.astype(jnp.float32)
    rows = img[y0] * (1.0 - wy)[:, None, None] + img[y1] * wy[:, None, None]  # [H, W, 3]
    return rows[:, x0] * (1.0 - wx)[None, :, None] + rows[:, x1] * wx[None, :, None]  # [H, W, 3]


def crop_and_resize(images: jax.Array, box: CropBox) -> jax.Array:
    """Cut `box` out of each image and resize it back to `H x W` (bilinear), uint8 in and out.

    images: uint8 `[..., H, W, 3]`; box: fields broadcastable to the leading shape `[...]`.
    Output pixel (i, j) samples the source at `top + (i + 0.5) * height / H - 0.5` (and likewise
    for columns), clamped to the image, then rounds to the nearest integer. A full-image box
    (`top = left = 0`, `height = H`, `width = W`) returns the input exactly.
    """
    height, width = _check_images(images)
    leading = tuple(jnp.shape(images)[:-3])
    flat = jnp.reshape(images, (-1, height, width, 3))
    fields = [jnp.broadcast_to(jnp.asarray(f, jnp.float32), leading).reshape(-1) for f in box]
    out = jax.vmap(_crop_one)(flat, *fields)  # [N, H, W, 3]
    return _to_uint8(out).reshape(jnp.shape(images))


def random_resized_crop(
    key: jax.Array, images: jax.Array, area: float = 0.9, *, sample_shape: Sequence[int] | None = None
) -> jax.Array:
    """A random crop keeping `area` of each image (aspect kept), resized back: uint8 `[..., H, W, 3]`.

    `sample_shape` (default: the leading shape) is the shape of independent crops; it must
    broadcast to the leading shape. See `sample_crop_box` and `crop_and_resize`.
    """
    height, width = _check_images(images)
    box = sample_crop_box(key, _leading(images, sample_shape), height, width, area)
    return crop_and_resize(images, box)


# ---------------------------------------------------------------------------------------------
# colour jitter


def jitter_factors(
    key: jax.Array, shape: Sequence[int], brightness: float = 0.2, contrast: float = 0.2
) -> tuple[jax.Array, jax.Array]:
    """`(brightness_factor, contrast_factor)`, each float32 `[shape]`, uniform in
    `[max(0, 1 - s), 1 + s]` for strength `s` (torchvision's ColorJitter ranges)."""
    for name, strength in (("brightness", brightness), ("contrast", contrast)):
        if strength < 0.0:
            raise ArvlaError(f"{name} jitter strength must be >= 0, got {strength}")
    k_b, k_c = jax.random.split(key)
    shape = tuple(shape)
    b = jax.random.uniform(k_b, shape, jnp.float32, max(0.0, 1.0 - brightness), 1.0 + brightness)
    c = jax.random.uniform(k_c, shape, jnp.float32, max(0.0, 1.0 - contrast), 1.0 + contrast)
    return b, c


def apply_color_jitter(images: jax.Array, brightness_factor: jax.Array, contrast_factor: jax.Array) -> jax.Array:
    """Brightness then contrast with given factors (broadcastable to the leading shape).

    `x <- clip(b x)`, then `x <- clip(c x + (1 - c) mean_grey(x))` with `mean_grey` the image's
    mean BT.601 luma; float arithmetic, rounded to uint8 once at the end. Factors of 1 are the
    identity.
    """
    _check_images(images)
    leading = tuple(jnp.shape(images)[:-3])
    b = jnp.broadcast_to(jnp.asarray(brightness_factor, jnp.float32), leading)[..., None, None, None]
    c = jnp.broadcast_to(jnp.asarray(contrast_factor, jnp.float32), leading)[..., None, None, None]
    x = jnp.clip(images.astype(jnp.float32) * b, 0.0, 255.0)  # [..., H, W, 3]
    grey = jnp.mean(x @ jnp.asarray(_LUMA, jnp.float32), axis=(-2, -1))[..., None, None, None]  # [..., 1, 1, 1]
    return _to_uint8(c * x + (1.0 - c) * grey)


def color_jitter(
    key: jax.Array,
    images: jax.Array,
    brightness: float = 0.2,
    contrast: float = 0.2,
    *,
    sample_shape: Sequence[int] | None = None,
) -> jax.Array:
    """Random brightness and contrast per image: uint8 `[..., H, W, 3]` -> same.

    Factors from `jitter_factors`, applied by `apply_color_jitter`; strength 0 is the identity.
    """
    _check_images(images)
    b, c = jitter_factors(key, _leading(images, sample_shape), brightness, contrast)
    return apply_color_jitter(images, b, c)


# ---------------------------------------------------------------------------------------------
# action labels


def action_noise(key: jax.Array, actions: jax.Array, sigma: float = 0.01) -> jax.Array:
    """Gaussian label noise: `actions + sigma * N(0, I)`, same shape and dtype (e.g. `[B, T, 7]`).

    `sigma` is in the units of `actions`: the paper's 0.01 is meant for normalised actions.
    """
    if sigma < 0.0:
        raise ArvlaError(f"action noise sigma must be >= 0, got {sigma}")
    actions = jnp.asarray(actions)
    noise = jax.random.normal(key, actions.shape, jnp.float32) * sigma
    return (actions.astype(jnp.float32) + noise).astype(actions.dtype)


# ---------------------------------------------------------------------------------------------
# language paraphrases (texts on the host, choice on the device)

def _default_paraphrases() -> Mapping[str, Sequence[str]]:
    """The training paraphrases of the 40 LIBERO instructions (`envs.libero.tasks.paraphrases.TRAIN`)."""
    return TRAIN


def paraphrase_table(
    instructions: Sequence[str], paraphrases: Mapping[str, Sequence[str]] | None = None
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Host-side: `(texts, table int32 [n, max_variants], counts int32 [n])`.

    `texts` lists, for each instruction in order, the instruction itself then its paraphrases
    (the LIBERO training paraphrases by default; duplicates and the instruction's own text dropped). Row i of
    `table` holds the indices into `texts` of instruction i's `counts[i]` variants; the unused
    tail of a row repeats the instruction's own index, so even an out-of-range draw stays on the
    right instruction. An instruction with no paraphrases has one variant, itself.
    """
    paraphrases = _default_paraphrases() if paraphrases is None else paraphrases
    instructions = list(instructions)
    if not instructions:
        raise ArvlaError("paraphrase_table needs at least one instruction")
    seen = set()
    for text in instructions:
        if text in seen:
            raise ArvlaError(f"instruction {text!r} is listed twice")
        seen.add(text)
    texts: list[str] = []
    rows: list[list[int]] = []
    for text in instructions:
        variants = [text]
        for alt in paraphrases.get(text, ()):
            if alt not in variants:
                variants.append(alt)
        rows.append(list(range(len(texts), len(texts) + len(variants))))
        texts.extend(variants)
    width = max(len(r) for r in rows)
    table = np.array([r + [r[0]] * (width - len(r)) for r in rows], np.int32)
    counts = np.array([len(r) for r in rows], np.int32)
    return texts, table, counts


def paraphrase(key: jax.Array, instruction_ids: jax.Array, table: jax.Array, counts: jax.Array) -> jax.Array:
    """A uniformly random variant of each instruction: int32 `[B]` indices into `texts`.

    instruction_ids: int `[B]` rows of `table` (`paraphrase_table`); table: int `[n, max_variants]`;
    counts: int `[n]`, the number of valid entries in each row.
    """
    if jnp.ndim(table) != 2 or tuple(jnp.shape(counts)) != (jnp.shape(table)[0],):
        raise ArvlaError(
            "table must be [n, max_variants] and counts [n]; "
            f"got {tuple(jnp.shape(table))} and {tuple(jnp.shape(counts))}"
        )
    instruction_ids = jnp.asarray(instruction_ids, jnp.int32)
    n_variants = jnp.asarray(counts, jnp.int32)[instruction_ids]  # [B]
    choice = jax.random.randint(key, instruction_ids.shape, 0, n_variants)  # [B], in [0, count)
    return jnp.asarray(table, jnp.int32)[instruction_ids, choice]
