"""Conformance: bop_toolkit itself (unmodified, ``../shared/reference/bop_toolkit``) reads and recomputes
what ``annotate`` writes, on the tiny studio, for every layout and image model.

The datasets are made once per module from the session-wide tiny studio, with the truth calibration: the
multisensor undistorted one by Cycles, the others by ``--renderer numpy``. The toolkit reaches them
through a ``dataset_params`` entry built from our ``dataset_params.json`` (``tests/boptk.py``, the lines of
``docs/dataset-format.md``). Its vispy renderer samples pixel i at x = i + 0.5 in ``cam_K`` coordinates,
ours (OpenCV) at x = i: the agreement checks shift its principal point by +0.5 px
(:func:`boptk.gl_shift`); :func:`test_half_pixel_gap_without_the_shift` shows what a user sees without.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import boptk
import numpy as np
import pytest

from multilog_bpy.calibration import read_calibration
from multilog_bpy.transforms import T_from_list

pytestmark = pytest.mark.bpy  # the tiny studio these tests read is rendered by Cycles

LAYOUTS = ("snap", "camera", "multisensor")
MODELS = ("undistorted", "raw")


def _annotate(session: Path, root: Path, layout: str, model: str, renderer: str) -> Path:
    from multilog_bpy.cli import main

    out = root / boptk.NAME
    args = ["-q", "annotate", str(session), "--calibration", str(session / "truth" / "calibration.json"),
            "--out", str(out), "--layout", layout, "--image-model", model, "--no-progress",
            "--occluders", "ignore"]  # the toolkit's visible masks come from the models alone (issue 15)
    if renderer == "numpy":
        args += ["--renderer", "numpy"]
    else:
        args += ["--render-workers", "1"]
    assert main(args) == 0
    return root


@pytest.fixture(scope="module")
def datasets(tiny_session, tmp_path_factory) -> dict:
    """(layout, image model) -> datasets_path (holding ``multilog/``); read-only for tests."""
    base = tmp_path_factory.mktemp("bop_conformance")
    return {(lay, mod): _annotate(tiny_session, base / f"{lay}_{mod}", lay, mod,
                                  "blender" if (lay, mod) == ("multisensor", "undistorted") else "numpy")
            for lay in LAYOUTS for mod in MODELS}


@pytest.fixture(scope="module")
def dp():
    boptk.install_entry()
    return boptk.toolkit()


def _sensors(dp_split) -> list:
    """(modality, sensor) pairs to read: classic (None, None), multisensor ('rgb', camera) per camera."""
    if isinstance(dp_split["im_modalities"], list):
        return [(None, None)]
    return [("rgb", s) for s in sorted(dp_split["im_modalities"])]


def _copy(src_root: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(src_root, dst)
    return dst


def _ours(root: Path) -> Path:
    return root / boptk.NAME


# ---------------------------------------------------------------------------------------------- loaders


def _check_camera_sizes(inout, ds: Path, split: dict, cameras: list[str], layout: str) -> None:
    """camera_<name>.json, as get_camera_params reads it: the size our dataset_params.json records for the
    camera, and the toolkit's split size (per sensor in the multisensor layout; one size else, None when the
    cameras' sizes differ)."""
    own = json.loads((ds / "dataset_params.json").read_text())["im_size_by_camera"]
    for cam_name in cameras:
        cp = inout.load_cam_params(str(ds / f"camera_{cam_name}.json"))
        assert cp["im_size"] == tuple(own[cam_name]), (cam_name, cp["im_size"], own[cam_name])
        want = split["im_size"][cam_name] if layout == "multisensor" else split["im_size"]
        assert want is not None or layout != "multisensor"
        if want is not None:
            assert cp["im_size"] == tuple(want), (cam_name, cp["im_size"], want)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("layout", LAYOUTS)
