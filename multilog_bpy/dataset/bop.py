"""BOP layout: paths, bop_toolkit-style JSON, image encoding, models and camera files.

The folder (``docs/dataset-format.md``)::

    DATASET/
      camera.json, camera_<name>.json      sensor parameters (bop_toolkit ``load_cam_params``)
      models/obj_XXXXXX.ply, models/models_info.json
      <split>/<scene_id:06d>/
        rgb/<im_id:06d>.png|jpg  depth/<im_id:06d>.png (uint16, x depth_scale = mm)
        mask/<im_id:06d>_<gt_id:06d>.png  mask_visib/<im_id:06d>_<gt_id:06d>.png  (0/255)
        scene_camera.json scene_gt.json scene_gt_info.json scene_gt_coco.json scene_source.json
      coco_<split>.json  report.json  stats.json  stats.md  dataset_info.json  calibration/<session>.json
      .multilog/                           resumption records (not part of the BOP dataset)

JSON files keyed by image id are written as bop_toolkit's ``inout.save_json`` writes them (one line per
image, keys in numeric order, values ``json.dumps(v, sort_keys=True)``), so that our files and the
toolkit's are alike byte for byte in form.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..errors import MultilogError
from ..fileio import atomic_write_bytes
from ..mesh import Mesh, write_ply
from . import png
from .types import MaskCrop

log = logging.getLogger(__name__)

UINT16_MAX = 65535


def scene_dir(out_dir: Path, split: str, scene_id: int) -> Path:
    return Path(out_dir) / split / f"{int(scene_id):06d}"


def suffixed(name: str, sensor: str | None) -> str:
    """``name`` with the multi-sensor suffix: ``rgb`` -> ``rgb_<sensor>``, ``scene_gt.json`` ->
    ``scene_gt_<sensor>.json`` (bop_toolkit ``dataset_params``' ipd / xyzibd convention); unchanged for
    ``sensor=None`` (the classic layouts)."""
    if sensor is None:
        return name
    stem, dot, ext = name.partition(".")
    return f"{stem}_{sensor}{dot}{ext}"


def rgb_name(im_id: int, ext: str, sensor: str | None = None) -> str:
    return f"{suffixed('rgb', sensor)}/{int(im_id):06d}.{ext}"


def depth_name(im_id: int, sensor: str | None = None) -> str:
    return f"{suffixed('depth', sensor)}/{int(im_id):06d}.png"


def mask_name(im_id: int, gt_id: int, visib: bool, sensor: str | None = None) -> str:
    return f"{suffixed('mask_visib' if visib else 'mask', sensor)}/{int(im_id):06d}_{int(gt_id):06d}.png"


_VALUE_ENCODER = json.JSONEncoder(sort_keys=True, allow_nan=False)
"""``json.dumps(v, sort_keys=True, allow_nan=False)`` made once (json.dumps makes an encoder a call: ~20 %
of the per-value time, ~1 s of the Ray merge at 10^5 images)."""


def dumps_bop_json(content) -> str:
    """Text of bop_toolkit's ``inout.save_json``: dicts one item per line sorted by key (numerically for
    integer keys), lists one element per line, each value ``json.dumps(v, sort_keys=True)``."""
    dump = _VALUE_ENCODER.encode
    if isinstance(content, dict):
        items = sorted(content.items(), key=lambda kv: (0, int(kv[0]), "") if str(kv[0]).lstrip("-").isdigit()
                       else (1, 0, str(kv[0])))
        lines = [f'  "{k}": {dump(v)}' for k, v in items]
        return "{\n" + ",\n".join(lines) + ("\n" if lines else "") + "}"
    if isinstance(content, list):
        lines = [f"  {dump(v)}" for v in content]
        return "[\n" + ",\n".join(lines) + ("\n" if lines else "") + "]"
    return dump(content)


def write_if_changed(path: Path, data: bytes) -> bool:
    """Write ``data`` atomically unless ``path`` already holds exactly these bytes. Returns True if written."""
    path = Path(path)
    try:
        if path.stat().st_size == len(data) and path.read_bytes() == data:
            return False
    except FileNotFoundError:
        pass
    atomic_write_bytes(path, data)
    return True


def write_text_if_changed(path: Path, text: str) -> bool:
    return write_if_changed(path, text.encode("utf-8"))


def encode_image(image: np.ndarray, ext: str, jpeg_quality: int = 95) -> bytes:
    """Encode ``image`` (H, W[, 3]) uint8/uint16 as PNG or JPEG bytes (deterministic)."""
    # PNG: OpenCV's default flags (fast zlib level + RLE-friendly strategy) are faster than any explicit
    # IMWRITE_PNG_COMPRESSION. Masks and depth maps go through ``png`` instead (encode_mask / encode_depth),
    # which skips their all-zero rows (``benchmarks/png_encode.py``).
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext in ("jpg", "jpeg") else []
    ok, buf = cv2.imencode(f".{ext}", image, params)
    if not ok:
        raise MultilogError(f"OpenCV could not encode a {image.shape} {image.dtype} image as {ext}")
    return buf.tobytes()


def encode_mask(mask) -> bytes:
    """A BOP mask PNG: (H, W) uint8, 255 inside, 0 outside, of a (H, W) mask or a
    :class:`~multilog_bpy.dataset.types.MaskCrop` (``png``: only the rows that hold the object are deflated;
    a crop is encoded without a full-size array)."""
    if isinstance(mask, MaskCrop):
        return png.encode_mask_crop_png(mask.data, mask.x, mask.y, mask.height, mask.width)
    return png.encode_mask_png(mask)


def encode_depth(depth: np.ndarray, r0: int = 0, height: int | None = None) -> bytes:
    """A BOP depth PNG from a (H, W) uint16 image (``png.encode_gray_png``, zero rows skipped), or from the
    rows ``[r0, r0 + len(depth))`` of an image of ``height`` rows that is zero elsewhere (a band, as
    :func:`depth_to_uint16` makes from ``ImageRender.depth_band``)."""
    if height is None:
        return png.encode_gray_png(depth)
    return png.encode_gray_band_png(depth, r0, height)


def depth_to_uint16(depth_mm: np.ndarray, depth_scale: float) -> tuple[np.ndarray, int]:
    """BOP depth image: ``round(depth_mm / depth_scale)`` as uint16, 0 where background.

    Values above 65535 cannot be stored: they become 0 (invalid) and are counted.
    Returns (depth (H, W) uint16, number of overflowing pixels).
    """
    src = np.asarray(depth_mm)
    if src.ndim != 2:
        raise ValueError(f"depth_to_uint16 wants an (H, W) depth map, got shape {src.shape}")
    out = np.zeros(src.shape, np.uint16)
    r0, r1 = png.row_band(src)  # only the band of rows holding surfaces is looked at (NaN is non-zero)
    if r1 == r0:
        return out, 0
    band = src[r0:r1]
    ok = (band > 0) & np.isfinite(band)  # NaN, inf, <= 0: no surface
    q = np.round(band[ok].astype(np.float64) / float(depth_scale))  # float64 on the surface pixels only
    over = q > UINT16_MAX
    n_over = int(over.sum())
    q[over] = 0
    out[r0:r1][ok] = q.astype(np.uint16)
    return out, n_over


def camera_json(camera: Camera, depth_scale: float) -> dict:
    """bop_toolkit ``camera.json`` content for a pinhole ``camera``."""
    return {"cx": camera.cx, "cy": camera.cy, "depth_scale": float(depth_scale), "fx": camera.fx,
            "fy": camera.fy, "height": camera.height, "width": camera.width}


CAM_MODEL_TYPE = "OpenCV"
"""``cam_model.projection_model_type`` of a raw image: OpenCV's pinhole + Brown-Conrady distortion,
``projection_params = [fx, fy, cx, cy, k1, k2, p1, p2, k3[, k4, k5, k6]]`` (the split
``fx, fy, cx, cy = params[:4]``, ``coeffs = params[4:]`` of ``bop_toolkit_lib/pose_error_htt.py``)."""


def cam_model_block(camera: Camera) -> dict:
    """The BOP24 ``cam_model`` of a camera with distortion (``docs/dataset-format.md``)."""
    dist = [float(v) for v in np.asarray(camera.dist, dtype=np.float64).ravel()]
    dist += [0.0] * (5 - len(dist))
    return {"image_height": int(camera.height), "image_width": int(camera.width),
            "projection_model_type": CAM_MODEL_TYPE,
            "projection_params": [float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)] + dist}


def scene_camera_entry(K: np.ndarray, T_cam_world: np.ndarray, depth_scale: float,
                       cam_model: dict | None = None, t_ns: int | None = None) -> dict:
    """A ``scene_camera.json`` entry: ``cam_K`` (row-wise 9) or, for a raw (distorted) image, the BOP24
    ``cam_model`` block instead (bop_toolkit's ``inout`` refuses both together), ``depth_scale``,
    ``cam_R_w2c`` (row-wise 9), ``cam_t_w2c`` (3, mm), and ``image_timestamps_ns`` (the image's instant on
    the mocap clock, integer ns, where HOT3D's converter puts it). World = the mocap frame."""
    T = np.asarray(T_cam_world, dtype=np.float64)
    d = {"cam_R_w2c": [float(v) for v in T[:3, :3].ravel()], "cam_t_w2c": [float(v) for v in T[:3, 3]],
         "depth_scale": float(depth_scale)}
    if cam_model is None:
        d["cam_K"] = [float(v) for v in np.asarray(K, dtype=np.float64).ravel()]
    else:
        d["cam_model"] = cam_model
    if t_ns is not None:
        d["image_timestamps_ns"] = int(t_ns)
    return d


def K_of_scene_camera(entry: dict) -> np.ndarray:
    """(3, 3) float64 K of a ``scene_camera`` entry: ``cam_K``, or the pinhole part of ``cam_model``."""
    if "cam_K" in entry:
        return np.asarray(entry["cam_K"], dtype=np.float64).reshape(3, 3)
    fx, fy, cx, cy = [float(v) for v in entry["cam_model"]["projection_params"][:4]]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def dist_of_scene_camera(entry: dict) -> np.ndarray | None:
    """OpenCV distortion (k1, k2, p1, p2, k3[, ...]) of a ``scene_camera`` entry (``cam_model``, or the
    older ``cam_dist``), None for a pinhole entry."""
    if "cam_model" in entry:
        return np.asarray(entry["cam_model"]["projection_params"][4:], dtype=np.float64)
    if "cam_dist" in entry:
        return np.asarray(entry["cam_dist"], dtype=np.float64)
    return None


def scene_gt_entry(T_cam_obj: np.ndarray, obj_id: int) -> dict:
    """A ``scene_gt.json`` instance: ``cam_R_m2c`` (row-wise 9), ``cam_t_m2c`` (3, mm), ``obj_id``."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    return {"cam_R_m2c": [float(v) for v in T[:3, :3].ravel()], "cam_t_m2c": [float(v) for v in T[:3, 3]],
            "obj_id": int(obj_id)}


def write_models(out_dir: Path, meshes: dict[int, Mesh], tmp_dir: Path | None = None) -> dict:
    """Write ``models/obj_XXXXXX.ply`` (ASCII PLY, mm) and ``models/models_info.json``, and the same files
    in ``models_eval/`` (what bop_toolkit's pose evaluation reads; BOP resamples its scanned models there,
    ours are the session's own meshes, used as they are), only files whose bytes change; returns the info.
    ``tmp_dir`` holds the scratch copies (default ``models/``)."""
    models = Path(out_dir) / "models"
    tmp_dir = Path(tmp_dir) if tmp_dir is not None else models
    info = {}
    for obj_id in sorted(meshes):
        tmp = tmp_dir / f"obj_{obj_id:06d}.new.ply"
        write_ply(tmp, meshes[obj_id], binary=False)
        for folder in ("models", "models_eval"):
            write_if_changed(Path(out_dir) / folder / f"obj_{obj_id:06d}.ply", tmp.read_bytes())
        tmp.unlink()
        info[str(obj_id)] = meshes[obj_id].models_info()
    for folder in ("models", "models_eval"):
        write_text_if_changed(Path(out_dir) / folder / "models_info.json", dumps_bop_json(info))
    return info


DATASET_PARAMS_FILE = "dataset_params.json"
MULTIVIEW_TARGETS_FILE = "test_targets_multiview_bop25.json"


def dataset_params(layout: str, split: str, sizes: dict[str, tuple[int, int]], has_depth: bool, rgb_ext: str,
                   obj_ids: list[int], scene_ids: list[int], pixel_convention: str = "opencv") -> dict:
    """``dataset_params.json``: what a bop_toolkit ``dataset_params`` entry needs (``docs/dataset-format.md``
    shows the lines): scene and object ids, ``im_modalities``, ``im_size`` (per sensor in the multisensor
    layout, else one (width, height); None when the cameras differ), the evaluation sensor and modality,
    the file extensions and ``sensor_modalities_have_separate_annotations`` per sensor, and the pose
    errors (multisensor: IPD's ``ad, add, adi, mssd, mspd``; the toolkit's VSD wants one image size).

    Args:
        sizes: camera -> (width, height) of its written images.
        pixel_convention: where the masks sample their pixels (``AnnotateOptions.pixel_convention``).
    """
    modalities = ["rgb", "depth"] if has_depth else ["rgb"]
    cams = sorted(sizes)
    if layout == "multisensor":
        im_size: object = {c: list(sizes[c]) for c in cams}
        im_modalities: object = {c: modalities for c in cams}
        exts: object = {c: {m: (rgb_ext if m == "rgb" else ".png") for m in modalities} for c in cams}
        separate: object = {c: False for c in cams}
        eval_sensor, eval_modality = (cams[0] if cams else None), "rgb"
    else:
        distinct = {tuple(v) for v in sizes.values()}
        im_size = list(distinct.pop()) if len(distinct) == 1 else None
        im_modalities, exts, separate, eval_sensor, eval_modality = modalities, None, False, None, None
    return {"format": "multilog-bop-params/1", "layout": layout, "split": split, "split_type": None,
            "scene_ids": {split: [int(s) for s in scene_ids]}, "obj_ids": [int(i) for i in obj_ids],
            "symmetric_obj_ids": [], "sensors": cams if layout == "multisensor" else None,
            "im_modalities": im_modalities, "im_size": im_size,
            "im_size_by_camera": {c: list(sizes[c]) for c in cams}, "pixel_convention": pixel_convention,
            "eval_sensor": eval_sensor, "eval_modality": eval_modality, "exts": exts,
            "sensor_modalities_have_separate_annotations": separate, "rgb_ext": rgb_ext, "depth_ext": ".png",
            "supported_error_types": (["ad", "add", "adi", "mssd", "mspd"] if layout == "multisensor" else
                                      ["vsd", "mssd", "mspd", "ad", "add", "adi", "cus", "proj", "rete", "re",
                                       "te"])}


def multiview_targets(records: list[dict]) -> list[dict]:
    """``test_targets_multiview_bop25.json`` in its style: one target per (scene, snap ``im_id``, obj_id)
    with ``inst_count`` the number of instances of that object in the snap (the most any camera annotates)
    and ``sensors``, the cameras whose image of the snap holds it."""
    counts: dict[tuple[int, int, int], dict[str, int]] = {}
    for r in records:
        if not r["kept"]:
            continue
        for g in r["gt"]:
            key = (int(r["scene_id"]), int(r["im_id"]), int(g["obj_id"]))
            per = counts.setdefault(key, {})
            per[r["camera"]] = per.get(r["camera"], 0) + 1
    return [{"im_id": im, "inst_count": max(per.values()), "obj_id": obj, "scene_id": sid,
             "sensors": sorted(per)} for (sid, im, obj), per in sorted(counts.items())]


TARGETS_BOP19_FILE = "test_targets_bop19.json"


def targets_bop19(records: list[dict], sensor: str | None) -> list[dict]:
    """``test_targets_bop19.json``: one target per (scene, im_id, obj_id) of every annotated image (of the
    evaluation ``sensor`` in the multisensor layout), ``inst_count`` its number of instances."""
    counts: dict[tuple[int, int, int], int] = {}
    for r in records:
        if r["kept"] and (sensor is None or r.get("sensor") == sensor):
            for g in r["gt"]:
                key = (int(r["scene_id"]), int(r["im_id"]), int(g["obj_id"]))
                counts[key] = counts.get(key, 0) + 1
    return [{"im_id": im, "inst_count": n, "obj_id": obj, "scene_id": sid}
            for (sid, im, obj), n in sorted(counts.items())]
