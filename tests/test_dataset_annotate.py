"""End-to-end tests of ``annotate`` with the numpy rasteriser on a synthetic scenario with known truth:
poses, boxes, provenance, filters, layouts, image models, depth, COCO (pycocotools), validation,
resumption and byte-identical reruns."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from test_dataset_kit import OBJECTS, OFFSETS, make_scenario

from multilog_bpy.cli import main as cli_main
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
from multilog_bpy.dataset.compare import compare_datasets
from multilog_bpy.dataset.gt_info import coco_bbox_from_mask
from multilog_bpy.dataset.validate import validate_dataset
from multilog_bpy.errors import InputError
from multilog_bpy.transforms import T_from_euler, pose_error

QUIET = dict(progress=False)


def _hashes(root: Path, skip=()) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_file() and not any(rel.startswith(s) for s in skip):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def scen(tmp_path_factory):
    return make_scenario(tmp_path_factory.mktemp("scen") / "s1")


@pytest.fixture(scope="module")
def ds(scen, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "dataset"
    res = annotate([SessionInput(scen.session, scen.calibration)], out, scen.backend(), AnnotateOptions(**QUIET))
    return out, res


def _instances(out: Path):
    """(scene dir, im_id, gt_id, gt, info, source, cam) for every annotated instance."""
    for sd in sorted((out / "train").iterdir()):
        gt = json.loads((sd / "scene_gt.json").read_text())
        info = json.loads((sd / "scene_gt_info.json").read_text())
        src = json.loads((sd / "scene_source.json").read_text())
        cam = json.loads((sd / "scene_camera.json").read_text())
        for k in gt:
            for gid, g in enumerate(gt[k]):
                yield sd, int(k), gid, g, info[k][gid], src[k], cam[k]


def _match_truth(scen, g, src):
    """The object whose true pose is nearest to the annotation (same obj_id), and the errors."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(g["cam_R_m2c"]).reshape(3, 3)
    T[:3, 3] = g["cam_t_m2c"]
    best = None
    for name, spec in OBJECTS.items():
        if spec[0] != g["obj_id"]:
            continue
        dt, dr = pose_error(T, scen.truth_T_cam_obj(src["camera"], src["t_mocap_s"], name))
        if best is None or dt < best[1]:
            best = (name, float(dt), float(dr))
    return best


def test_poses_equal_truth(scen, ds):
    out, res = ds
    n = 0
    for sd, im_id, gid, g, _info, src, _cam in _instances(out):
        name, dt, dr = _match_truth(scen, g, src)
        assert dt < 0.5 and dr < 0.01, (sd.name, im_id, gid, name, dt, dr)
        n += 1
    assert n == res.instances > 20


def test_provenance_and_clock_offsets(scen, ds):
    out, _ = ds
    seen = 0
    for sd in (out / "train").iterdir():
        src = json.loads((sd / "scene_source.json").read_text())
        for s in src.values():
            assert (scen.root / s["image"]).is_file()
            assert s["t_mocap_s"] == pytest.approx(s["t_cam_s"] + OFFSETS[s["camera"]], abs=1e-12)
            assert s["session"] == "scen1"
            seen += 1
    assert seen == 12


def test_boxes_match_projected_vertices(scen, ds):
    """Unoccluded, untruncated instances: the pixel area of bbox_obj equals the box of cv2.projectPoints of
    the mesh vertices within 1 px (the output images are undistorted, so K is the whole model)."""
    out, _ = ds
    n = 0
    for sd, im_id, gid, g, info, _src, cam in _instances(out):
        if info["visib_fract"] < 1.0:
            continue
        K = np.asarray(cam["cam_K"]).reshape(3, 3)
        R = np.asarray(g["cam_R_m2c"]).reshape(3, 3)
        mesh = next(o.mesh for o in scen.objects.values() if o.obj_id == g["obj_id"])
        uv = cv2.projectPoints(mesh.vertices_mm, cv2.Rodrigues(R)[0], np.asarray(g["cam_t_m2c"]), K, None)[0]
        uv = uv.reshape(-1, 2)
        x, y, w, h = info["bbox_obj"]
        assert x >= 0 and y >= 0
        for a, b in ((x - 0.5, uv[:, 0].min()), (y - 0.5, uv[:, 1].min()), (x + w + 0.5, uv[:, 0].max()),
                     (y + h + 0.5, uv[:, 1].max())):
            assert abs(a - b) <= 1.0, (sd.name, im_id, gid, info["bbox_obj"], uv.min(0), uv.max(0))
        n += 1
    assert n >= 5