def test_toolkit_loaders_read_every_file(datasets, dp, tiny_session, layout, model):
    from bop_toolkit_lib import inout

    root = datasets[(layout, model)]
    ds = _ours(root)
    split = dp.get_split_params(str(root), boptk.NAME, "train")
    models = dp.get_model_params(str(root), boptk.NAME)
    assert split["scene_ids"] == dp.get_present_scene_ids(split)
    assert (len(split["scene_ids"]) == 1) == (layout == "multisensor")
    calib = read_calibration(tiny_session / "truth" / "calibration.json")
    truth = {d["image"]: d
             for d in map(json.loads, (tiny_session / "truth/image_poses.jsonl").read_text().splitlines())}
    read: set[Path] = set()
    n_gt = 0
    for obj_id in models["obj_ids"]:
        pts = inout.load_ply(models["model_tpath"].format(obj_id=obj_id))["pts"]
        assert pts.shape[1] == 3 and len(pts) > 3
    info = inout.load_json(models["models_info_path"], keys_to_int=True)
    assert sorted(info) == models["obj_ids"]
    for scene_id in split["scene_ids"]:
        for modality, sensor in _sensors(split):
            keys = dp.scene_tpaths_keys(modality, sensor, scene_id)
            w, h = (split["im_size"][sensor] if sensor else split["im_size"])
            paths = {k: split[keys[k]].format(scene_id=scene_id) for k in
                     ("scene_camera_tpath", "scene_gt_tpath", "scene_gt_info_tpath", "scene_gt_coco_tpath")}
            read.update(Path(p) for p in paths.values())
            cams = inout.load_scene_camera(paths["scene_camera_tpath"])
            gts = inout.load_scene_gt(paths["scene_gt_tpath"])
            infos = inout.load_json(paths["scene_gt_info_tpath"], keys_to_int=True)
            coco = inout.load_json(paths["scene_gt_coco_tpath"])
            assert sorted(cams) == sorted(gts) == sorted(infos) == sorted(i["id"] for i in coco["images"])
            src = json.loads((Path(paths["scene_gt_tpath"]).parent / Path(paths["scene_gt_tpath"]).name
                              .replace("scene_gt", "scene_source")).read_text())
            read.add(Path(paths["scene_gt_tpath"]).parent / Path(paths["scene_gt_tpath"]).name
                     .replace("scene_gt", "scene_source"))
            # ours too (issue 14): the QA scores, one entry per gt entry, readable by the toolkit's JSON loader
            qa_path = Path(paths["scene_gt_tpath"]).parent / Path(paths["scene_gt_tpath"]).name.replace(
                "scene_gt", "scene_qa")
            qa = inout.load_json(str(qa_path), keys_to_int=True)
            assert sorted(qa) == sorted(gts) and all(len(qa[k]) == len(gts[k]) for k in gts)
            read.add(qa_path)
            for im_id in sorted(gts):
                cam, s = cams[im_id], src[str(im_id)]
                if sensor:
                    assert s["camera"] == sensor
                cal = calib[s["camera"]]
                if model == "raw":       # BOP24: cam_model instead of cam_K (inout refuses both)
                    assert "cam_K" not in cam and cam["cam_model"]["projection_model_type"] == "OpenCV"
                    prm = cam["cam_model"]["projection_params"]
                    assert np.allclose(prm[:4], [cal.camera.fx, cal.camera.fy, cal.camera.cx, cal.camera.cy])
                    assert np.allclose(prm[4:4 + cal.camera.dist.size], cal.camera.dist)
                else:
                    assert "cam_model" not in cam and cam["cam_K"].shape == (3, 3)
                assert np.allclose(cam["cam_R_w2c"], cal.T_cam_mocap[:3, :3], atol=1e-12)
                assert np.allclose(cam["cam_t_w2c"][:, 0], cal.T_cam_mocap[:3, 3], atol=1e-9)
                assert cam["image_timestamps_ns"] == round(s["t_mocap_s"] * 1e9)
                rgb = split[keys["rgb_tpath"]].format(scene_id=scene_id, im_id=im_id)
                depth = split[keys["depth_tpath"]].format(scene_id=scene_id, im_id=im_id)
                assert inout.load_im(rgb).shape[:2] == (h, w)
                assert inout.load_depth(depth).shape == (h, w)
                read.update((Path(rgb), Path(depth)))
                # Provenance: the gt entries' instances, each matching its own truth pose (pallet_1 and
                # pallet_2 share an obj_id and stand metres apart).
                assert len(s["instances"]) == len(gts[im_id]) == len(infos[im_id])
                T_true = truth[s["image"]]["T_mocap_obj"]
                for gt_id, (g, name) in enumerate(zip(gts[im_id], s["instances"], strict=True)):
                    t_true = (cal.T_cam_mocap @ T_from_list(T_true[name]))[:3, 3]
                    assert np.linalg.norm(g["cam_t_m2c"][:, 0] - t_true) < 30.0, (name, im_id)
                    for tk in ("mask_tpath", "mask_visib_tpath"):
                        mp = split[keys[tk]].format(scene_id=scene_id, im_id=im_id, gt_id=gt_id)
                        m = inout.load_im(mp)
                        assert m.shape == (h, w) and set(np.unique(m)) <= {0, 255}
                        read.add(Path(mp))
                    n_gt += 1
    assert n_gt > 20
    written = {p for p in (ds / "train").rglob("*") if p.is_file()}
    assert written == read, sorted(map(str, written ^ read))[:5]
    _check_camera_sizes(inout, ds, split, list(calib.cameras), layout)
    if layout == "multisensor":
        targets = inout.load_json(ds / "test_targets_multiview_bop25.json")
        per = {}
        for sid in split["scene_ids"]:
            for _, sensor in _sensors(split):
                keys = dp.scene_tpaths_keys("rgb", sensor, sid)
                for im_id, g in inout.load_scene_gt(split[keys["scene_gt_tpath"]].format(scene_id=sid)).items():
                    for e in g:
                        per.setdefault((sid, im_id, e["obj_id"]), {}).setdefault(sensor, 0)
                        per[(sid, im_id, e["obj_id"])][sensor] += 1
        assert [(t["scene_id"], t["im_id"], t["obj_id"]) for t in targets] == sorted(per)
        assert all(t["inst_count"] == max(per[(t["scene_id"], t["im_id"], t["obj_id"])].values())
                   and t["sensors"] == sorted(per[(t["scene_id"], t["im_id"], t["obj_id"])]) for t in targets)


