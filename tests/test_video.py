"""Videos: MP4 round trip through OpenCV (lossy, so means at a tolerance), the codec choice,
tiling and grids."""

import cv2
import numpy as np
import pytest

from arvla_jax import video
from envs.errors import ArvlaError


def moving_square(t: int, h: int, w: int, color=(220, 60, 30)) -> np.ndarray:
    """uint8 [t, h, w, 3]: a flat-coloured square sliding over a grey gradient."""
    frames = np.empty((t, h, w, 3), np.uint8)
    frames[:] = np.linspace(40, 160, w, dtype=np.uint8)[None, None, :, None]
    for i in range(t):
        x = (2 * i) % (w - 12)
        frames[i, 6:18, x : x + 12] = color
    return frames


def read_back(path):
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    fps = cap.get(cv2.CAP_PROP_FPS)
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    cap.release()
    return np.stack(frames), fps


def test_write_and_read_back(tmp_path):
    frames = moving_square(30, 48, 64)
    path = video.write_mp4(tmp_path / "roll.mp4", frames, fps=20)
    assert path == tmp_path / "roll.mp4"
    assert [p.name for p in tmp_path.iterdir()] == ["roll.mp4"]  # no temp file left behind
    got, fps = read_back(path)
    assert got.shape == frames.shape
    assert fps == pytest.approx(20)
    # Lossy codec: per-frame, per-channel means within a few grey levels. OpenCV's FFmpeg colour
    # conversion darkens flat frames by 2-5 levels per channel (measured: grey 100 -> RGB 96, 98, 95).
    np.testing.assert_allclose(got.mean(axis=(1, 2)), frames.mean(axis=(1, 2)), atol=6.0)
    square = got[10, 8:16, 22:30].reshape(-1, 3).mean(0)
    np.testing.assert_allclose(square, [220, 60, 30], atol=25)


def test_scale_and_odd_size(tmp_path):
    frames = moving_square(5, 21, 33)
    got, _ = read_back(video.write_mp4(tmp_path / "big.mp4", frames, scale=3))
    assert got.shape == (5, 64, 100, 3)  # 63x99 padded to even
    np.testing.assert_allclose(got[:, :63, :99].mean(), np.repeat(np.repeat(frames, 3, 1), 3, 2).mean(), atol=6.0)


def test_write_validates(tmp_path):
    with pytest.raises(ArvlaError, match="dtype float32"):
        video.write_mp4(tmp_path / "a.mp4", np.zeros((3, 8, 8, 3), np.float32))
    with pytest.raises(ArvlaError, match=r"shape \(8, 8, 3\)"):
        video.write_mp4(tmp_path / "a.mp4", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ArvlaError, match="scale"):
        video.write_mp4(tmp_path / "a.mp4", np.zeros((3, 8, 8, 3), np.uint8), scale=0)
    with pytest.raises(ArvlaError, match=".mp4"):
        video.write_mp4(tmp_path / "a.avi", np.zeros((3, 8, 8, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_tile_cameras():
    a, b = moving_square(4, 8, 10), moving_square(4, 8, 10, color=(0, 0, 255))
    tiled = video.tile_cameras(a, b)
    assert tiled.shape == (4, 8, 20, 3)
    np.testing.assert_array_equal(tiled[:, :, :10], a)
    np.testing.assert_array_equal(tiled[:, :, 10:], b)
    with pytest.raises(ArvlaError, match="same"):
        video.tile_cameras(a, b[:3])


def test_grid_pads_with_last_frame_and_captions():
    eps = [moving_square(n, 16, 24) for n in (5, 2, 4)]
    out = video.grid(eps)  # 3 episodes -> 2 x 2, no captions
    assert out.shape == (5, 32, 48, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[:, :16, :24], eps[0])
    np.testing.assert_array_equal(out[:2, :16, 24:], eps[1])
    np.testing.assert_array_equal(out[2:, :16, 24:], np.broadcast_to(eps[1][-1], (3, 16, 24, 3)))
    np.testing.assert_array_equal(out[4, 16:, :24], eps[2][-1])
    assert not out[:, 16:, 24:].any()  # the unused slot stays black

    cap = video.grid(eps, captions=["ep 0 success", "ep 1 fail", "ep 2 success"], cols=3, caption_height=12)
    assert cap.shape == (5, 28, 72, 3)
    for i in range(3):
        strip = cap[:, :12, 24 * i : 24 * (i + 1)]
        assert strip.max() > 100  # text was drawn
        np.testing.assert_array_equal(strip[0], strip[-1])  # the caption is static
    np.testing.assert_array_equal(cap[:5, 12:, :24], eps[0])


def test_grid_validates():
    with pytest.raises(ArvlaError, match="no episodes"):
        video.grid([])
    with pytest.raises(ArvlaError, match=r"episodes\[1\]"):
        video.grid([np.zeros((2, 8, 8, 3), np.uint8), np.zeros((2, 8, 9, 3), np.uint8)])
    with pytest.raises(ArvlaError, match="captions"):
        video.grid([np.zeros((2, 8, 8, 3), np.uint8)], captions=["a", "b"])


# The FourCC OpenCV reports when it reads back a file written with each of video.CODECS.
READ_BACK_FOURCC = {"avc1": ("avc1", "h264"), "vp09": ("vp90", "vp09"), "mp4v": ("fmp4", "mp4v")}


def test_codec_is_the_first_this_opencv_writes_and_the_file_decodes_whole(tmp_path):
    """H.264, else VP9, else mp4v: the first this OpenCV can write (the pip wheel has no H.264
    encoder but a VP9 one, so browsers play the videos); the file reads back in that codec with
    every frame."""
    writable = [c for c in video.CODECS if video._can_write(c)]
    assert writable and video.mp4_codec() == writable[0]
    path = video.write_mp4(tmp_path / "c.mp4", moving_square(13, 16, 32))
    cap = cv2.VideoCapture(str(path))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode().lower()
    frame_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert fourcc in READ_BACK_FOURCC[video.mp4_codec()]
    assert frame_count == 13 and read_back(path)[0].shape == (13, 16, 32, 3)


def test_codec_probe_is_silent_but_for_one_notice(capfd):
    """Probing the codecs leaves none of FFmpeg's or OpenCV's errors on stderr; when the codec is
    not H.264 one line says which it is."""
    video.mp4_codec.cache_clear()
    try:
        codec = video.mp4_codec()
        video.mp4_codec()  # cached: no second notice
    finally:
        video.mp4_codec.cache_clear()
    err = capfd.readouterr().err
    if codec == "avc1":
        assert err == ""
    else:
        assert err.count("\n") == 1 and f"no H.264 encoder; videos are {video.CODEC_NAMES[codec]} ({codec})" in err
