"""A session with no masks/ through the whole chain after calibration: `multilog tune` (photo evidence by
default), `multilog annotate` with the tuned calibration (the session has no board views: its
calibration is given, perturbed from the truth). The session is written from the synthetic tuning
problem (known truth): Motive CSV mocap, PLY meshes, photos rendered from the truth (numpy, no bpy)."""

import json

import cv2
import numpy as np
import pytest
from sessionkit import write_problem_session

from multilog_bpy.calibration import Calibration, CameraCalibration, read_calibration, write_calibration
from multilog_bpy.cli import main
from multilog_bpy.session import load_session
from multilog_bpy.tuning.search import apply_correction
from multilog_bpy.tuning.synthetic import floor_image, make_problem, render_photo, reprojection_error_px

PERTURB = np.array([-17.32, 17.32, 17.32, -0.1732, 0.1732, 0.1732, -20.0])
TIMES = np.linspace(0.6, 9.6, 12)


@pytest.fixture(scope="module")
def photo_session(tmp_path_factory):
    pb = make_problem(n_images=4, ragged_px=0.0, seed=5)
    root = tmp_path_factory.mktemp("photo_session")
    write_problem_session(root, pb, "photo_test")
    frames = root / "cameras" / "cam0" / "frames"
    frames.mkdir(parents=True)
    room = floor_image(pb.camera, seed=2)
    rows = []
    for k, t in enumerate(TIMES):
        cv2.imwrite(str(frames / f"{k:04d}.jpg"), render_photo(pb, float(t), room, seed=k),
                    [cv2.IMWRITE_JPEG_QUALITY, 92])
        rows.append(f"frames/{k:04d}.jpg,{t:.6f}\n")
    (root / "cameras" / "cam0" / "timestamps.csv").write_text("image,t_cam_s\n" + "".join(rows))
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    write_calibration(root / "calibration.json",
                      Calibration({"cam0": CameraCalibration(pb.camera, T0, off0, rms_px=0.4, n_views=12)}))
    return root, pb