# ------------------------------------------------------------------------ recomputed info, masks, COCO


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 1.0


def _compare(ours_root: Path, theirs_root: Path, dp) -> dict:
    """Mask and visible-mask IoUs, box and visib_fract differences between our files and the toolkit's
    recomputation (same paths in a copy)."""
    from bop_toolkit_lib import inout

    out = {"iou": [], "iou_visib": [], "box": [], "box_visib": [], "visib_fract": [], "px_all": []}
    sp_o = dp.get_split_params(str(ours_root), boptk.NAME, "train")
    sp_t = dp.get_split_params(str(theirs_root), boptk.NAME, "train")
    for sid in sp_o["scene_ids"]:
        for modality, sensor in _sensors(sp_o)[:1] if sensor_eval_only(sp_o) else _sensors(sp_o):
            keys = dp.scene_tpaths_keys(modality, sensor, sid)
            io = inout.load_json(sp_o[keys["scene_gt_info_tpath"]].format(scene_id=sid), keys_to_int=True)
            it = inout.load_json(sp_t[keys["scene_gt_info_tpath"]].format(scene_id=sid), keys_to_int=True)
            for im_id in io:
                for gt_id, (a, b) in enumerate(zip(io[im_id], it[im_id], strict=True)):
                    for key, name in (("mask_tpath", "iou"), ("mask_visib_tpath", "iou_visib")):
                        ma = inout.load_im(sp_o[keys[key]].format(scene_id=sid, im_id=im_id, gt_id=gt_id)) > 0
                        mb = inout.load_im(sp_t[keys[key]].format(scene_id=sid, im_id=im_id, gt_id=gt_id)) > 0
                        out[name].append(_iou(ma, mb))
                    out["box"].append(np.abs(np.subtract(a["bbox_obj"], b["bbox_obj"])).max())
                    out["box_visib"].append(np.abs(np.subtract(a["bbox_visib"], b["bbox_visib"])).max())
                    out["visib_fract"].append(abs(a["visib_fract"] - b["visib_fract"]))
                    out["px_all"].append(abs(a["px_count_all"] - b["px_count_all"]) / max(1, a["px_count_all"]))
    return {k: np.asarray(v, float) for k, v in out.items()}


def sensor_eval_only(sp) -> bool:
    """The toolkit's scripts handle one sensor per run (the evaluation sensor)."""
    return not isinstance(sp["im_modalities"], list)


def _recompute(root: Path, tmp_path: Path, shift: float, coco: bool = False, info: bool = True) -> Path:
    """The toolkit's calc_gt_masks (and calc_gt_info, calc_gt_coco) run on a copy of ``root``; without
    ``info`` the copy keeps our scene_gt_info (only the masks are the toolkit's: ~4x faster)."""
    dst = _copy(root, tmp_path)
    q = json.loads((_ours(root) / "dataset_params.json").read_text())
    sensor, modality = q["eval_sensor"], q["eval_modality"]
    if info:
        boptk.run_script("calc_gt_info.py", {"dataset": boptk.NAME, "dataset_split": "train",
                                             "datasets_path": str(dst), "modality": modality, "sensor": sensor,
                                             "delta": 15}, shift=shift)
    boptk.run_script("calc_gt_masks.py", {"sensor": sensor, "modality": modality},
                     ["--dataset", boptk.NAME, "--dataset_split", "train", "--datasets_path", str(dst)], shift=shift)
    if coco:
        boptk.run_script("calc_gt_coco.py", {}, ["--dataset", boptk.NAME, "--dataset_split", "train",
                                                 "--datasets_path", str(dst), "--use_all_gt"])
    return dst


