"""Intrinsics: real photographs (OpenCV's left*.jpg) against the reference figures, outlier views,
degenerate view sets, the CLI and its JSON."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from multilog_bpy.calib.board import detect_corners, grid_orderings
from multilog_bpy.calib.intrinsics import (
    board_grid_mm,
    calibrate_intrinsics,
    intrinsics_from_images,
    list_images,
    read_intrinsics_json,
)
from multilog_bpy.calib.simulate import render_board_image, simulate_rig
from multilog_bpy.cli import main
from multilog_bpy.errors import CalibrationError, InputError
from multilog_bpy.transforms import invert_T

# README of ../shared/data/opencv-left: plain OpenCV (findChessboardCorners + cornerSubPix (5,5), default
# calibrateCamera flags, all 12 views).
REF = {"rms": 0.197, "fx": 532.8, "fy": 532.9, "cx": 342.4, "cy": 234.4}


@pytest.fixture(scope="module")
def left_result(shared_data):
    paths = list_images(shared_data / "opencv-left")
    assert len(paths) == 12
    return intrinsics_from_images(paths, 9, 6, 25.0, name="left", progress=False)


def test_real_images_match_opencv_reference(left_result):
    r = left_result
    assert r.n_views == 12 and not r.dropped
    assert abs(r.rms_px - REF["rms"]) < 0.01
    c = r.camera
    for key, val in (("fx", c.fx), ("fy", c.fy), ("cx", c.cx), ("cy", c.cy)):
        assert abs(val - REF[key]) < 0.5, (key, val)
    np.testing.assert_allclose(c.dist, [-0.283, 0.037, 0.0013, -0.0002, 0.144], atol=0.002)
    assert (c.width, c.height) == (640, 480)
    assert r.per_view_rms_px.shape == (12,) and np.all(r.per_view_rms_px < 0.3)
    assert np.all(r.std_intrinsics[:4] > 0) and np.all(r.std_intrinsics[:4] < 2.0)


def test_outlier_view_is_dropped_and_logged(shared_data, caplog):
    paths = list_images(shared_data / "opencv-left")
    corners = [detect_corners(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), 9, 6) for p in paths]
    rng = np.random.default_rng(3)
    corners[4] = corners[4] + rng.normal(scale=3.0, size=corners[4].shape)  # a badly detected view
    names = [p.name for p in paths]
    with caplog.at_level("INFO"):
        r = calibrate_intrinsics(corners, board_grid_mm(9, 6, 1.0), (640, 480), names=names, name="left")
    assert [v for v, _ in r.dropped] == [names[4]]
    assert "reprojection RMS" in r.dropped[0][1] and names[4] in caplog.text
    assert r.n_views == 11 and r.rms_px < 0.25
    assert abs(r.camera.fx - REF["fx"]) < 2.0


def test_too_few_views_and_degenerate_views_raise_naming_the_camera(shared_data):
    paths = list_images(shared_data / "opencv-left")[:2]
    with pytest.raises(CalibrationError, match="camera 'c7'.*2 usable"):
        intrinsics_from_images(paths, 9, 6, name="c7", progress=False)
    # four fronto-parallel views of one plane: focal length unobservable
    cam = simulate_rig(n_cameras=1, n_views=1, width=640, height=480, f_px=600).cameras["cam0"]
    grid = board_grid_mm(8, 5, 30.0)
    corners = []
    for dx, dy in ((0, 0), (60, 0), (0, 40), (-50, -30)):
        T = np.eye(4)
        T[:3, 3] = [-105 + dx, -60 + dy, 900.0]
        corners.append(cam.project(grid @ T[:3, :3].T + T[:3, 3])[0])
    with pytest.raises(CalibrationError, match="camera 'flat'.*degenerate.*parallel"):
        calibrate_intrinsics(corners, grid, cam.size, name="flat")


def test_orderings_are_grid_symmetries():
    orders = dict(grid_orderings(4, 3))
    assert set(orders) == {"identity", "rot180", "flip_x", "flip_y"}
    assert orders["rot180"].tolist() == list(range(11, -1, -1))
    assert orders["flip_x"][:4].tolist() == [3, 2, 1, 0]
    assert len(grid_orderings(3, 3)) == 8  # square grids add the quarter turns and diagonal mirrors


def test_synthetic_render_recovers_true_intrinsics(tmp_path):
    rig = simulate_rig(n_cameras=1, n_views=10, width=640, height=480, f_px=560, seed=5, scramble_order=False,
                       dist=(-0.12, 0.03, 0.0, 0.0, 0.0), noise_px=0.0)
    cam = rig.cameras["cam0"]
    for i, v in enumerate(rig.views["cam0"]):
        T_cam_c0 = invert_T(rig.T_mocap_cam["cam0"]) @ v.T_mocap_marker @ rig.T_marker_corner0_true
        cv2.imwrite(str(tmp_path / f"b{i:02d}.png"), render_board_image(cam, T_cam_c0, rig.cols, rig.rows,
                                                                        rig.square_mm))
    r = intrinsics_from_images(list_images(tmp_path), rig.cols, rig.rows, rig.square_mm, progress=False)
    assert r.n_views == 10 and r.rms_px < 0.15
    assert abs(r.camera.fx - cam.fx) < 3.0 and abs(r.camera.fy - cam.fy) < 3.0
    assert np.hypot(r.camera.cx - cam.cx, r.camera.cy - cam.cy) < 4.0


def test_cli_json_and_read_back(shared_data, tmp_path, capsys):
    out = tmp_path / "left.json"
    rc = main(["-q", "intrinsics", str(shared_data / "opencv-left"), "--pattern", "9x6", "--json", "--out", str(out)])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("width", "height", "K", "dist", "rms_px", "n_views", "per_view_rms_px"):
        assert key in d
    assert d["n_views"] == 12 and len(d["per_view_rms_px"]) == 12
    assert abs(d["rms_px"] - REF["rms"]) < 0.01 and abs(d["K"][0][0] - REF["fx"]) < 0.5
    cam = read_intrinsics_json(out, "left")
    assert cam.size == (640, 480) and abs(cam.cy - REF["cy"]) < 0.5
    assert json.loads(out.read_text()) == d


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    assert main(["intrinsics", str(tmp_path), "--pattern", "9by6"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--pattern" in err[0]
    assert main(["intrinsics", str(tmp_path / "nope"), "--pattern", "9x6"]) == 2
    assert "not a folder" in capsys.readouterr().err
    with pytest.raises(InputError):
        read_intrinsics_json(tmp_path / "missing.json", "x")


def test_distortion_model_chosen_by_leave_one_view_out_on_real_images(shared_data):
    """OpenCV's 5 coefficients fit left*.jpg no better on held-out views than k1 k2 p1 p2: auto takes the
    simpler model, whose K stays within 1-sigma of the reference; a forced model is used as given."""
    paths = list_images(shared_data / "opencv-left")
    r = intrinsics_from_images(paths, 9, 6, 25.0, name="left", progress=False, dist_model="auto")
    loo = r.model_loo_rms_px
    assert set(loo) == {"k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"}
    assert r.dist_model == "k1k2p1p2"  # seen: 0.2034 px against k3's 0.2035, k1k2's 0.2137, rational's 0.2061
    assert loo["k1k2p1p2"] <= 1.01 * min(loo.values()) and loo["k1k2"] > 1.01 * min(loo.values())
    assert r.camera.dist[4] == 0.0
    for key, i in (("fx", 0), ("fy", 1), ("cx", 2), ("cy", 3)):
        assert abs(getattr(r.camera, key) - REF[key]) < max(r.std_intrinsics[i], 0.5), key
    forced = intrinsics_from_images(paths, 9, 6, 25.0, name="left", progress=False, dist_model="k1k2p1p2k3")
    assert forced.dist_model == "k1k2p1p2k3" and not forced.model_loo_rms_px
    assert abs(forced.camera.fx - REF["fx"]) < 0.5 and abs(forced.rms_px - REF["rms"]) < 0.01


def test_two_radial_terms_are_chosen_where_the_lens_has_only_those():
    rig = simulate_rig(n_cameras=1, n_views=14, noise_px=0.15, dist=(-0.12, 0.03, 0.0, 0.0, 0.0), seed=4,
                       scramble_order=False)
    corners = [v.corners_px for v in rig.views["cam0"]]
    r = calibrate_intrinsics(corners, rig.grid_corner0_mm, rig.cameras["cam0"].size, dist_model="auto")
    assert r.dist_model == "k1k2" and np.all(r.camera.dist[2:] == 0.0)
    with pytest.raises(CalibrationError, match="distortion model must be"):
        calibrate_intrinsics(corners, rig.grid_corner0_mm, rig.cameras["cam0"].size, dist_model="k4")


def test_cli_truncated_jpeg_and_unwritable_out_are_one_line(shared_data, tmp_path, capsys):
    """A board JPEG cut in half is named with what is wrong (the verified reader, not 'cannot read'); an
    ``--out`` below a file is refused before the solve."""
    import shutil

    d = tmp_path / "left"
    shutil.copytree(shared_data / "opencv-left", d)
    victim = d / "left03.jpg"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    capsys.readouterr()
    assert main(["-q", "intrinsics", str(d), "--pattern", "9x6"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("multilog: ")]   # not tqdm's
    assert len(err) == 1 and "left03.jpg" in err[0] and "truncated JPEG" in err[0], err
    shutil.copy(shared_data / "opencv-left" / "left03.jpg", victim)
    (tmp_path / "blocker").write_text("a file\n")
    assert main(["intrinsics", str(d), "--pattern", "9x6", "--out", str(tmp_path / "blocker" / "k.json")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("multilog: ")]
    assert len(err) == 1 and "cannot create the intrinsics file" in err[0] and "blocker" in err[0], err


def test_zhang_converges_on_a_strongly_distorted_lens():
    """12 close-ups of the demo studio's cam02 (seed 0, k1 -0.26, corner noise 0.07 px) at the default close-up
    distance and tilt (1.7-3.2 m, 0-45 deg, as the tiny and quick sizes take them): OpenCV's default stop (30
    iterations) ends 100+ px off in fx at 0.58 px RMS; the solve here reaches the truth within its 3 sigma at
    the noise floor (sqrt(2) x 0.07 px per corner)."""
    import dataclasses

    from multilog_bpy.calib.simulate import simulate_studio
    from multilog_bpy.synth.spec import SizeSpec, load_studio

    spec = load_studio(Path(__file__).resolve().parents[1] / "scenes" / "demo_warehouse.toml")
    d = SizeSpec()
    demo = dataclasses.replace(spec.size("demo"), intrinsics_views=12, intrinsics_distance_mm=d.intrinsics_distance_mm,
                               intrinsics_tilt_deg=d.intrinsics_tilt_deg, intrinsics_tracked=False)
    st = simulate_studio(dataclasses.replace(spec, sizes=dict(spec.sizes, demo=demo)), "demo", 0)
    true = st.rig.cameras["cam02"]
    views = st.free_views["cam02"]
    obj = np.asarray(st.rig.grid_corner0_mm, np.float32)
    ips = [np.asarray(v, np.float32).reshape(-1, 1, 2) for v in views]
    rms0, K0, *_ = cv2.calibrateCamera([obj] * len(ips), ips, true.size, None, None)
    assert rms0 > 0.3 and abs(K0[0, 0] - true.fx) > 30.0  # the trap: OpenCV's default stop
    r = calibrate_intrinsics(views, st.rig.grid_corner0_mm, true.size, name="cam02")
    assert r.n_views == len(views) and not r.dropped
    assert r.rms_px < 0.11
    got = np.array([r.camera.fx, r.camera.fy, r.camera.cx, r.camera.cy])
    want = np.array([true.fx, true.fy, true.cx, true.cy])
    assert np.all(np.abs(got - want) < 3 * r.std_intrinsics[:4]), (got - want, r.std_intrinsics[:4])
