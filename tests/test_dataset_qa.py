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
    doc[k][0]["edge_inliers"] = 1.0
    doc[k][0]["pose_fit_T"] = (2.0 * np.eye(4)).tolist()          # not a rotation
    (sd / "scene_qa.json").write_text(json.dumps(doc))
    assert any("pose_fit_T" in p and "is not null or a rigid 4x4 transform" in p
               for p in validate_dataset(out)["violations"])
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


def _box_scene(yaw_deg=0.0, shift_mm=(0.0, 0.0, 0.0)):
    """A 400 x 300 x 250 mm box 3 m in front of a 640 x 480 pinhole camera, seen from above at an angle;
    its contour points (camera frame, px, normals) and vertices at the annotated pose, and the edges of the
    photo: the same box turned by ``yaw_deg`` about its up axis (model z) and moved by ``shift_mm``."""
    from multilog_bpy.dataset.qa import contour_points_3d
    from multilog_bpy.evidence.contours import ContourMesh
    from multilog_bpy.mesh import box_mesh
    from multilog_bpy.transforms import transform_points
    from multilog_bpy.tuning.silhouette import Projector

    cam = Camera("c", 640, 480, np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]))
    proj = Projector.for_camera(cam)
    cm = ContourMesh.from_mesh(box_mesh((400.0, 300.0, 250.0)))
    T = T_from_euler("xyz", [-120.0, 0.0, 30.0], [0.0, 0.0, 3000.0])
    true = T @ T_from_euler("xyz", [0.0, 0.0, yaw_deg], shift_mm)
    P, uv, n = contour_points_3d(cm, proj, T, 1.0)
    _, uv_t, n_t = contour_points_3d(cm, proj, true, 0.25)
    V = transform_points(T, cm.vertices_mm)
    err = float(np.linalg.norm(cam.project(transform_points(true, cm.vertices_mm))[0] - cam.project(V)[0],
                               axis=1).mean())
    return cam, proj, T, P, uv, n, V, edge_map(uv_t, n_t, (480, 640)), err


def test_fit_pose_finds_a_turn_the_shift_cannot_explain():
    """A box turned 5 deg about its up axis (its vertices ~3 px off): the best plain shift leaves the
    contour off the edges, the turn about the up axis puts it back and measures the vertices' motion."""
    from multilog_bpy.dataset.qa import fit_pose

    cam, proj, T, P, uv, n, V, em, err = _box_scene(yaw_deg=5.0)
    assert 2.0 < err < 5.0
    oe = OrientedEdges.of(em, pad=20)
    f = fit_shift(uv, n, oe, search_px=12)
    pf = fit_pose(P, n, oe, proj, np.zeros(2), V, f.shift_px, 12.0, yaw_axis=T[:3, 2])
    assert pf.fit_px < 0.5 and pf.fit_inliers > 0.97        # (edge points one per pixel: ~0.4 px along a line)
    assert f.fit_px > pf.fit_px + 0.25                       # the shift alone cannot explain the turn
    assert pf.pose_px == pytest.approx(err, abs=0.25)
    np.testing.assert_allclose(pf.T_delta[:3, :3] @ T[:3, 2], T[:3, 2], atol=1e-6)   # a turn about the up axis
    angle = np.degrees(np.arccos((np.trace(pf.T_delta[:3, :3]) - 1.0) / 2.0))
    assert angle == pytest.approx(5.0, abs=0.5)
    # a box 10 mm across the view: the turn fit reports a translation of the same size as the shift
    cam, proj, T, P, uv, n, V, em, err = _box_scene(shift_mm=(10.0, 0.0, 0.0))
    oe = OrientedEdges.of(em, pad=20)
    f = fit_shift(uv, n, oe, search_px=12)
    pf = fit_pose(P, n, oe, proj, np.zeros(2), V, f.shift_px, 12.0, yaw_axis=T[:3, 2])
    assert pf.pose_px == pytest.approx(err, abs=0.25) and pf.fit_px < 0.5


