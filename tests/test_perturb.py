"""Perturbations: seeded, per episode, within their stated ranges; camera jitter = a moved camera."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.errors import ArvlaError
from envs import perturb
from envs import render as render_lib
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.tasks.paraphrases import HELD_OUT, TRAIN, paraphrases_of


@pytest.fixture(scope="module")
def env():
    return LiberoEnv(EnvConfig(image_size=24))


def test_light_is_seeded_and_in_range(env):
    p = perturb.render_params_for(env, "light", 16, seed=1)
    again = perturb.render_params_for(env, "light", 16, seed=1)
    other = perturb.render_params_for(env, "light", 16, seed=2)
    np.testing.assert_array_equal(np.asarray(p.light_dir), np.asarray(again.light_dir))
    assert not np.allclose(np.asarray(p.light_dir), np.asarray(other.light_dir))
    base = env.render_params
    d0 = np.asarray(base.light_dir) / np.linalg.norm(base.light_dir)
    d = np.asarray(p.light_dir)
    angle = np.degrees(np.arccos(np.clip(d @ d0 / np.linalg.norm(d, axis=1), -1, 1)))
    assert np.all(angle >= 15 - 1e-3) and np.all(angle <= 40 + 1e-3)
    ratio = np.asarray(p.light_intensity) / float(base.light_intensity)
    assert np.all((ratio >= 0.5) & (ratio <= 1.5)) and np.ptp(ratio) > 0.1
    np.testing.assert_array_equal(np.asarray(p.geom_rgba), np.broadcast_to(np.asarray(base.geom_rgba), p.geom_rgba.shape))


@pytest.mark.filterwarnings("ignore:All-NaN slice")
def test_color_changes_table_and_objects_only(env):
    p = perturb.render_params_for(env, "color", 4, seed=0)
    groups = perturb.look_groups(env)
    base = np.asarray(env.render_params.geom_rgba)
    for ep in range(4):
        rgba = np.asarray(p.geom_rgba[ep])
        table = rgba[groups.table, :3]
        np.testing.assert_allclose(table, np.broadcast_to(table[0], table.shape))  # one table colour
        untouched = (~groups.table) & (groups.body_of_geom < 0)  # robot, floor, mount
        np.testing.assert_array_equal(rgba[untouched], base[untouched])
        for obj in range(groups.n_objects):
            geoms = groups.body_of_geom == obj
            shift = rgba[geoms, :3] - base[geoms, :3]
            inside = (rgba[geoms, :3] > 1e-6) & (rgba[geoms, :3] < 1 - 1e-6)  # not clipped
            assert np.all(np.abs(shift) <= perturb.COLOR_SHIFT + 1e-6)
            ref = np.where(inside, shift, np.nan)
            spread = np.nanmax(ref, axis=0) - np.nanmin(ref, axis=0)  # one offset per object
            assert np.all(np.nan_to_num(spread) < 1e-5)


def test_camera_jitter_renders_like_a_moved_camera(env):
    """Offsets in RenderParams == moving the agentview camera in the model, pixel for pixel."""
    p = perturb.render_params_for(env, "camera", 1, seed=3)
    p0 = jax.tree.map(lambda x: x[0], p)
    shift = np.asarray(p0.cam_offset_pos)
    rot = np.asarray(p0.cam_offset_rot)
    cam = env.render_spec.cam_names.index("agentview")
    assert np.linalg.norm(shift[cam]) == pytest.approx(perturb.CAMERA_SHIFT_M, rel=1e-5)
    angle = np.degrees(np.arccos((np.trace(rot[cam]) - 1) / 2))
    assert angle == pytest.approx(3.0, abs=1e-2)
    np.testing.assert_allclose(shift[1 - cam], 0.0)
    np.testing.assert_allclose(rot[1 - cam], np.eye(3), atol=1e-7)

    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(env.init_qpos[0])
    mujoco.mj_forward(m, d)
    frames = render_lib.render(env.render_spec, d.geom_xpos, d.geom_xmat, d.cam_xpos, d.cam_xmat, p0)
    cam_id = env.render_spec.cam_ids[cam]
    xmat = d.cam_xmat[cam_id].reshape(3, 3)
    moved_pos = d.cam_xpos.copy()
    moved_mat = d.cam_xmat.copy().reshape(-1, 3, 3)
    moved_pos[cam_id] = d.cam_xpos[cam_id] + xmat @ shift[cam]
    moved_mat[cam_id] = xmat @ rot[cam]
    ref = render_lib.render(env.render_spec, d.geom_xpos, d.geom_xmat, moved_pos, moved_mat, env.render_params)
    np.testing.assert_array_equal(np.asarray(frames.segmentation), np.asarray(ref.segmentation))
    plain = render_lib.render(env.render_spec, d.geom_xpos, d.geom_xmat, d.cam_xpos, d.cam_xmat, env.render_params)
    changed = np.mean(np.asarray(plain.segmentation[cam]) != np.asarray(frames.segmentation[cam]))
    assert changed > 0.01  # a 3-degree turn moves the picture
    np.testing.assert_array_equal(np.asarray(plain.rgb[1 - cam]), np.asarray(frames.rgb[1 - cam]))


def test_paraphrase_and_errors(env):
    text = env.task.instruction
    assert perturb.instruction_for(text, "paraphrase", seed=0) in HELD_OUT[text]
    assert perturb.instruction_for(text, "light") == text
    assert {perturb.instruction_for(text, "paraphrase", seed=s) for s in range(20)} == set(HELD_OUT[text])
    with pytest.raises(ArvlaError, match="valid.*camera"):
        perturb.get_perturbation("fog")
    with pytest.raises(ArvlaError, match="no paraphrases"):
        paraphrases_of("do a backflip")


def test_paraphrase_table_covers_the_40_instructions():
    assert len(TRAIN) == 40 and set(TRAIN) == set(HELD_OUT)
    for text in TRAIN:
        variants = TRAIN[text] + HELD_OUT[text]
        assert len(variants) == 5 and len(set(variants)) == 5 and text not in variants