@pytest.fixture(scope="module")
def recomputed(datasets, tmp_path_factory) -> dict:
    """(layout, shift) -> the toolkit's recomputation (a copy of the undistorted dataset), made once: masks
    always, info and COCO with the shift on snap and multisensor (the camera layout holds the snap layout's
    images, renumbered: its masks through its own path templates suffice)."""
    cache: dict = {}

    def full(layout: str, shift: float) -> bool:
        return shift != 0 and layout != "camera"

    def get(layout: str, shift: float) -> Path:
        if (layout, shift) not in cache:
            cache[(layout, shift)] = _recompute(datasets[(layout, "undistorted")],
                                                tmp_path_factory.mktemp(f"tk_{layout}"), shift,
                                                coco=full(layout, shift), info=full(layout, shift))
        return cache[(layout, shift)]

    return get


@pytest.mark.parametrize("layout", LAYOUTS)
def test_toolkit_recomputes_our_info_and_masks_with_the_half_pixel_shift(datasets, dp, recomputed, layout):
    root = datasets[(layout, "undistorted")]
    theirs = recomputed(layout, 0.5)
    d = _compare(root, theirs, dp)
    print(f"{layout}: mean IoU {d['iou'].mean():.4f} (min {d['iou'].min():.4f}), visib {d['iou_visib'].mean():.4f}, "
          + (f"box max {d['box'].max():.0f} px, visib_fract max {d['visib_fract'].max():.4f}, " if layout != "camera"
             else "(masks only), ") + f"n {len(d['iou'])}")
    assert len(d["iou"]) > 20
    assert d["iou"].mean() >= 0.995 and d["iou_visib"].mean() >= 0.995
    if layout != "camera":          # calc_gt_info and calc_gt_coco ran (see ``recomputed``)
        assert d["box"].max() <= 1 and d["box_visib"].max() <= 1
        assert d["visib_fract"].max() <= 0.01
        _check_coco(root, theirs, dp)


def _check_coco(ours: Path, theirs: Path, dp) -> None:
    """calc_gt_coco's areas and boxes (from its recomputed masks) against our scene_gt_coco files."""
    sp_o = dp.get_split_params(str(ours), boptk.NAME, "train")
    sp_t = dp.get_split_params(str(theirs), boptk.NAME, "train")
    area_rel, box = [], []
    for sid in sp_o["scene_ids"]:
        keys = dp.scene_tpaths_keys(sp_o["eval_modality"], sp_o["eval_sensor"], sid)
        a = json.loads(Path(sp_o[keys["scene_gt_coco_tpath"]].format(scene_id=sid)).read_text())
        b = json.loads(Path(sp_t[keys["scene_gt_coco_tpath"]].format(scene_id=sid)).read_text())
        ta = sorted(a["annotations"], key=lambda x: (x["image_id"], x["bop_gt_id"]))
        tb = sorted(b["annotations"], key=lambda x: x["id"])      # the toolkit's: image, then gt order
        assert [(x["image_id"], x["category_id"]) for x in ta] == [(y["image_id"], y["category_id"]) for y in tb]
        assert {i["id"]: i["file_name"] for i in a["images"]} == {i["id"]: i["file_name"] for i in b["images"]}
        for x, y in zip(ta, tb, strict=True):
            area_rel.append(abs(x["area"] - y["area"]) / x["area"])
            box.append(np.abs(np.subtract(x["bbox"], y["bbox"])).max())
    area_rel, box = np.asarray(area_rel), np.asarray(box)
    print(f"coco: n {len(box)}, area rel diff mean {area_rel.mean():.4f} max {area_rel.max():.4f}, "
          f"box max {box.max():.0f}")
    assert len(box) > 20 and area_rel.mean() <= 0.01 and box.max() <= 1


