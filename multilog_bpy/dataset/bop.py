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


def rgb_name(im_id: int, ext: str) -> str:
    return f"rgb/{int(im_id):06d}.{ext}"


def depth_name(im_id: int) -> str:
    return f"depth/{int(im_id):06d}.png"


def mask_name(im_id: int, gt_id: int, visib: bool) -> str:
    return f"{'mask_visib' if visib else 'mask'}/{int(im_id):06d}_{int(gt_id):06d}.png"


def dumps_bop_json(content) -> str:
    """Text of bop_toolkit's ``inout.save_json``: dicts one item per line sorted by key (numerically for
    integer keys), lists one element per line, each value ``json.dumps(v, sort_keys=True)``."""
    def dump(v):
        return json.dumps(v, sort_keys=True, allow_nan=False)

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


def scene_camera_entry(K: np.ndarray, T_cam_world: np.ndarray, depth_scale: float,
                       dist: np.ndarray | None = None) -> dict:
    """A ``scene_camera.json`` entry: ``cam_K`` (row-wise 9), ``depth_scale``, ``cam_R_w2c`` (row-wise 9),
    ``cam_t_w2c`` (3, mm). World = the mocap frame. ``cam_dist`` (OpenCV order) when the image is raw."""
    T = np.asarray(T_cam_world, dtype=np.float64)
    d = {"cam_K": [float(v) for v in np.asarray(K, dtype=np.float64).ravel()],
         "cam_R_w2c": [float(v) for v in T[:3, :3].ravel()], "cam_t_w2c": [float(v) for v in T[:3, 3]],
         "depth_scale": float(depth_scale)}
    if dist is not None:
        d["cam_dist"] = [float(v) for v in np.asarray(dist).ravel()]
    return d


def scene_gt_entry(T_cam_obj: np.ndarray, obj_id: int) -> dict:
    """A ``scene_gt.json`` instance: ``cam_R_m2c`` (row-wise 9), ``cam_t_m2c`` (3, mm), ``obj_id``."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    return {"cam_R_m2c": [float(v) for v in T[:3, :3].ravel()], "cam_t_m2c": [float(v) for v in T[:3, 3]],
            "obj_id": int(obj_id)}


def write_models(out_dir: Path, meshes: dict[int, Mesh], tmp_dir: Path | None = None) -> dict:
    """Write ``models/obj_XXXXXX.ply`` (ASCII PLY, mm) and ``models/models_info.json`` (only files whose
    bytes change); returns the info. ``tmp_dir`` holds the scratch copies (default ``models/``)."""
    models = Path(out_dir) / "models"
    tmp_dir = Path(tmp_dir) if tmp_dir is not None else models
    info = {}
    for obj_id in sorted(meshes):
        path = models / f"obj_{obj_id:06d}.ply"
        tmp = tmp_dir / f"obj_{obj_id:06d}.new.ply"
        write_ply(tmp, meshes[obj_id], binary=False)
        write_if_changed(path, tmp.read_bytes())
        tmp.unlink()
        info[str(obj_id)] = meshes[obj_id].models_info()
    write_text_if_changed(models / "models_info.json", dumps_bop_json(info))
    return info