def test_filters_have_reasons(ds):
    out, res = ds
    rep = json.loads((out / "report.json").read_text())
    drops = rep["drops"]
    far = [d for d in drops if d["object"] == "far_box"]
    assert len(far) == 12 and all(d["reason"].startswith("projection outside the image") for d in far)
    lost = [d for d in drops if d["object"] == "klt_2"]
    # KLT2 is lost over 0.28-0.52 s: frames at t = 0.3 and 0.5 of each of the 3 cameras.
    assert sorted({round(d["t_mocap_s"], 6) for d in lost}) == [0.3, 0.5] and len(lost) == 6
    assert all(d["reason"].startswith("no valid mocap pose: gap of") for d in lost)
    assert rep["summary"]["instances_dropped"] == res.instances_dropped == 18
    assert rep["summary"]["instances_written"] == res.instances
    stats = json.loads((out / "stats.json").read_text())
    s = stats["sessions"]["scen1"]
    assert s["frames"] == 12 and s["instances"] == res.instances
    assert s["instances_per_class"] == {"klt": 18, "pallet": 12}
    assert sum(v["instances"] for v in s["per_camera"].values()) == res.instances
    assert "| Number of instances | 30 |" in (out / "stats.md").read_text()


def test_validate_passes_and_corruptions_fail(ds, tmp_path, capsys):
    out, res = ds
    v = validate_dataset(out)
    assert v["violations"] == [] and v["images"] == 12 and v["instances"] == res.instances
    assert cli_main(["validate", str(out)]) == 0
    assert cli_main(["validate", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.split("\n", 1)[1])["violations"] == []
    # A deleted mask.
    bad = tmp_path / "bad1"
    shutil.copytree(out, bad)
    victim = sorted((bad / "train" / "000001" / "mask_visib").iterdir())[0]
    victim.unlink()
    v = validate_dataset(bad)
    assert any(victim.name in x and "missing" in x for x in v["violations"])
    assert cli_main(["validate", str(bad)]) == 2
    # An edited box.
    bad2 = tmp_path / "bad2"
    shutil.copytree(out, bad2)
    p = bad2 / "train" / "000002" / "scene_gt_info.json"
    info = json.loads(p.read_text())
    info["0"][0]["bbox_visib"][2] += 3
    p.write_text(json.dumps(info))
    info["1"][0]["bbox_obj"][0] -= 2
    p.write_text(json.dumps(info))
    c = bad2 / "train" / "000002" / "scene_gt_coco.json"
    doc = json.loads(c.read_text())
    doc["annotations"][0]["bbox"][3] += 1
    # the second annotation's visible mask moved down by one pixel (same area), the third's RLE written with
    # zero-length runs (not canonical, the same mask: no violation)
    counts = doc["annotations"][1]["segmentation"]["counts"]
    counts[0] += 1
    counts[-1] -= 1
    third = doc["annotations"][2]["segmentation"]["counts"]
    third[1:1] = [0, 0]
    c.write_text(json.dumps(doc))
    info["0"][0]["px_count_valid"] += 1
    p.write_text(json.dumps(info))
    v = validate_dataset(bad2)
    assert any("bbox_visib" in x for x in v["violations"]), v["violations"]
    assert any("bbox_obj" in x and "image 1, gt 0" in x for x in v["violations"]), v["violations"]
    assert any("annotation 1: bbox" in x for x in v["violations"]), v["violations"]
    ids = [a["id"] for a in doc["annotations"]]
    assert any(f"annotation {ids[1]}: RLE differs" in x for x in v["violations"]), v["violations"]
    assert not any(f"annotation {ids[2]}:" in x for x in v["violations"]), v["violations"]
    assert any("image 0, gt 0: px_count_valid" in x for x in v["violations"]), v["violations"]
    # A non-rotation.
    bad3 = tmp_path / "bad3"
    shutil.copytree(out, bad3)
    p = bad3 / "train" / "000003" / "scene_gt.json"
    gt = json.loads(p.read_text())
    gt["1"][0]["cam_R_m2c"][0] *= 1.1
    p.write_text(json.dumps(gt))
    assert any("not a rotation" in x for x in validate_dataset(bad3)["violations"])


def test_pycocotools_reads_coco(ds):
    out, res = ds
    n = 0
    for sd in sorted((out / "train").iterdir()):
        c = COCO(str(sd / "scene_gt_coco.json"))
        gi = json.loads((sd / "scene_gt_info.json").read_text())
        for ann in c.loadAnns(c.getAnnIds()):
            im = c.loadImgs(ann["image_id"])[0]
            assert (sd / im["file_name"]).is_file()
            m = c.annToMask(ann).astype(bool)
            mv = cv2.imread(str(sd / "mask_visib" / f"{im['id']:06d}_{ann['bop_gt_id']:06d}.png"), 0) > 0
            mf = cv2.imread(str(sd / "mask" / f"{im['id']:06d}_{ann['bop_gt_id']:06d}.png"), 0) > 0
            assert np.array_equal(m, mv)
            assert ann["area"] == int(mask_utils.area(c.annToRLE(ann))) == int(mv.sum())
            assert ann["bbox"] == coco_bbox_from_mask(mf)
            assert ann["ignore"] == (gi[str(im["id"])][ann["bop_gt_id"]]["visib_fract"] < 0.1)
            assert ann["category_id"] in c.getCatIds()
            n += 1
    assert n == res.instances
    merged = COCO(str(out / "coco_train.json"))
    assert len(merged.getAnnIds()) == n and len(merged.getImgIds()) == 12
    for im in merged.loadImgs(merged.getImgIds()):
        assert (out / im["file_name"]).is_file()


def test_rerun_changes_no_byte_and_resume_is_exact(scen, ds, tmp_path):
    out, _ = ds
    before = _hashes(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    res = annotate([SessionInput(scen.session, scen.calibration)], out, scen.backend(), AnnotateOptions(**QUIET))
    assert res.rendered_now == 0 and res.skipped_done == 12
    assert _hashes(out) == before
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == mtimes

    # Interrupted after 5 renders, then resumed: the same dataset (timings aside).
    calls = {"n": 0}
    inner = scen.backend()

    class Flaky:
        name, accepts_distorted = inner.name, inner.accepts_distorted

        def render_many(self, jobs):
            for key, render in inner.render_many(jobs):
                calls["n"] += 1
                if calls["n"] == 6:
                    raise KeyboardInterrupt
                yield key, render

        def close(self):
            return None

    flaky = Flaky()

    out2 = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        annotate([SessionInput(scen.session, scen.calibration)], out2, flaky, AnnotateOptions(**QUIET))
    res2 = annotate([SessionInput(scen.session, scen.calibration)], out2, scen.backend(),
                    AnnotateOptions(**QUIET))
    assert 0 < res2.skipped_done <= 5 and res2.rendered_now == 12 - res2.skipped_done
    skip = (".multilog/records", "stats.json", "stats.md")
    assert _hashes(out2, skip) == _hashes(out, skip)
    # Another option into the same folder is refused.
    with pytest.raises(InputError, match="other options"):
        annotate([SessionInput(scen.session, scen.calibration)], out2, scen.backend(),
                 AnnotateOptions(depth="mock", **QUIET))


def test_camera_layout_same_poses(scen, ds, tmp_path):
    out, _ = ds
    out2 = tmp_path / "bycam"
    annotate([SessionInput(scen.session, scen.calibration)], out2, scen.backend(),
             AnnotateOptions(layout="camera", **QUIET))
    scenes = sorted(p.name for p in (out2 / "train").iterdir())
    assert scenes == ["000001", "000002", "000003"]
    for i, sd in enumerate(sorted((out2 / "train").iterdir())):
        src = json.loads((sd / "scene_source.json").read_text())
        assert {s["camera"] for s in src.values()} == {["cam_a", "cam_b", "cam_c"][i]}
        assert sorted(int(k) for k in src) == [0, 1, 2, 3]
        assert [s["t_cam_s"] for _, s in sorted(src.items(), key=lambda kv: int(kv[0]))] == \
            sorted(s["t_cam_s"] for s in src.values())
    cmp = compare_datasets(out, out2)
    assert cmp["instances"] == 30 and cmp["mean_iou"] == 1.0 and cmp["max_translation_mm"] == 0.0
    assert validate_dataset(out2)["violations"] == []


def test_multisensor_layout_same_poses_one_scene_per_session(scen, ds, tmp_path):
    out, _ = ds
    out2 = tmp_path / "multi"
    annotate([SessionInput(scen.session, scen.calibration)], out2, scen.backend(),
             AnnotateOptions(layout="multisensor", **QUIET))
    assert [p.name for p in (out2 / "train").iterdir()] == ["000001"]
    sd = out2 / "train" / "000001"
    snap_src = {}                       # the snap layout's scene = our im_id; its im_id = camera index
    for ssd in sorted((out / "train").iterdir()):
        for v in json.loads((ssd / "scene_source.json").read_text()).values():
            snap_src[(v["camera"], v["image"])] = int(ssd.name) - 1
    for cam in ("cam_a", "cam_b", "cam_c"):
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            assert (sd / f"{sub}_{cam}").is_dir()
        src = json.loads((sd / f"scene_source_{cam}.json").read_text())
        assert {v["camera"] for v in src.values()} == {cam}
        assert {int(k) for k in src} == {snap_src[(cam, v["image"])] for v in src.values()}   # im_id = snap
        for k, v in src.items():
            assert snap_src[(cam, v["image"])] == int(k)
    assert not (sd / "scene_gt.json").exists() and not (sd / "rgb").exists()
    cmp = compare_datasets(out, out2)
    assert cmp["instances"] == 30 and cmp["mean_iou"] == 1.0 and cmp["max_translation_mm"] == 0.0
    assert cmp["only_a"] == cmp["only_b"] == 0
    assert validate_dataset(out2)["violations"] == []
    params = json.loads((out2 / "dataset_params.json").read_text())
    assert params["sensors"] == ["cam_a", "cam_b", "cam_c"] and params["eval_sensor"] == "cam_a"
    assert params["im_size"] == {c: [320, 240] for c in ("cam_a", "cam_b", "cam_c")}
    assert params["scene_ids"] == {"train": [1]}
    from multilog_bpy.dataset.report import build_report

    html = build_report(out2)                  # one section per camera, overlays from rgb_<cam>/, mask_<cam>/
    assert html.count("<figure>") == 9 and "image missing" not in html
    assert all(f"<h3>{c} (4 images)</h3>" in html for c in ("cam_a", "cam_b", "cam_c"))
    # validate checks each sensor's files: a missing visible mask is named with its sensor folder
    victim = min((sd / "mask_visib_cam_b").iterdir())
    victim.unlink()
    v = validate_dataset(out2)["violations"]
    assert any(f"mask_visib_cam_b/{victim.name}: missing" in x for x in v), v
    # the cross-file checks read each sensor's files too: a pose moved by 50 mm in scene_gt_cam_c.json,
    # and a lost scene_gt_cam_a.json beside its sensor's other files
    gt_c = json.loads((sd / "scene_gt_cam_c.json").read_text())
    key = next(k for k, v in gt_c.items() if v)
    gt_c[key][0]["cam_t_m2c"][0] += 50.0
    (sd / "scene_gt_cam_c.json").write_text(json.dumps(gt_c))
    (sd / "scene_gt_cam_a.json").unlink()
    v = validate_dataset(out2)["violations"]
    assert any(f"scene_gt_cam_c.json: image {key}, gt 0: the pose does not match" in x for x in v), v
    assert any("scene_gt_cam_a.json: missing, but the sensor's other files are there" in x for x in v), v
    # a sensor is known from any of its files: without scene_camera_cam_b.json its moved pose is not passed
    # silently (the missing file is named), and without every file of cam_a bar its folders it is still named
    (sd / "scene_camera_cam_b.json").unlink()
    gt_b = json.loads((sd / "scene_gt_cam_b.json").read_text())
    gt_b[key][0]["cam_t_m2c"][0] += 50.0
    (sd / "scene_gt_cam_b.json").write_text(json.dumps(gt_b))
    for f in sd.glob("scene_*_cam_a.json"):
        f.unlink()
    v = validate_dataset(out2)["violations"]
    assert any(x == "train/000001/scene_camera_cam_b.json: missing" for x in v), v
    assert any("scene_gt_cam_a.json: missing, but the sensor's other files are there" in x for x in v), v
    assert len([x for x in v if "scene_gt_cam_a.json: missing" in x]) == 1, v
    for f in sd.glob("*_cam_a"):
        shutil.rmtree(f)
    v = validate_dataset(out2)["violations"]     # dataset_params.json still names cam_a
    assert "train/000001/scene_gt_cam_a.json: missing (dataset_params.json names sensor cam_a; none of its files " \
        "is here)" in v, v


def test_raw_images_and_mock_depth(scen, ds, tmp_path):
    out = tmp_path / "raw"
    annotate([SessionInput(scen.session, scen.calibration)], out, scen.backend(),
             AnnotateOptions(image_model="raw", depth="mock", mock_depth_mm=1500.0, **QUIET))
    assert validate_dataset(out)["violations"] == []
    n_c = 0
    for sd, im_id, _gid, g, info, src, cam in _instances(out):
        rgb = sd / "rgb" / f"{im_id:06d}.png"
        assert rgb.read_bytes() == (scen.root / src["image"]).read_bytes()     # the photo, untouched
        calib = scen.calibration[src["camera"]].camera
        assert "cam_K" not in cam                                               # BOP24: cam_model instead
        model = cam["cam_model"]
        assert model["projection_model_type"] == "OpenCV"
        assert (model["image_width"], model["image_height"]) == (calib.width, calib.height)
        assert model["projection_params"] == [calib.fx, calib.fy, calib.cx, calib.cy] + \
            (calib.dist.tolist() + [0.0] * 5)[:max(5, calib.dist.size)]
        assert cam["image_timestamps_ns"] == round(src["t_mocap_s"] * 1e9)
        d = cv2.imread(str(sd / "depth" / f"{im_id:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert set(np.unique(d).tolist()) <= {0, 1500}
        if src["camera"] == "cam_c" and info["visib_fract"] == 1.0 and info["bbox_obj"][0] > 0:
            # Distorted camera: the box is that of the distorted projection of the vertices within 1.5 px
            # (nearest-neighbour warping of the pinhole render adds up to half a pixel).
            R = np.asarray(g["cam_R_m2c"]).reshape(3, 3)
            mesh = next(o.mesh for o in scen.objects.values() if o.obj_id == g["obj_id"])
            uv = cv2.projectPoints(mesh.vertices_mm, cv2.Rodrigues(R)[0], np.asarray(g["cam_t_m2c"]),
                                   calib.K, calib.dist)[0].reshape(-1, 2)
            x, y, w, h = info["bbox_obj"]
            for a, b in ((x - 0.5, uv[:, 0].min()), (y - 0.5, uv[:, 1].min()), (x + w + 0.5, uv[:, 0].max()),
                         (y + h + 0.5, uv[:, 1].max())):
                assert abs(a - b) <= 1.5
            n_c += 1
    assert n_c >= 2
    # The raw masks are the undistorted ones carried through the distortion: nearly the same pixel count.
    cmp = compare_datasets(ds[0], out)
    assert cmp["instances"] == 30


def test_calibration_error_lowers_iou(scen, ds, tmp_path):
    """Annotations with a slightly wrong calibration against those with the truth: IoU < 1 but high, and
    the pose difference is what the perturbation explains."""
    cal = scen.calibration
    for name in cal.cameras:
        T = cal[name].T_mocap_cam @ T_from_euler("xyz", [0.1, -0.1, 0.05], [3.0, -2.0, 4.0])
        cal = cal.with_camera(name, T_mocap_cam=T)
    out = tmp_path / "perturbed"
    annotate([SessionInput(scen.session, cal)], out, scen.backend(), AnnotateOptions(**QUIET))
    cmp = compare_datasets(ds[0], out)
    assert cmp["images"] == 12 and cmp["instances"] >= 28
    assert 0.8 < cmp["mean_iou"] < 1.0
    assert 1.0 < cmp["median_translation_mm"] < 30.0


def test_two_sessions_one_dataset_and_cli(scen, tmp_path, capsys):
    s2 = make_scenario(tmp_path / "s2", n_frames=2, name="scen2")
    out = tmp_path / "both"
    rc = cli_main(["annotate", str(scen.root), str(s2.root), "--calibration", str(scen.calibration_path),
                   "--calibration", str(s2.calibration_path), "--out", str(out), "--renderer", "numpy",
                   "--no-progress"])
    assert rc == 0
    assert "dataset:" in capsys.readouterr().out
    info = json.loads((out / "dataset_info.json").read_text())
    ids1, ids2 = (s["scene_ids"] for s in info["sessions"])
    assert ids1 == [1, 2, 3, 4] and ids2 == [5, 6]
    stats = json.loads((out / "stats.json").read_text())
    assert stats["sessions"]["scen2"]["frames"] == 6
    assert stats["total"]["frames"] == 18
    assert validate_dataset(out)["violations"] == []
    merged = json.loads((out / "coco_train.json").read_text())
    assert len({im["id"] for im in merged["images"]}) == 18
    assert cli_main(["report", str(out), "--out", str(tmp_path / "r.html")]) == 0
    html = (tmp_path / "r.html").read_text()
    frames, qa = html.split("<h2>QA: the photos check the annotations</h2>")
    assert frames.count("data:image/jpeg;base64,") == 9         # 3 cameras x 3 frames
    assert "Worst instances by camera" in qa and "Worst instances by body" in qa  # then the worst QA instances
    # 4 per camera (3) and per body in view (3: far_box never is)
    assert qa.split("<h2>")[0].count("data:image/jpeg;base64,") == 3 * 4 + 3 * 4
    assert "Annotation time [min]" in html and "scen2" in html and "no valid mocap pose" in html


def test_min_visible_pixels_empty_images_and_overwrite(scen, tmp_path):
    inp = [SessionInput(scen.session, scen.calibration)]
    out = tmp_path / "strict"
    res = annotate(inp, out, scen.backend(), AnnotateOptions(min_px_visib=6000, **QUIET))
    rep = json.loads((out / "report.json").read_text())
    small = [d for d in rep["drops"] if "visible px < 6000" in d["reason"]]
    empty = [d for d in rep["drops"] if d["reason"] == "no instance left"]
    assert small and all(d["object"] for d in small)
    for *_, info, _src, _cam in _instances(out):
        assert info["px_count_visib"] >= 6000
    assert res.images_dropped == len(empty) > 0 and res.images_written == 12 - len(empty)
    assert validate_dataset(out)["violations"] == []
    # Overwriting with keep_empty: the empty images come back, without instances.
    res2 = annotate(inp, out, scen.backend(), AnnotateOptions(min_px_visib=6000, keep_empty=True, **QUIET),
                    overwrite=True)
    assert res2.images_written == 12 and res2.images_dropped == 0 and res2.instances == res.instances
    gt_all = {}
    for sd in (out / "train").iterdir():
        gt_all.update({(sd.name, k): v for k, v in json.loads((sd / "scene_gt.json").read_text()).items()})
    assert sum(1 for v in gt_all.values() if v == []) == len(empty)
    assert validate_dataset(out)["violations"] == []


def test_cocoeval_of_the_ground_truth_against_itself_is_perfect(ds):
    """pycocotools' evaluation runs on our files: the ground truth as detections scores AP = 1."""
    import contextlib
    import io

    from pycocotools.cocoeval import COCOeval

    out, _ = ds
    gt = COCO(str(out / "coco_train.json"))
    dets = []
    for a in gt.loadAnns(gt.getAnnIds()):
        im = gt.loadImgs(a["image_id"])[0]
        dets.append({"image_id": a["image_id"], "category_id": a["category_id"], "score": 1.0,
                     "segmentation": mask_utils.frPyObjects(a["segmentation"], im["height"], im["width"]),
                     "bbox": a["bbox"]})
    for iou_type in ("segm", "bbox"):
        with contextlib.redirect_stdout(io.StringIO()):
            ev = COCOeval(gt, gt.loadRes(dets), iou_type)
            ev.params.areaRng = [[0, 1e10]] * 4
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        assert ev.stats[0] == pytest.approx(1.0), (iou_type, ev.stats)


def test_progress_through_the_callback_and_the_cli_json_lines(scen, tmp_path, capsys):
    """Progress is structured: ``Progress(done, total)`` to a callback, and ``--progress-json`` lines that
    the add-on parses (no scraping of tqdm's text)."""
    from multilog_bpy.commands.annotate import parse_progress
    from multilog_bpy.dataset.annotate import Progress

    seen: list = []
    annotate([SessionInput(scen.session, scen.calibration)], tmp_path / "p", scen.backend(), AnnotateOptions(**QUIET),
             progress=seen.append)
    assert seen[0] == Progress(0, 12) and seen[-1] == Progress(12, 12)
    assert [p.done for p in seen] == sorted({p.done for p in seen})  # each count once, increasing
    again: list = []
    annotate([SessionInput(scen.session, scen.calibration)], tmp_path / "p", scen.backend(), AnnotateOptions(**QUIET),
             progress=again.append)
    assert again == [Progress(0, 12), Progress(12, 12)]  # a finished folder: all found done at once
    rc = cli_main(["annotate", str(scen.session.root), "--calibration", str(scen.calibration_path), "--out",
                   str(tmp_path / "cli"), "--renderer", "numpy", "--no-progress", "--progress-json"])
    assert rc == 0
    got = [p for p in map(parse_progress, capsys.readouterr().out.splitlines()) if p is not None]
    assert got[0] == {"stage": "annotate", "done": 0, "total": 12} and got[-1]["done"] == 12
    assert parse_progress("annotate:  50%|#####     | 6/12") is None  # tqdm's text is not read


def test_backends_implement_the_protocol_and_choices_are_shared():
    from multilog_bpy.choices import DEPTH, IMAGE_MODEL, LAYOUT, RGB_FORMAT
    from multilog_bpy.cli import build_parser
    from multilog_bpy.dataset.raster import RasterBackend
    from multilog_bpy.dataset.types import RenderBackend

    assert isinstance(RasterBackend([]), RenderBackend)
    assert not isinstance(object(), RenderBackend)
    sub = next(a for a in build_parser()._actions if a.dest == "command" or getattr(a, "choices", None)
               and "annotate" in (a.choices or {}))
    ann = sub.choices["annotate"]
    by_dest = {a.dest: a for a in ann._actions}
    for dest, ch in (("layout", LAYOUT), ("depth", DEPTH), ("image_model", IMAGE_MODEL), ("rgb_format", RGB_FORMAT)):
        assert tuple(by_dest[dest].choices) == ch.values and by_dest[dest].default == ch.default
        assert getattr(AnnotateOptions(), dest) == ch.default
    with pytest.raises(InputError, match="snap, camera"):
        AnnotateOptions(layout="grid")
