"""Paper PnP and joint solve over plain data, against synthetic truth made here (simulate_rig: true cameras,
true board offset, noisy detections read from random grid corners, a nominal board offset 10 mm / 1 deg off)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from multilog_bpy.calib.joint import rotation_spread_deg, solve_joint
from multilog_bpy.calib.localize import board_points_mocap, orient_views, solve_paper
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.errors import CalibrationError
from multilog_bpy.transforms import T_from_euler, invert_T, pose_error


def _oriented(rig):
    out = {}
    for n, cam in rig.cameras.items():
        vs, dropped = orient_views(cam, rig.views[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                                   rig.cols, rig.rows, name=n)
        assert not dropped
        out[n] = vs
    return out


@pytest.fixture(scope="module")
def rig():
    return simulate_rig(n_cameras=5, n_views=14, noise_px=0.3, seed=11)


@pytest.fixture(scope="module")
def oriented(rig):
    return _oriented(rig)


def test_board_points_chain_by_hand():
    T_mocap_marker = T_from_euler("xyz", [0, 0, 90.0], [1000.0, 0.0, 0.0])
    T_marker_corner0 = T_from_euler("xyz", [0, 0, 0.0], [10.0, 20.0, 0.0])
    grid = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    # corner0 at marker (10, 20) -> mocap (1000 - 20, 10); x axis of the board along mocap +y
    np.testing.assert_allclose(board_points_mocap(T_mocap_marker, T_marker_corner0, grid),
                               [[980.0, 10.0, 0.0], [980.0, 110.0, 0.0]], atol=1e-9)


def test_orientation_recovers_corner0_order(rig, oriented):
    for n, vs in oriented.items():
        cam = rig.cameras[n]
        for v in vs:
            uv, _ = cam.project_world(invert_T(rig.T_mocap_cam[n]),
                                      board_points_mocap(v.T_mocap_marker, rig.T_marker_corner0_true,
                                                         rig.grid_corner0_mm))
            assert np.max(np.linalg.norm(uv - v.corners_px, axis=1)) < 2.0, (n, v.name, v.ordering)
    used = {v.ordering for vs in oriented.values() for v in vs}
    assert {"identity", "rot180"} <= used  # the scramble really exercised both readings


def test_paper_method_is_biased_by_the_board_offset_error(rig, oriented):
    for n, cam in rig.cameras.items():
        r = solve_paper(cam, oriented[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
        dt, dr = pose_error(r.T_mocap_cam, rig.T_mocap_cam[n])
        assert dt < 60.0 and dr < 1.0  # right place, but the 10 mm / 1 deg offset error leaks in
        assert r.rms_px > 0.6  # systematic residuals well above the 0.42 px of pure noise
        # with the true offset the same solve is accurate: the bias is the offset's
        r_true = solve_paper(cam, oriented[n], rig.T_marker_corner0_true, rig.grid_corner0_mm)
        dt, dr = pose_error(r_true.T_mocap_cam, rig.T_mocap_cam[n])
        assert dt < 3.0 and dr < 0.03 and r_true.rms_px < 0.5


def test_joint_recovers_cameras_and_board_offset(rig, oriented):
    init = {n: solve_paper(c, oriented[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm).T_mocap_cam
            for n, c in rig.cameras.items()}
    j = solve_joint(rig.cameras, oriented, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    assert j.board_refined and not j.messages
    bt, br = pose_error(j.T_marker_corner0, rig.T_marker_corner0_true)
    assert bt < 1.0 and br < 0.05
    errs = []
    for n, c in j.cameras.items():
        dt, dr = pose_error(c.T_mocap_cam, rig.T_mocap_cam[n])
        errs.append((dt, dr))
        assert dt < 2.0 and dr < 0.02, n
        # noise 0.3 px per coordinate -> RMS of the 2D error ~ 0.3 * sqrt(2)
        assert 0.35 < c.rms_px < 0.5
        # the reported 1-sigma is the right size: errors within 5 sigma, sigma not absurdly large
        assert dt < 5 * c.sigma_center_mm + 0.2 and c.sigma_center_mm < 2.0
        assert dr < 5 * c.sigma_rotation_deg + 0.005 and c.sigma_rotation_deg < 0.05
        assert not c.dropped
    assert bt < 5 * j.sigma_board_translation_mm + 0.2


def test_joint_drops_a_view_with_a_wrong_mocap_pose(rig, oriented):
    views = {n: list(v) for n, v in oriented.items()}
    bad = views["cam2"][3]
    views["cam2"][3] = replace(bad, T_mocap_marker=T_from_euler("xyz", [2.0, 0, 0], [15.0, 0, 0]) @ bad.T_mocap_marker)
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0, 0.3, 0], [20.0, -10.0, 5.0]) for n in rig.cameras}
    j = solve_joint(rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    assert [d[0] for d in j.cameras["cam2"].dropped] == [bad.name]
    dt, dr = pose_error(j.cameras["cam2"].T_mocap_cam, rig.T_mocap_cam["cam2"])
    assert dt < 2.0 and dr < 0.02


def test_the_result_is_of_the_views_kept_when_the_last_round_drops_one(rig, oriented):
    """With max_rounds=1 the only round drops the bad view: the solution (and its K-consider covariance, which
    rebuilt the problem from the views kept and crashed on the extra view: seen on the quick demo size's
    held-out folds) is that of the views kept, as with rounds to spare."""
    views = {n: list(v) for n, v in oriented.items()}
    bad = views["cam2"][3]
    views["cam2"][3] = replace(bad, T_mocap_marker=T_from_euler("xyz", [2.0, 0, 0], [15.0, 0, 0]) @ bad.T_mocap_marker)
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0, 0.3, 0], [20.0, -10.0, 5.0]) for n in rig.cameras}
    sig = {n: [0.5] * 4 + [1e-3] * len(c.dist) for n, c in rig.cameras.items()}
    one = solve_joint(rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm, max_rounds=1,
                      intrinsics_sigma=sig)
    four = solve_joint(rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                       intrinsics_sigma=sig)
    assert [d[0] for d in one.cameras["cam2"].dropped] == [bad.name]
    assert len(one.cameras["cam2"].views) == len(four.cameras["cam2"].views) == len(views["cam2"]) - 1
    dt, dr = pose_error(one.cameras["cam2"].T_mocap_cam, four.cameras["cam2"].T_mocap_cam)
    assert dt < 0.01 and dr < 1e-4


def test_view_with_inconsistent_mocap_is_dropped_by_orientation(rig):
    n = "cam1"
    views = list(rig.views[n])
    T_wrong = T_from_euler("xyz", [0, 0, 40.0], [800.0, 0, 0]) @ views[0].T_mocap_marker
    views[0] = replace(views[0], T_mocap_marker=T_wrong)
    kept, dropped = orient_views(rig.cameras[n], views, rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                                 rig.cols, rig.rows, name=n)
    assert [d[0] for d in dropped] == [views[0].name] and "mocap-predicted corners" in dropped[0][1]
    assert len(kept) == len(views) - 1


def test_too_few_views_errors_name_the_camera_and_others_still_solve(rig, oriented):
    with pytest.raises(CalibrationError, match="camera 'cam0'.*2 usable"):
        solve_paper(rig.cameras["cam0"], oriented["cam0"][:2], rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    views = dict(oriented)
    views["cam0"] = oriented["cam0"][:2]
    init = {n: rig.T_mocap_cam[n] for n in rig.cameras}
    j = solve_joint(rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    assert "cam0" not in j.cameras and set(j.cameras) == {"cam1", "cam2", "cam3", "cam4"}
    assert any("cam0" in m for m in j.messages)


def test_board_offset_unobservable_without_rotation_is_kept_and_said():
    rig = simulate_rig(n_cameras=2, n_views=8, seed=4, offset_error_mm=0.0, offset_error_deg=0.0)
    # the board only translates: replace every pose's rotation by the first one's
    R0 = rig.views["cam0"][0].T_mocap_marker[:3, :3]
    views = {}
    for n, vs in rig.views.items():
        cam = rig.cameras[n]
        new = []
        for v in vs:
            T = v.T_mocap_marker.copy()
            T[:3, :3] = R0 if n == "cam0" else vs[0].T_mocap_marker[:3, :3]
            uv, _ = cam.project_world(invert_T(rig.T_mocap_cam[n]),
                                      board_points_mocap(T, rig.T_marker_corner0_true, rig.grid_corner0_mm))
            new.append(replace(v, T_mocap_marker=T, corners_px=uv))
        views[n] = new
    stack = np.stack([v.T_mocap_marker for v in views["cam0"]])
    assert rotation_spread_deg(stack) < 1e-6
    j = solve_joint({"cam0": rig.cameras["cam0"]}, {"cam0": views["cam0"]}, {"cam0": rig.T_mocap_cam["cam0"]},
                    rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    assert not j.board_refined and "not observable" in j.messages[0]
    np.testing.assert_allclose(j.T_marker_corner0, rig.T_marker_corner0_nominal)
    dt, dr = pose_error(j.cameras["cam0"].T_mocap_cam, rig.T_mocap_cam["cam0"])
    assert dt < 0.5 and dr < 0.01


def test_square_board_quarter_turns_are_resolved():
    rig = simulate_rig(n_cameras=1, n_views=10, cols=6, rows=6, seed=8)
    vs, dropped = orient_views(rig.cameras["cam0"], rig.views["cam0"], rig.T_marker_corner0_nominal,
                               rig.grid_corner0_mm, 6, 6, name="cam0")
    assert not dropped and len({v.ordering for v in vs}) >= 3
    r = solve_paper(rig.cameras["cam0"], vs, rig.T_marker_corner0_true, rig.grid_corner0_mm)
    dt, dr = pose_error(r.T_mocap_cam, rig.T_mocap_cam["cam0"])
    assert dt < 3.0 and dr < 0.03 and r.rms_px < 0.5


def test_refine_intrinsics_with_free_closeup_views():
    kw = dict(n_cameras=3, width=1296, height=1024, f_px=700, dist=(-0.25, 0.08, 0.0, 0.0, 0.0), cols=5, rows=8,
              square_mm=120.0, noise_px=0.15)
    rig = simulate_rig(n_views=12, distance_mm=(3000, 6000), seed=31, **kw)
    close = simulate_rig(n_views=8, distance_mm=(1200, 2500), seed=32, **kw)  # same cameras, other poses
    free = {n: [v.corners_px for v in close.views[n]] for n in rig.cameras}
    # start from intrinsics 4 px off in focal, 3 px in the principal point
    cams = {n: c.with_(K=c.K + np.array([[4.0, 0, 3.0], [0, 4.0, -3.0], [0, 0, 0]])) for n, c in rig.cameras.items()}
    ov = {}
    for n, c in cams.items():
        ov[n], _ = orient_views(c, rig.views[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm, 5, 8)
    init = {n: solve_paper(c, ov[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm).T_mocap_cam
            for n, c in cams.items()}
    fixed = solve_joint(cams, ov, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    j = solve_joint(cams, ov, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm, refine_intrinsics=True,
                    free_views=free)
    for n, c in j.cameras.items():
        true = rig.cameras[n]
        assert abs(c.camera.fx - true.fx) < 0.5 and abs(c.camera.fy - true.fy) < 0.5
        assert np.hypot(c.camera.cx - true.cx, c.camera.cy - true.cy) < 1.5  # from 4.2 px
        np.testing.assert_allclose(c.camera.dist[:2], true.dist[:2], atol=0.01)
        dt, dr = pose_error(c.T_mocap_cam, rig.T_mocap_cam[n])
        dt0, dr0 = pose_error(fixed.cameras[n].T_mocap_cam, rig.T_mocap_cam[n])
        assert dt < 3.0 and dr < 0.08 and dt < dt0 / 3 and dr < dr0 / 2, (n, dt, dr, dt0, dr0)
        assert dr < 3 * c.sigma_rotation_deg and dt < 3 * c.sigma_center_mm
    bt, br = pose_error(j.T_marker_corner0, rig.T_marker_corner0_true)
    assert bt < 1.0 and br < 0.05


def test_board_prior_matters_only_where_the_views_are_few(rig, oriented):
    def solve(r, ov, prior):
        init = {n: solve_paper(c, ov[n], r.T_marker_corner0_nominal, r.grid_corner0_mm).T_mocap_cam
                for n, c in r.cameras.items()}
        return solve_joint(r.cameras, ov, init, r.T_marker_corner0_nominal, r.grid_corner0_mm, board_prior=prior)

    a, b = solve(rig, oriented, None), solve(rig, oriented, (15.0, 1.5))
    assert pose_error(a.T_marker_corner0, b.T_marker_corner0)[0] < 0.01  # 70 views: the prior is negligible
    weak = simulate_rig(n_cameras=1, n_views=3, seed=4)  # 3 views of one camera: the offset is barely seen
    ov = _oriented(weak)
    a, b = solve(weak, ov, None), solve(weak, ov, (15.0, 1.5))
    moved_a = pose_error(a.T_marker_corner0, weak.T_marker_corner0_nominal)[0]
    moved_b = pose_error(b.T_marker_corner0, weak.T_marker_corner0_nominal)[0]
    assert moved_b < moved_a and b.sigma_board_translation_mm < a.sigma_board_translation_mm
    assert a.sigma_board_translation_mm > 5.0  # and the uncertainty says so


def test_studio_close_ups_taken_while_the_mocap_records_are_tracked_views():
    """Issue 20: with the size's ``intrinsics_tracked`` (on at demo size) the simulated studio's close-ups
    (``simulate.simulate_studio``) are board captures with a tracked pose, taken first: no untracked close-up
    is left, and each camera has its own close-ups (the same board poses as the untracked ones) as views whose
    corners are the projections of their tracked pose within the corner noise (0.07 px; exact mocap here)."""
    import dataclasses
    from pathlib import Path

    from multilog_bpy.calib.simulate import simulate_studio
    from multilog_bpy.synth.spec import load_studio

    spec = load_studio(Path(__file__).resolve().parents[1] / "scenes" / "demo_warehouse.toml")
    tiny = spec.size("tiny")
    assert not tiny.intrinsics_tracked and spec.size("demo").intrinsics_tracked
    tracked = dataclasses.replace(spec, sizes=dict(spec.sizes, tiny=dataclasses.replace(tiny, intrinsics_tracked=True)))
    a = simulate_studio(spec, "tiny", 2, mocap_errors=False)
    b = simulate_studio(tracked, "tiny", 2, mocap_errors=False)
    m = tiny.intrinsics_views
    assert all(len(f) == m for f in a.free_views.values()) and not any(b.free_views.values())
    assert b.n_captures == a.n_captures + m * len(a.free_views)
    for i, (n, cam) in enumerate(b.rig.cameras.items()):
        views = {v.name: v for v in b.rig.views[n]}
        for j in range(m):
            v = views[f"{n}/board/{i * m + j:04d}.png"]
            uv, _ = cam.project_world(invert_T(b.rig.T_mocap_cam[n]), board_points_mocap(
                v.T_mocap_marker, b.rig.T_marker_corner0_true, b.rig.grid_corner0_mm))
            assert np.abs(uv - v.corners_px).max() < 5 * 0.07, (n, j)
            assert np.abs(a.free_views[n][j] - v.corners_px).max() < 10 * 0.07, (n, j)
        assert len(views) >= len(a.rig.views[n]) + m
