"""Compare two datasets made from the same photos (e.g. with an estimated and with the true calibration):
mask IoU and pose differences per matched instance.

Images are matched by provenance (``scene_source.json``: session, camera, source image), instances by
``obj_id`` and, among several instances of one obj_id, by the nearest translation. Only instances present
in both count toward the IoU (the ones present in one only are counted separately).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..transforms import rotation_angle_deg
from .bop import suffixed
from .validate import find_scenes, scene_sensors


def _index(root: Path) -> dict:
    """(session, camera, source image) -> (scene folder, sensor, im_id, gt list)."""
    out = {}
    for sd in find_scenes(root):
        for sensor in scene_sensors(sd):
            sp, gp = sd / suffixed("scene_source.json", sensor), sd / suffixed("scene_gt.json", sensor)
            if not gp.is_file():        # a sensor that lost its scene_gt file: nothing to compare
                continue
            src = json.loads(sp.read_text()) if sp.exists() else {}
            gt = json.loads(gp.read_text())
            for k, g in gt.items():
                s = src.get(k, {})
                key = (s.get("session", ""), s.get("camera", sensor or sd.name), s.get("image", k))
                out[key] = (sd, sensor, int(k), g)
    return out


def _mask(sd: Path, sensor: str | None, im_id: int, gt_id: int, sub: str) -> np.ndarray:
    m = cv2.imread(str(sd / suffixed(sub, sensor) / f"{im_id:06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE)
    return m > 0


def compare_datasets(a: str | Path, b: str | Path, *, sub: str = "mask_visib") -> dict:
    """Mask IoU (``sub``: 'mask_visib' or 'mask') and pose differences between datasets ``a`` and ``b``.

    Returns ``{"images": matched images, "instances": matched instances, "only_a", "only_b": unmatched
    instance counts, "mean_iou", "min_iou", "median_translation_mm", "max_translation_mm",
    "median_rotation_deg", "max_rotation_deg"}``.
    """
    ia, ib = _index(Path(a)), _index(Path(b))
    ious, dts, drs = [], [], []
    only_a = only_b = n_img = 0
    for key in sorted(set(ia) | set(ib)):
        if key not in ia or key not in ib:
            only_a += len(ia[key][3]) if key in ia else 0
            only_b += len(ib[key][3]) if key in ib else 0
            continue
        n_img += 1
        (sa, na, ka, ga), (sb, nb, kb, gb) = ia[key], ib[key]
        used = set()
        for i, g in enumerate(ga):
            ta = np.asarray(g["cam_t_m2c"])
            cands = [(np.linalg.norm(np.asarray(h["cam_t_m2c"]) - ta), j) for j, h in enumerate(gb)
                     if h["obj_id"] == g["obj_id"] and j not in used]
            if not cands:
                only_a += 1
                continue
            d, j = min(cands)
            used.add(j)
            ma, mb = _mask(sa, na, ka, i, sub), _mask(sb, nb, kb, j, sub)
            union = np.count_nonzero(ma | mb)
            ious.append(np.count_nonzero(ma & mb) / union if union else 1.0)
            dts.append(float(d))
            Ra = np.asarray(g["cam_R_m2c"]).reshape(3, 3)
            Rb = np.asarray(gb[j]["cam_R_m2c"]).reshape(3, 3)
            drs.append(float(rotation_angle_deg(Ra.T @ Rb)))
        only_b += len(gb) - len(used)
    f = lambda fn, v: float(fn(v)) if v else float("nan")  # noqa: E731
    return {"images": n_img, "instances": len(ious), "only_a": only_a, "only_b": only_b,
            "mean_iou": f(np.mean, ious), "min_iou": f(np.min, ious),
            "median_translation_mm": f(np.median, dts), "max_translation_mm": f(np.max, dts),
            "median_rotation_deg": f(np.median, drs), "max_rotation_deg": f(np.max, drs)}
