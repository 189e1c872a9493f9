"""``--occluders detect`` in ``annotate``: the detection pass before rendering and its use when writing.

:func:`find_occluders` runs :func:`multilog_bpy.dataset.occluders.detect_occluders` over every planned image
(the raw photos at half resolution, the planned poses) and leaves each job's :class:`OccludedMap` on
``job.occluded`` (so that it travels with the job, to a Ray worker too). :func:`remove_occluded` (writer
threads) takes the detected pixels out of each kept instance's visible mask when they are enough to flag
it, and returns the per-instance entries of the QA file (``occluders.json``, ``docs/dataset-format.md``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from ...camera import Camera
from ...imageio import camera_image_problem
from .. import coco
from ..occluders import (
    FLAG,
    FLAG_FRACTION,
    FLAG_MIN_PX,
    FrameInput,
    detect_occluders,
    occluded_pixels,
    refine_band,
    scaled_camera,
    without_slivers,
    working_scale,
)
from ..types import InstanceRender, MaskCrop

log = logging.getLogger(__name__)

QA_FILE = "occluders.json"
QA_FORMAT = "multilog-occluders/1"


def _loader(path: Path, bayer: str | None, work: Camera, scale: float):
    """``() -> (h, w, 3) uint8 BGR`` at the working size (None when unreadable): JPEG and PNG colour images
    decoded by OpenCV (at half size ``IMREAD_REDUCED_COLOR_2`` for ``scale`` 0.5), others through the
    verified reader, resized."""
    flag = {0.5: cv2.IMREAD_REDUCED_COLOR_2, 1.0: cv2.IMREAD_COLOR}.get(scale)

    def load() -> np.ndarray | None:
        img = None
        if not bayer and flag is not None and path.suffix.lower() in (".jpg", ".jpeg", ".png"):
            img = cv2.imread(str(path), flag)
        if img is None:
            full, _ = camera_image_problem(path, bayer)
            if full is None:
                return None
            img = full
        if img.shape[:2] != (work.height, work.width):
            img = cv2.resize(img, (work.width, work.height), interpolation=cv2.INTER_AREA)
        return img
    return load


def find_occluders(jobs: Sequence, inputs: Sequence, cam_models: dict, meshes: dict) -> int:
    """Detect untracked occluders in every job's photo (jobs with poses, not dropped); sets ``job.occluded``.
    Returns how many images were examined."""
    frames, by_key = [], {}
    work_cams: dict = {}
    for k, job in enumerate(jobs):
        if job.image_drop is not None or not job.poses:
            continue
        inp = inputs[job.session_idx]
        session = inp.session
        cm = cam_models[(job.session_idx, job.record.camera)]
        scale = working_scale(cm.raw.width)
        wc = work_cams.setdefault((job.session_idx, job.record.camera), scaled_camera(cm.raw, scale))
        objs = [o for o in session.objects if o.name in job.poses]
        frames.append(FrameInput(
            key=k, camera=f"{job.session_idx}/{job.record.camera}", work_camera=wc,
            load=_loader(session.root / job.record.path, session.camera(job.record.camera).bayer, wc, scale),
            names=tuple(o.name for o in objs), meshes=tuple(meshes[o.obj_id] for o in objs),
            T_cam_objs=tuple(np.asarray(job.poses[o.name], dtype=np.float64) for o in objs), scale=scale))
        by_key[k] = job
    found = detect_occluders(frames)
    for k, occ in found.items():
        by_key[k].occluded = occ
    return len(found)


def _photo_window(photo: np.ndarray | None, v: MaskCrop, raw_xy) -> np.ndarray | None:
    """The raw ``photo`` on the output-image window of ``v`` (nearest raw pixel through ``raw_xy``, None: the
    output image is the raw one); None without a photo or when it is not 8-bit colour."""
    if photo is None or photo.dtype != np.uint8 or photo.ndim != 3 or photo.shape[2] != 3:
        return None
    h, w = v.data.shape
    if raw_xy is None:
        return photo[v.y:v.y + h, v.x:v.x + w]
    mx, my = (m[v.y:v.y + h, v.x:v.x + w] for m in raw_xy)
    return cv2.remap(photo, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)


def remove_occluded(insts: list[InstanceRender], occ, raw_xy, photo: np.ndarray | None = None
                    ) -> tuple[list[InstanceRender], list[dict]]:
    """Each instance with its detected occluded pixels removed from ``mask_visib`` where they flag it (their
    edge band decided again on the full-resolution raw ``photo`` where given,
    :func:`~multilog_bpy.dataset.occluders.refine_band`; and the slivers they leave,
    :func:`~multilog_bpy.dataset.occluders.without_slivers`), and one QA entry per
    instance (in order): ``px_count_visib_modelled``, ``px_occluded`` (found; when flagged, removed),
    ``flags`` and, when flagged, ``occluded_rle`` (COCO RLE of the removed pixels, full image)."""
    out, entries = [], []
    for inst in insts:
        v = inst.visib_crop
        found = occluded_pixels(occ, inst.obj_name, v.x, v.y, v.data.shape, raw_xy) & v.data
        n_vis, n_occ = int(v.count()), int(found.sum())
        entry: dict = {"object": inst.obj_name, "px_count_visib_modelled": n_vis, "px_occluded": n_occ, "flags": []}
        if n_occ >= max(FLAG_MIN_PX, FLAG_FRACTION * n_vis):
            window = _photo_window(photo, v, raw_xy)
            if window is not None:
                found = refine_band(found, v.data, window, occ.scale) & v.data
            left = without_slivers(v.data & ~found, occ.scale)
            removed = v.data & ~left
            entry["flags"] = [FLAG]
            entry["px_occluded"] = int(removed.sum())
            entry["occluded_rle"] = coco.rle_encode(MaskCrop(v.x, v.y, removed, v.height, v.width))
            inst = InstanceRender(obj_name=inst.obj_name, obj_id=inst.obj_id, T_cam_obj=inst.T_cam_obj,
                                  mask=inst.mask_crop, mask_visib=MaskCrop(v.x, v.y, left, v.height, v.width),
                                  px_count_all=inst.px_count_all, bbox_obj=inst.bbox_obj)
        out.append(inst)
        entries.append(entry)
    return out, entries


def qa_document(records: list[dict]) -> dict:
    """The QA file: per written instance with occluded pixels found, its ids, the modelled and the final
    visible pixel counts and fractions, and its flags; plus how many instances were examined and flagged."""
    rows, examined = [], 0
    for rec in records:
        if not rec.get("kept"):
            continue
        for gt_id, e in enumerate(rec.get("occluders") or []):
            examined += 1
            if not e["px_occluded"]:
                continue
            info = rec["gt_info"][gt_id]
            px_all = max(int(info["px_count_all"]), 1)
            rows.append({"scene_id": rec["scene_id"], "im_id": rec["im_id"], "sensor": rec.get("sensor"),
                         "gt_id": gt_id, "session": rec["session"], "camera": rec["camera"],
                         "object": e["object"], "px_count_visib_modelled": e["px_count_visib_modelled"],
                         "px_occluded": e["px_occluded"], "px_count_visib": int(info["px_count_visib"]),
                         "visib_fract_modelled": round(e["px_count_visib_modelled"] / px_all, 6),
                         "visib_fract": info["visib_fract"], "flags": e["flags"],
                         **({"occluded_rle": e["occluded_rle"]} if "occluded_rle" in e else {})})
    return {"format": QA_FORMAT, "examined": examined, "flagged": sum(1 for r in rows if r["flags"]),
            "instances": rows}
