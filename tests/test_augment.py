"""Augmentations: crop geometry against a float64 NumPy bilinear reference, jitter and noise
statistics, paraphrase draws; everything under jit."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import augment
from envs.errors import ArvlaError

H, W = 16, 20


def _np_crop(image, top, left, crop_h, crop_w):
    """Float64 bilinear resample of one window, pixel centres at +0.5, clamped at the borders."""
    out_h, out_w = image.shape[:2]
    out = np.zeros(image.shape, np.float64)
    for i in range(out_h):
        y = np.clip(top + (i + 0.5) * crop_h / out_h - 0.5, 0, image.shape[0] - 1)
        y0 = int(np.floor(y))
        y1, wy = min(y0 + 1, image.shape[0] - 1), y - y0
        for j in range(out_w):
            x = np.clip(left + (j + 0.5) * crop_w / out_w - 0.5, 0, image.shape[1] - 1)
            x0 = int(np.floor(x))
            x1, wx = min(x0 + 1, image.shape[1] - 1), x - x0
            out[i, j] = (
                (1 - wy) * (1 - wx) * image[y0, x0]
                + (1 - wy) * wx * image[y0, x1]
                + wy * (1 - wx) * image[y1, x0]
                + wy * wx * image[y1, x1]
            )
    return out


@pytest.fixture(scope="module")
def images():
    return jax.random.randint(jax.random.key(0), (2, 3, H, W, 3), 0, 256).astype(jnp.uint8)


@pytest.fixture(scope="module")
def jit_crop():
    return jax.jit(augment.random_resized_crop, static_argnames=("area", "sample_shape"))


def test_crop_keeps_shape_dtype_and_area_one_is_identity(images, jit_crop):
    out = jit_crop(jax.random.key(1), images)
    assert out.shape == images.shape and out.dtype == jnp.uint8
    assert not np.array_equal(np.asarray(out), np.asarray(images))
    same = jit_crop(jax.random.key(1), images, area=1.0)
    np.testing.assert_array_equal(np.asarray(same), np.asarray(images))


def test_crop_box_distribution():
    box = augment.sample_crop_box(jax.random.key(2), (4000,), H, W, 0.9)
    side = math.sqrt(0.9)
    np.testing.assert_allclose(np.asarray(box.height * box.width) / (H * W), 0.9, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(box.height / box.width), H / W, rtol=1e-6)
    top, left = np.asarray(box.top), np.asarray(box.left)
    assert top.min() >= 0 and (top + np.asarray(box.height)).max() <= H + 1e-5
    assert left.min() >= 0 and (left + np.asarray(box.width)).max() <= W + 1e-5
    np.testing.assert_allclose(top.mean(), (H - side * H) / 2, rtol=0.05)  # uniform over the slack
    np.testing.assert_allclose(left.max(), W - side * W, rtol=0.01)


def test_crop_matches_numpy_on_a_ramp_and_random_images(images):
    # a linear ramp: bilinear resampling reproduces it exactly at the (clamped) source coordinates
    ys, xs = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    ramp = np.stack([2 * xs + 3 * ys + 10, 5 * ys + 20, 4 * xs + 1], axis=-1).astype(np.uint8)  # [H, W, 3]
    key = jax.random.key(3)
    box = augment.sample_crop_box(key, (), H, W, 0.81)
    out = np.asarray(jax.jit(augment.crop_and_resize)(jnp.asarray(ramp), box))
    top, left, crop_h, crop_w = (float(f) for f in box)
    src_y = np.clip(top + (np.arange(H) + 0.5) * crop_h / H - 0.5, 0, H - 1)[:, None]
    src_x = np.clip(left + (np.arange(W) + 0.5) * crop_w / W - 0.5, 0, W - 1)[None, :]
    expected = np.stack([2 * src_x + 3 * src_y + 10, 5 * src_y + 20 + 0 * src_x, 4 * src_x + 1 + 0 * src_y], axis=-1)
    assert np.max(np.abs(out - expected)) <= 0.5 + 1e-4
    # the same box through random_resized_crop (same key -> same box), and a NumPy reference
    np.testing.assert_array_equal(np.asarray(augment.random_resized_crop(key, jnp.asarray(ramp), 0.81)), out)
    imgs = np.asarray(images)
    boxes = augment.sample_crop_box(jax.random.key(4), imgs.shape[:2], H, W, 0.9)
    got = np.asarray(jax.jit(augment.crop_and_resize)(images, boxes)).astype(np.float64)
    for b in range(imgs.shape[0]):
        for c in range(imgs.shape[1]):
            ref = _np_crop(imgs[b, c].astype(np.float64), *(float(f[b, c]) for f in boxes))
            assert np.max(np.abs(got[b, c] - ref)) <= 0.5 + 1e-3  # rounding only


def test_crop_sample_shape_shares_a_box(images, jit_crop):
    frames = jnp.broadcast_to(images[:, :1], images.shape)  # three identical frames per sample
    out = np.asarray(jit_crop(jax.random.key(5), frames, sample_shape=(2, 1)))
    np.testing.assert_array_equal(out[:, 0], out[:, 1])
    np.testing.assert_array_equal(out[:, 0], out[:, 2])
    assert not np.array_equal(out[0, 0], np.asarray(jit_crop(jax.random.key(5), frames))[0, 1])
    with pytest.raises(ArvlaError, match="must broadcast"):
        augment.random_resized_crop(jax.random.key(5), images, sample_shape=(4,))
    with pytest.raises(ArvlaError, match="uint8"):
        augment.random_resized_crop(jax.random.key(5), images.astype(jnp.float32))


def test_color_jitter_identity_and_brightness_mean():
    images = jax.random.randint(jax.random.key(6), (8, H, W, 3), 20, 200).astype(jnp.uint8)
    jitter = jax.jit(augment.color_jitter, static_argnames=("brightness", "contrast", "sample_shape"))
    same = jitter(jax.random.key(7), images, brightness=0.0, contrast=0.0)
    np.testing.assert_array_equal(np.asarray(same), np.asarray(images))
    # brightness only: the mean scales by the drawn factor (no clipping: 200 * 1.2 < 255)
    key = jax.random.key(8)
    out = np.asarray(jitter(key, images, brightness=0.2, contrast=0.0)).astype(np.float64)
    factor, contrast = augment.jitter_factors(key, (8,), 0.2, 0.0)
    np.testing.assert_array_equal(np.asarray(contrast), 1.0)
    factor = np.asarray(factor, np.float64)
    assert factor.min() >= 0.8 and factor.max() <= 1.2 and factor.std() > 0.01
    in_mean = np.asarray(images, np.float64).mean(axis=(1, 2, 3))
    np.testing.assert_allclose(out.mean(axis=(1, 2, 3)), factor * in_mean, atol=0.3)
    # contrast only: grey mean kept, deviations from it scaled by the factor
    out_c = np.asarray(jitter(key, images, brightness=0.0, contrast=0.2)).astype(np.float64)
    _, c_factor = augment.jitter_factors(key, (8,), 0.0, 0.2)
    x = np.asarray(images, np.float64)
    grey = (x @ np.array([0.299, 0.587, 0.114])).mean(axis=(1, 2))[:, None, None, None]
    expected = np.clip(np.asarray(c_factor, np.float64)[:, None, None, None] * (x - grey) + grey, 0, 255)
    assert np.max(np.abs(out_c - expected)) <= 0.5 + 1e-3


def test_action_noise_statistics():
    actions = jnp.zeros((64, 8, 7), jnp.float32) + 0.3
    noisy = jax.jit(augment.action_noise, static_argnames="sigma")(jax.random.key(9), actions, sigma=0.01)
    assert noisy.shape == actions.shape and noisy.dtype == jnp.float32
    diff = np.asarray(noisy - actions, np.float64)
    np.testing.assert_allclose(diff.std(), 0.01, rtol=0.03)  # 3584 samples: std error about 1.2%
    assert abs(diff.mean()) < 3 * 0.01 / np.sqrt(diff.size)
    silent = augment.action_noise(jax.random.key(9), actions, 0.0)
    np.testing.assert_array_equal(np.asarray(silent), np.asarray(actions))


def test_paraphrase_table_and_draws():
    base = "pick up the black bowl between the plate and the ramekin and place it on the plate"
    from envs.libero.tasks.paraphrases import TRAIN

    assert len(TRAIN[base]) == 3
    other = "open the top drawer"
    instructions = [other, base, "close the microwave"]
    table_src = {other: ["pull the top drawer open", "open the drawer at the top", other]}
    texts, table, counts = augment.paraphrase_table(instructions, {**TRAIN, **table_src})
    assert counts.tolist() == [3, 1 + len(TRAIN[base]), 1]
    assert augment.paraphrase_table([base])[0] == [base, *TRAIN[base]]  # the default table
    assert texts[table[0, 0]] == other and texts[table[1, 0]] == base and texts[table[2, 0]] == "close the microwave"
    owner = {}
    for i in range(len(instructions)):
        for j in range(counts[i]):
            owner[int(table[i, j])] = i
    assert sorted(owner) == list(range(len(texts)))  # every text belongs to exactly one instruction

    ids = jnp.asarray(np.tile([0, 1, 2], 200), jnp.int32)
    draw = jax.jit(augment.paraphrase)
    picked = np.asarray(draw(jax.random.key(10), ids, jnp.asarray(table), jnp.asarray(counts)))
    assert picked.dtype == np.int32
    assert all(owner[int(p)] == int(i) for p, i in zip(picked, np.asarray(ids)))
    for i in range(3):  # every variant of an instruction gets drawn
        assert set(picked[np.asarray(ids) == i].tolist()) == set(table[i, : counts[i]].tolist())
    with pytest.raises(ArvlaError, match="listed twice"):
        augment.paraphrase_table([base, base])
