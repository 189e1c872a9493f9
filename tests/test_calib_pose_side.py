"""Issue 20: the side of the tracked-pose noise (``joint.POSE_SIDES``): in the tracked body's frame ('marker', a
mocap rigid body) or in the tracking system's ('mocap': on a robot hand-eye set the flange, where the robot's
errors arise), chosen by the held-out score of the left-out views or given (session.toml / calibrate)."""

from __future__ import annotations

import numpy as np
import pytest

from multilog_bpy.calib.heldout import HeldOut, choose_pose_model, choose_side
from multilog_bpy.calib.joint import _Problem, apply_pose_error, group_captures, solve_joint, view_log_score
from multilog_bpy.calib.localize import BoardView
from multilog_bpy.calib.simulate import simulate_handeye, simulate_rig
from multilog_bpy.camera import Camera
from multilog_bpy.errors import CalibrationError
from multilog_bpy.transforms import T_from_euler, invert_T, make_T


def test_apply_pose_error_sides_by_hand():
    """A pose 1000 mm along x, a correction of 90 deg about z and 5 mm along y. Marker side, ``T @ E``: the
    body's point (1, 0, 0) goes to E (0, 1 + 5, 0) then T: (1000, 6, 0). Mocap side, ``E @ T``: T gives
    (1001, 0, 0), E turns it about the mocap origin to (0, 1001, 0) and adds 5 mm: (0, 1006, 0)."""
    T = make_T(np.eye(3), [1000.0, 0.0, 0.0])[None]
    d = np.array([[0.0, 5.0, 0.0, 0.0, 0.0, np.pi / 2]])
    p = np.array([1.0, 0.0, 0.0, 1.0])
    assert apply_pose_error(T, d, "marker")[0] @ p == pytest.approx([1000.0, 6.0, 0.0, 1.0])
    assert apply_pose_error(T, d, "mocap")[0] @ p == pytest.approx([0.0, 1006.0, 0.0, 1.0])
    assert apply_pose_error(T, np.zeros((1, 6)), "mocap")[0] == pytest.approx(T[0])


def _pinhole_derivative(K, p_cam):
    """d(u, v) / d(p_cam) of a distortion-free pinhole, by hand: u = fx x / z + cx, v = fy y / z + cy."""
    x, y, z = p_cam
    return np.array([[K[0, 0] / z, 0.0, -K[0, 0] * x / z ** 2], [0.0, K[1, 1] / z, -K[1, 1] * y / z ** 2]])


def _skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


@pytest.mark.parametrize("side", ["marker", "mocap"])
def test_pose_correction_jacobian_by_hand(side):
    """The joint solve's forward-difference Jacobian in a capture's correction [v, w] at 0 against the hand
    derivation. A corner q in the marker frame, p = T_mocap_marker q in the mocap frame, p_c = R_cm p + t_cm in
    the camera. Marker side, ``M [Rot(w) | v] q``: dp_c/dv = R_cm R_m, dp_c/dw = -R_cm R_m [q]x. Mocap side,
    ``[Rot(w) | v] M q``: dp_c/dv = R_cm, dp_c/dw = -R_cm [p]x. Then the pinhole's derivative."""
    K = np.array([[1200.0, 0, 640], [0, 1190.0, 480], [0, 0, 1]])
    cam = Camera("c", 1280, 960, K, np.zeros(5))
    grid = np.array([[0.0, 0, 0], [100, 0, 0], [0, 80, 0], [100, 80, 0]])
    T_marker_corner0 = T_from_euler("xyz", [170, 5, 10], [20.0, -30.0, 15.0])
    T_cam_mocap = T_from_euler("xyz", [3, -4, 2], [30.0, 20.0, 10.0])
    # the board 1.5 m in front of the camera
    T_mocap_marker = invert_T(T_cam_mocap) @ T_from_euler("xyz", [8, -6, 30], [-50.0, -40.0, 1500.0]) @ \
        invert_T(T_marker_corner0)
    v = BoardView("v", T_mocap_marker, np.zeros((4, 2)))
    prob = _Problem({"c": cam}, {"c": [v]}, {"c": T_cam_mocap}, T_marker_corner0, grid, False, set(),
                    captures=group_captures({"c": [v]}), pose_sigma=(1.0, 0.01), pose_side=side)
    x = np.zeros(prob.n_params)
    J = prob.jacobian(x, prob(x), step=1e-7).toarray()[:8, prob.pose_start:prob.pose_start + 6]
    R_cm, t_cm, R_m = T_cam_mocap[:3, :3], T_cam_mocap[:3, 3], T_mocap_marker[:3, :3]
    for i, g in enumerate(grid):
        q = T_marker_corner0[:3, :3] @ g + T_marker_corner0[:3, 3]
        p = T_mocap_marker[:3, :3] @ q + T_mocap_marker[:3, 3]
        p_c = R_cm @ p + t_cm
        D = (np.hstack([R_cm @ R_m, -R_cm @ R_m @ _skew(q)]) if side == "marker" else
             np.hstack([R_cm, -R_cm @ _skew(p)]))
        hand = _pinhole_derivative(K, p_c) @ D
        assert J[2 * i:2 * i + 2] == pytest.approx(hand, rel=2e-4, abs=2e-3)


