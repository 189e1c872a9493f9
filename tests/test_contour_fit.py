"""The contour method against synthetic truth: photos (edges only, no hand work) and hand masks."""

import numpy as np
import pytest

from multilog_bpy.evidence import ContourMesh, image_edges
from multilog_bpy.evidence.session import SceneObject
from multilog_bpy.tuning.contour_fit import ContourImage, ContourObjective, EdgeTerm, fit_contours
from multilog_bpy.tuning.evidence_tune import mask_images
from multilog_bpy.tuning.objective import CameraObjective
from multilog_bpy.tuning.search import apply_correction
from multilog_bpy.tuning.synthetic import floor_image, make_problem, render_photo, reprojection_error_px

PERTURB = np.array([-17.32, 17.32, 17.32, -0.1732, 0.1732, 0.1732, -20.0])
TIMES = np.linspace(0.6, 9.6, 10)


@pytest.fixture(scope="module")
def problem():
    pb = make_problem(n_images=6, ragged_px=2.5, seed=3)
    room = floor_image(pb.camera, seed=1)
    photos = [render_photo(pb, t, room, seed=k) for k, t in enumerate(TIMES)]
    objects = {n: SceneObject(n, o.mesh, ContourMesh.from_mesh(pb.meshes[n]), o.track, o.T_marker_model)
               for n, o in pb.objects.items()}
    return pb, photos, objects


def photo_objective(pb, photos, objects, occluder_frames=()):
    images = []
    for k, (t, ph) in enumerate(zip(TIMES, photos, strict=True)):
        images.append(ContourImage(f"frames/{k:04d}.png", float(t), tuple(objects), (EdgeTerm(image_edges(ph)),)))
    return ContourObjective(pb.camera, images, objects)


def test_photos_recover_the_camera(problem):
    pb, photos, objects = problem
    objective = photo_objective(pb, photos, objects)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    err0 = reprojection_error_px(pb, T0, off0)
    assert err0 > 5.0
    res = fit_contours(objective, T0, off0)
    err = reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s)
    print(f"photos: {err0:.2f} -> {err:.3f} px, clock {1000 * (res.clock_offset_s - pb.clock_offset_s):+.2f} ms, "
          f"{res.n_evaluations} evaluations, {res.rounds} rounds")
    assert res.accepted and res.score_after.robust_rms_px < res.score_before.robust_rms_px
    assert err <= 0.2
    assert res.clock_offset_s == pytest.approx(pb.clock_offset_s, abs=0.004)
    # far fewer evaluations than the IoU pattern search (about 1900, docs/tuning.md)
    assert res.n_evaluations <= 200
    # at the truth the contours sit on the photo's edges to well under a pixel
    at_truth = objective.score(pb.T_mocap_cam, pb.clock_offset_s)
    assert at_truth.median_px < 0.3 and at_truth.inlier_fraction > 0.9


def test_photos_with_an_untracked_occluder(problem):
    # a grey block (a shelf nobody tracks) in front of the pallet's path in every photo
    pb, _, objects = problem
    room = floor_image(pb.camera, seed=1)
    block = (520, 300, 700, 560)
    photos = [render_photo(pb, t, room, seed=k, occluder=block) for k, t in enumerate(TIMES)]
    objective = photo_objective(pb, photos, objects)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    res = fit_contours(objective, T0, off0)
    err = reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s)
    print(f"occluded: {err:.3f} px")
    assert err <= 0.3


def test_masks_through_the_contour_method(problem):
    pb, _, objects = problem
    masks = CameraObjective(pb.camera, pb.observations, pb.objects)
    images = mask_images(masks)
    assert len(images) == len({o.image for o in pb.observations})
    assert all(im.fill_holes and im.fine_outline and im.terms[0].objects for im in images)
    objective = ContourObjective(pb.camera, [ContourImage(im.image, im.t_cam_s, tuple(objects), im.terms, True, True)
                                             for im in images], objects)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    res = fit_contours(objective, T0, off0)
    err = reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s)
    print(f"masks: {err:.3f} px, {res.n_evaluations} evaluations")
    assert err <= 0.5  # masks with ragged edges of up to 2.5 px, as the IoU search's test
    assert masks.mean_iou(res.T_mocap_cam, res.clock_offset_s) > masks.mean_iou(T0, off0) + 0.1


def test_unknown_object_is_an_error(problem):
    pb, photos, objects = problem
    from multilog_bpy.errors import InputError

    with pytest.raises(InputError, match="unknown object"):
        ContourObjective(pb.camera, [ContourImage("a", 1.0, ("ghost",), ())], objects)


