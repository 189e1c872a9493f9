"""Render a session's annotations to files: the code path behind ``scripts/render_annotations.py``.

Output folder (per camera, then one JSON for everything)::

    OUT/<camera>/mask/<image stem>_<k:06d>.png        amodal mask of the k-th instance of that image (0/255)
    OUT/<camera>/mask_visib/<image stem>_<k:06d>.png  visible mask
    OUT/<camera>/depth/<image stem>.png               uint16 planar depth, mm / depth_scale (0 = none)
    OUT/annotations.json                              per image: camera, image, t_mocap_s, instances
                                                      (obj_name, obj_id, T_cam_obj, px_count_all,
                                                      px_count_visib, bbox_obj, bbox_visib), the output
                                                      cameras (K, size), mode, depth_scale, dropped pairs

The PNG encoding (OpenCV releases the GIL) runs in a small thread pool while the next image renders.
The BOP/COCO dataset writer (``multilog annotate``) calls the same ``session_render_jobs`` + ``render_jobs``.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from ..dataset.types import ImageRender
from ..fileio import atomic_path, write_json
from ..transforms import T_to_list

log = logging.getLogger(__name__)

UINT16_MAX = 65535


def _bbox(mask: np.ndarray) -> list[int]:
    rows = np.flatnonzero(mask.any(1))
    if rows.size == 0:
        return [-1, -1, -1, -1]
    cols = np.flatnonzero(mask.any(0))
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]


def _imwrite(path: Path, image: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"cannot write {path}")


def depth_png(depth_mm: np.ndarray, depth_scale: float) -> tuple[np.ndarray, int]:
    """uint16 depth image ``round(depth_mm / depth_scale)``; values that do not fit become 0.
    Returns (image, number of pixels zeroed)."""
    d = np.rint(depth_mm / depth_scale)
    over = d > UINT16_MAX
    d[over] = 0
    return d.astype(np.uint16), int(over.sum())


def write_image_files(out: Path, image_path: str, r: ImageRender, depth_scale: float) -> list[dict]:
    """Write one image's masks and depth; returns its instance records for the JSON."""
    stem = Path(image_path).stem
    cam_dir = out / r.camera
    recs = []
    for k, inst in enumerate(r.instances):
        _imwrite(cam_dir / "mask" / f"{stem}_{k:06d}.png", inst.mask.astype(np.uint8) * 255)
        _imwrite(cam_dir / "mask_visib" / f"{stem}_{k:06d}.png", inst.mask_visib.astype(np.uint8) * 255)
        recs.append({"obj_name": inst.obj_name, "obj_id": int(inst.obj_id), "T_cam_obj": T_to_list(inst.T_cam_obj),
                     "px_count_all": int(inst.px_count_all), "px_count_visib": int(inst.mask_visib.sum()),
                     "bbox_obj": [int(v) for v in inst.bbox_obj], "bbox_visib": _bbox(inst.mask_visib)})
    if r.depth_mm is not None:
        img, n_over = depth_png(r.depth_mm, depth_scale)
        if n_over:
            log.warning("%s/%s: %d depth pixels beyond %.1f mm set to 0 (raise --depth-scale)", r.camera, stem,
                        n_over, UINT16_MAX * depth_scale)
        _imwrite(cam_dir / "depth" / f"{stem}.png", img)
    return recs


def render_session(session_path, calibration_path, out, *, workers: int = 1, raw: bool = False,
                   alpha: float = 0.0, kind: str = "frames", cameras=None, depth_scale: float = 0.1,
                   write_threads: int = 2, progress: bool = True) -> dict:
    """Render the annotations of a session's images into ``out`` (see the module docstring).

    Returns a summary ``{"images", "instances", "dropped", "out"}``.
    """
    from ..calibration import read_calibration
    from ..mocap import load_session_trajectories
    from ..session import load_session
    from .jobs import session_render_jobs
    from .workers import render_jobs

    session = load_session(session_path)
    calibration = read_calibration(calibration_path)
    trajectories = load_session_trajectories(session)
    objects, jobs, dropped = session_render_jobs(session, calibration, trajectories, kind=kind, raw=raw,
                                                 alpha=alpha, cameras=cameras)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    by_key = {j.key: j for j in jobs}
    images = []
    n_inst = 0
    with ThreadPoolExecutor(max_workers=max(1, write_threads)) as pool:
        pending = []
        for key, r in render_jobs(objects, jobs, workers=workers, progress=progress):
            pending.append((key, pool.submit(write_image_files, out, key[1], r, depth_scale)))
            # bound the queue: at most a few images in flight
            while len(pending) > 2 * max(1, write_threads):
                k, f = pending.pop(0)
                images.append(_image_record(k, by_key[k], f.result()))
        for k, f in pending:
            images.append(_image_record(k, by_key[k], f.result()))
    n_inst = sum(len(i["instances"]) for i in images)
    cams = {}
    for j in jobs:
        cams.setdefault(j.camera.name, {"width": j.camera.width, "height": j.camera.height,
                                        "K": j.camera.K.tolist(), "dist": j.camera.dist.tolist()})
    write_json(out / "annotations.json", {
        "format": "multilog-annotations/1", "session": session.name, "mode": "raw" if raw else "undistorted",
        "alpha": None if raw else float(alpha), "depth_scale": float(depth_scale), "cameras": cams,
        "images": images,
        "dropped": [{"camera": d.camera, "image": d.image, "obj_name": d.obj_name, "reason": d.reason}
                    for d in dropped]})
    return {"images": len(images), "instances": n_inst, "dropped": len(dropped), "out": str(out)}


def _image_record(key, job, instances) -> dict:
    return {"camera": key[0], "image": key[1], "t_mocap_s": float(job.t_mocap_s), "instances": instances}
