"""`multilog tune` end to end on a session folder written from a synthetic problem with known truth
(Motive CSV mocap, PLY meshes, PNG masks, calibration JSON with a perturbed camera)."""

import json

import cv2
import numpy as np
import pytest
from sessionkit import write_problem_session

from multilog_bpy.calibration import Calibration, CameraCalibration, read_calibration, write_calibration
from multilog_bpy.cli import main
from multilog_bpy.session import load_session
from multilog_bpy.tuning import build_camera_objective, tune_session
from multilog_bpy.tuning.search import apply_correction
from multilog_bpy.tuning.synthetic import make_problem, reprojection_error_px

PERTURB = np.array([-17.32, 17.32, 17.32, -0.1732, 0.1732, 0.1732, -20.0])


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    pb = make_problem(n_images=6, ragged_px=2.5, seed=3)
    root = tmp_path_factory.mktemp("tune_session")
    write_problem_session(root, pb, "tune_test")
    cam_dir = root / "cameras" / "cam0"
    cam_dir.mkdir(parents=True)
    rows = sorted({(o.image, o.t_cam_s) for o in pb.observations}, key=lambda r: r[1])
    (cam_dir / "timestamps.csv").write_text("image,t_cam_s\n" + "".join(f"{img},{t:.6f}\n" for img, t in rows))
    masks = root / "masks" / "cam0"
    masks.mkdir(parents=True)
    for o in pb.observations:
        stem = o.image.split("/")[-1].rsplit(".", 1)[0]
        cv2.imwrite(str(masks / f"{stem}__{o.object_name}.png"),
                    o.full_mask(pb.camera.width, pb.camera.height).astype(np.uint8) * 255)
    # strays: an unknown object, a badly named file
    cv2.imwrite(str(masks / "0000__ghost.png"), np.zeros((pb.camera.height, pb.camera.width), np.uint8))
    cv2.imwrite(str(masks / "junk.png"), np.zeros((pb.camera.height, pb.camera.width), np.uint8))
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, PERTURB)
    write_calibration(root / "calibration.json",
                      Calibration({"cam0": CameraCalibration(pb.camera, T0, off0, rms_px=0.4, n_views=12)}))
    return root, pb


def test_build_objective_from_session(session_dir):
    root, pb = session_dir
    session = load_session(root)
    from multilog_bpy.mocap import load_session_trajectories

    dropped = []
    calib = read_calibration(root / "calibration.json")
    objective = build_camera_objective(session, calib, "cam0", load_session_trajectories(session), dropped=dropped)
    assert len(objective) == len(pb.observations)
    assert any("0000__ghost.png: no object named 'ghost'" in d for d in dropped)
    assert any("junk.png: name is not" in d for d in dropped)
    # at the true camera the masks read from disk match as well as the in-memory ones
    from multilog_bpy.tuning.objective import CameraObjective

    direct = CameraObjective(pb.camera, pb.observations, pb.objects)
    assert objective.mean_iou(pb.T_mocap_cam, pb.clock_offset_s) == pytest.approx(
        direct.mean_iou(pb.T_mocap_cam, pb.clock_offset_s), abs=2e-3)


@pytest.mark.slow
def test_cli_tune_optimize(session_dir, tmp_path, capsys):
    root, pb = session_dir
    out, report = tmp_path / "tuned.json", tmp_path / "report.json"
    rc = main(["tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out),
               "--report", str(report), "--restarts", "1", "--method", "optimize"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "cam0" in text and "tuned" in text and "2 mask(s) dropped" in text
    tuned = read_calibration(out)["cam0"]
    err = reprojection_error_px(pb, tuned.T_mocap_cam, tuned.clock_offset_s)
    print(text, f"\nreprojection error after tuning: {err:.3f} px")
    assert err <= 0.5
    assert tuned.rms_px == 0.4 and tuned.n_views == 12  # the rest of the calibration is kept
    rep = json.loads(report.read_text())["cameras"][0]
    assert rep["accepted"] and rep["holdout_iou_after"] > rep["holdout_iou_before"] + 0.1
    assert rep["fit_iou_after"] > 0.97 and rep["n_holdout"] > 0
    assert rep["clock_ms"] == pytest.approx(20.0, abs=5.0)
    assert tuned.extra["tuning"]["method"] == "optimize"


def test_cli_tune_grid_and_errors(session_dir, tmp_path, capsys):
    root, pb = session_dir
    out = tmp_path / "grid.json"
    rc = main(["tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out),
               "--method", "grid", "--grid-rotation-deg", "0", "--grid-translation-mm", "20", "--grid-rounds", "1",
               "--threshold", "0.5"])
    text = capsys.readouterr().out
    assert rc == 0 and "tuned" in text
    before = read_calibration(root / "calibration.json")["cam0"]
    after = read_calibration(out)["cam0"]
    # 27 translations only: better than the start, far from perfect
    assert reprojection_error_px(pb, after.T_mocap_cam, after.clock_offset_s) < \
        reprojection_error_px(pb, before.T_mocap_cam, before.clock_offset_s)
    rc = main(["tune", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out),
               "--cameras", "nope"])
    err = capsys.readouterr().err
    assert rc == 2 and "no camera 'nope'" in err and err.count("\n") == 1


def test_holdout_guard_keeps_initial_pose(session_dir):
    # A tolerance of -1 means "the held-out IoU must rise by 1": every correction is rejected.
    root, pb = session_dir
    session = load_session(root)
    calib = read_calibration(root / "calibration.json")
    tuned, report = tune_session(session, calib, "optimize", holdout_tolerance=-1.0, max_evaluations=40,
                                 progress=False)
    rep = report.cameras[0]
    assert not rep.accepted and "held-out IoU" in rep.note
    assert rep.fit_iou_after == rep.fit_iou_before and rep.translation_mm == 0.0
    np.testing.assert_array_equal(tuned["cam0"].T_mocap_cam, calib["cam0"].T_mocap_cam)
    assert tuned["cam0"].extra["tuning"]["accepted"] is False
    assert tuned.extra["tuning"]["cameras_tuned"] == []
