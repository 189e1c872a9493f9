"""Real hand-eye data through ``multilog calibrate``'s joint solve, against the K-fixed OpenCV-only reference
(issue #20): six real photographs of a chessboard from a camera on a robot, with the robot's poses
(``tests/data/handeye-toolkit``, MIT; see its README). The loader, the session writer and the reference are
``benchmarks/calib_real_handeye.py``'s (which runs the same on the larger KUKA sets from a local path)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from multilog_bpy.calib.session import jackknife_threshold
from multilog_bpy.errors import InputError
from multilog_bpy.mocap import load_session_trajectories
from multilog_bpy.session import load_session
from multilog_bpy.transforms import invert_T

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
import calib_real_handeye as bench  # noqa: E402

DATA = REPO / "tests" / "data" / "handeye-toolkit"


def test_toolkit_loader_reads_the_poses_in_mm_and_the_board():
    images, poses, square_mm, board = bench.load_dataset(DATA)
    assert [p.name for p in images] == ["0.jpg", "4.jpg", "8.jpg", "12.jpg", "16.jpg", "20.jpg"]
    assert board == (11, 8) and square_mm == 20.0
    # 0.json's end2base, metres in the file
    assert np.allclose(poses[0][:3, 3], [-245.1210916042328, 199.83337819576263, 555.079996585846])
    assert np.allclose(poses[0][0, :3], [0.8483358000834954, 0.4197707800308347, -0.3226745458337243])
    R = poses[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-6)


def test_session_plays_the_inverse_robot_poses_at_the_image_frames(tmp_path):
    """Roles swapped: the board body is inv(T_base_gripper) at each image's mocap frame (hardware-triggered)."""
    images, poses, square_mm, (cols, rows) = bench.load_dataset(DATA)
    root = bench.write_session(tmp_path / "s", images, poses, cols, rows, square_mm)
    session = load_session(root)
    traj = load_session_trajectories(session)["Board"]
    recs = session.images("cam0", "board")
    assert len(recs) == 6 and all(r.mocap_frame is not None for r in recs)
    for k, r in enumerate(recs):
        assert np.allclose(traj.T_mocap_marker[r.mocap_frame], invert_T(poses[k]), atol=1e-6)
    assert session.board.cols == 11 and session.board.rows == 8 and session.board.square_mm == 20.0


def test_pose_side_given_by_session_toml_and_the_cli(tmp_path, capsys):
    """``[mocap] pose_error_side = "mocap"`` makes calibrate's held-out test try that side only (the flange
    frame on a hand-eye set); ``calibrate --pose-side marker`` overrides the file; a bad value is one error."""
    from multilog_bpy.calib.session import calibrate_session
    from multilog_bpy.cli import main

    images, poses, square_mm, (cols, rows) = bench.load_dataset(DATA)
    root = bench.write_session(tmp_path / "s", images, poses, cols, rows, square_mm)
    toml = root / "session.toml"
    toml.write_text(toml.read_text().replace('units = "mm"\n', 'units = "mm"\npose_error_side = "mocap"\n'))
    session = load_session(root)
    assert session.mocap.pose_error_side == "mocap"
    _, report = calibrate_session(session, "joint", progress=False, heldout_folds=6)
    pn = report["pose_noise"]
    assert pn["side"] == "mocap" and list(pn["choice"]["held_out_side_score"]) == ["mocap"]
    assert "pose noise in the mocap frame (given)" in pn["choice"]["reason"]
    out = tmp_path / "c.json"
    assert main(["-q", "calibrate", str(root), "--out", str(out), "--pose-side", "marker", "--heldout-folds", "0"]) == 0
    text = capsys.readouterr().out
    assert "tracked-pose noise (estimated, marker frame, 6 captures)" in text
    assert json.loads(out.read_text())["pose_noise"]["side"] == "marker"
    with pytest.raises(Exception, match="pose_side must be one of auto, marker, mocap"):
        calibrate_session(session, "joint", progress=False, pose_side="flange")
    toml.write_text(toml.read_text().replace('pose_error_side = "mocap"', 'pose_error_side = "flange"'))
    with pytest.raises(InputError, match="mocap.pose_error_side: 'flange' is not one of auto, marker, mocap"):
        load_session(root)