def test_a_hole_filled_silhouette_has_no_outline_around_its_hole():
    """A 20 px square ring (an 8 px hole): the hole's edge is outline of the plain silhouette, not of the
    hole-filled one (hand masks: an annotator outlines, tune's mask evidence); the outer edge is of both."""
    from multilog_bpy.evidence.contours import FineSilhouettes, on_outline

    def quad(x0, y0, x1, y1):
        a, b, c, d = [x0, y0], [x1, y0], [x1, y1], [x0, y1]
        return [[a, b, c], [a, c, d]]

    ring = np.array(quad(9.5, 9.5, 29.5, 15.5) + quad(9.5, 23.5, 29.5, 29.5) + quad(9.5, 15.5, 15.5, 23.5)
                    + quad(23.5, 15.5, 29.5, 23.5), float)
    box = {"ring": (10, 10, 30, 30)}
    hole, _ = _rectangle(15.5, 15.5, 8.0, 8.0)
    outer, _ = _rectangle(9.5, 9.5, 20.0, 20.0)
    plain = FineSilhouettes({"ring": ring}, box, (40, 40))
    filled = FineSilhouettes({"ring": ring}, box, (40, 40), fill_holes=True)
    assert on_outline(hole, plain).all() and not on_outline(hole, filled).any()
    assert on_outline(outer, plain).all() and on_outline(outer, filled).all()


def test_only_contour_points_on_the_union_outline_are_kept():
    """A 20 px square under a 22 px one (a crate's wall under its rim: 1 px inside on every side): the
    inner square's contour is not outline; a 4 px square beside them is, all but where the big one covers."""
    from multilog_bpy.dataset.qa import FineSilhouettes, on_outline

    def square(x0, y0, s):
        lo, hi = -0.5, s - 0.5
        a, b, c, d = [x0 + lo, y0 + lo], [x0 + hi, y0 + lo], [x0 + hi, y0 + hi], [x0 + lo, y0 + hi]
        return np.array([[a, b, c], [a, c, d]], float)

    tris = {"rim": square(10, 10, 22), "wall": square(11, 11, 20), "small": square(40, 12, 4)}
    fine = FineSilhouettes(tris, {k: (int(np.ceil(t[..., 0].min())), int(np.ceil(t[..., 1].min())),
                                      int(np.floor(t[..., 0].max())) + 1, int(np.floor(t[..., 1].max())) + 1)
                                  for k, t in tris.items()}, (60, 60))
    rim, _ = _rectangle(9.5, 9.5, 22.0, 22.0)
    wall, _ = _rectangle(10.5, 10.5, 20.0, 20.0)
    assert on_outline(rim, fine).all()
    assert not on_outline(wall, fine).any()
    assert on_outline(np.array([[39.5, 14.0], [43.5, 14.0], [41.0, 11.5]]), fine).all()
    # the coarse silhouette: one sample per pixel, the pixels whose centres the square covers
    sil = fine.coarse("small")
    assert sil.sum() == 16 and sil[12:16, 40:44].all()
    # ... and in its box (what score_image counts in): the same pixels, nothing outside the box
    for name in tris:
        (x0, y0, x1, y1), part = fine.coarse_box(name)
        full = fine.coarse(name)
        assert np.array_equal(full[y0:y1, x0:x1], part) and full.sum() == part.sum() > 0
    assert fine.coarse_box("small")[0] == (39, 11, 45, 17)      # the triangles' box grown by a pixel
    away = FineSilhouettes({"x": square(80, 80, 3)}, {"x": None}, (60, 60))
    assert away.coarse_box("x") is None and not away.coarse("x").any()


