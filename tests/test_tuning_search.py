"""Searches on a synthetic problem with known truth: a distorted 1296 x 1024 camera, three moving objects,
ragged hand masks; the camera is perturbed by 30 mm, 0.3 deg and 20 ms and must be corrected."""

import numpy as np
import pytest

from multilog_bpy.errors import InputError
from multilog_bpy.transforms import invert_T
from multilog_bpy.tuning.objective import CameraObjective, split_holdout
from multilog_bpy.tuning.search import (
    apply_correction,
    camera_change,
    correction_from,
    correction_T,
    grid_search,
    objects_centre_cam_mm,
    optimize,
)
from multilog_bpy.tuning.synthetic import make_problem, reprojection_error_px

# 30 mm, 0.3 deg and +20 ms, spread over the axes
PERTURB = np.array([17.32, -17.32, 17.32, 0.1732, 0.1732, -0.1732, 20.0])


@pytest.fixture(scope="module")
def problem():
    return make_problem(n_images=8, ragged_px=2.5, seed=0)


def test_correction_parametrisation():
    T0 = np.eye(4)
    p = np.array([10.0, -5.0, 3.0, 0.2, -0.1, 0.3, 7.0])
    T, off = apply_correction(T0, 0.5, p)
    assert off == pytest.approx(0.507)
    np.testing.assert_allclose(correction_from(T0, T), p[:6], atol=1e-10)
    ch = camera_change(T0, T)
    assert ch["translation_mm"] == pytest.approx(np.sqrt(134.0)) and ch["along_view_mm"] == pytest.approx(3.0)
    assert ch["rotation_deg"] == pytest.approx(np.sqrt(0.14), rel=1e-9)
    # orbit: translating about a pivot keeps the pivot on the optical ray it was on
    pivot = np.array([200.0, -100.0, 3000.0])
    Tc = correction_T([40.0, 25.0, -60.0, 0, 0, 0], pivot)
    seen = invert_T(Tc) @ np.append(pivot, 1)
    np.testing.assert_allclose(seen[:2] / seen[2], pivot[:2] / pivot[2], atol=1e-12)
    np.testing.assert_allclose(Tc[:3, 3], [40.0, 25.0, -60.0])


@pytest.mark.slow
def test_optimize_recovers_perturbed_camera(problem):
    pb = problem
    objective = CameraObjective(pb.camera, pb.observations, pb.objects)
    fit_idx, hold_idx = split_holdout(pb.observations, 0.25)
    fit, hold = objective.subset(fit_idx), objective.subset(hold_idx)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    err0 = reprojection_error_px(pb, T0, off0)
    assert err0 > 5.0  # the perturbation is visible: ~10 px
    res = optimize(fit, T0, off0, progress=False)
    assert res.accepted and res.iou_after > res.iou_before + 0.15
    err = reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s)
    err_cam = reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s, annotation=False)
    print(f"reprojection {err0:.2f} -> {err:.3f} px (camera only {err_cam:.3f} px), clock error "
          f"{(res.clock_offset_s - pb.clock_offset_s) * 1e3:+.2f} ms, {res.n_evaluations} evaluations, "
          f"{res.seconds:.1f} s")
    assert err <= 0.5 and err_cam <= 0.5
    assert abs(res.clock_offset_s - pb.clock_offset_s) < 0.005
    truth_hold = hold.mean_iou(pb.T_mocap_cam, pb.clock_offset_s)
    after_hold = hold.mean_iou(res.T_mocap_cam, res.clock_offset_s)
    assert hold.mean_iou(T0, off0) < 0.85 and after_hold > truth_hold - 0.003


@pytest.mark.slow
def test_grid_search_finds_grid_point_and_threshold(problem):
    pb = problem
    # two images only, to keep 729 evaluations quick; the perturbation is a pure translation on the grid
    keep = [i for i, o in enumerate(pb.observations) if o.image in ("frames/0001.png", "frames/0005.png")]
    objective = CameraObjective(pb.camera, pb.observations, pb.objects).subset(keep)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, [30.0, -30.0, 0.0, 0, 0, 0, 0])
    res = grid_search(objective, T0, off0, translation_mm=30.0, rotation_deg=0.3, steps=3, rounds=1,
                      threshold=0.95, progress=False)
    assert res.n_evaluations == 3 ** 6 + 1
    assert res.accepted
    np.testing.assert_allclose(res.correction, [-30.0, 30.0, 0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(res.T_mocap_cam, pb.T_mocap_cam, atol=1e-9)
    # a threshold nobody reaches: the initial pose is kept
    strict = grid_search(objective, T0, off0, translation_mm=30.0, rotation_deg=0.0, steps=3, rounds=1,
                         threshold=0.999, progress=False)
    assert strict.n_evaluations == 3 ** 3 + 1  # a zero range leaves those degrees of freedom out
    assert not strict.accepted and "threshold" in strict.note
    np.testing.assert_array_equal(strict.T_mocap_cam, T0)
    assert strict.iou_after == strict.iou_before < strict.best_iou
    with pytest.raises(InputError):
        grid_search(objective, T0, off0, translation_mm=0.0, rotation_deg=0.0, progress=False)


def test_pivot_is_the_objects_centre(problem):
    pb = problem
    objective = CameraObjective(pb.camera, pb.observations, pb.objects)
    c = objects_centre_cam_mm(objective, pb.T_mocap_cam, pb.clock_offset_s)
    T_obj, valid = objective.object_poses(pb.clock_offset_s)
    assert valid.all()
    expected = (invert_T(pb.T_mocap_cam) @ np.append(T_obj[:, :3, 3].mean(0), 1))[:3]
    np.testing.assert_allclose(c, expected)
    assert 3000 < c[2] < 7000
