"""Checks of ``multilog validate`` that look across files: the pose against the masks, scene folders whose
``scene_gt.json`` is gone, the merged COCO file against the scenes' own, and orphan temporary files.

The pose check: the amodal mask (``mask/``) is a render of the model at ``cam_R_m2c``, ``cam_t_m2c``, so the
box of its pixels (``bbox_obj`` of ``scene_gt_info.json``, itself checked against the mask file) must agree
with the box of the model's hull vertices projected with ``cam_K`` (and ``cam_dist`` for raw images): a
pixel belongs to the mask when its centre lies inside the silhouette, so the mask's first column is
``ceil(u_min)`` and its last ``floor(u_max)`` (likewise rows). Edges that the image border cuts are not
compared. A pose edited by a few centimetres across the view moves the projected box by several pixels.

Along the view a 50 mm edit changes a box at 5 m by 1 %: invisible in the masks. Where the depth images are
rendered (our datasets with ``depth = "real"`` in ``dataset_info.json``; a sensor's depth is left alone), every
visible pixel's depth, back-projected and carried into the model frame by the pose, must lie on the model,
so inside its convex hull: more than :data:`DEPTH_OUTSIDE_FRACTION` of them farther than
:data:`DEPTH_TOL_MM` outside it is a pose that does not match the depth.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from ..errors import MultilogError
from ..mesh import read_ply
from .bop import K_of_scene_camera, dist_of_scene_camera, suffixed
from .outdir import find_orphan_temporaries
from .validate import (
    SCENE_RE,
    SENSOR_FILES,
    SENSOR_FOLDERS,
    _is_box,
    _is_number,
    multisensor_names,
    scene_sensors,
)

POSE_BOX_TOL_PX = 1.5
"""Largest difference between an edge of the mask's box and of the projected model (pixels); measured on
the tiny studio with the numpy rasteriser: every edge within 1 px (360 edges)."""
POSE_BOX_TOL_PX_RAW = 2.5
"""The same for raw (distorted) images, whose masks are pinhole renders warped by nearest neighbour
(up to 1.5 px, ``tests/test_dataset_annotate.py::test_raw_images_and_mock_depth``)."""

DEPTH_TOL_MM = 10.0
"""How far outside the model's hull a back-projected depth pixel may lie (depth rounding, edge pixels)."""
DEPTH_OUTSIDE_FRACTION = 0.2
"""Fraction of an instance's visible pixels allowed beyond DEPTH_TOL_MM."""
DEPTH_SAMPLES = 4000
"""At most this many visible pixels per instance are back-projected (evenly strided)."""

SCENE_FILES = ("scene_camera.json", "scene_gt_info.json", "scene_gt_coco.json", "scene_source.json")


def cross_file_problems(root: Path, scenes: list[Path], rel, *, check_pose: bool = True) -> list[str]:
    """Every problem of this module for the dataset at ``root`` (``scenes``: its scene folders)."""
    problems: list[str] = []
    for p in find_orphan_temporaries(root):
        problems.append(f"{rel(p)}: orphan temporary file of an interrupted write (rerun annotate to finish "
                        "the dataset, or delete it)")
    problems += _scenes_without_gt(root, scenes, rel)
    for cf in sorted(root.glob("coco_*.json")):
        problems += _merged_coco_vs_scenes(cf, rel)
    if check_pose:
        info = _read(root / "dataset_info.json") if (root / "dataset_info.json").is_file() else None
        rendered_depth = isinstance(info, dict) and str(info.get("format", "")).startswith("multilog-dataset") \
            and info.get("depth") == "real"
        toolkit = pixel_convention(root) == "toolkit"
        hulls: dict[int, object] = {}
        for sd in scenes:
            for sensor in scene_sensors(sd):
                problems += _pose_vs_masks(root, sd, sensor, rel, hulls, rendered_depth, toolkit)
    return problems


def pixel_convention(root: Path) -> str:
    """Where the dataset's masks and depth sample their pixels: ``pixel_convention`` of dataset_params.json,
    else of dataset_info.json's options; 'opencv' when neither says (a foreign BOP dataset)."""
    params = _read(root / "dataset_params.json") if (root / "dataset_params.json").is_file() else None
    if isinstance(params, dict) and isinstance(params.get("pixel_convention"), str):
        return str(params["pixel_convention"])
    info = _read(root / "dataset_info.json") if (root / "dataset_info.json").is_file() else None
    opts = info.get("options") if isinstance(info, dict) else None
    if isinstance(opts, dict) and isinstance(opts.get("pixel_convention"), str):
        return str(opts["pixel_convention"])
    return "opencv"


