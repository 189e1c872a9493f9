"""Issue 16: camera image formats (16-bit, mono, raw Bayer) and video files, through imageio/videoio."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from multilog_bpy.imageio import ImageError, demosaic, read_camera_image, to_bgr8
from multilog_bpy.videoio import iter_video_frames, video_times, write_video

BGR = (50, 100, 200)  # B, G, R of a flat test colour


def _mosaic(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """A raw Bayer frame sampling ``bgr`` with ``pattern`` (top-left 2x2 cell, row by row)."""
    ch = {"B": 0, "G": 1, "R": 2}
    raw = np.zeros(bgr.shape[:2], bgr.dtype)
    for k, colour in enumerate(pattern):
        dy, dx = divmod(k, 2)
        raw[dy::2, dx::2] = bgr[dy::2, dx::2, ch[colour]]
    return raw


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_demosaic_recovers_a_flat_colour(pattern, dtype):
    scale = 257 if dtype == np.uint16 else 1
    img = np.empty((16, 20, 3), dtype)
    img[:] = np.array(BGR) * scale
    out = demosaic(_mosaic(img, pattern), pattern)
    assert out.dtype == dtype
    # Away from the border every channel is interpolated from its own samples: the flat colour exactly.
    np.testing.assert_array_equal(out[4:-4, 4:-4], img[4:-4, 4:-4])


def test_demosaic_pattern_matters_and_bad_input_is_named(tmp_path):
    img = np.empty((8, 8, 3), np.uint8)
    img[:] = BGR
    wrong = demosaic(_mosaic(img, "RGGB"), "BGGR")[4, 4]
    assert tuple(wrong) == BGR[::-1]  # R and B swapped
    with pytest.raises(ImageError, match="unknown Bayer pattern 'RGBG'"):
        demosaic(np.zeros((8, 8), np.uint8), "RGBG", tmp_path / "x.png")
    with pytest.raises(ImageError, match="even size"):
        demosaic(np.zeros((7, 8), np.uint8), "RGGB")
    with pytest.raises(ImageError, match="one 8- or 16-bit channel"):
        demosaic(np.zeros((8, 8, 3), np.uint8), "RGGB")


def test_to_bgr8_maps_16_bit_and_mono():
    mono16 = np.array([[0, 256, 65535, 32896]], np.uint16)
    out = to_bgr8(mono16)
    assert out.shape == (1, 4, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[0, :, 0], [0, 1, 255, 128])
    np.testing.assert_array_equal(out[..., 0], out[..., 2])
    with pytest.raises(ImageError, match="sample type float32"):
        to_bgr8(np.zeros((2, 2), np.float32))


FORMATS = [(s, k) for s in (".png", ".tif") for k in ("colour8", "mono8", "colour16", "mono16")] + [
    (".jpg", "colour8"), (".jpg", "mono8")]  # baseline JPEG holds 8-bit samples only


@pytest.mark.parametrize(("suffix", "kind"), FORMATS)
def test_read_camera_image_formats(tmp_path, suffix, kind):
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur((rng.random((24, 32, 3)) * 255).astype(np.uint8), (7, 7), 0)
    img = base if kind.startswith("colour") else base[:, :, 1].copy()
    if kind.endswith("16"):
        img = img.astype(np.uint16) * 257
    path = tmp_path / f"f{suffix}"
    assert cv2.imwrite(str(path), img)
    out = read_camera_image(path)
    want = base if kind.startswith("colour") else np.repeat(base[:, :, 1:2], 3, axis=2)
    assert out.shape == (24, 32, 3) and out.dtype == np.uint8
    err = np.abs(out.astype(int) - want.astype(int))
    if suffix == ".jpg":  # lossy: chroma subsampling and quantisation
        assert err.mean() < 4
    else:
        assert err.max() == 0


def test_read_camera_image_bayer_png(tmp_path):
    img = np.empty((16, 16, 3), np.uint16)
    img[:] = np.array(BGR) * 257
    path = tmp_path / "raw.png"
    cv2.imwrite(str(path), _mosaic(img, "GRBG"))
    out = read_camera_image(path, bayer="GRBG")
    np.testing.assert_array_equal(out[5, 5], BGR)


def _frames(n: int, w: int = 64, h: int = 48) -> list[np.ndarray]:
    """Frames whose index can be read back from their brightness (steps of 20 levels survive any codec)."""
    return [np.full((h, w, 3), 20 + 20 * k, np.uint8) for k in range(n)]


@pytest.mark.parametrize(("suffix", "codec"), [(".mp4", "libx264"), (".mkv", "libx265"), (".avi", "mjpeg")])
def test_video_frames_with_presentation_times(tmp_path, suffix, codec):
    times = [0.003, 0.04, 0.1, 0.133, 0.2, 0.25]  # irregular, not from 0: the pts, not a nominal rate
    if suffix == ".avi":
        times[0] = 0.0  # AVI stores frame slots from 0: no start offset (docs/video.md)
    path = write_video(tmp_path / f"cam{suffix}", _frames(6), times, codec=codec)
    np.testing.assert_allclose(video_times(path), times, atol=1e-3)
    got = list(iter_video_frames(path))
    assert [i for i, _, _ in got] == list(range(6))
    np.testing.assert_allclose([t for _, t, _ in got], times, atol=1e-3)
    for k, (_, _, img) in enumerate(got):
        assert img.shape == (48, 64, 3) and abs(float(img.mean()) - (20 + 20 * k)) < 4


def test_video_keep_some_frames_and_bad_files(tmp_path):
    path = write_video(tmp_path / "cam.mp4", _frames(5), [0, 0.1, 0.2, 0.3, 0.4])
    got = list(iter_video_frames(path, keep={1, 3}))
    assert [i for i, _, _ in got] == [1, 3]
    assert abs(float(got[1][2].mean()) - 80) < 4
    with pytest.raises(ImageError, match="video not found"):
        video_times(tmp_path / "none.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all" * 10)
    with pytest.raises(ImageError, match="bad.mp4"):
        video_times(bad)


def test_session_frame_refs_read_video_frames_in_place(tmp_path):
    from multilog_bpy.imageio import frame_ref, image_problem, read_image

    path = write_video(tmp_path / "rec.mp4", _frames(6), [0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert frame_ref(tmp_path / "rec.mp4#000003") == (tmp_path / "rec.mp4", 3)
    assert frame_ref(tmp_path / "a#1.png") is None and frame_ref(tmp_path / "rec.mp4") is None
    for k in (0, 2, 3, 1, 5):  # forwards continues the decoder, backwards reopens it
        img = read_image(f"{path}#{k:06d}")
        assert img.shape == (48, 64, 3) and abs(float(img.mean()) - (20 + 20 * k)) < 4
    assert read_image(f"{path}#000004", cv2.IMREAD_GRAYSCALE).shape == (48, 64)
    img, why = image_problem(f"{path}#000009")
    assert img is None and why == "the video has 6 frames, frame 9 asked for"


def test_session_bayer_pattern_per_camera(tmp_path):
    from sessionkit import write_minimal_session

    from multilog_bpy.errors import MultilogError
    from multilog_bpy.imageio import camera_image_problem
    from multilog_bpy.session import load_session

    root = write_minimal_session(tmp_path / "s")
    toml = (root / "session.toml").read_text()
    (root / "session.toml").write_text(toml.replace('name = "cam0"\n', 'name = "cam0"\nbayer = "rggb"\n'))
    assert load_session(root).camera("cam0").bayer == "RGGB"
    img = np.empty((16, 16, 3), np.uint8)
    img[:] = BGR
    raw = root / "cameras" / "cam0" / "frames" / "000000.png"
    cv2.imwrite(str(raw), _mosaic(img, "RGGB"))
    out, why = camera_image_problem(raw, load_session(root).camera("cam0").bayer)
    assert why is None and tuple(out[6, 6]) == BGR
    (root / "session.toml").write_text(toml.replace('name = "cam0"\n', 'name = "cam0"\nbayer = "RGB"\n'))
    with pytest.raises(MultilogError, match="cameras\\[0\\].bayer: 'RGB' is not one of RGGB, BGGR, GRBG, GBRG"):
        load_session(root)


def test_calibrate_reads_board_photos_of_a_bayer_camera_demosaiced(tmp_path):
    """calib's reader demosaics a Bayer camera's board photo as annotate and session init do: the corners
    found on the mosaic read with the camera's pattern equal those of the colour image it was made from."""
    import cv2

    from multilog_bpy.calib.board import detect_corners, read_gray

    cols, rows, sq = 9, 6, 24
    board = np.full(((rows + 1) * sq + 2 * sq, (cols + 1) * sq + 2 * sq), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                board[sq + r * sq:sq + (r + 1) * sq, sq + c * sq:sq + (c + 1) * sq] = 0
    colour = cv2.GaussianBlur(cv2.cvtColor(board, cv2.COLOR_GRAY2BGR), (5, 5), 1.2)
    colour[:, :, 0] = (colour[:, :, 0] * 0.4).astype(np.uint8)          # a tint: the channels differ
    mosaic = np.zeros(colour.shape[:2], np.uint8)                      # RGGB: R at (0, 0), B at (1, 1)
    mosaic[0::2, 0::2] = colour[0::2, 0::2, 2]
    mosaic[0::2, 1::2] = colour[0::2, 1::2, 1]
    mosaic[1::2, 0::2] = colour[1::2, 0::2, 1]
    mosaic[1::2, 1::2] = colour[1::2, 1::2, 0]
    cv2.imwrite(str(tmp_path / "raw.png"), mosaic)
    cv2.imwrite(str(tmp_path / "colour.png"), colour)
    want = detect_corners(read_gray(tmp_path / "colour.png"), cols, rows)
    got = detect_corners(read_gray(tmp_path / "raw.png", "RGGB"), cols, rows)
    assert want is not None and got is not None
    assert np.abs(np.asarray(got) - np.asarray(want)).max() < 0.1
    demosaiced, plain = read_gray(tmp_path / "raw.png", "RGGB"), read_gray(tmp_path / "raw.png")
    truth = read_gray(tmp_path / "colour.png")
    assert demosaiced.shape == mosaic.shape
    err = [float(np.abs(x.astype(float) - truth).mean()) for x in (demosaiced, plain)]
    assert err[0] < 0.5 * err[1], err          # the mosaic read as grey is the wrong image


def test_intrinsics_command_demosaics_bayer_images(tmp_path, capsys):
    """``multilog intrinsics DIR --bayer PATTERN``: the same K from a folder of raw GBRG mosaics as from the
    colour photos they sample, and the true K of the simulated camera; colour photos given --bayer are one
    clear error naming the file."""
    import json

    import cv2

    from multilog_bpy.calib.simulate import render_board_image, simulate_rig
    from multilog_bpy.cli import main
    from multilog_bpy.transforms import invert_T

    rig = simulate_rig(n_cameras=1, n_views=8, width=640, height=480, f_px=560, seed=5, scramble_order=False,
                       dist=(-0.12, 0.03, 0.0, 0.0, 0.0), noise_px=0.0)
    cam = rig.cameras["cam0"]
    (tmp_path / "colour").mkdir()
    (tmp_path / "raw").mkdir()
    for i, v in enumerate(rig.views["cam0"]):
        grey = render_board_image(cam, invert_T(rig.T_mocap_cam["cam0"]) @ v.T_mocap_marker @ rig.T_marker_corner0_true,
                                  rig.cols, rig.rows, rig.square_mm)
        colour = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)                # channel gains of a raw sensor (no
        colour[:, :, 0] = (colour[:, :, 0] * 0.35).astype(np.uint8)     # white balance): blue and red weak
        colour[:, :, 2] = (colour[:, :, 2] * 0.6).astype(np.uint8)
        cv2.imwrite(str(tmp_path / "colour" / f"b{i:02d}.png"), colour)
        cv2.imwrite(str(tmp_path / "raw" / f"b{i:02d}.png"), _mosaic(colour, "GBRG"))

    def k_of(folder, *extra):
        rc = main(["-q", "intrinsics", str(tmp_path / folder), "--pattern", f"{rig.cols}x{rig.rows}", "--json",
                   *extra])
        out, err = capsys.readouterr()
        return rc, (json.loads(out) if rc == 0 else err)

    _, want = k_of("colour")
    rc, got = k_of("raw", "--bayer", "gbrg")
    assert rc == 0 and got["n_views"] == want["n_views"] == 8
    np.testing.assert_allclose(np.asarray(got["K"]), np.asarray(want["K"]), atol=1.0)  # demosaic: ~0.5 px
    assert abs(got["K"][0][0] - cam.fx) < 3.0 and abs(got["K"][1][2] - cam.cy) < 4.0
    rc, err = k_of("colour", "--bayer", "RGGB")              # colour photos are not mosaics: one clear line
    assert rc == 2 and "b00.png" in err and "a raw Bayer frame is one 8- or 16-bit channel" in err
    with pytest.raises(SystemExit) as e:
        main(["intrinsics", str(tmp_path / "raw"), "--pattern", "9x6", "--bayer", "RGB"])
    assert e.value.code == 2 and "invalid choice: 'RGB'" in capsys.readouterr().err