def test_view_log_score_by_hand():
    """The score against the dense Gaussian log density of the same residuals ``N(0, s^2 I + J P J^T)`` (J by
    central differences here, forward in the score), and with a pose noise of ~0 the plain corner term
    ``0.5 (|r|^2 / s^2 + 2N log s^2 + 2N log 2 pi)``."""
    rig = simulate_handeye(n_views=1, pose_noise_mm=0.5, pose_noise_deg=0.05, seed=2)
    cam, v = rig.cameras["cam0"], rig.views["cam0"][0]
    T_cm, X, g = invert_T(rig.T_mocap_cam["cam0"]), rig.T_marker_corner0_true, rig.grid_corner0_mm
    sig, s = (0.5, np.radians(0.05)), 0.2

    def res(d, side):
        T = T_cm @ apply_pose_error(v.T_mocap_marker[None], d[None], side)[0] @ X
        uv = cam.project(g @ T[:3, :3].T + T[:3, 3])[0]
        return (uv - v.corners_px).ravel()

    for side in ("marker", "mocap"):
        r = res(np.zeros(6), side)
        h = 1e-5
        J = np.stack([(res(h * e, side) - res(-h * e, side)) / (2 * h) for e in np.eye(6)], axis=1)
        C = s ** 2 * np.eye(r.size) + J @ np.diag(np.r_[[sig[0] ** 2] * 3, [sig[1] ** 2] * 3]) @ J.T
        dense = 0.5 * (r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1] + r.size * np.log(2 * np.pi))
        assert view_log_score(cam, T_cm, v, X, g, s, sig, side) == pytest.approx(dense, rel=1e-6)
    r = res(np.zeros(6), "marker")
    plain = 0.5 * (r @ r / s ** 2 + r.size * np.log(s ** 2) + r.size * np.log(2 * np.pi))
    assert view_log_score(cam, T_cm, v, X, g, s, (1e-9, 1e-12), "marker") == pytest.approx(plain, rel=1e-9)


@pytest.mark.parametrize("side", ["mocap", "marker"])
def test_pose_side_chosen_by_held_out_score(side):
    """A simulated robot hand-eye set (20 views, corners 0.2 px) whose robot errors (0.5 mm / 0.05 deg per
    axis) are in the flange frame ('mocap') or in the base frame ('marker'): the held-out score picks that
    side and the estimate on it recovers the sigma (seen: mocap +1.41 +- 0.35 nats per view, 0.422 mm /
    0.0497 deg; marker -1.12 +- 0.33, 0.413 mm / 0.0463 deg). The held-out RMS alone cannot tell (seen on 24
    views: 2.884 px marker against 2.843 px mocap, +0.035 +- 0.043 px): every pixel weighs alike and the
    left-out view's own pose error dominates it."""
    rig = simulate_handeye(n_views=20, pose_noise_mm=0.5, pose_noise_deg=0.05, pose_noise_side=side, seed=1)
    j, h, _, pm = choose_pose_model(rig.cameras, rig.views, rig.T_mocap_cam, rig.T_marker_corner0_nominal,
                                    rig.grid_corner0_mm, set(), folds=10, board_prior=None)
    assert pm.side == side and j.pose_side == side and pm.chosen == "estimated"
    assert set(pm.side_score) == {"marker", "mocap"} and set(pm.side_px) == {"marker", "mocap"}
    gain = pm.side_score["marker"] - pm.side_score["mocap"]
    assert pm.side_gain == pytest.approx(gain)
    assert abs(pm.side_gain) > 2 * pm.side_gain_se and (pm.side_gain > 0) == (side == "mocap")
    assert j.pose_sigma_mm == pytest.approx(0.5, rel=0.25) and j.pose_sigma_deg == pytest.approx(0.05, rel=0.25)
    assert ("scores significantly better and its RMS is no higher: taken" in pm.reason) == (side == "mocap")
    assert (pm.side_px["mocap"] <= pm.side_px["marker"]) == (side == "mocap")
    assert h["cam0"].per_view_score and len(h["cam0"].per_view_score) == 20
    d = pm.as_dict()
    assert d["side"] == side and d["held_out_side_score"] == pm.side_score