def test_half_pixel_gap_without_the_shift(datasets, dp, recomputed):
    """What a bop_toolkit user sees on our data as the toolkit stands: its silhouettes half a pixel up and
    left of ours (and of the true projection), costing several % IoU on these 10-60 px objects (masks
    only: calc_gt_masks; its visible masks come from its own depth test against our depth image)."""
    root = datasets[("snap", "undistorted")]
    with_shift = _compare(root, recomputed("snap", 0.5), dp)
    without = _compare(root, recomputed("snap", 0.0), dp)
    print(f"mean mask IoU: +0.5 shift {with_shift['iou'].mean():.4f}, none {without['iou'].mean():.4f}; "
          f"visib {with_shift['iou_visib'].mean():.4f} vs {without['iou_visib'].mean():.4f}")
    assert without["iou"].mean() < with_shift["iou"].mean() - 0.02
    assert 0.85 < without["iou"].mean() < 0.98


# --------------------------------------------------------------------------------------------- evaluation

EVAL_ERRORS = [
    {"n_top": -1, "type": "vsd", "vsd_deltas": {boptk.NAME: 15}, "vsd_taus": [0.2],
     "vsd_normalized_by_diameter": True, "correct_th": [[0.2]]},
    {"n_top": -1, "type": "mssd", "correct_th": [[0.2]]},
    {"n_top": -1, "type": "mspd", "correct_th": [[20]]}]
"""BOP19's three pose errors at one mid-range threshold each (its full 10 x 10 VSD grid starts 100 score
processes: minutes); our dataset's VSD delta in the toolkit's per-dataset table."""


def _pose_recall(root: Path, tmp_path: Path, stdt: float, stdo: float) -> float:
    """Our gt as results (``create_pose_results_file_from_gt.py``, optionally perturbed), scored by
    ``eval_bop19_pose.py``: its ``bop19_average_recall``."""
    results, evals = tmp_path / "results", tmp_path / "eval"
    tmp_path.mkdir(parents=True, exist_ok=True)
    boptk.run_script("create_pose_results_file_from_gt.py", {"datasets_path": str(root)},
                     ["--dataset", boptk.NAME, "--split", "train", "--results_path", str(results),
                      "--targets_filename", "test_targets_bop19.json", "--stdt", str(stdt), "--stdo", str(stdo),
                      "--results_name", "gt"], datasets_path=root)
    (name,) = [p.name for p in results.iterdir()]
    boptk.run_script("eval_bop19_pose.py", {"p_update": {"errors": EVAL_ERRORS}},
                     ["--results_path", str(results), "--eval_path", str(evals), "--result_filenames", name,
                      "--num_workers", "1"], datasets_path=root)
    scores = json.loads(next(evals.rglob("scores_bop19.json")).read_text())
    return float(scores["bop19_average_recall"])


def test_toolkit_scores_our_gt_as_results_recall_one(datasets, tmp_path):
    """On the snap layout (~25 s, so one layout only). Not on multisensor: ``eval_calc_errors.py`` sizes
    its VSD renderer with ``width, height = dp_split["im_size"]``, a per-sensor dict in every multi-sensor
    dataset (IPD's too, whose ``supported_error_types`` leave VSD out), and ``eval_bop19_pose.py``'s final
    score needs VSD."""
    layout = "snap"
    root = datasets[(layout, "undistorted")]
    exact = _pose_recall(root, tmp_path / "exact", 0.0, 0.0)
    perturbed = _pose_recall(root, tmp_path / "noisy", 60.0, 0.2)
    print(f"{layout}: average recall gt {exact:.3f}, perturbed (60 mm, 0.2 rad) {perturbed:.3f}")
    assert exact == 1.0
    assert perturbed < 0.9


def _coco_ap(root: Path, tmp_path: Path, shift_px: int) -> float:
    """Our COCO gt as segmentation results (``create_coco_results_file_from_gt.py``; masks moved by
    ``shift_px`` right for a perturbed copy), scored by ``eval_bop22_coco.py``: its AP."""
    from pycocotools import mask as mask_utils

    results, evals = tmp_path / "results", tmp_path / "eval"
    tmp_path.mkdir(parents=True, exist_ok=True)
    settings = {"datasets_path": str(root), "results_path": str(results)}
    boptk.run_script("create_coco_results_file_from_gt.py", settings,
                     ["--dataset", boptk.NAME, "--split", "train", "--results_path", str(results),
                      "--results_name", "gt"], datasets_path=root)
    (path,) = list(results.iterdir())
    if shift_px:
        res = json.loads(path.read_text())
        for r in res:
            rle = r["segmentation"]
            m = mask_utils.decode(mask_utils.frPyObjects(rle, *rle["size"]) if isinstance(rle["counts"], list)
                                  else rle)
            enc = mask_utils.encode(np.asfortranarray(np.roll(m, shift_px, axis=1)))
            r["segmentation"] = {"size": list(enc["size"]), "counts": enc["counts"].decode()}
        path.write_text(json.dumps(res))
    boptk.run_script("eval_bop22_coco.py", dict(settings, eval_path=str(evals)),
                     ["--results_path", str(results), "--eval_path", str(evals), "--result_filenames", path.name,
                      "--ann_type", "segm"], datasets_path=root)
    return float(json.loads(next(evals.rglob("scores_bop22_coco_segm.json")).read_text())["AP"])


