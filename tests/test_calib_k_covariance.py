"""Issue 20: a kept K's uncertainty in the joint solve's sigmas with Zhang's whole covariance (the coefficients'
correlations: fx with fy by 0.98-0.99 on the real sets), not only its 1-sigmas (``intrinsics.zhang_covariance``,
``joint.intrinsics_covariance``, ``solve_joint(intrinsics_sigma=...)``)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from multilog_bpy.calib.intrinsics import board_grid_mm, calibrate_intrinsics, zhang_covariance
from multilog_bpy.calib.joint import intrinsics_covariance, solve_joint
from multilog_bpy.calib.localize import orient_views
from multilog_bpy.calib.session import _file_cov
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.errors import CalibrationError


def _board_views(rng, K, dist, grid, n, noise_px):
    """``n`` views of ``grid`` 0.6-1.2 m away, tilted up to 40 deg, with Gaussian corner noise: [(N, 2)]."""
    out = []
    while len(out) < n:
        R = cv2.Rodrigues(np.radians(rng.uniform(-40, 40, 3)) * [1, 1, 0.5])[0]
        c = grid.mean(axis=0)
        t = np.r_[rng.uniform(-80, 80, 2), rng.uniform(600, 1200)] - R @ c
        uv = cv2.projectPoints(grid, cv2.Rodrigues(R)[0], t, K, dist)[0].reshape(-1, 2)
        if uv.min() > 5 and uv[:, 0].max() < 1275 and uv[:, 1].max() < 795:
            out.append(uv + rng.normal(0, noise_px, uv.shape))
    return out


def test_zhang_covariance_is_opencvs_sigmas_and_the_scatter_of_zhang_over_noise():
    """The diagonal is OpenCV's ``stdDeviationsIntrinsics`` squared (the same normal matrix); the whole matrix is
    the scatter of Zhang's estimate over 150 draws of the corner noise (12 views, 0.3 px): the correlation of
    fx with fy (about 0.97 here) and the variances (within 25 %)."""
    K = np.array([[900.0, 0, 650], [0, 905.0, 395], [0, 0, 1]])
    dist = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
    grid = board_grid_mm(9, 6, 30.0)
    rng = np.random.default_rng(7)
    truth = _board_views(rng, K, dist, grid, 12, 0.0)
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    est, covs = [], []
    for _ in range(150):
        uv = [v + rng.normal(0, 0.3, v.shape) for v in truth]
        r = calibrate_intrinsics(uv, grid, (1280, 800), flags=flags)
        est.append([r.camera.K[0, 0], r.camera.K[1, 1], r.camera.K[0, 2], r.camera.K[1, 2], *r.camera.dist[:2]])
        covs.append(r.cov_intrinsics[np.ix_([0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 4, 5])])
        m = r.cov_intrinsics.shape[0]
        assert np.sqrt(np.diag(r.cov_intrinsics)) == pytest.approx(r.std_intrinsics[:m], rel=1e-6, abs=1e-12)
    C = np.mean(covs, axis=0)
    scatter = np.cov(np.array(est).T)
    assert np.diag(scatter) == pytest.approx(np.diag(C), rel=0.25)
    corr = C[0, 1] / np.sqrt(C[0, 0] * C[1, 1])
    corr_mc = scatter[0, 1] / np.sqrt(scatter[0, 0] * scatter[1, 1])
    assert corr > 0.9 and corr_mc == pytest.approx(corr, abs=0.04)
    # the fixed coefficients (p1, p2, k3) have no variance and no correlation
    assert np.all(r.cov_intrinsics[6:, :] == 0) and np.all(r.cov_intrinsics[:, 6:] == 0)
    # the intrinsics JSON carries it
    assert np.allclose(np.array(r.to_json_dict()["cov_intrinsics"]), r.cov_intrinsics)


def test_zhang_covariance_drops_the_fixed_coefficients():
    """``zhang_covariance`` at a hand-fixed solution: a coefficient with ``std`` 0 gets a zero row and column, and
    the others' covariance is that of the normal matrix without it."""
    K = np.array([[800.0, 0, 640], [0, 800.0, 400], [0, 0, 1]])
    dist = np.zeros(5)
    grid = board_grid_mm(8, 5, 40.0)
    rng = np.random.default_rng(1)
    uv = _board_views(rng, K, dist, grid, 6, 0.2)
    ret = [cv2.solvePnP(grid, u, K, dist) for u in uv]
    rv, tv = [r[1] for r in ret], [r[2] for r in ret]
    all_free = zhang_covariance(uv, grid, K, dist, rv, tv, np.ones(9))
    some = zhang_covariance(uv, grid, K, dist, rv, tv, [1, 1, 1, 1, 1, 1, 0, 0, 0])
    assert np.all(some[6:] == 0) and np.all(some[:, 6:] == 0) and np.all(np.diag(some)[:6] > 0)
    # fixing coefficients can only shrink the others' variances
    assert np.all(np.diag(some)[:6] <= np.diag(all_free)[:6] * (1 + 1e-9))