def test_mask_evidence_is_guarded_by_the_held_out_iou_alone(problem):
    """With ``masks`` evidence the contour-score guards (meant for the photos' shading) do not apply: guards
    set so strict that no gain could pass them refuse the same correction from ``both`` evidence and let it
    through from ``masks``, where the held-out masks' IoU guards it."""
    from multilog_bpy.calibration import Calibration, CameraCalibration
    from multilog_bpy.tuning.evidence_tune import tune_camera_contour

    pb, _, objects = problem
    masks = CameraObjective(pb.camera, pb.observations, pb.objects)
    objective = ContourObjective(pb.camera, [ContourImage(im.image, im.t_cam_s, tuple(objects), im.terms, True, True)
                                             for im in mask_images(masks)], objects)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    name = pb.camera.name
    cal = Calibration(cameras={name: CameraCalibration(camera=pb.camera, T_mocap_cam=T0, clock_offset_s=off0)})
    strict = dict(min_gain_sigmas=1e9, min_holdout_sigmas=1e9)
    _, rep = tune_camera_contour(objective, cal, name, evidence="both", mask_objective=masks, **strict)
    assert not rep.accepted and "no significant gain" in rep.note
    tuned, rep = tune_camera_contour(objective, cal, name, evidence="masks", mask_objective=masks, **strict)
    assert rep.accepted and rep.holdout_iou_after >= rep.holdout_iou_before
    assert reprojection_error_px(pb, tuned[name].T_mocap_cam, tuned[name].clock_offset_s) < 0.5


def _masks_objective(pb, objects):
    masks = CameraObjective(pb.camera, pb.observations, pb.objects)
    return ContourObjective(pb.camera, [ContourImage(im.image, im.t_cam_s, tuple(objects), im.terms, True, True)
                                        for im in mask_images(masks)], objects)


def test_paired_gains_by_hand(problem):
    """Pose 0 looks away from the scene: every point finds no edge and loses the cap, 0.5 * 0.5^2 * ln(1 + (3 /
    0.5)^2) = 0.125 ln 37 = 0.4514 px^2; at the truth the points sit on the masks' outlines (loss ~0), so each
    (image, object) gains a little less than that. The same pose twice gains exactly 0; swapping the poses
    negates every gain."""
    pb, _, objects = problem
    objective = _masks_objective(pb, objects)
    T, off = pb.T_mocap_cam, pb.clock_offset_s
    away = T @ np.diag([-1.0, 1.0, -1.0, 1.0])  # turned 180 deg about its y axis
    cap = 0.125 * np.log(37.0)
    g = objective.paired_gains(away, off, T, off)
    n_pairs = len(objective.select(T, off).groups)
    assert len(g) == n_pairs >= 6
    # nothing is chosen at the pose that looks away: the gain of group k is the cap less the mean loss of
    # its points at the truth (the masks are ragged by up to 2.5 px: ~0.4 px RMS)
    sel = objective.select(T, off)
    assert not objective.select(away, off).n_rows
    r, status, _ = objective.residuals(T, off, sel, max_px=3.0, with_ok=True)
    k = sel.group[sel.row_point]
    expected = [cap - np.mean(0.125 * np.log1p((r[(k == j) & (status >= 0)] / 0.5) ** 2)) for j in range(n_pairs)]
    np.testing.assert_allclose(g, expected, rtol=1e-12)
    assert np.all(g <= cap) and np.all(g > 0.6 * cap)
    np.testing.assert_array_equal(objective.paired_gains(T, off, T, off), np.zeros(n_pairs))
    T1, off1 = apply_correction(T, off, PERTURB / 10)
    np.testing.assert_allclose(np.sort(objective.paired_gains(T1, off1, T, off)),
                               np.sort(-objective.paired_gains(T, off, T1, off1)), atol=1e-12)


def test_the_held_out_guard_takes_a_small_real_correction_and_refuses_a_drift(problem):
    """The photo guard on the synthetic photos: from 0.32 px off (the size of cam03's correction on the
    baseline demo, which the held-out RMS rule of 0.02 px had refused there) the correction is taken; from
    the truth the fit's drift is refused and the camera kept exactly, with the reason."""
    from multilog_bpy.calibration import Calibration, CameraCalibration
    from multilog_bpy.tuning.evidence_tune import tune_camera_contour

    pb, photos, objects = problem
    objective = photo_objective(pb, photos, objects)
    name = pb.camera.name
    for factor in (0.05, 0.0):
        T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB * factor)
        cal = Calibration(cameras={name: CameraCalibration(camera=pb.camera, T_mocap_cam=T0, clock_offset_s=off0)})
        tuned, rep = tune_camera_contour(objective, cal, name, evidence="photos")
        err0 = reprojection_error_px(pb, T0, off0)
        err = reprojection_error_px(pb, tuned[name].T_mocap_cam, tuned[name].clock_offset_s)
        print(f"{err0:.3f} -> {err:.3f} px: {rep.note}")
        if factor:
            assert 0.25 < err0 < 0.4 and rep.accepted and err < 0.1
        else:
            assert not rep.accepted and "initial pose kept" in rep.note
            np.testing.assert_array_equal(tuned[name].T_mocap_cam, T0)