def test_toolkit_scores_our_coco_gt_as_segmentation_results(datasets, tmp_path):
    root = datasets[("snap", "undistorted")]
    exact, shifted = _coco_ap(root, tmp_path / "exact", 0), _coco_ap(root, tmp_path / "shifted", 4)
    print(f"COCO segm AP: gt {exact:.3f}, masks moved 4 px {shifted:.3f}")
    assert exact == 1.0
    assert shifted < 0.8


@pytest.mark.parametrize("layout", ("snap", "multisensor"))
def test_toolkit_vis_poses_draws_our_gt_on_our_objects(datasets, dp, tmp_path, layout):
    """``vis_poses.py gt`` renders its overlays from our files (scene 1, the evaluation sensor); its
    coloured model renders sit on our visible masks (median saturation inside >> outside)."""
    import cv2

    root = datasets[(layout, "undistorted")]
    boptk.run_script("vis_poses.py", {}, ["gt", "--datasets_path", str(root), "--vis_path", str(tmp_path),
                                          "--dataset", boptk.NAME, "--dataset_split", "train", "--scene_ids", "1"],
                     datasets_path=root)
    sp = dp.get_split_params(str(root), boptk.NAME, "train")
    keys = dp.scene_tpaths_keys(sp["eval_modality"], sp["eval_sensor"], 1)
    from bop_toolkit_lib import inout

    gts = inout.load_scene_gt(sp[keys["scene_gt_tpath"]].format(scene_id=1))
    split_dir = "train" if sp["eval_sensor"] is None else f"train_{sp['eval_sensor']}"   # vis_poses' naming
    shots = sorted((tmp_path / boptk.NAME / split_dir / "000001").glob("*_overlay.jpg"))
    assert [int(p.name[:6]) for p in shots] == sorted(gts)
    for shot in shots:
        im_id = int(shot.name[:6])
        sat = cv2.cvtColor(cv2.imread(str(shot)), cv2.COLOR_BGR2HSV)[..., 1].astype(float)
        union = np.zeros(sat.shape, bool)
        for gt_id in range(len(gts[im_id])):
            union |= inout.load_im(sp[keys["mask_visib_tpath"]].format(scene_id=1, im_id=im_id, gt_id=gt_id)) > 0
        assert np.median(sat[union]) > 4 * max(8.0, np.median(sat[~union])), shot.name


def test_toolkit_pixel_convention_matches_the_unshifted_toolkit(tiny_session, datasets, dp, tmp_path):
    """``--pixel-convention toolkit``: our masks, boxes and visibility as the toolkit draws them, so its
    recomputation *without* any shift agrees (what a user mixing our data with toolkit-rendered BOP data
    wants); the price: they sit half a pixel up-left of the true projection (and of OpenCV's)."""
    from multilog_bpy.cli import main

    root = tmp_path / "tk"
    args = ["-q", "annotate", str(tiny_session), "--calibration", str(tiny_session / "truth" / "calibration.json"),
            "--out", str(root / boptk.NAME), "--renderer", "numpy", "--pixel-convention", "toolkit", "--no-progress",
            "--occluders", "ignore"]
    assert main(args) == 0
    assert json.loads((root / boptk.NAME / "dataset_params.json").read_text())["pixel_convention"] == "toolkit"
    d = _compare(root, _recompute(root, tmp_path / "theirs", 0.0, info=False), dp)
    ours_default = _compare(datasets[("snap", "undistorted")], root, dp)    # our two conventions
    print(f"toolkit convention vs unshifted toolkit: mean IoU {d['iou'].mean():.4f}, visib "
          f"{d['iou_visib'].mean():.4f}; vs our OpenCV masks {ours_default['iou'].mean():.4f}")
    assert d["iou"].mean() >= 0.995 and d["iou_visib"].mean() >= 0.995
    assert ours_default["iou"].mean() < 0.98