def _fx_fy_case():
    rig = simulate_rig(n_cameras=1, n_views=24, noise_px=0.2, seed=3)
    cam = rig.cameras["cam0"]
    views = orient_views(cam, rig.views["cam0"], rig.T_marker_corner0_nominal, rig.grid_corner0_mm, rig.cols,
                         rig.rows)[0]
    args = ({"cam0": cam}, {"cam0": views}, rig.T_mocap_cam, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    return cam, args


KW = dict(pose_noise=None, board_prior=None, max_rounds=0, jackknife=False)


@pytest.mark.parametrize("rho", [0.95, -0.95])
def test_correlated_focal_lengths_give_the_share_the_independent_treatment_misses(rho):
    """K kept, its fx and fy uncertain by 0.5 px each with correlation ``rho`` (Zhang's are +0.98 on the real sets;
    cx, cy, dist exact). Both focal lengths scale the camera's distance to the boards, so the camera centre's
    sensitivities to them, ``s_fx`` and ``s_fy`` (mm per px, by re-solves with each moved by 0.5 px: seen 1.51 and
    0.48 mm per px, 34 deg apart), point nearly the same way, and the K share of the centre's variance is, by
    hand, ``0.25 (|s_fx|^2 + |s_fy|^2 + 2 rho s_fx . s_fy)``: with rho = +0.95 1.45 x the independent treatment's
    ``0.25 (|s_fx|^2 + |s_fy|^2)``, with rho = -0.95 0.55 x. The consider share with the whole covariance is the
    former; with the 1-sigmas alone it is the latter."""
    cam, args = _fx_fy_case()
    m = 4 + len(cam.dist)
    sig = np.zeros(m)
    sig[:2] = 0.5
    C = np.diag(sig ** 2)
    C[0, 1] = C[1, 0] = rho * 0.25
    T0 = solve_joint(*args, **KW).cameras["cam0"].T_mocap_cam
    s = []
    for i in (0, 1):
        K = cam.K.copy()
        K[i, i] += 0.5
        T = solve_joint({"cam0": cam.with_(K=K)}, *args[1:], **KW).cameras["cam0"].T_mocap_cam
        s.append((T[:3, 3] - T0[:3, 3]) / 0.5)
    s_fx, s_fy = s
    assert s_fx @ s_fy > 0.7 * np.linalg.norm(s_fx) * np.linalg.norm(s_fy)  # nearly parallel: the distance
    independent = 0.25 * (s_fx @ s_fx + s_fy @ s_fy)
    by_hand = independent + 2 * rho * 0.25 * (s_fx @ s_fy)
    full = solve_joint(*args, intrinsics_sigma={"cam0": C}, **KW).cameras["cam0"]
    ind = solve_joint(*args, intrinsics_sigma={"cam0": sig}, **KW).cameras["cam0"]
    assert full.consider_center_mm ** 2 == pytest.approx(by_hand, rel=0.03)
    assert ind.consider_center_mm ** 2 == pytest.approx(independent, rel=0.03)
    ratio = by_hand / independent
    assert (ratio > 1.35) if rho > 0 else (ratio < 0.65)
    # the reported model sigma carries the same share: its variance grows by it over K without uncertainty
    plain = solve_joint(*args, **KW).cameras["cam0"]
    assert full.sigma_center_mm ** 2 - plain.sigma_center_mm ** 2 == pytest.approx(full.consider_center_mm ** 2,
                                                                                   rel=1e-6)
    assert np.allclose(full.T_mocap_cam, plain.T_mocap_cam)  # the solution is unchanged


def test_intrinsics_covariance_from_sigmas_or_a_matrix():
    """A vector of 1-sigmas is the diagonal; a matrix is cut to the camera's coefficients; a coefficient the
    model fixes (1-sigma 1e-9, ``session._k_prior``; or variance 0) has neither variance nor correlation."""
    assert np.allclose(intrinsics_covariance([0.3, 0.4, 0.5, 0.6, 1e-9, 1e-3, 0, 0, 0, 9], 6),
                       np.diag([0.09, 0.16, 0.25, 0.36, 0, 1e-6]))
    C = np.arange(100.0).reshape(10, 10)
    C = C @ C.T + np.eye(10)
    C[4, 4] = 0.0
    got = intrinsics_covariance(C, 6)
    want = C[:6, :6].copy()
    want[4, :] = 0
    want[:, 4] = 0
    assert np.allclose(got, want)
    with pytest.raises(CalibrationError, match="at least 6 x 6"):
        intrinsics_covariance(np.eye(4), 6)


def test_an_intrinsics_file_gives_its_covariance_or_one_error(tmp_path):
    f = tmp_path / "cam.json"
    C = np.diag([0.3, 0.3, 0.2, 0.2, 1e-3, 1e-4, 0, 0, 0]) ** 2
    C[0, 1] = C[1, 0] = 0.98 * 0.09
    f.write_text(json.dumps({"K": np.eye(3).tolist(), "cov_intrinsics": C.tolist()}))
    assert np.allclose(_file_cov(f, "cam0", 5), C)
    f.write_text(json.dumps({"K": np.eye(3).tolist()}))
    assert _file_cov(f, "cam0", 5) is None
    f.write_text(json.dumps({"K": np.eye(3).tolist(), "cov_intrinsics": np.eye(5).tolist()}))
    with pytest.raises(CalibrationError, match="at least 9 x 9") as e:
        _file_cov(f, "cam0", 5)
    assert "cam.json" in str(e.value)
    bad = np.eye(9)
    bad[0, 1] = bad[1, 0] = 2.0
    f.write_text(json.dumps({"K": np.eye(3).tolist(), "cov_intrinsics": bad.tolist()}))
    with pytest.raises(CalibrationError, match="not a covariance"):
        _file_cov(f, "cam0", 5)
    f.write_text(json.dumps({"K": np.eye(3).tolist(), "cov_intrinsics": [["a"] * 9] * 9}))
    with pytest.raises(CalibrationError, match="square matrix of numbers"):
        _file_cov(f, "cam0", 5)
