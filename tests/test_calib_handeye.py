"""Closed-form hand-eye start (calib/handeye.py) on plain data from simulate_rig (true cameras and offset)."""

from __future__ import annotations

import numpy as np
import pytest

from multilog_bpy.calib.handeye import (
    board_offset_start,
    grid_symmetries,
    solve_handeye,
)
from multilog_bpy.calib.joint import solve_joint
from multilog_bpy.calib.localize import orient_views, solve_paper
from multilog_bpy.calib.session import board_start
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.errors import CalibrationError
from multilog_bpy.transforms import T_from_euler, pose_error


@pytest.fixture(scope="module")
def rig():
    return simulate_rig(n_cameras=4, n_views=12, noise_px=0.3, seed=5)


def _localize(rig, T_nominal):
    T_start, prior, note = board_start(rig.cameras, rig.views, rig.grid_corner0_mm, rig.cols, rig.rows, T_nominal)
    oriented, init = {}, {}
    for n, cam in rig.cameras.items():
        oriented[n], dropped = orient_views(cam, rig.views[n], T_start, rig.grid_corner0_mm, rig.cols, rig.rows)
        assert not dropped
        init[n] = solve_paper(cam, oriented[n], T_start, rig.grid_corner0_mm).T_mocap_cam
    return solve_joint(rig.cameras, oriented, init, T_start, rig.grid_corner0_mm, board_prior=prior), note


def test_grid_symmetry_maps_the_grid_onto_its_reading_by_hand():
    grid = np.array([[x * 10.0, y * 10.0, 0.0] for y in range(2) for x in range(3)])
    (n0, S0), (_, S1) = grid_symmetries(grid, 3, 2)
    assert n0 == "identity" and np.allclose(S0, np.eye(4))
    # rot180: corner0 goes to the opposite corner (20, 10), x and y axes reversed
    np.testing.assert_allclose(S1, [[-1, 0, 0, 20], [0, -1, 0, 10], [0, 0, 1, 0], [0, 0, 0, 1]], atol=1e-9)


def test_closed_form_per_camera_is_near_the_truth(rig):
    for n, cam in rig.cameras.items():
        r = solve_handeye(cam, rig.views[n], rig.grid_corner0_mm, rig.cols, rig.rows, name=n)
        dt, dr = pose_error(r.T_mocap_cam, rig.T_mocap_cam[n])
        assert dt < 15.0 and dr < 0.4 and r.n_views == 12, (n, dt, dr)
        # the board offset up to the grid's 180-degree symmetry
        errs = [pose_error(r.T_marker_corner0 @ S, rig.T_marker_corner0_true) for _, S in
                grid_symmetries(rig.grid_corner0_mm, rig.cols, rig.rows)]
        assert min(e[0] for e in errs) < 15.0 and min(e[1] for e in errs) < 0.4


def test_nominal_off_by_half_a_metre_and_90_deg_converges_to_the_same_answer(rig):
    good, note_good = _localize(rig, rig.T_marker_corner0_nominal)
    assert note_good["nominal_used"]
    bad_nominal = rig.T_marker_corner0_true @ T_from_euler("xyz", [90.0, 0.0, 0.0], [300.0, 400.0, 0.0])
    assert abs(pose_error(bad_nominal, rig.T_marker_corner0_true)[0] - 500.0) < 1e-6
    bad, note_bad = _localize(rig, bad_nominal)
    assert not note_bad["nominal_used"] and "not used" in note_bad["message"]
    bt, br = pose_error(bad.T_marker_corner0, good.T_marker_corner0)
    assert bt < 0.05 and br < 0.005
    for n in rig.cameras:
        dt, dr = pose_error(bad.cameras[n].T_mocap_cam, good.cameras[n].T_mocap_cam)
        assert dt < 0.05 and dr < 0.001, (n, dt, dr)
        dt, dr = pose_error(bad.cameras[n].T_mocap_cam, rig.T_mocap_cam[n])
        assert dt < 2.0 and dr < 0.03
    bt, br = pose_error(bad.T_marker_corner0, rig.T_marker_corner0_true)
    assert bt < 1.0 and br < 0.05


def test_no_rotation_spread_is_one_clear_error():
    rig = simulate_rig(n_cameras=1, n_views=4, noise_px=0.1, seed=2)
    views = [v.__class__(v.name, rig.views["cam0"][0].T_mocap_marker, v.corners_px) for v in rig.views["cam0"]]
    with pytest.raises(CalibrationError, match="cam0"):
        board_offset_start(rig.cameras, {"cam0": views}, rig.grid_corner0_mm, rig.cols, rig.rows)
