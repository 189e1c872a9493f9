"""Issue 20, findings 1-3 of the real hand-eye data: the tracked-pose model chosen by held-out error
(``heldout.choose_pose_model``), the jackknife of the held-out folds in the reported sigma, and the minimum
relative gain of the held-out test (``heldout.significant``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multilog_bpy.calib.heldout import (
    MIN_REL_GAIN,
    PoseModelDecision,
    choose_pose_model,
    held_out,
    jackknife_sigma,
    significant,
)
from multilog_bpy.calib.joint import solve_joint
from multilog_bpy.calib.localize import orient_views
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.transforms import make_T, pose_error


def _rig(pose_mm, pose_deg, seed=3):
    rig = simulate_rig(n_cameras=1, n_views=24, noise_px=0.2, pose_noise_mm=pose_mm, pose_noise_deg=pose_deg,
                       seed=seed)
    views = {n: orient_views(rig.cameras[n], rig.views[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                             rig.cols, rig.rows)[0] for n in rig.cameras}
    return rig, views


@pytest.mark.parametrize("pose_mm,pose_deg,expected", [(0.0, 0.0, "estimated"), (1.0, 0.1, "estimated")])
def test_pose_model_chosen_by_held_out_error(pose_mm, pose_deg, expected):
    """Tracked poses exact: the estimated model finds next to no pose noise and the exact one predicts no
    better (seen: 0.0001 px), so the default pose-noise model stays. Poses 1 mm / 0.1 deg off per axis: the
    estimated model predicts the left-out views better (seen: 0.031 +- 0.015 px of 0.68 px, leave-one-view-out)
    and is kept. The exact model is taken where it predicts significantly better: the real six-view set in
    tests/test_calib_real_handeye.py."""
    rig, views = _rig(pose_mm, pose_deg)
    j, h, dec, pm = choose_pose_model(rig.cameras, views, rig.T_mocap_cam, rig.T_marker_corner0_nominal,
                                      rig.grid_corner0_mm, set(), folds=24, board_prior=None)
    assert isinstance(pm, PoseModelDecision) and pm.chosen == expected and dec == {}
    assert pm.n_views == len(views["cam0"])
    if pose_mm == 0.0:
        assert pm.estimated_sigma_mm < 0.1 and abs(pm.gain_px) < 0.01 * pm.exact_px
        assert "the pose-noise model is kept" in pm.reason and j.pose_sigma_mm < 0.1
    else:
        assert pm.gain_px > 2 * pm.gain_se_px and pm.estimated_px < pm.exact_px
        assert abs(j.pose_sigma_mm / pose_mm - 1) < 0.3 and "kept" in pm.reason
    # the final solve is the chosen model's: its held-out figure is the test's
    assert h["cam0"].rms_px == pytest.approx(pm.estimated_px if expected == "estimated" else pm.exact_px)


def test_jackknife_sigma_by_hand():
    """Four folds whose camera centres sit at x = 0, 1, 2, 3 mm (mean 1.5), rotations 0 / 0 / 0 / 0.4 deg
    about z: var_x = 3/4 * (2.25 + 0.25 + 0.25 + 2.25) = 3.75 mm^2, var_rz = 3/4 * (3 * 0.01 + 0.09) = 0.09."""
    Ts = [make_T(Rotation.from_euler("z", a, degrees=True).as_matrix(), [x, 0.0, 0.0])
          for x, a in ((0, 0), (1, 0), (2, 0), (3, 0.4))]
    st, sr = jackknife_sigma(Ts, np.eye(4))
    assert st == pytest.approx(np.sqrt(3.75)) and sr == pytest.approx(0.3)
    assert all(np.isnan(jackknife_sigma(Ts[:2], np.eye(4))))


def test_jackknife_makes_the_exact_model_honest():
    """The exact-pose model on poses 0.5 mm / 0.05 deg off: its model sigma is far below its true error, the
    jackknife of its held-out folds is not, and covers the truth within 3 sigma on every seed."""
    for seed in (3, 4, 5):
        rig, views = _rig(0.5, 0.05, seed)
        kw = dict(pose_noise=None, board_prior=None)
        j = solve_joint(rig.cameras, views, rig.T_mocap_cam, rig.T_marker_corner0_nominal, rig.grid_corner0_mm, **kw)
        h = held_out(j, rig.cameras, rig.grid_corner0_mm, folds=10, **kw)["cam0"]
        c = j.cameras["cam0"]
        dt, dr = pose_error(c.T_mocap_cam, rig.T_mocap_cam["cam0"])
        assert h.jack_folds == 10 and h.jack_center_mm > 2 * c.sigma_center_mm
        assert dt < 3 * h.jack_center_mm and dr < 3 * h.jack_rotation_deg
        assert np.isfinite(h.jack_board_mm) and np.isfinite(h.jack_board_deg)
        # the solve's own leave-one-capture-out jackknife (the reported one) is as honest, without the folds
        assert j.jack_captures == 24 and c.jack_center_mm > 2 * c.sigma_center_mm
        assert dt < 3 * c.jack_center_mm and dr < 3 * c.jack_rotation_deg
        bt, br = pose_error(j.T_marker_corner0, rig.T_marker_corner0_true)
        assert bt < 3 * j.jack_board_mm and br < 3 * j.jack_board_deg


@pytest.mark.parametrize("pose_noise,n_views", [(None, 24), ("estimate", 12)])
def test_capture_jackknife_matches_solving_each_capture(pose_noise, n_views):
    """The leave-one-capture-out jackknife of ``solve_joint`` (one Gauss-Newton step per capture) against the
    same jackknife with every capture left out and the rest solved again (an independent computation: the full
    nonlinear solve per fold, the estimated noise kept, no drops). Seen on 24 views, poses exact: 1.556 /
    1.553 mm, 0.02453 / 0.02450 deg (with the IRLS weight alone in the normal matrix, without the loss's
    curvature: 1.466 mm, 6 % low); pose noise estimated: within 0.5 %."""
    rig = simulate_rig(n_cameras=1, n_views=n_views, noise_px=0.2, pose_noise_mm=0.5 if pose_noise is None else 1.0,
                       pose_noise_deg=0.05 if pose_noise is None else 0.1, seed=3)
    views = orient_views(rig.cameras["cam0"], rig.views["cam0"], rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                         rig.cols, rig.rows)[0]
    kw = dict(board_prior=None)
    j = solve_joint(rig.cameras, {"cam0": views}, rig.T_mocap_cam, rig.T_marker_corner0_nominal,
                    rig.grid_corner0_mm, pose_noise=pose_noise, **kw)
    c = j.cameras["cam0"]
    vs = list(c.views)
    assert j.jack_captures == len(vs) == n_views
    fixed = None if pose_noise is None else (j.pose_sigma_mm, j.pose_sigma_deg)
    Ts, Bs = [], []
    for i in range(len(vs)):
        f = solve_joint(rig.cameras, {"cam0": vs[:i] + vs[i + 1:]}, {"cam0": c.T_mocap_cam}, j.T_marker_corner0,
                        rig.grid_corner0_mm, pose_noise=fixed, max_rounds=0, jackknife=False,
                        corner_sigma_px=j.corner_sigma_px if np.isfinite(j.corner_sigma_px) else 1.0, **kw)
        assert np.isnan(f.jack_board_mm) and f.jack_captures == 0
        Ts.append(f.cameras["cam0"].T_mocap_cam)
        Bs.append(f.T_marker_corner0)
    (ct, cr), (bt, br) = jackknife_sigma(Ts, c.T_mocap_cam), jackknife_sigma(Bs, j.T_marker_corner0)
    assert c.jack_center_mm == pytest.approx(ct, rel=0.03) and c.jack_rotation_deg == pytest.approx(cr, rel=0.03)
    assert j.jack_board_mm == pytest.approx(bt, rel=0.03) and j.jack_board_deg == pytest.approx(br, rel=0.03)


def test_minimum_relative_gain_by_hand():
    """kuka_2 (exact model): a gain of 0.0021 +- 0.0009 px of 1.267 px is 2.3 SE but 0.17 %: not kept; the
    same significance at 2 % of the RMS is; 1 % of a 1 px RMS needs more than 0.01 px."""
    assert MIN_REL_GAIN == 0.01
    assert not significant(0.0021, 0.0009, 1.267)
    assert significant(0.0253, 0.011, 1.267)
    assert not significant(0.0099, 0.001, 1.0) and significant(0.0101, 0.001, 1.0)
    assert not significant(0.05, 0.03, 1.0)  # 1.7 SE
    assert not significant(0.0, 0.0, 1.0) and not significant(-0.1, 0.01, 1.0)


def test_jackknife_replaces_the_model_sigma_only_where_significantly_larger():
    """The chi-square quantiles by hand (tables): chi2(28) 95 % = 41.337 -> sqrt(41.337 / 28) = 1.2150 for 29
    captures (kuka_1); chi2(4) 95 % = 9.488 -> 1.5401 for a camera with 5 views (the studio's fewest). A
    jackknife 1.3x the model's over 29 groups replaces it; 1.1x does not, nor 1.5x over 5 views."""
    from multilog_bpy.calib.session import _honest_sigma, jackknife_threshold

    assert jackknife_threshold(29) == pytest.approx(np.sqrt(41.337 / 28), abs=1e-4)
    assert jackknife_threshold(5) == pytest.approx(np.sqrt(9.488 / 4), abs=1e-4)
    assert jackknife_threshold(1) == np.inf
    s = _honest_sigma(1.0, 0.1, 1.3, 0.11, 29, "center")
    assert s["sigma_center_mm"] == 1.3 and s["sigma_rotation_deg"] == 0.1
    assert s["sigma_center_model_mm"] == 1.0 and s["sigma_rotation_jackknife_deg"] == 0.11
    s = _honest_sigma(1.0, 0.1, 1.5, 0.2, 5, "translation")
    assert s["sigma_translation_mm"] == 1.0 and s["sigma_rotation_deg"] == 0.2
    nan = float("nan")
    s = _honest_sigma(1.0, 0.1, nan, nan, 2, "center")  # no jackknife (below 3 captures): the model's
    assert s["sigma_center_mm"] == 1.0 and s["sigma_rotation_deg"] == 0.1


def test_jackknife_test_compares_the_parts_without_the_fixed_K_share():
    """A fixed K's share (0.8 mm) is in both sigmas (added in quadrature); the test compares the data's parts:
    model sqrt(1.0^2 - 0.8^2) = 0.6, jackknife sqrt(1.15^2 - 0.8^2) = 0.8261, 1.377 x > 1.215 over 29 groups,
    so the jackknife (1.15, with the share) is reported, where the totals alone (1.15 x) would keep the
    model's. A share larger than the jackknife (a numerical corner) leaves the model's."""
    from multilog_bpy.calib.session import _honest_sigma

    s = _honest_sigma(1.0, 0.1, 1.15, 0.11, 29, "center", 0.8, 0.0)
    assert s["sigma_center_mm"] == 1.15 and s["sigma_rotation_deg"] == 0.1
    assert s["sigma_center_intrinsics_mm"] == 0.8 and s["sigma_rotation_intrinsics_deg"] == 0.0
    assert _honest_sigma(1.0, 0.1, 1.15, 0.11, 29, "center")["sigma_center_mm"] == 1.0
    assert _honest_sigma(1.0, 0.1, 1.1, 0.11, 29, "center", 1.2, 0.0)["sigma_center_mm"] == 1.0


def test_capture_jackknife_with_the_fixed_K_share_covers_the_truth():
    """K fixed at a K drawn from its stated 1-sigma (0.3 px on fx, fy, cx, cy; 5e-4, 2e-4 on k1, k2) and the
    tracked poses taken as exact on poses 0.5 mm / 0.05 deg off (so the capture jackknife is reported), 24
    seeds: the error / reported sigma RMS of the camera rotation is 1.06 with the K share in the jackknife,
    1.43 without (the jackknife holds K; cx, cy turn the camera); the centre 0.90 against 1.00. The z-RMS is
    the honest figure: the error's norm against the root of the covariance trace."""
    from multilog_bpy.calib.session import _honest_sigma

    sig_k = np.array([0.3, 0.3, 0.3, 0.3, 5e-4, 2e-4, 0.0, 0.0, 0.0])
    z = []
    for seed in range(24):
        rig = simulate_rig(n_cameras=1, n_views=24, noise_px=0.2, pose_noise_mm=0.5, pose_noise_deg=0.05, seed=seed)
        cam = rig.cameras["cam0"]
        views = orient_views(cam, rig.views["cam0"], rig.T_marker_corner0_nominal, rig.grid_corner0_mm, rig.cols,
                             rig.rows)[0]
        e = np.random.default_rng(100 + seed).normal(size=9) * sig_k
        K = cam.K + np.array([[e[0], 0, e[2]], [0, e[1], e[3]], [0, 0, 0]])
        j = solve_joint({"cam0": cam.with_(K=K, dist=cam.dist + e[4:])}, {"cam0": views}, rig.T_mocap_cam,
                        rig.T_marker_corner0_nominal, rig.grid_corner0_mm, pose_noise=None, board_prior=None,
                        intrinsics_sigma={"cam0": sig_k.tolist()})
        c = j.cameras["cam0"]
        dt, dr = pose_error(c.T_mocap_cam, rig.T_mocap_cam["cam0"])
        with_k = _honest_sigma(c.sigma_center_mm, c.sigma_rotation_deg, c.jack_center_mm, c.jack_rotation_deg,
                               len(c.views), "center", c.consider_center_mm, c.consider_rotation_deg)
        assert with_k["sigma_center_mm"] == c.jack_center_mm and with_k["sigma_rotation_deg"] == c.jack_rotation_deg
        held_k = [np.sqrt(c.jack_center_mm ** 2 - c.consider_center_mm ** 2),
                  np.sqrt(c.jack_rotation_deg ** 2 - c.consider_rotation_deg ** 2)]
        z.append([dt / c.jack_center_mm, dr / c.jack_rotation_deg, dt / held_k[0], dr / held_k[1]])
    zr = np.sqrt(np.mean(np.square(z), axis=0))
    assert 0.75 < zr[0] < 1.25 and 0.8 < zr[1] < 1.25
    assert zr[3] > 1.3 and zr[3] > 1.25 * zr[1]


def test_capture_jackknife_takes_the_folds_drop_round():
    """One capture's tracked pose 7.8 mm off (pose noise given, 1 mm / 0.1 deg per axis): the full solve keeps
    it (just under POSE_OUTLIER_Z), but without some other captures its correction crosses 5 sigma and the
    fold's drop round drops it. The one-step jackknife with the drop round taken to first order
    (``capture_jackknife``'s ``drop``) against every capture left out and the rest solved again with one drop
    round, as the real-data benchmark does (seen 5.0731 / 5.0714 mm, 0.07496 / 0.07494 deg, 4 folds drop; the
    one-step without the drop round 3.111 mm, as the re-solves without it, 3.112 mm)."""
    from multilog_bpy.transforms import make_T

    rig = simulate_rig(n_cameras=1, n_views=16, noise_px=0.2, pose_noise_mm=1.0, pose_noise_deg=0.1, seed=3)
    g = rig.grid_corner0_mm
    views = orient_views(rig.cameras["cam0"], rig.views["cam0"], rig.T_marker_corner0_nominal, g, rig.cols,
                         rig.rows)[0]
    views[0] = dataclasses.replace(views[0], T_mocap_marker=views[0].T_mocap_marker @ make_T(np.eye(3), [7.8, 0, 0]))
    kw = dict(board_prior=None, pose_noise=(1.0, 0.1))
    j = solve_joint(rig.cameras, {"cam0": views}, rig.T_mocap_cam, rig.T_marker_corner0_nominal, g, **kw)
    c = j.cameras["cam0"]
    assert c.dropped == () and len(c.views) == 16
    one_step = solve_joint(rig.cameras, {"cam0": views}, rig.T_mocap_cam, rig.T_marker_corner0_nominal, g,
                           max_rounds=0, **kw)  # no drop rounds: the one step without them
    assert np.allclose(one_step.cameras["cam0"].T_mocap_cam, c.T_mocap_cam, atol=1e-6)
    Ts, Bs, dropped = [], [], 0
    for i in range(16):
        f = solve_joint(rig.cameras, {"cam0": views[:i] + views[i + 1:]}, {"cam0": c.T_mocap_cam}, j.T_marker_corner0,
                        g, max_rounds=1, jackknife=False, corner_sigma_px=j.corner_sigma_px, **kw)
        dropped += len(f.cameras["cam0"].dropped)
        Ts.append(f.cameras["cam0"].T_mocap_cam)
        Bs.append(f.T_marker_corner0)
    (ct, cr), (bt, br) = jackknife_sigma(Ts, c.T_mocap_cam), jackknife_sigma(Bs, j.T_marker_corner0)
    assert dropped >= 2
    assert c.jack_center_mm == pytest.approx(ct, rel=0.02) and c.jack_rotation_deg == pytest.approx(cr, rel=0.02)
    assert j.jack_board_mm == pytest.approx(bt, rel=0.02) and j.jack_board_deg == pytest.approx(br, rel=0.02)
    assert c.jack_center_mm > 1.4 * one_step.cameras["cam0"].jack_center_mm