def test_on_outline_is_the_fine_unions_distance_transform():
    """``on_outline`` reads 13 fine pixels per point (5 at 2x) instead of a distance transform over the
    points' box: against that definition (OpenCV's 5x5 distance transform of the pasted union, <= 0.5 px:
    2 fine px at 4x, 1 at 2x) on random
    triangles, overlapping, leaving the image, with coordinates on pixel centres (ties), and points near the
    border, the same answer for every point; with ``fill_holes`` too."""
    import cv2

    from multilog_bpy.evidence.contours import FineSilhouettes, on_outline
    from multilog_bpy.tuning.silhouette import triangles_bbox

    rng = np.random.default_rng(7)
    checked = 0
    for case in range(60):
        h, w = (int(v) for v in rng.integers(20, 70, 2))
        tris = {}
        for k in range(int(rng.integers(1, 4))):
            t = rng.uniform([0, 0], [w, h]) + rng.normal(0, rng.uniform(2, 15), (int(rng.integers(1, 12)), 3, 2))
            tris[f"o{k}"] = np.round(t * 4) / 4 if case % 3 == 0 else t
        boxes = {k: triangles_bbox(t) for k, t in tris.items()}
        uv = rng.uniform(-0.49, [w - 0.51, h - 0.51], (150, 2))
        for fill, S in ((False, 4), (True, 4), (False, 2), (True, 2)):
            fine = FineSilhouettes(tris, boxes, (h, w), fill_holes=fill, supersample=S)
            got = on_outline(uv, fine)
            x0 = max(int(np.floor(uv[:, 0].min())) - 2, 0)
            y0 = max(int(np.floor(uv[:, 1].min())) - 2, 0)
            x1 = min(int(np.ceil(uv[:, 0].max())) + 3, w)
            y1 = min(int(np.ceil(uv[:, 1].max())) + 3, h)
            union = fine.union((S * x0, S * y0, S * x1, S * y1))
            d = cv2.distanceTransform(union.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
            q = np.floor((uv + 0.5) * S).astype(int) - [S * x0, S * y0]
            q = np.clip(q, 0, [union.shape[1] - 1, union.shape[0] - 1])
            want = d[q[:, 1], q[:, 0]] <= 0.5 * S
            assert np.array_equal(got, want)
            checked += int(want.sum()) + int((~want).sum() if fill else 0)
    assert checked > 6000


_QA_WORKERS_SCRIPT = """
import json, os, sys
from multilog_bpy.calibration import read_calibration
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput
from multilog_bpy.dataset.annotate.planning import collect_models, plan_session
from multilog_bpy.dataset.annotate.qa_pass import qa_processes, run_qa
from multilog_bpy.session import load_session
inp = SessionInput(load_session(sys.argv[1]), read_calibration(sys.argv[2]))
meshes, _ = collect_models([inp])
out = {}
for n in (1, 2):
    opts = AnnotateOptions(progress=False, qa_workers=n)
    jobs = plan_session(0, inp, 1, opts, meshes, direct_raw=False).jobs
    out[n] = {"processes": qa_processes(opts, 8), "cpu": run_qa([inp], jobs, opts),
              "qa": [json.dumps(j.qa, sort_keys=True, default=str) for j in jobs],
              "cameras": len({j.record.camera for j in jobs})}
# started, other work in this process meanwhile (annotate finds the occluders), then finished
import multiprocessing
from multilog_bpy.dataset.annotate.qa_pass import start_qa
opts = AnnotateOptions(progress=False, qa_workers=2)
jobs = plan_session(0, inp, 1, opts, meshes, direct_raw=False).jobs
pending = start_qa([inp], jobs, opts)
out["started"] = {"empty_before": all(not j.qa for j in jobs), "workers": len(multiprocessing.active_children())}
sum(i * i for i in range(10 ** 6))
out["started"]["cpu"] = pending.finish()
out["started"]["qa"] = [json.dumps(j.qa, sort_keys=True, default=str) for j in jobs]
jobs = plan_session(0, inp, 1, opts, meshes, direct_raw=False).jobs
pending = start_qa([inp], jobs, opts)
pending.cancel()
out["cancelled"] = {"empty": all(not j.qa for j in jobs), "workers": len(multiprocessing.active_children())}
print(json.dumps(out))
"""


def test_qa_workers_give_the_scores_of_one_process(kit):
    """The camera passes forked over 2 processes fill every job's QA exactly as one process does (the
    faulty session: flagged instances too) and count the workers' CPU time; also when started, left to run
    while the process does other work, and finished (``start_qa``: annotate finds the occluders meanwhile);
    cancelled, they leave nothing filled and no worker. In a fresh process: pytest's
    has loaded Blender (hidden behind the suite's bpy tripwire), whose threads a fork does not survive."""
    import os
    import subprocess
    import sys
    from pathlib import Path


    scen, faulty = kit
    assert AnnotateOptions().qa_workers == 0                                # the default: one per CPU
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(repo))
    proc = subprocess.run([sys.executable, "-c", _QA_WORKERS_SCRIPT, str(faulty), str(scen.calibration_path)],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["1"]["processes"] == 1 and got["2"]["processes"] == 2 and got["1"]["cameras"] >= 2
    assert got["1"]["qa"] == got["2"]["qa"] and any('"misaligned"' in g for g in got["1"]["qa"])
    assert got["2"]["cpu"] > 0.3 * got["1"]["cpu"]
    # started (the workers running, nothing filled yet), finished after other work: the same scores
    started = got["started"]
    assert started["empty_before"] and started["workers"] == 2
    assert started["qa"] == got["1"]["qa"] and started["cpu"] > 0.3 * got["1"]["cpu"]
    assert got["cancelled"] == {"empty": True, "workers": 0}         # cancelled: nothing filled, no worker left


def test_qa_does_not_fork_a_process_connected_to_ray(monkeypatch):
    """Ray's gRPC threads do not survive a fork: with a connected Ray (a stand-in module) one process."""
    import sys
    import types

    from multilog_bpy.dataset.annotate import qa_pass
    from multilog_bpy.dataset.annotate.qa_pass import qa_processes

    monkeypatch.setattr(qa_pass, "_bpy_loaded", lambda: False)    # (the suite's process may have loaded it)
    monkeypatch.setattr(qa_pass.threading, "active_count", lambda: 1)
    opts = AnnotateOptions(**QUIET, qa_workers=4)
    fake = types.ModuleType("ray")
    fake.is_initialized = lambda: False
    monkeypatch.setitem(sys.modules, "ray", fake)
    assert qa_processes(opts, 8) == 4 and qa_processes(opts, 3) == 3
    fake.is_initialized = lambda: True
    assert qa_processes(opts, 8) == 1


def test_the_background_modelled_only_under_the_covers_gives_the_same_scores(kit, monkeypatch):
    """The camera pass models the background only inside the union of its images' cover masks (where the
    silhouettes and the foreground's opening read it): the faulty kit session's QA (flags included) is the
    same as with the model over the whole box."""
    from multilog_bpy.dataset.annotate import qa_pass
    from multilog_bpy.dataset.annotate.planning import collect_models, plan_session
    from multilog_bpy.session import load_session

    scen, faulty = kit
    inp = SessionInput(load_session(faulty), scen.calibration)
    meshes, _ = collect_models([inp])
    opts = AnnotateOptions(**QUIET, qa_workers=1)

    def qa_of():
        jobs = plan_session(0, inp, 1, opts, meshes, direct_raw=False).jobs
        qa_pass.run_qa([inp], jobs, opts)
        return [json.dumps(j.qa, sort_keys=True, default=str) for j in jobs]

    calls = []
    real = qa_pass.build_background

    def spy(frames, covered, where=None):
        calls.append(float(where.mean()))
        return real(frames, covered, where=where)

    monkeypatch.setattr(qa_pass, "build_background", spy)
    got = qa_of()
    assert calls and max(calls) < 1.0                          # it did leave pixels out
    monkeypatch.setattr(qa_pass, "build_background", lambda frames, covered, where=None: real(frames, covered))
    assert got == qa_of() and any('"misaligned"' in g for g in got)


def test_hulls_drawn_into_one_canvas_are_their_union():
    """``hull_mask(..., out=)`` fills into a shared canvas: the union of the separate hull masks."""
    from multilog_bpy.dataset.qa import hull_mask

    rng = np.random.default_rng(3)
    pts = [rng.uniform([5, 5], [70, 50], (int(rng.integers(1, 9)), 2)) for _ in range(6)]
    canvas = np.zeros((60, 80), np.uint8)
    for p in pts:
        assert hull_mask(p, (60, 80), out=canvas) is canvas
    union = np.zeros((60, 80), bool)
    for p in pts:
        union |= hull_mask(p, (60, 80))
    assert canvas.dtype == np.uint8 and set(np.unique(canvas)) <= {0, 1} and np.array_equal(canvas.astype(bool), union)
    assert union.any() and not hull_mask(pts[0][:2], (60, 80)).any()     # two points: no area


def test_qa_does_not_fork_beside_other_threads(monkeypatch):
    """A Python thread running beside the QA (a lock it may hold would stay held in the child): one
    process; without it, as many as asked."""
    import threading

    from multilog_bpy.dataset.annotate import qa_pass

    monkeypatch.setattr(qa_pass, "_bpy_loaded", lambda: False)
    monkeypatch.delitem(__import__("sys").modules, "ray", raising=False)
    opts = AnnotateOptions(**QUIET, qa_workers=3)
    if threading.active_count() == 1:
        assert qa_pass.qa_processes(opts, 8) == 3
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert qa_pass.qa_processes(opts, 8) == 1
    finally:
        stop.set()
        t.join()


_BPY_HIDDEN_SCRIPT = """
import sys, types
from multilog_bpy.dataset.annotate.qa_pass import _bpy_loaded
before = _bpy_loaded()
import bpy
sys.modules["bpy"] = types.ModuleType("bpy")     # what the suite's tripwire does between bpy tests
print(before, _bpy_loaded())
"""


@pytest.mark.bpy
def test_qa_sees_blender_loaded_behind_a_stand_in_module():
    """Blender's library stays mapped when ``sys.modules['bpy']`` is replaced (the suite's tripwire):
    ``_bpy_loaded`` still says so, so the QA does not fork there (a forked pass hung on Blender's pool)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.run([sys.executable, "-c", _BPY_HIDDEN_SCRIPT], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["False", "True"]


def test_a_side_without_edges_does_not_vouch_for_a_shift():
    """A contour whose far side has an edge 2 px inside (a rim's inner edge where its outer one has no
    contrast) and whose near side has none (a face against its own shadow): a 2 px shift puts the far side on
    the inner edge, but the side it pushes out finds nothing, so the motion is not the object's. The same
    outline with every side 2 px off is a real shift."""
    from multilog_bpy.dataset.qa import _trailing_side_agrees

    pts, n = _rectangle(100.0, 80.0, 60.0, 40.0)
    sil = np.zeros((240, 320), bool)
    sil[80:121, 100:161] = True
    far = n[:, 1] < -0.5                                   # the top side; the bottom one has no edge
    edges = np.concatenate([pts[far] + [0.0, 2.0], pts[n[:, 0] != 0]])
    normals = np.concatenate([n[far], n[n[:, 0] != 0]])
    oe = OrientedEdges.of(edge_map(edges, normals, (240, 320)), pad=20)
    assert not _trailing_side_agrees(pts, n, sil, oe, np.array([0.0, 2.0]))
    oe = OrientedEdges.of(edge_map(pts + [0.0, 2.0], n, (240, 320)), pad=20)
    assert _trailing_side_agrees(pts, n, sil, oe, np.array([0.0, 2.0]))


def test_the_report_overlay_moves_the_outline_by_the_turn_fit(tmp_path):
    """The report's green outline is where QA's turn fit puts the object: a box's mask outline moved by
    ``pose_fit_T`` (6 deg about its up axis and 10 mm) lies on the outline of the box rendered at the turned pose
    (an independent rasterisation), which the plain shift does not reach."""
    import cv2
    from scipy.spatial import cKDTree

    from multilog_bpy.dataset.qa import _rounded_T
    from multilog_bpy.dataset.report import _moved_by_pose_fit, qa_overlay
    from multilog_bpy.evidence.edges import boundary_points
    from multilog_bpy.mesh import box_mesh, write_ply
    from multilog_bpy.tuning.silhouette import render_silhouette

    cam = Camera("c", 640, 480, np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]))
    mesh = box_mesh((400.0, 300.0, 250.0))
    T = T_from_euler("xyz", [-120.0, 0.0, 30.0], [0.0, 0.0, 3000.0])
    turn = np.eye(4)
    turn[:3, :3] = T_from_euler("xyz", [0.0, 0.0, 6.0], [0.0, 0.0, 0.0])[:3, :3]
    T_delta = T_from_euler("xyz", [0.0, 0.0, 0.0], [10.0, 0.0, 0.0]) @ T @ turn @ invert_T(T)  # turned, moved
    sd = tmp_path / "train" / "000000"
    (sd / "mask_visib").mkdir(parents=True)
    (sd / "rgb").mkdir()
    (tmp_path / "models").mkdir()
    write_ply(tmp_path / "models" / "obj_000001.ply", mesh)
    (sd / "scene_gt.json").write_text(json.dumps({"0": [{"cam_R_m2c": T[:3, :3].reshape(-1).tolist(),
                                                          "cam_t_m2c": T[:3, 3].tolist(), "obj_id": 1}]}))
    (sd / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": [600.0, 0, 319.5, 0, 600.0, 239.5, 0, 0, 1]}}))
    mask = render_silhouette(cam, mesh, T)
    cv2.imwrite(str(sd / "mask_visib" / "000000_000000.png"), mask.astype(np.uint8) * 255)
    cv2.imwrite(str(sd / "rgb" / "000000.png"), np.full((480, 640, 3), 90, np.uint8))

    def off_by(pts, m):                                    # mean distance (px) of points to m's outline
        return float(cKDTree(boundary_points(m)[0]).query(pts)[0].mean())

    turned = render_silhouette(cam, mesh, T_delta @ T)
    before = boundary_points(mask)[0]                      # the annotation's outline: pixel-edge midpoints
    assert off_by(before, turned) > 1.0                    # the motion moves the outline by a few px
    moved = _moved_by_pose_fit(sd, None, 0, 0, np.asarray(_rounded_T(T_delta)), before)
    assert moved is not None and off_by(moved, turned) < 0.55  # (both outlines pixel staircases: 0.44 here)
    # the overlay draws it (green) where it differs from the red outline
    img = qa_overlay(sd, None, 0, 0, {"pose_fit_T": np.asarray(_rounded_T(T_delta)), "shift_px": [0.0, 0.0]})
    assert img is not None and ((img[:, :, 1] > 150) & (img[:, :, 2] < 100)).sum() > 100
    img0 = qa_overlay(sd, None, 0, 0, {"pose_fit_T": None, "shift_px": [0.0, 0.0]})
    assert ((img0[:, :, 1] > 150) & (img0[:, :, 2] < 100)).sum() == 0


def test_cross_camera_check_clears_only_a_still_body_aligned_elsewhere():
    """A still crate flagged in one camera while two others see it aligned is cleared (with the reason);
    the same flag stays when the body moves (a clock error could explain it), when another camera flags it
    too, when only one other camera sees it aligned, or when its image's disagreement is camera-wide."""
    from multilog_bpy.dataset.qa import CROSS_STILL_MM, cross_camera_clear

    box = np.array([[x, y, z] for x in (0, 600) for y in (0, 400) for z in (0, 300)], float)

    def inst(t, cam, pose_px, flagged, move_mm=0.0, others=(0, 3)):
        return {"t": t, "camera": cam, "corners_mm": box + [move_mm * t, 0.0, 0.0],
                "entry": {"flags": ["misaligned"] if flagged else [], "pose_px": pose_px},
                "others_flagged": others[0], "others_scored": others[1]}

    def case(move_mm=0.0, third=(0.3, False), others=(0, 3)):
        return [inst(0.0, "c4", 2.2, True, move_mm, others), inst(0.05, "c1", 0.3, False, move_mm),
                inst(-0.1, "c2", 0.35, False, move_mm), inst(0.1, "c3", *third, move_mm=move_mm),
                inst(5.0, "c5", 0.3, True, move_mm)]                         # far in time: not compared
    why = cross_camera_clear(case())
    assert why[0] is not None and "aligned in c1, c2, c3" in why[0] and why[1:] == [None] * 4
    assert cross_camera_clear(case(move_mm=2 * CROSS_STILL_MM / 0.1))[0] is None   # moves: a clock error?
    assert cross_camera_clear(case(third=(2.5, True)))[0] is None                # another camera flags it
    one = case(third=(0.8, False))
    one[2]["entry"]["pose_px"] = 0.7                                          # only c1 within 0.5 px
    assert cross_camera_clear(one)[0] is None
    assert cross_camera_clear(case(others=(2, 3)))[0] is None                  # camera-wide
    assert cross_camera_clear(case(others=(1, 3)))[0] is not None              # one other flag is not


def _look_at(position_mm, fx=1000.0):
    """A camera (OpenCV frame) at ``position_mm`` looking at the mocap origin: ``(R_cam_mocap, T_cam_mocap)``."""
    p = np.asarray(position_mm, float)
    z = -p / np.linalg.norm(p)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ p
    return R, T


def _views_of_a_translated_body(delta_mm, cameras, t=0.0, fx=1000.0):
    """One instance per camera of a body at the mocap origin whose annotation is off by ``delta_mm`` (mocap
    frame; a still 600 x 400 x 300 mm box): each camera's photo measures the exact pinhole displacement of its
    centre (``shift_px``), and the one-view rule flagged those over 2 px."""
    out = []
    for name, pos in cameras.items():
        R, T = _look_at(pos, fx)
        c = T[:3, 3]                                      # the body's centre in the camera frame
        q = c + R @ np.asarray(delta_mm, float)
        d = fx * (q[:2] / q[2] - c[:2] / c[2])
        out.append({"t": t, "camera": name, "c_cam": c, "R_cam_mocap": R, "fx": fx, "fy": fx,
                    "corners_mm": np.array([[x, y, z] for x in (-300, 300) for y in (-200, 200) for z in (-150, 150)],
                                           float),
                    "entry": {"flags": ["misaligned"] if np.hypot(*d) > 2.0 else [], "why": [],
                              "pose_px": float(np.hypot(*d)), "shift_px": [float(d[0]), float(d[1])],
                              "pose_fit_T": None, "edge_px": 1.0, "pose_fit_px": 0.5}})
    return out


def test_the_other_cameras_confirm_a_misalignment_one_view_held_back():
    """A body 9 mm off along the mocap x, seen by six cameras 3 m away: the camera looking along y (c0) sees
    it fx * 9 / 3000 = 3.0 px to the right (its x axis is the mocap x). Its own photo (weak edges) read
    2.6 px the wrong way and fitted only a little better, so no one-view rule flagged it: the five other
    cameras' measured shifts give back the 9 mm and flag it. Not when the others see no error, when the
    translation is under 2 px in c0 (4 mm: 1.3 px), with only three other views, with the others 0.2 s
    away while the body moves (still, 0.2 s away is the same pose), when c0's own photo says under 2 px or
    fits no better moved, when it is flagged already. A view that disagrees (a late clock) is left out while
    more than four remain; of five, two that disagree stop it. A view measured by the turn fit counts as its
    shift does."""
    from multilog_bpy.dataset.qa import cross_camera_confirm

    cams = {"c0": (0.0, -3000.0, 0.0), "c1": (3000.0, 0.0, 500.0), "c2": (-2000.0, -2000.0, 1500.0),
            "c3": (-2500.0, 1500.0, 800.0), "c4": (1500.0, 2500.0, 2000.0), "c5": (2000.0, -2200.0, 1000.0)}

    def case(delta=(9.0, 0.0, 0.0), own=(2.6, 1.4), n_others=5, dt=0.0, speed_mm_s=0.0):
        inst = _views_of_a_translated_body(delta, dict(list(cams.items())[:1 + n_others]))
        e = inst[0]["entry"]                                # c0: its own weak reading
        e.update(pose_px=own[0], shift_px=[0.0, own[0]], edge_px=1.7, pose_fit_px=own[1], flags=[])
        for x in inst[1:]:
            x["t"] += dt
        for x in inst:                                      # the body's box, moving along y
            x["corners_mm"] = x["corners_mm"] + [0.0, speed_mm_s * x["t"], 0.0]
        return inst

    why = cross_camera_confirm(case(), 2.0)
    assert why[1:] == [None] * 5                            # the others: flagged already or < 2 px
    assert why[0] is not None and "c1, c2, c3, c4, c5 together move it (+3.0, +0.0) px" in why[0]
    assert "a translation of 9 mm" in why[0]
    assert cross_camera_confirm(case(delta=(0.0, 0.0, 0.0)), 2.0)[0] is None     # the others see it in place
    assert cross_camera_confirm(case(delta=(4.0, 0.0, 0.0)), 2.0)[0] is None     # 1.3 px here: no error
    assert cross_camera_confirm(case(dt=0.2), 2.0)[0] is not None                # still: 0.2 s is the same pose
    assert cross_camera_confirm(case(dt=0.2, speed_mm_s=100.0), 2.0)[0] is None  # moving: another instant
    assert cross_camera_confirm(case(dt=0.04, speed_mm_s=100.0), 2.0)[0] is not None
    assert cross_camera_confirm(case(own=(1.8, 1.0)), 2.0)[0] is None            # its photo: < 2 px
    assert cross_camera_confirm(case(own=(2.6, 1.7)), 2.0)[0] is None            # fits no better moved
    flagged = case()
    flagged[0]["entry"]["flags"] = ["misaligned"]
    assert cross_camera_confirm(flagged, 2.0)[0] is None                         # flagged already
    late = case()
    late[3]["entry"]["shift_px"] = [6.0, -1.0]                                   # c3 disagrees (its clock)
    why = cross_camera_confirm(late, 2.0)[0]
    assert why is not None and "c1, c2, c4, c5 together" in why
    late[4]["entry"]["shift_px"] = [-5.0, 4.0]                                   # two disagree: 3 agree
    assert cross_camera_confirm(late, 2.0)[0] is None
    assert cross_camera_confirm(case(n_others=4), 2.0)[0] is not None
    assert cross_camera_confirm(case(n_others=3), 2.0)[0] is None                # too few views
    turned = case()                                         # c2 measured by the turn fit: a pure translation
    R, T = _look_at(cams["c2"])
    Td = np.eye(4)
    Td[:3, 3] = R @ [9.0, 0.0, 0.0]
    turned[2]["entry"].update(pose_fit_T=Td.tolist(), shift_px=[0.0, 0.0])
    assert cross_camera_confirm(turned, 2.0)[0] == cross_camera_confirm(case(), 2.0)[0]


def _cross_camera_pass(cams, views, tmp_path, misaligned_px=2.0):
    """``annotate``'s cross-camera step (``qa_pass._cross_camera``) on one crate's ``views`` (one image each,
    cameras ``cams`` looking at the mocap origin); returns the jobs."""
    from types import SimpleNamespace

    from multilog_bpy.dataset.annotate.qa_pass import _cross_camera
    from multilog_bpy.transforms import invert_T

    mesh = tmp_path / "box.ply"
    box = np.array([[x, y, z] for x in (-300, 300) for y in (-200, 200) for z in (-150, 150)], float)
    obj = SimpleNamespace(mesh=str(mesh))
    calibration, jobs = {}, []
    for v in views:
        _, T_cam_mocap = _look_at(cams[v["camera"]])
        calibration[v["camera"]] = SimpleNamespace(T_mocap_cam=invert_T(T_cam_mocap),
                                                   camera=SimpleNamespace(fx=1000.0, fy=1000.0))
        jobs.append(SimpleNamespace(qa={"crate": v["entry"]}, session_idx=0, record=SimpleNamespace(camera=v["camera"]),
                                    poses={"crate": T_cam_mocap}, t_mocap_s=0.0))
    inp = SimpleNamespace(calibration=calibration, session=SimpleNamespace(object=lambda name: obj))
    _cross_camera([inp], jobs, {str(mesh.resolve()): (None, SimpleNamespace(vertices_mm=box))}, misaligned_px)
    return jobs


def test_the_qa_pass_flags_what_the_other_cameras_confirm(tmp_path):
    """``annotate``'s cross-camera step gives each body's instances (centre, camera rotation, focal length
    from the planned pose and the calibration) to ``cross_camera_confirm`` and adds its flag and reason."""
    cams = {"c0": (0.0, -3000.0, 0.0), "c1": (3000.0, 0.0, 500.0), "c2": (-2000.0, -2000.0, 1500.0),
            "c3": (-2500.0, 1500.0, 800.0), "c4": (1500.0, 2500.0, 2000.0)}
    views = _views_of_a_translated_body((9.0, 0.0, 0.0), cams)
    views[0]["entry"].update(pose_px=2.6, shift_px=[0.0, 2.6], edge_px=1.7, pose_fit_px=1.4, flags=[])
    jobs = _cross_camera_pass(cams, views, tmp_path)
    e = jobs[0].qa["crate"]
    assert e["flags"] == ["misaligned"] and "c1, c2, c3, c4 together move it (+3.0, +0.0) px" in e["why"][0]
    assert all(j.qa["crate"]["why"] == [] for j in jobs[1:])


def test_the_confirm_wins_over_the_clear_and_keeps_only_its_reason(tmp_path):
    """A still crate 7 mm off along the mocap x: c0 (looking along y) sees it 7 px * 1000 / 3000 = 2.33 px off
    and flags it; c1 and c1b look along x and see it within 0.5 px, which alone clears c0's flag (two
    aligned cameras); the five other views together measure the 7 mm, which flags it again: one flag, and
    only the confirm's reason (not the clear's beside it). With the confirm's threshold out of reach the
    clear stands."""
    cams = {"c0": (0.0, -3000.0, 0.0), "c1": (3000.0, 0.0, 300.0), "c1b": (-3000.0, 100.0, -200.0),
            "c2": (-2000.0, -2000.0, 1500.0), "c3": (-2500.0, 1500.0, 800.0), "c4": (1500.0, 2500.0, 2000.0)}
    views = _views_of_a_translated_body((7.0, 0.0, 0.0), cams)
    px = {v["camera"]: v["entry"]["pose_px"] for v in views}
    assert px["c0"] > 2.0 and px["c1"] < 0.5 and px["c1b"] < 0.5
    assert [v["camera"] for v in views if v["entry"]["flags"]] == ["c0"]
    views[0]["entry"]["why"] = ["misaligned: the one-view rule"]       # flags and reasons go in pairs
    jobs = _cross_camera_pass(cams, views, tmp_path)
    e = jobs[0].qa["crate"]
    assert e["flags"] == ["misaligned"] and len(e["why"]) == 1
    assert "together move it (+2.3, +0.0) px" in e["why"][0] and "a translation of 7 mm" in e["why"][0]
    views = _views_of_a_translated_body((7.0, 0.0, 0.0), cams)
    views[0]["entry"]["why"] = ["misaligned: the one-view rule"]
    e = _cross_camera_pass(cams, views, tmp_path, misaligned_px=10.0)[0].qa["crate"]
    assert e["flags"] == [] and len(e["why"]) == 1 and "cleared by the other cameras" in e["why"][0]