def _held(rms, score):
    return {"c": HeldOut(rms_px=0.0, per_view_rms_px=dict(zip("abcd", rms, strict=True)), fit_rms_px=0.0,
                         flagged=False, per_view_score=dict(zip("abcd", score, strict=True)))}


def test_side_rule_by_hand():
    """Four views, scores (nats) marker 10, 11, 12, 13 and mocap 9, 9.5, 10, 12: gains 1, 1.5, 2, 1, mean 1.375,
    sd sqrt(((-.375)^2 * 2 + .125^2 + .625^2) / 3) = 0.4787, se 0.2394: 5.7 se. With the mocap side's pixels
    no worse (RMS 1.0 each against 1.1) it is taken; with them worse (1.2 each) the marker side stays, as on
    kuka_1 (+1.06 +- 0.50 nats per view, 2.661 against 2.609 px); a gain of 1.67 se is not enough."""
    mk, mc = _held([1.1] * 4, [10, 11, 12, 13]), _held([1.0] * 4, [9, 9.5, 10, 12])
    side, gain, se = choose_side(mk, mc)
    assert side == "mocap" and gain == pytest.approx(1.375) and se == pytest.approx(0.478714 / 2, rel=1e-5)
    assert choose_side(mk, _held([1.2] * 4, [9, 9.5, 10, 12]))[0] == "marker"
    # gains 2, 2, 2, -1: mean 1.25, sd 1.5, se 0.75: 1.67 se
    side, gain, se = choose_side(mk, _held([1.0] * 4, [8, 9, 10, 14]))
    assert side == "marker" and gain == pytest.approx(1.25) and se == pytest.approx(0.75)


def test_pose_side_given_and_its_errors():
    """A given side is the only one tried; a bad side is one clear error; the exact model has no side."""
    rig = simulate_rig(n_cameras=1, n_views=10, noise_px=0.2, pose_noise_mm=0.5, pose_noise_deg=0.05, seed=4,
                       scramble_order=False)
    args = (rig.cameras, rig.views, rig.T_mocap_cam, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    j, _, _, pm = choose_pose_model(*args, set(), folds=5, board_prior=None, sides=("mocap",))
    assert pm.side == "mocap" and list(pm.side_score) == ["mocap"] and np.isnan(pm.side_gain)
    assert "mocap frame (given)" in pm.reason
    with pytest.raises(CalibrationError, match="pose_side must be one of marker, mocap"):
        solve_joint(*args, board_prior=None, pose_side="flange")
    with pytest.raises(CalibrationError, match="sides must be among"):
        choose_pose_model(*args, set(), folds=5, sides=("flange",))
    assert solve_joint(*args, board_prior=None, pose_noise=None, jackknife=False).pose_side == ""


def test_studio_rig_mocap_side_noise_recovered():
    """The ring rig (the studio's geometry, board 1.5-3.5 m from cameras 5 m from the mocap origin) with its
    pose noise drawn in the mocap frame: the solve on that side recovers the sigma; the marker side, whose
    isotropic prior cannot carry a rotation about an origin metres away, reads the translation far higher."""
    rig = simulate_rig(n_cameras=2, n_views=16, noise_px=0.2, pose_noise_mm=0.5, pose_noise_deg=0.05,
                       pose_noise_side="mocap", seed=5, scramble_order=False)
    args = (rig.cameras, rig.views, rig.T_mocap_cam, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    right = solve_joint(*args, board_prior=None, pose_side="mocap", jackknife=False)
    wrong = solve_joint(*args, board_prior=None, pose_side="marker", jackknife=False)
    assert right.pose_sigma_mm == pytest.approx(0.5, rel=0.3) and right.pose_sigma_deg == pytest.approx(0.05, rel=0.3)
    assert wrong.pose_sigma_mm > 2 * right.pose_sigma_mm