def render_K(K: np.ndarray, toolkit: bool) -> np.ndarray:
    """The K the masks and depth were rendered with: ``cam_K`` (3, 3), with cx, cy shifted by -0.5 for a
    ``pixel_convention: toolkit`` dataset (``dataset/annotate/planning.py::camera_model``)."""
    if not toolkit:
        return K
    K = np.array(K, np.float64)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K


def _read(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None      # reported by the per-file checks


def _scenes_without_gt(root: Path, scenes: list[Path], rel) -> list[str]:
    """Scene folders (or, in the multisensor layout, sensors of a scene) whose scene_gt file is gone while
    their other files are there."""
    known = set(scenes)
    out = []
    for split in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for sd in sorted(split.iterdir()):
            if not (sd.is_dir() and SCENE_RE.match(sd.name)):
                continue
            if sd not in known and any((sd / f).exists() for f in SCENE_FILES):
                out.append(f"{rel(sd / 'scene_gt.json')}: missing, but the scene's other files are there")
            for sensor in multisensor_names(sd):
                if not (sd / suffixed("scene_gt.json", sensor)).exists():
                    why = ", but the sensor's other files are there" if _sensor_has_files(sd, sensor) else \
                        f" (dataset_params.json names sensor {sensor}; none of its files is here)"
                    out.append(f"{rel(sd / suffixed('scene_gt.json', sensor))}: missing{why}")
    return out


def _sensor_has_files(sd: Path, sensor: str) -> bool:
    return any((sd / f"{n}_{sensor}.json").exists() for n in SENSOR_FILES) or \
        any((sd / f"{n}_{sensor}").exists() for n in SENSOR_FOLDERS)


def _merged_coco_vs_scenes(path: Path, rel) -> list[str]:
    """Each merged annotation must equal its scene's (all but the renumbered ids), and each annotation of the
    split's scene COCO files must be in the merged file (as many per scene, none dropped)."""
    doc = _read(path)
    if not isinstance(doc, dict):
        return []
    out: list[str] = []
    scene_docs: dict[Path, dict | None] = {}      # scene COCO file -> its document
    merged_per_scene: dict[Path, int] = {}        # scene COCO file -> merged annotations that name it
    found: set[tuple[Path, str, object]] = set()  # (scene COCO file, file_name in it, bop_gt_id) matched
    images = {im.get("id"): im for im in _dicts(doc.get("images")) if _hashable(im.get("id"))}
    for a in _dicts(doc.get("annotations")):
        im = images.get(a.get("image_id")) if _hashable(a.get("image_id")) else None
        if im is None or not isinstance(im.get("file_name"), str):
            continue
        parts = Path(im["file_name"]).parts
        if len(parts) < 3:
            continue
        sd = path.parent / parts[0] / parts[1]
        sensor = parts[2][len("rgb_"):] if parts[2].startswith("rgb_") else None    # multisensor: rgb_<sensor>/
        scf = sd / suffixed("scene_gt_coco.json", sensor)
        merged_per_scene[scf] = merged_per_scene.get(scf, 0) + 1
        if "bop_gt_id" not in a:
            continue
        if scf not in scene_docs:
            scene_docs[scf] = _read(scf) if scf.is_file() else None
            if not isinstance(scene_docs[scf], dict):
                out.append(f"{rel(path)}: image {im.get('id')} ({im['file_name']}) is in a scene without a "
                           f"readable {rel(scf)}")
        sdoc = scene_docs[scf]
        if not isinstance(sdoc, dict):
            continue
        fname = Path(*parts[2:]).as_posix()
        sim = next((s for s in _dicts(sdoc.get("images")) if s.get("file_name") == fname), None)
        match = None if sim is None else next(
            (s for s in _dicts(sdoc.get("annotations")) if s.get("image_id") == sim.get("id")
             and s.get("bop_gt_id") == a.get("bop_gt_id")), None)
        if match is None:
            out.append(f"{rel(path)}: annotation {a.get('id')}: no annotation of {im['file_name']} gt "
                       f"{a.get('bop_gt_id')} in {rel(scf)}")
            continue
        found.add((scf, fname, _key(a.get("bop_gt_id"))))
        diff = sorted(k for k in set(a) | set(match) if k not in ("id", "image_id") and a.get(k) != match.get(k))
        if diff:
            out.append(f"{rel(path)}: annotation {a.get('id')}: {', '.join(diff)} differ from {rel(scf)}")
    return out + _scene_coco_in_merged(path, rel, merged_per_scene, found)


def _scene_coco_in_merged(path: Path, rel, merged_per_scene: dict[Path, int],
                          found: set[tuple[Path, str, object]]) -> list[str]:
    """The other direction: every annotation of the split's scene COCO files is in the merged ``path``."""
    split = path.parent / path.stem[len("coco_"):]
    out: list[str] = []
    if not split.is_dir():
        return out
    for sd in sorted(p for p in split.iterdir() if p.is_dir() and SCENE_RE.match(p.name)):
        for sensor in scene_sensors(sd):
            scf = sd / suffixed("scene_gt_coco.json", sensor)
            sdoc = _read(scf) if scf.is_file() else None
            if not isinstance(sdoc, dict):
                continue
            names = {im.get("id"): im.get("file_name") for im in _dicts(sdoc.get("images"))
                     if _hashable(im.get("id"))}
            anns = _dicts(sdoc.get("annotations"))
            if len(anns) != merged_per_scene.get(scf, 0):
                out.append(f"{rel(path)}: {merged_per_scene.get(scf, 0)} annotations of {rel(sd)}"
                           f"{'' if sensor is None else f' (sensor {sensor})'}, {len(anns)} in {rel(scf)}")
            for a in anns:
                fname = names.get(a.get("image_id")) if _hashable(a.get("image_id")) else None
                if "bop_gt_id" in a and isinstance(fname, str) and (scf, fname, _key(a["bop_gt_id"])) not in found:
                    out.append(f"{rel(path)}: no annotation of {rel(sd)}/{fname} gt {a['bop_gt_id']} (it is in "
                               f"{rel(scf)})")
    return out


def _dicts(v: object) -> list[dict]:
    """The objects of a JSON list (anything else in it, or a non-list, is reported by validate.py)."""
    return [x for x in v if isinstance(x, dict)] if isinstance(v, list) else []


def _hashable(v: object) -> bool:
    return isinstance(v, (int, str, float, bool)) or v is None


def _key(v: object) -> object:
    return v if _hashable(v) else repr(v)


def _hull(root: Path, obj_id: int, cache: dict) -> tuple[np.ndarray, np.ndarray | None] | None:
    """(hull vertices (N, 3) mm, hull facets (F, 4): unit normal and offset, ``n.x + off <= 0`` inside, or
    None for a flat model) of a model; None when the model does not read (reported elsewhere)."""
    if obj_id not in cache:
        try:
            v = read_ply(root / "models" / f"obj_{obj_id:06d}.ply").vertices_mm
        except MultilogError:
            cache[obj_id] = None
            return None
        try:
            from scipy.spatial import ConvexHull, QhullError

            h = ConvexHull(v)
            cache[obj_id] = (v[h.vertices], h.equations)
        except (QhullError, ValueError):  # flat or degenerate: all vertices, no depth check
            cache[obj_id] = (v, None)
    return cache[obj_id]


def projected_box(v_model_mm: np.ndarray, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray,
                  dist: np.ndarray | None) -> tuple[float, float, float, float] | None:
    """(u_min, v_min, u_max, v_max) in pixels of ``v_model_mm (N, 3)`` at ``R (3, 3)``, ``t_mm (3,)``;
    None when a vertex is not in front of the camera."""
    v = v_model_mm @ R.T + t_mm
    if not np.all(v[:, 2] > 1.0):
        return None
    if dist is None or not np.any(dist):
        uv = (v[:, :2] / v[:, 2:]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        uv[:, 0] += K[0, 1] * v[:, 1] / v[:, 2]
    else:
        uv = cv2.projectPoints(v, np.zeros(3), np.zeros(3), K, np.asarray(dist, np.float64))[0].reshape(-1, 2)
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


def _pose_vs_masks(root: Path, sd: Path, sensor: str | None, rel, hulls: dict, rendered_depth: bool,
                   toolkit: bool = False) -> list[str]:
    """Each gt pose of one scene (one ``sensor`` of it in the multisensor layout, None otherwise) against its
    mask box and rendered depth (``toolkit``: the dataset's pixel convention, see :func:`render_K`)."""
    gt_path = sd / suffixed("scene_gt.json", sensor)
    gt, cam, info = (_read(sd / suffixed(n, sensor))
                     for n in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"))
    if not all(isinstance(x, dict) for x in (gt, cam, info)):
        return []
    out = []
    for key, insts in gt.items():
        c, infos = cam.get(key), info.get(key)
        if not isinstance(c, dict) or not isinstance(insts, list) or not isinstance(infos, list) \
                or len(infos) != len(insts):
            continue
        rgb_dir = sd / suffixed("rgb", sensor)
        rgb = next((p for p in sorted(rgb_dir.glob(f"{key.zfill(6)}.*"))), None) if key.isdigit() else None
        try:
            K = render_K(K_of_scene_camera(c), toolkit)   # cam_K, or the pinhole part of a raw cam_model
            dist = dist_of_scene_camera(c)
        except (KeyError, TypeError, ValueError, IndexError):
            continue
        size = _size(rgb)
        if size is None:
            continue
        depth = None
        depth_path = sd / suffixed("depth", sensor) / f"{int(key):06d}.png"
        if rendered_depth and depth_path.is_file():
            depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
            scale = c.get("depth_scale", 1.0)     # a bad one is reported by validate.py's scene_camera check
            ok = depth is not None and depth.ndim == 2 and _is_number(scale) and math.isfinite(scale) and scale > 0
            depth = depth * float(scale) if ok else None
        for gt_id, (g, e) in enumerate(zip(insts, infos, strict=False)):  # lengths: checked elsewhere
            try:
                R = np.asarray(g["cam_R_m2c"], np.float64).reshape(3, 3)
                t = np.asarray(g["cam_t_m2c"], np.float64).reshape(3)
                box = e["bbox_obj"]
                hull = _hull(root, int(g["obj_id"]), hulls)
            except (KeyError, TypeError, ValueError):
                continue
            if not _is_box(box):            # reported by validate.py's scene_gt_info check
                continue
            if hull is None or box[2] < 0 or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
                continue
            proj = projected_box(hull[0], R, t, K, dist)
            if proj is None:
                continue
            bad = _box_edges_off(proj, box, size, POSE_BOX_TOL_PX if dist is None else POSE_BOX_TOL_PX_RAW)
            if bad is None and depth is not None and hull[1] is not None:
                bad = _depth_off(sd / suffixed("mask_visib", sensor) / f"{int(key):06d}_{gt_id:06d}.png", depth,
                                 K, dist, R, t, hull[1])
            if bad:
                out.append(f"{rel(gt_path)}: image {key}, gt {gt_id}: the pose does not match the "
                           f"mask or depth ({bad}); was cam_R_m2c/cam_t_m2c edited?")
    return out


def _depth_off(mask_path: Path, depth_mm: np.ndarray, K: np.ndarray, dist, R: np.ndarray, t: np.ndarray,
               facets: np.ndarray) -> str | None:
    """The visible pixels' depth (``depth_mm (H, W)``), back-projected (OpenCV camera, ``K``, ``dist``) and
    carried into the model frame by ``R``, ``t``, against the hull ``facets``; a description when too many lie
    outside, else None."""
    m = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) if mask_path.is_file() else None
    if m is None or m.shape != depth_mm.shape:
        return None
    ys, xs = np.nonzero(m)
    step = max(1, len(xs) // DEPTH_SAMPLES)
    ys, xs = ys[::step], xs[::step]
    d = depth_mm[ys, xs]
    keep = d > 0
    if keep.sum() < 20:
        return None
    uv, d = np.stack([xs[keep], ys[keep]], -1).astype(np.float64), d[keep].astype(np.float64)
    if dist is None or not np.any(dist):
        xn = (uv - [K[0, 2], K[1, 2]]) / [K[0, 0], K[1, 1]]
    else:
        xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.asarray(dist, np.float64)).reshape(-1, 2)
    X_cam = np.column_stack([xn * d[:, None], d])
    X_model = (X_cam - t) @ R                      # R^T (X - t), row-wise
    outside = (X_model @ facets[:, :3].T + facets[:, 3]).max(1)
    frac = float(np.mean(outside > DEPTH_TOL_MM))
    if frac <= DEPTH_OUTSIDE_FRACTION:
        return None
    return (f"{100 * frac:.0f} % of its visible pixels' depth lie more than {DEPTH_TOL_MM:g} mm outside the model "
            f"(median {float(np.median(outside)):.0f} mm)")


def _size(rgb: Path | None) -> tuple[int, int] | None:
    from .validate import image_size

    return None if rgb is None else image_size(rgb)


def _box_edges_off(proj, box, size, tol_px: float) -> str | None:
    """Compare the mask's BOP box ``[x, y, w, h]`` (pixels ``x..x+w``) with the projected extent; the edges
    inside the image only. A description of the worst edge beyond ``tol_px``, else None."""
    W, H = size
    u0, v0, u1, v1 = proj
    want = {"left": math.ceil(u0), "top": math.ceil(v0), "right": math.floor(u1), "bottom": math.floor(v1)}
    have = {"left": box[0], "top": box[1], "right": box[0] + box[2], "bottom": box[1] + box[3]}
    inside = {"left": u0 > 0.5, "top": v0 > 0.5, "right": u1 < W - 1.5, "bottom": v1 < H - 1.5}
    worst = None
    for edge in want:
        if inside[edge]:
            d = abs(want[edge] - have[edge])
            if d > tol_px and (worst is None or d > worst[1]):
                worst = (edge, d)
    if worst is None:
        return None
    return f"{worst[0]} edge of the mask at {have[worst[0]]} px, of the projected model at {want[worst[0]]} px"
