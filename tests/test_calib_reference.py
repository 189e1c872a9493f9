"""The joint solve against an OpenCV-only hand-eye pipeline built from OpenCV calls (calibrateCamera for K,
calibrateRobotWorldHandEye for the start, Levenberg-Marquardt on the two rigid transforms with K fixed:
``benchmarks/calib_real_handeye.opencv_reference``, which the real-data benchmark and
``tests/test_calib_real_handeye.py`` use too), on a simulated hand-eye set whose tracked poses have errors
(simulate_rig: 0.5 mm / 0.05 deg per axis)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from multilog_bpy.calib.heldout import choose_intrinsics, held_out
from multilog_bpy.calib.joint import solve_joint
from multilog_bpy.calib.localize import orient_views
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.transforms import pose_error

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from calib_real_handeye import opencv_reference  # noqa: E402  (the reference the real-data benchmark uses)

POSE_MM, POSE_DEG, CORNER_PX = 0.5, 0.05, 0.2


@pytest.fixture(scope="module")
def case():
    rig = simulate_rig(n_cameras=1, n_views=24, cols=9, rows=6, square_mm=40.0, noise_px=CORNER_PX,
                       pose_noise_mm=POSE_MM, pose_noise_deg=POSE_DEG, distance_mm=(800.0, 1800.0), f_px=2000.0,
                       width=1928, height=1208, seed=3)
    g = rig.grid_corner0_mm
    views = orient_views(rig.cameras["cam0"], rig.views["cam0"], rig.T_marker_corner0_nominal, g, rig.cols,
                         rig.rows)[0]
    ref = opencv_reference(views, g, (1928, 1208), leave_one_out=False)
    cam = rig.cameras["cam0"].with_(K=ref["K"], dist=ref["dist"])
    return dict(rig=rig, views=views, cam=cam, std=ref["std"], T_mocap_cam_ref=ref["T_mocap_cam"],
                X_ref=ref["T_marker_corner0"], rms_ref=ref["rms_px"])


def _K4(cam):
    return np.array([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]])


def test_pose_error_model_meets_the_reference_and_stays_honest(case):
    rig, cam, n = case["rig"], case["cam"], "cam0"
    init = {n: case["T_mocap_cam_ref"]}
    j = solve_joint({n: cam}, {n: case["views"]}, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                    refine_intrinsics={n}, intrinsics_prior={n: case["std"]}, board_prior=None)
    c = j.cameras[n]
    # fit at least as good as the K-fixed OpenCV pipeline. At the measured poses the reference is the optimum
    # (it minimises exactly that) and overfits the pose errors: 1.268 px, less than the truth's 1.298 px
    # (true K, cameras, offset); ours 1.336 px, within 6 % of it
    assert c.rms_px <= 1.02 * case["rms_ref"]
    assert case["rms_ref"] <= c.rms_measured_poses_px <= 1.06 * case["rms_ref"]
    # the noise levels are recovered from the residuals (per axis)
    assert abs(j.corner_sigma_px / CORNER_PX - 1) < 0.1
    assert abs(j.pose_sigma_mm / POSE_MM - 1) < 0.3 and abs(j.pose_sigma_deg / POSE_DEG - 1) < 0.3
    # K stays within Zhang's 3-sigma
    assert np.all(np.abs(_K4(c.camera) - _K4(cam)) < 3 * case["std"][:4])
    # distance to the K-fixed reference within the reported 3-sigma; truth within the reported 2-sigma
    dt, dr = pose_error(c.T_mocap_cam, case["T_mocap_cam_ref"])
    assert dt < 3 * c.sigma_center_mm and dr < 3 * c.sigma_rotation_deg
    # truth within the reported 3-sigma (one sample; coverage over seeds: benchmarks/calib_coverage.py)
    dt, dr = pose_error(c.T_mocap_cam, rig.T_mocap_cam[n])
    assert dt < 3 * c.sigma_center_mm and dr < 3 * c.sigma_rotation_deg


def test_exact_pose_model_is_overconfident(case):
    """The old model (tracked poses exact) on the same data: its claimed 1-sigma is far below its true error."""
    rig, cam, n = case["rig"], case["cam"], "cam0"
    j = solve_joint({n: cam}, {n: case["views"]}, {n: case["T_mocap_cam_ref"]}, rig.T_marker_corner0_nominal,
                    rig.grid_corner0_mm, pose_noise=None, board_prior=None)
    c = j.cameras[n]
    dt, _ = pose_error(c.T_mocap_cam, rig.T_mocap_cam[n])
    assert dt > 5 * c.sigma_center_mm  # seen: 3.1 mm against a claimed 0.14 mm
    # and it is the reference model (soft-L1 instead of squares): near the OpenCV pipeline's solution
    dt, dr = pose_error(c.T_mocap_cam, case["T_mocap_cam_ref"])
    assert dt < 1.0 and dr < 0.02


def test_held_out_error_prefers_the_pose_model_and_keeps_K(case):
    rig, cam, n = case["rig"], case["cam"], "cam0"
    args = ({n: cam}, {n: case["views"]}, {n: case["T_mocap_cam_ref"]}, rig.T_marker_corner0_nominal,
            rig.grid_corner0_mm)
    j, h, dec = choose_intrinsics(*args, {n}, folds=4, board_prior=None, intrinsics_prior={n: case["std"]})
    # Zhang's focal lengths are 4.5 px (2.5 sigma) off here: refining pays on the held-out views (seen: gain
    # 0.055 +- 0.022 px), and the refined K is nearer the truth, within Zhang's 3-sigma of its start
    assert dec[n].refined and dec[n].gain_px > 2 * dec[n].gain_se_px
    K_true, K_z, K_j = _K4(rig.cameras[n]), _K4(cam), _K4(j.cameras[n].camera)
    assert np.all(np.abs(K_j - K_true)[:2] < np.abs(K_z - K_true)[:2])
    assert np.all(np.abs(K_j - K_z) < 3 * case["std"][:4])
    exact = solve_joint(*args, pose_noise=None, board_prior=None)
    h_exact = held_out(exact, {n: cam}, rig.grid_corner0_mm, folds=4, pose_noise=None, board_prior=None)
    assert h[n].rms_px < h_exact[n].rms_px
    assert len(h[n].per_view_rms_px) == len(case["views"]) and not h[n].flagged
    assert h[n].rms_px > h[n].fit_rms_px  # predicting unseen views is harder than fitting them


def test_fixed_K_uncertainty_enters_the_reported_sigma(case):
    """K kept fixed at Zhang's estimate (2.5 sigma off here): with ``intrinsics_sigma`` its uncertainty is in
    the camera's sigma (larger than without, the solution unchanged), in its capture jackknife too (by the same
    variance: ``consider_*``), and the truth falls within 3 sigma."""
    rig, cam, n = case["rig"], case["cam"], "cam0"
    args = ({n: cam}, {n: case["views"]}, {n: case["T_mocap_cam_ref"]}, rig.T_marker_corner0_nominal,
            rig.grid_corner0_mm)
    plain = solve_joint(*args, board_prior=None).cameras[n]
    cons = solve_joint(*args, board_prior=None, intrinsics_sigma={n: case["std"]}).cameras[n]
    assert np.allclose(cons.T_mocap_cam, plain.T_mocap_cam) and np.allclose(cons.camera.K, cam.K)
    assert cons.sigma_center_mm > 1.2 * plain.sigma_center_mm and cons.sigma_rotation_deg > plain.sigma_rotation_deg
    # the capture jackknife (K held in it) carries the same K share: variances add (issue 20, session 11)
    assert plain.consider_center_mm == 0.0 == plain.consider_rotation_deg
    for a in ("center_mm", "rotation_deg"):
        share = getattr(cons, f"sigma_{a}") ** 2 - getattr(plain, f"sigma_{a}") ** 2
        assert getattr(cons, f"consider_{a}") ** 2 == pytest.approx(share, rel=1e-6)
        assert getattr(cons, f"jack_{a}") ** 2 == pytest.approx(getattr(plain, f"jack_{a}") ** 2 + share, rel=1e-6)
        assert getattr(cons, f"jack_{a}") > getattr(plain, f"jack_{a}")
    dt, dr = pose_error(cons.T_mocap_cam, rig.T_mocap_cam[n])
    assert dt < 3 * cons.sigma_center_mm and dr < 3 * cons.sigma_rotation_deg