def test_no_masks_whole_chain(photo_session, tmp_path, capsys):
    root, pb = photo_session
    assert not (root / "masks").exists()
    out, report = tmp_path / "tuned.json", tmp_path / "report.json"
    rc = main(["tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out),
               "--report", str(report)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "photos" in text and "tuned" in text
    before = read_calibration(root / "calibration.json")["cam0"]
    tuned = read_calibration(out)["cam0"]
    err0 = reprojection_error_px(pb, before.T_mocap_cam, before.clock_offset_s)
    err = reprojection_error_px(pb, tuned.T_mocap_cam, tuned.clock_offset_s)
    print(text, f"\nreprojection error {err0:.2f} -> {err:.3f} px")
    assert err <= 0.3 < 5.0 < err0
    rep = json.loads(report.read_text())["cameras"][0]
    assert rep["evidence"] == "photos" and rep["method"] == "contour" and rep["accepted"]
    assert rep["n_holdout"] == 3 and rep["holdout_px_after"] < rep["holdout_px_before"]
    assert rep["fit_iou_before"] is None  # no masks, no IoU
    assert tuned.extra["tuning"]["evidence"] == "photos"
    # the tuned calibration annotates the session (numpy renderer): every frame gets its instances
    ds = tmp_path / "dataset"
    rc = main(["annotate", str(root), "--calibration", str(out), "--out", str(ds), "--renderer", "numpy",
               "--no-progress"])
    assert rc == 0, capsys.readouterr()
    gt = [json.loads(p.read_text()) for p in sorted(ds.rglob("scene_gt.json"))]
    assert gt and sum(len(v) for g in gt for v in g.values()) >= len(TIMES)


def test_photo_evidence_errors(photo_session, tmp_path, capsys):
    root, _ = photo_session
    out = tmp_path / "x.json"
    # the IoU methods need masks; this session has none
    rc = main(["tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out),
               "--method", "optimize"])
    err = capsys.readouterr().err
    assert rc == 2 and "needs hand masks" in err and err.count("\n") == 1
    rc = main(["tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out),
               "--evidence", "masks"])
    err = capsys.readouterr().err
    assert rc == 0 or (rc == 2 and err.count("\n") == 1)
    session = load_session(root)
    assert session.images("cam0", "frames")


def test_a_second_tune_of_a_tuned_camera_keeps_it(photo_session, tmp_path, capsys):
    """A camera already within ~0.05 px of the truth: tuning it again finds no held-out gain of at least
    ``MIN_HOLDOUT_SIGMAS`` standard errors (or a loss), so it is kept exactly as it was (no drift from
    noise-level 'gains')."""
    from multilog_bpy.tuning.evidence_tune import MIN_HOLDOUT_SIGMAS

    root, pb = photo_session
    first, second, report = tmp_path / "t1.json", tmp_path / "t2.json", tmp_path / "r2.json"
    assert main(["-q", "tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(first)]) == 0
    assert main(["-q", "tune", str(root), "--calibration", str(first), "--out", str(second),
                 "--report", str(report)]) == 0
    a, b = read_calibration(first)["cam0"], read_calibration(second)["cam0"]
    rep = json.loads(report.read_text())["cameras"][0]
    print(rep["note"], rep["holdout_px_before"], rep["holdout_px_after"])
    assert not rep["accepted"] and ("no significant gain" in rep["note"] or "rose" in rep["note"])
    assert rep["holdout_px_after"] == rep["holdout_px_before"]
    np.testing.assert_array_equal(b.T_mocap_cam, a.T_mocap_cam)
    assert b.clock_offset_s == a.clock_offset_s and MIN_HOLDOUT_SIGMAS > 0


def test_gain_significance_by_hand():
    """Per-image gains 0.02, 0.04, 0.06 px: mean 0.04, sd 0.02, standard error 0.02 / sqrt(3) = 0.011547;
    NaN images are left out; one image has no standard error."""
    from multilog_bpy.tuning.evidence_tune import MIN_GAIN_SIGMAS, gain_significance

    mean, se, n = gain_significance(np.array([1.0, 1.0, 1.0, np.nan]), np.array([0.98, 0.96, 0.94, 0.5]))
    assert n == 3 and mean == pytest.approx(0.04) and se == pytest.approx(0.02 / np.sqrt(3))
    assert mean > MIN_GAIN_SIGMAS * se   # 3.46 sigma: kept
    mean, se, n = gain_significance(np.array([1.0, 1.0, 1.0, 1.0]), np.array([0.97, 1.02, 0.98, 1.01]))
    assert mean == pytest.approx(0.005) and not mean > MIN_GAIN_SIGMAS * se   # mixed: 0.22 sigma
    assert gain_significance(np.array([1.0]), np.array([0.5]))[1:] == (float("inf"), 1)


def test_a_correction_the_fit_images_disagree_on_is_refused(photo_session, tmp_path):
    """The same tune with the significance rule demanding 1000 sigma: the correction that the default keeps
    (the start is 6 px off) is refused with the reason, the camera kept exactly."""
    from multilog_bpy.mocap import load_session_trajectories
    from multilog_bpy.tuning import tune_session

    root, _ = photo_session
    session, start = load_session(root), read_calibration(root / "calibration.json")
    trajectories = load_session_trajectories(session)
    tuned, rep = tune_session(session, start, evidence="photos", progress=False, trajectories=trajectories)
    assert rep.cameras[0].accepted
    kept, rep2 = tune_session(session, start, evidence="photos", progress=False, trajectories=trajectories,
                              min_gain_sigmas=1000.0)
    assert not rep2.cameras[0].accepted and "below 1000 sigma: no significant gain" in rep2.cameras[0].note
    np.testing.assert_array_equal(kept["cam0"].T_mocap_cam, start["cam0"].T_mocap_cam)
