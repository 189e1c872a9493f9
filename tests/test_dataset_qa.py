"""The annotation QA (issue 14): the shift fit against hand-built edges, pose jumps from hand-built poses,
and on the dataset kit (photos rendered from the truth) clean instances unflagged, a body whose marker
frame is 60 mm off flagged ``misaligned`` with the shift it shows, ``scene_qa.json`` checked by validate
(and its corruptions caught), counted in stats, dropped with ``--qa-drop``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_dataset_kit import make_scenario

from multilog_bpy.camera import Camera
from multilog_bpy.cli import main as cli_main
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
from multilog_bpy.dataset.qa import OrientedEdges, fit_shift, pose_jumps
from multilog_bpy.dataset.validate import validate_dataset
from multilog_bpy.evidence.edges import edge_map
from multilog_bpy.session import load_session
from multilog_bpy.synth.faults import Fault, write_faulty_session
from multilog_bpy.transforms import T_from_euler, invert_T

QUIET = dict(progress=False)


def _rectangle(x0, y0, w, h, step=0.5):
    """Points (N, 2) and outward normals along a w x h rectangle with its corner at (x0, y0)."""
    t = np.arange(0.0, 1.0, step / max(w, h))
    top = np.stack([x0 + w * t, np.full_like(t, y0)], 1)
    bottom = np.stack([x0 + w * t, np.full_like(t, y0 + h)], 1)
    left = np.stack([np.full_like(t, x0), y0 + h * t], 1)
    right = np.stack([np.full_like(t, x0 + w), y0 + h * t], 1)
    n = np.concatenate([np.tile([0.0, -1.0], (len(t), 1)), np.tile([0.0, 1.0], (len(t), 1)),
                        np.tile([-1.0, 0.0], (len(t), 1)), np.tile([1.0, 0.0], (len(t), 1))])
    return np.concatenate([top, bottom, left, right]), n


def test_fit_shift_recovers_a_known_translation_and_scores_it():
    pts, n = _rectangle(100.0, 80.0, 60.0, 40.0)
    oe = OrientedEdges.of(edge_map(pts, n, (240, 320)), pad=20)
    uv = pts + [3.0, -2.0]                         # the annotation 3 px right and 2 px up of the photo
    f = fit_shift(uv, n, oe, search_px=12)
    np.testing.assert_allclose(f.shift_px, [-3.0, 2.0], atol=0.25)
    # one edge point is kept per pixel (EdgeMap): a point on the line is up to ~0.5 px from it along the line
    assert f.fit_px < 0.35 and f.fit_inliers > 0.95
    # where it is: the vertical sides 3 px off, the horizontal ones 2 px (truncated at 3): about 2.5 px
    assert f.edge_px == pytest.approx((2 * 40 * 3.0 + 2 * 60 * 2.0) / 200, abs=0.2)
    assert f.edge_inliers < 0.05
    g = fit_shift(pts, n, oe, search_px=12)         # on the edges: no shift, distance 0
    assert np.hypot(*g.shift_px) < 0.1 and g.edge_px < 0.35 and g.edge_inliers == 1.0


def test_pose_jump_needs_agreeing_neighbours():
    cam = Camera("c", 640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]))
    corners = {"a": np.array([[x, y, z] for x in (-100, 100) for y in (-100, 100) for z in (-50, 50)], float)}
    T = [T_from_euler("xyz", [0, 0, 0], [0.0, 0.0, 2000.0]) for _ in range(5)]
    T[2] = T_from_euler("xyz", [0, 0, 0], [20.0, 0.0, 2000.0])   # 20 mm at 2 m: 5 px, the others agree
    jumps = pose_jumps(cam, [{"a": t} for t in T], corners, 2.0)
    assert [bool(j) for j in jumps] == [False, False, True, False, False]
    assert "5.0 px from the image before and 5.0 px from the one after" in jumps[2]["a"]
    T[3] = T[2]                                     # two images off: the neighbours of each disagree
    assert not any(pose_jumps(cam, [{"a": t} for t in T], corners, 2.0))


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    base = tmp_path_factory.mktemp("qa")
    scen = make_scenario(base / "clean", n_frames=5)
    faulty = write_faulty_session(scen.root, base / "faulty", [Fault("marker_frame", "PAL1", offset_mm=60.0)])
    return scen, faulty


def _qa(out):
    return {(sd.name, k, e["object"]): e for sd in sorted((out / "train").iterdir())
            for k, v in json.loads((sd / "scene_qa.json").read_text()).items() for e in v}


def test_clean_instances_are_not_flagged_and_validate_checks_scene_qa(kit, tmp_path):
    scen, _ = kit
    out = tmp_path / "ds"
    annotate([SessionInput(scen.session, scen.calibration)], out, scen.backend(), AnnotateOptions(**QUIET))
    qa = _qa(out)
    gt = {(sd.name, k): v for sd in sorted((out / "train").iterdir())
          for k, v in json.loads((sd / "scene_gt.json").read_text()).items()}
    assert len(qa) == sum(len(v) for v in gt.values()) > 10
    scored = [e for e in qa.values() if e["edge_px"] is not None]
    assert len(scored) >= 0.8 * len(qa)
    assert not [e for e in qa.values() if e["flags"]]
    assert max(np.hypot(*e["shift_px"]) for e in scored) < 1.0      # the photos are renders of the truth
    assert np.median([e["edge_inliers"] for e in scored]) > 0.9
    stats = json.loads((out / "stats.json").read_text())["total"]["qa"]
    assert stats["instances_scored"] == len(scored) and stats["instances_flagged"] == 0
    assert validate_dataset(out)["violations"] == []
    # corruptions of scene_qa.json are named
    sd = sorted((out / "train").iterdir())[0]
    doc = json.loads((sd / "scene_qa.json").read_text())
    k = next(iter(doc))
    doc[k][0]["flags"] = ["wobbly"]
    doc[k][0]["edge_inliers"] = 1.5
    (sd / "scene_qa.json").write_text(json.dumps(doc))
    problems = validate_dataset(out)["violations"]
    assert any("scene_qa.json: image" in p and "flags ['wobbly']" in p for p in problems)
    doc[k][0]["flags"] = []
    (sd / "scene_qa.json").write_text(json.dumps(doc))
    assert any("edge_inliers 1.5 is not null or in [0, 1]" in p for p in validate_dataset(out)["violations"])
    doc[k] = doc[k][1:]
    (sd / "scene_qa.json").write_text(json.dumps(doc))
    assert any(f"image {k}: {len(doc[k])} entries for" in p for p in validate_dataset(out)["violations"])


def test_a_shifted_marker_frame_is_misaligned_and_qa_drop_drops_it(kit, tmp_path):
    scen, faulty = kit
    inp = SessionInput(load_session(faulty), scen.calibration)
    out = tmp_path / "ds"
    annotate([inp], out, scen.backend(), AnnotateOptions(**QUIET))
    qa = _qa(out)
    src = {(sd.name, k): v for sd in sorted((out / "train").iterdir())
           for k, v in json.loads((sd / "scene_source.json").read_text()).items()}
    pal = {key: e for key, e in qa.items() if key[2] == "pallet_1" and e["edge_px"] is not None}
    assert len(pal) >= 10
    for (scene, k, _), e in pal.items():
        # the truth is where the photo shows the pallet: the shift carries the annotation there
        s = src[(scene, k)]
        cal = scen.calibration[s["camera"]]
        T_cam = invert_T(cal.T_mocap_cam)
        T_true = T_cam @ scen.trajectories["PAL1"].sample([s["t_mocap_s"]]).T_mocap_marker[0]
        moved = T_true[:3, 3] + 60.0 * T_true[:3, 0]
        want = (cal.camera.project(T_true[:3, 3][None])[0] - cal.camera.project(moved[None])[0])[0]
        np.testing.assert_allclose(e["shift_px"], want, atol=1.0)
        assert "misaligned" in e["flags"] and e["why"][0].startswith("misaligned: the photo's edges put the object")
    assert not [key for key, e in qa.items() if key[2] != "pallet_1" and e["flags"]]
    # --qa-drop: the flagged instances are dropped before rendering with their reason, the rest stay
    out2 = tmp_path / "ds2"
    assert cli_main(["-q", "annotate", str(faulty), "--calibration", str(scen.calibration_path), "--out", str(out2),
                     "--renderer", "numpy", "--qa-drop", "--no-progress"]) == 0
    drops = json.loads((out2 / "report.json").read_text())["drops"]
    qa_drops = [d for d in drops if d["reason"].startswith("qa misaligned")]
    assert {d["object"] for d in qa_drops} == {"pallet_1"} and len(qa_drops) == len(pal)
    qa2 = _qa(out2)
    assert not any(e["flags"] for e in qa2.values()) and len(qa2) == len(qa) - len(pal)
    assert validate_dataset(out2)["violations"] == []
    assert json.loads((out2 / "report.json").read_text())["summary"]["instance_drops_by_reason"][
        "qa misaligned"] == len(pal)


def test_an_object_annotated_where_the_photo_shows_nothing_has_no_evidence(kit, tmp_path):
    scen, _ = kit
    root = write_faulty_session(scen.root, tmp_path / "far", [Fault("marker_frame", "KLT2", offset_mm=1500.0)])
    out = tmp_path / "ds"
    annotate([SessionInput(load_session(root), scen.calibration)], out, scen.backend(), AnnotateOptions(**QUIET))
    qa = _qa(out)
    klt2 = [e for key, e in qa.items() if key[2] == "klt_2" and e["edge_px"] is not None]
    assert len(klt2) >= 3 and all("no_evidence" in e["flags"] for e in klt2)
    assert all(e["fit_inliers"] < 0.25 for e in klt2)
    assert all(w.startswith("no_evidence: ") for e in klt2 for w in e["why"] if "no_evidence" in w)