def test_bad_dataset_folders_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not a hand-eye dataset folder"):
        bench.load_dataset(tmp_path)
    (tmp_path / "RobotPosesVec.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0\n")
    with pytest.raises(InputError, match="line 1: expected 16 finite numbers") as e:
        bench.load_dataset(tmp_path)
    assert "RobotPosesVec.txt" in str(e.value)
    (tmp_path / "RobotPosesVec.txt").write_text(" ".join(["1", "0", "0", "0"] * 4) + "\n")
    with pytest.raises(InputError, match="not a rigid transform"):
        bench.load_dataset(tmp_path)
    d = tmp_path / "kit"
    d.mkdir()
    (d / "chessboard_config.json").write_text(json.dumps({"parameters": {"width": 11, "height": 8,
                                                                         "square_size": 0.02}}))
    (d / "0.json").write_text(json.dumps({"end2base": np.eye(4).tolist()}))
    with pytest.raises(InputError, match="no image beside this pose file") as e:
        bench.load_dataset(d)
    assert "0.json" in str(e.value)


@pytest.fixture(scope="module")
def exact(tmp_path_factory):
    """calibrate with the tracked poses exact (the reference's model)."""
    return bench.run(DATA, tmp_path_factory.mktemp("exact"), pose_noise=None)


@pytest.fixture(scope="module")
def estimated(tmp_path_factory):
    """calibrate as ``multilog calibrate`` runs by default (pose errors estimated, intrinsics auto)."""
    return bench.run(DATA, tmp_path_factory.mktemp("estimated"))


def test_exact_pose_model_meets_the_goals_against_the_reference(exact):
    """Same model as the reference: RMS within 1.02 (seen 1.005), K kept (the held-out test refused its
    change: gain -0.026 +- 0.049 px), within 3 reported sigma of the reference (0.34 / 0.17 sigma); its
    leave-one-view-out error matches the reference's (0.840 vs 0.836 px)."""
    assert exact["views_used"] == 6 and exact["reference_views"] == 6
    assert all(ok for ok, _ in bench.goals(exact).values()), bench.report_text(exact)
    assert abs(exact["reference"]["held_out_ratio"] - 1) < 0.02
    # the exact-pose model's own sigmas are far below the scatter over left-out views (s7real saw 3.3x and
    # 2.1x): the reported sigma is the larger of it and calibrate's leave-one-capture-out jackknife (one
    # Gauss-Newton step per capture), which matches the benchmark's jackknife of the six views solved one by
    # one, computed independently (seen 2.189 against 2.109 mm: each of six views moves the solution far
    # enough for the one step to differ by 4 %; within 1 % on 24 views, tests/test_calib_pose_model.py). Both
    # jackknifes hold the kept K, so both add its share in quadrature: calibrate's from its consider
    # covariance with Zhang's whole K covariance, the benchmark's by re-solving with K moved along that
    # covariance's eigenvectors; the two agree (seen 0.6810 / 0.6831 mm, 0.1000 / 0.1000 deg, board 0.0557 /
    # 0.0566 mm, 0.0211 / 0.0213 deg). The coefficients' correlations (fx-fy +0.99) matter: taken as
    # independent, the re-solves give 0.5922 mm / 0.1185 deg, board 0.3031 mm / 0.0920 deg (the check of
    # session 11, which agreed with the consider share of then because both left them out)
    assert not exact["intrinsics_refined"]
    assert exact["k_share_calibrate"] == pytest.approx(exact["k_share"], rel=0.05)
    assert exact["zhang_corr_fx_fy"] > 0.95 and exact["zhang_cov_vs_opencv_std"] < 1e-6
    assert exact["k_share_independent"][2] > 3 * exact["k_share"][2]
    assert exact["k_share"][0] > 0.2 * exact["sigma_center_mm"]  # the share matters here: 0.68 of 2.19 mm
    assert exact["sigma_center_mm"] == pytest.approx(exact["camera_jack"][0], rel=0.08)
    assert exact["sigma_rotation_deg"] == pytest.approx(exact["camera_jack"][1], rel=0.08)
    assert exact["sigma_center_mm"] == exact["sigma_jack"][0] > 2 * exact["sigma_model"][0]


