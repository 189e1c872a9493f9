"""Compare two datasets made from the same photos (e.g. with an estimated and with the true calibration):
mask IoU and pose differences per matched instance.

Images are matched by provenance (``scene_source.json``: session, camera, source image) or, with
``images_by="instant"``, by camera and mocap instant (the same photos under other names and times, e.g. a
raw export's back through ``session init``: the nearest instant within :data:`INSTANT_TOL_S`). Instances are
matched by object name where both images' ``scene_source.json`` lists them (``instances``), else by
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

INSTANT_TOL_S = 0.02
"""``images_by="instant"``: images of one camera whose mocap instants differ by less than this are one."""


def _index(root: Path) -> dict:
    """(session, camera, source image) -> (scene folder, sensor, im_id, gt list, source entry)."""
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
                out[key] = (sd, sensor, int(k), g, s)
    return out


def _mask(sd: Path, sensor: str | None, im_id: int, gt_id: int, sub: str) -> np.ndarray:
    m = cv2.imread(str(sd / suffixed(sub, sensor) / f"{im_id:06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE)
    return m > 0


def _by_instant(ia: dict, ib: dict) -> tuple[dict, dict]:
    """Both indexes re-keyed by (camera, instant): b's images take the key of a's image of the same camera
    at the nearest mocap instant (within INSTANT_TOL_S)."""
    def t_of(v):
        return float(v[4].get("t_mocap_s", float("nan")))

    ka = {(k[1], t_of(v)): v for k, v in ia.items()}
    kb = {}
    for k, v in ib.items():
        t = t_of(v)
        near = [(abs(ta - t), (cam, ta)) for cam, ta in ka if cam == k[1] and abs(ta - t) < INSTANT_TOL_S]
        kb[min(near)[1] if near else (k[1], t)] = v
    return ka, kb


def compare_datasets(a: str | Path, b: str | Path, *, sub: str = "mask_visib", images_by: str = "source") -> dict:
    """Mask IoU (``sub``: 'mask_visib' or 'mask') and pose differences between datasets ``a`` and ``b``;
    images matched by ``images_by`` ('source' or 'instant', module doc).

    Returns ``{"images": matched images, "instances": matched instances, "only_a", "only_b": unmatched
    instance counts, "mean_iou", "min_iou", "median_translation_mm", "max_translation_mm",
    "median_rotation_deg", "max_rotation_deg"}``.
    """
    ia, ib = _index(Path(a)), _index(Path(b))
    if images_by == "instant":
        ia, ib = _by_instant(ia, ib)
    elif images_by != "source":
        raise ValueError(f"images_by must be source or instant, got {images_by!r}")
    ious, dts, drs = [], [], []
    only_a = only_b = n_img = 0
    for key in sorted(set(ia) | set(ib)):
        if key not in ia or key not in ib:
            only_a += len(ia[key][3]) if key in ia else 0
            only_b += len(ib[key][3]) if key in ib else 0
            continue
        n_img += 1
        (sa, na, ka, ga, src_a), (sb, nb, kb, gb, src_b) = ia[key], ib[key]
        names_a, names_b = src_a.get("instances"), src_b.get("instances")
        by_name = names_a is not None and names_b is not None
        used = set()
        for i, g in enumerate(ga):
            ta = np.asarray(g["cam_t_m2c"])
            cands = [(np.linalg.norm(np.asarray(h["cam_t_m2c"]) - ta), j) for j, h in enumerate(gb)
                     if (names_b[j] == names_a[i] if by_name else h["obj_id"] == g["obj_id"]) and j not in used]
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