def test_default_pose_model_on_six_real_views(estimated):
    """``multilog calibrate``'s default on six views: the poses taken as exact predict the left-out views better
    (0.840 against 1.219 px) but not significantly with six views (-0.298 +- 0.255 px), so the pose-noise model,
    the default, stays (kuka_2's 28 views take the poses as exact: RESULTS.md). K within Zhang's 3-sigma,
    within 3 reported sigma of the reference, the reported sigma the model's (the jackknife not significantly
    larger over six views). Not met here:
    its RMS at the measured poses is 1.86 x the reference's (the estimated per-capture pose noise absorbs the
    residuals of six captures); calibrate flags the camera (held-out 1.22 px against a fit of 0.74 px)."""
    assert estimated["pose_model"] == "estimated", estimated["pose_model_choice"]
    ch = estimated["pose_model_choice"]
    assert ch["chosen"] == "estimated" and ch["views"] == 6
    # the side of the pose noise: the flange frame scores the left-out views worse here (seen -5.26 +- 2.80
    # nats per view, 1.584 against 1.219 px held-out), so the marker frame stays (kuka_2: the flange, RESULTS.md)
    assert ch["side"] == "marker" == estimated["pose_side"] and ch["side_gain"] < 2 * ch["side_gain_se"]
    assert set(ch["held_out_side_score"]) == {"marker", "mocap"}
    assert ch["held_out_side_px"]["mocap"] > ch["held_out_side_px"]["marker"]
    assert ch["held_out_exact_px"] < ch["held_out_estimated_px"] and -ch["gain_px"] < 2 * ch["gain_se_px"]
    g = bench.goals(estimated)
    assert g["K"][0] and g["distance"][0], bench.report_text(estimated)
    # the like-for-like fit figure of the pose-noise model is the prediction of left-out views: 1.46 x here
    assert not g["fit"][0] and "leave-one-view-out" in g["fit"][1]
    assert estimated["reference"]["held_out_ratio"] > 1.3
    assert estimated["held_out_flagged"]
    # calibrate's capture jackknife against the benchmark's six views solved one by one, each with the kept
    # K's share added (seen 1.5976 / 1.5980 mm, 0.2334 / 0.2332 deg; board 1.4094 / 1.4088 mm, 0.2360 / 0.2357
    # deg; the shares 0.8628 / 0.8638 mm, 0.0908 / 0.0908 deg, board 0.2652 / 0.2659 mm, 0.0405 / 0.0405 deg)
    assert estimated["k_share_calibrate"] == pytest.approx(estimated["k_share"], rel=0.05)
    assert estimated["sigma_jack"] == pytest.approx([*estimated["camera_jack"], *estimated["board_jack"]], rel=0.08)
    # over six views the jackknife's data part (without the K share) is not significantly above the model's
    # (camera rotation sqrt(0.2334^2 - 0.0908^2) = 0.215 against sqrt(0.1859^2 - 0.0908^2) = 0.162 deg: 1.33 x,
    # the threshold for 6 groups 1.49 x), so the model's sigma is reported; the jackknifes are within that
    # threshold of it
    assert estimated["sigma_center_mm"] == estimated["sigma_model"][0]
    assert estimated["sigma_rotation_deg"] == estimated["sigma_model"][1]
    thr = jackknife_threshold(6)
    reported = [estimated[k] for k in ("sigma_center_mm", "sigma_rotation_deg", "sigma_board_mm", "sigma_board_deg")]
    assert all(thr * s >= jk for s, jk in zip(reported, [*estimated["camera_jack"], *estimated["board_jack"]],
                                              strict=True))


def test_the_kept_K_share_is_linear_in_its_covariance_on_six_real_views(tmp_path):
    """The consider share of a kept K is ``S C_KK S^T``: linear in K's covariance, so K 100 x more certain gives a
    share 10 x smaller, and it equals the benchmark's re-solves along the covariance's eigenvectors. On these six
    views the pose noise's variance components were still moving after their 5 rounds (the rotation 0.082 ->
    0.101 -> 0.108 deg), and the solve kept the last estimate without solving at it: the covariances built from
    the kept sigmas (the consider problem's) differed from the solve's own Jacobian, which put a floor of 0.27 mm
    / 0.05 deg into the "K share" whatever K's covariance (seen 0.269 mm for a K 1-sigma of 3e-4). The solve now
    ends at the sigmas it reports (``joint._solve_vce``)."""
    from multilog_bpy.calib.detection_cache import DetectionCache
    from multilog_bpy.calib.intrinsics import calibrate_intrinsics, detect_in_images
    from multilog_bpy.calib.joint import solve_joint
    from multilog_bpy.calib.localize import BoardView, orient_views, solve_paper
    from multilog_bpy.calib.session import board_start

    images, poses, square_mm, (cols, rows) = bench.load_dataset(DATA)
    root = bench.write_session(tmp_path / "s", images, poses, cols, rows, square_mm)
    session = load_session(root)
    grid = session.board.corners_corner0_mm()
    paths = [root / "cameras" / "cam0" / "board" / f"{k:06d}.png" for k in range(len(images))]
    found, _, size = detect_in_images(paths, cols, rows, progress=False, cache=DetectionCache(None))
    frame = {str(p): k for k, p in enumerate(paths)}
    raw = [BoardView(p, invert_T(poses[frame[p]]), c) for p, c in found.items()]
    z = calibrate_intrinsics([v.corners_px for v in raw], grid, size, dist_model="k1k2")
    cams = {"cam0": z.camera}
    T_start, _, _ = board_start(cams, {"cam0": raw}, grid, cols, rows, session.board.T_marker_corner0)
    views, _ = orient_views(z.camera, raw, T_start, grid, cols, rows, name="cam0")
    init = {"cam0": solve_paper(z.camera, views, T_start, grid, name="cam0").T_mocap_cam}
    C = z.cov_intrinsics
    j = {s: solve_joint(cams, {"cam0": views}, init, T_start, grid, board_prior=None, jackknife=False,
                        intrinsics_sigma={"cam0": s ** 2 * C}) for s in (1.0, 0.1)}
    c = {s: r.cameras["cam0"] for s, r in j.items()}
    assert c[1.0].consider_center_mm > 0.5  # seen 0.78 mm: a share that matters
    for a in ("consider_center_mm", "consider_rotation_deg"):
        assert 10 * getattr(c[0.1], a) == pytest.approx(getattr(c[1.0], a), rel=0.01)
    assert 10 * j[0.1].consider_board_mm == pytest.approx(j[1.0].consider_board_mm, rel=0.01)
    share = bench.k_share_by_resolves(z.camera, list(c[1.0].views), c[1.0], j[1.0], grid, C,
                                      (j[1.0].pose_sigma_mm, j[1.0].pose_sigma_deg), j[1.0].corner_sigma_px)
    assert [c[1.0].consider_center_mm, c[1.0].consider_rotation_deg] == pytest.approx(share["camera"], rel=0.03)
    assert [j[1.0].consider_board_mm, j[1.0].consider_board_deg] == pytest.approx(share["board"], rel=0.03)
