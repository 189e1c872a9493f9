"""Intrinsic calibration (Zhang's method, ``cv2.calibrateCameraExtended``) with outlier-view rejection, and
the intrinsics JSON file (``multilog intrinsics --json``).

The object points of a board are the corner0-frame grid (mm, z = 0); any square size gives the same
intrinsics. Views whose reprojection RMS is far above the others are dropped one at a time (each drop
logged with its reason) and the calibration is redone.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..camera import Camera
from ..errors import CalibrationError, InputError, MultilogError
from ..fileio import read_json
from .board import coverage_fraction

log = logging.getLogger(__name__)

MIN_VIEWS = 3
MIN_TILT_SPREAD_DEG = 5.0
"""Views whose board normals all lie within this angle of each other cannot give the focal length."""
LOW_COVERAGE = 0.3
"""Warn when detected corners touch less than this fraction of an 8 x 8 tiling of the image."""


def board_grid_mm(cols: int, rows: int, square_mm: float) -> np.ndarray:
    """Inner corners of a cols x rows board in its corner0 frame, (cols*rows, 3) float64 mm, row by row,
    x fastest (the same as ``BoardSpec.corners_corner0_mm()``)."""
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_mm, j.ravel() * square_mm, np.zeros(i.size)], -1).astype(np.float64)


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """Result of an intrinsic calibration.

    Attributes:
        camera: the calibrated Camera (K px, dist in OpenCV order, 5 coefficients by default).
        rms_px: overall reprojection RMS (px) over the views used.
        views: names of the views used, in input order.
        per_view_rms_px: (len(views),) float64 RMS of each view used (px).
        dropped: ((view name, reason), ...) for views left out.
        std_intrinsics: standard deviations of (fx, fy, cx, cy, k1, k2, p1, p2, k3, ...) as OpenCV reports.
        cov_intrinsics: the full covariance of (fx, fy, cx, cy, dist...) (``4 + len(camera.dist)`` square, the
            views' board poses marginalised; :func:`zhang_covariance`): its diagonal is ``std_intrinsics``
            squared, its off-diagonal the coefficients' correlations (fx with fy, a principal point with the
            distortion), which ``std_intrinsics`` drops. None where not computed.
        coverage: fraction of the image (8 x 8 tiles) touched by corners of the views used.
        dist_model: the distortion model ('' when given as flags); model_loo_rms_px: {model: leave-one-view-out
            RMS px} of every model tried when it was chosen ('auto').
    """

    camera: Camera
    rms_px: float
    views: tuple
    per_view_rms_px: np.ndarray
    dropped: tuple
    std_intrinsics: np.ndarray
    coverage: float
    dist_model: str = ""
    model_loo_rms_px: dict = field(default_factory=dict)
    cov_intrinsics: np.ndarray | None = None

    @property
    def n_views(self) -> int:
        return len(self.views)

    def to_json_dict(self) -> dict:
        """The intrinsics JSON: width, height, K, dist, rms_px, n_views, per_view_rms_px (+ views, dropped,
        std_intrinsics, coverage)."""
        d = self.camera.to_dict()
        d.update({"rms_px": float(self.rms_px), "n_views": self.n_views,
                  "per_view_rms_px": [float(x) for x in self.per_view_rms_px],
                  "views": list(self.views),
                  "dropped": [{"view": v, "reason": r} for v, r in self.dropped],
                  "std_intrinsics": [float(x) for x in self.std_intrinsics],
                  "coverage": float(self.coverage), "dist_model": self.dist_model,
                  "model_loo_rms_px": {m: float(v) for m, v in self.model_loo_rms_px.items()}})
        if self.cov_intrinsics is not None:
            d["cov_intrinsics"] = np.asarray(self.cov_intrinsics, np.float64).tolist()
        return d


DIST_MODELS = {"k1k2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST, "k1k2p1p2": cv2.CALIB_FIX_K3,
               "k1k2p1p2k3": 0, "rational": cv2.CALIB_RATIONAL_MODEL}
"""Distortion models, simplest first, as ``cv2.calibrateCamera`` flags ('k1k2p1p2k3' is OpenCV's default)."""
ZHANG_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
"""Levenberg-Marquardt stop of every Zhang solve. OpenCV's default (30 iterations) stops far from the minimum
on strongly distorted lenses: on the demo studio's close-ups (k1 ~ -0.25) half the cameras ended with fx
65-135 px off and 0.4-0.6 px RMS instead of 0.1 px."""
MODEL_TOLERANCE = 0.01
"""'auto' takes the simplest model whose leave-one-view-out RMS is within this fraction of the best one's."""


def zhang_covariance(corners_list, object_points_mm, K, dist, rvecs, tvecs, std) -> np.ndarray:
    """The covariance of Zhang's (fx, fy, cx, cy, dist...) at a solution of ``cv2.calibrateCamera*`` (its K,
    dist, per-view ``rvecs`` / ``tvecs`` of the views ``corners_list``), as OpenCV computes its standard
    deviations but whole: the Gauss-Newton normal matrix of every corner residual in the intrinsics and the views'
    board poses (``cv2.projectPoints``' Jacobian), the poses eliminated (Schur complement), inverted, times the
    residual variance ``sum r^2 / (2 n_corners - n_unknowns)``. The coefficients the distortion model fixes
    (``std`` 0, as OpenCV reports them) are not unknowns: their rows and columns are 0. ``(4 + len(dist))``
    square."""
    obj = np.asarray(object_points_mm, np.float64).reshape(-1, 3)
    dist = np.asarray(dist, np.float64).ravel()
    m = 4 + dist.size
    free = np.flatnonzero(np.asarray(std, np.float64).ravel()[:m] > 0)
    N_kk = np.zeros((m, m))
    S = np.zeros((m, m))  # sum over views of N_kv N_vv^-1 N_vk
    ss, n_res = 0.0, 0
    for uv, rv, tv in zip(corners_list, rvecs, tvecs, strict=True):
        proj, jac = cv2.projectPoints(obj, np.asarray(rv, np.float64), np.asarray(tv, np.float64), K, dist)
        r = proj.reshape(-1, 2) - np.asarray(uv, np.float64).reshape(-1, 2)
        ss += float(np.sum(r ** 2))
        n_res += r.size
        Jv, Jk = jac[:, 0:6], jac[:, 6:6 + m]  # (rvec, tvec) | (fx, fy, cx, cy, dist...)
        N_vk = Jv.T @ Jk
        N_kk += Jk.T @ Jk
        S += N_vk.T @ np.linalg.solve(Jv.T @ Jv, N_vk)
    sub = np.ix_(free, free)
    s2 = ss / max(n_res - free.size - 6 * len(corners_list), 1)
    cov = np.zeros((m, m))
    cov[sub] = s2 * np.linalg.inv((N_kk - S)[sub])
    return cov


def _zhang(corners_list, obj, W, H, names, name, flags, outlier_factor, outlier_min_px, min_views, drops):
    """calibrateCameraExtended with the worst-view drop loop: (keep, rms, K, dist, rvecs, std, per_view, cov)
    (``cov``: :func:`zhang_covariance`)."""
    keep = list(range(len(corners_list)))
    while True:
        if len(keep) < min_views:
            raise CalibrationError(f"camera {name!r}: only {len(keep)} usable board view(s), need {min_views} "
                                   f"for intrinsics" + (f" (dropped: {len(drops)})" if drops else ""))
        ips = [np.asarray(corners_list[i], np.float32).reshape(-1, 1, 2) for i in keep]
        try:
            rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
                [obj] * len(ips), ips, (W, H), None, None, flags=flags, criteria=ZHANG_CRITERIA)
        except cv2.error as exc:
            raise CalibrationError(f"camera {name!r}: OpenCV calibration failed: {exc.err}") from None
        per_view = per_view.ravel()
        med = float(np.median(per_view))
        worst = int(np.argmax(per_view))
        limit = max(outlier_factor * med, outlier_min_px)
        if per_view[worst] > limit and len(keep) > min_views:
            reason = f"reprojection RMS {per_view[worst]:.3f} px > {limit:.3f} px ({outlier_factor:g} x median)"
            log.info("camera %s: dropping view %s: %s", name, names[keep[worst]], reason)
            drops.append((names[keep[worst]], reason))
            keep.pop(worst)
            continue
        cov = zhang_covariance(ips, obj, K, dist, rvecs, tvecs, std_in.ravel())
        return keep, rms, K, dist, rvecs, std_in, per_view, cov


def leave_one_view_out_rms(corners_list, object_points_mm, image_size, flags: int = 0) -> np.ndarray:
    """Per view: the RMS (px) of its corners under intrinsics calibrated without it (its own board pose by
    PnP with those intrinsics fixed). (n_views,) float64."""
    obj = np.asarray(object_points_mm, np.float32).reshape(-1, 3)
    ips = [np.asarray(c, np.float32).reshape(-1, 1, 2) for c in corners_list]
    out = np.empty(len(ips))
    for i in range(len(ips)):
        rest = ips[:i] + ips[i + 1:]
        _, K, dist, _, _ = cv2.calibrateCamera([obj] * len(rest), rest, tuple(int(v) for v in image_size), None,
                                               None, flags=flags, criteria=ZHANG_CRITERIA)
        ok, rvec, tvec = cv2.solvePnP(obj, ips[i], K, dist)
        rvec, tvec = cv2.solvePnPRefineLM(obj, ips[i], K, dist, rvec, tvec)
        uv = cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(-1, 2)
        out[i] = float(np.sqrt(np.mean(np.sum((uv - ips[i].reshape(-1, 2)) ** 2, axis=1)))) if ok else np.inf
    return out


def choose_dist_model(corners_list, object_points_mm, image_size) -> tuple[str, dict]:
    """The distortion model by leave-one-view-out RMS: the simplest within MODEL_TOLERANCE of the best.
    Returns (model name, {model: held-out RMS px})."""
    loo = {}
    for m, fl in DIST_MODELS.items():
        try:
            e = leave_one_view_out_rms(corners_list, object_points_mm, image_size, fl)
            loo[m] = float(np.sqrt(np.mean(np.square(e))))
        except cv2.error:
            loo[m] = float("inf")
    best = min(loo.values())
    return next(m for m in DIST_MODELS if loo[m] <= best * (1 + MODEL_TOLERANCE)), loo


def calibrate_intrinsics(corners_list: list[np.ndarray], object_points_mm: np.ndarray, image_size: tuple,
                         *, names: list[str] | None = None, name: str = "camera", flags: int = 0,
                         outlier_factor: float = 3.0, outlier_min_px: float = 0.5,
                         min_views: int = MIN_VIEWS, dropped: tuple = (), dist_model: str | None = None
                         ) -> IntrinsicsResult:
    """Zhang calibration of one camera from detected board corners.

    Args:
        corners_list: per view (N, 2) float64 px detections, in the order of ``object_points_mm``.
        object_points_mm: (N, 3) float64 board corners in the board frame (z = 0), mm.
        image_size: (width, height) px.
        names: view names (default 'view0', ...), used in logs and the result.
        flags: ``cv2.calibrateCamera`` flags (default 0: k1, k2, p1, p2, k3, free aspect and centre), used when
            ``dist_model`` is None.
        outlier_factor, outlier_min_px: a view is dropped when its RMS exceeds both
            ``outlier_factor * median`` and ``outlier_min_px``; the worst such view goes first, then re-solve.
        min_views: fewest views to solve with.
        dropped: earlier drops (view, reason) to carry into the result.
        dist_model: None (``flags``), one of DIST_MODELS (forced), or 'auto': chosen by leave-one-view-out RMS
            on the views kept (:func:`choose_dist_model`), the choice and every model's figure in the result.
    Raises:
        CalibrationError naming ``name`` when fewer than ``min_views`` views remain or the model is unknown.
    """
    names = list(names) if names is not None else [f"view{i}" for i in range(len(corners_list))]
    obj = np.asarray(object_points_mm, np.float32).reshape(-1, 3)
    drops = list(dropped)
    W, H = int(image_size[0]), int(image_size[1])
    if dist_model is not None and dist_model != "auto" and dist_model not in DIST_MODELS:
        raise CalibrationError(f"camera {name!r}: distortion model must be auto or one of "
                               f"{', '.join(DIST_MODELS)}, got {dist_model!r}")
    fl = DIST_MODELS.get(dist_model, DIST_MODELS["k1k2p1p2k3"] if dist_model == "auto" else flags)
    keep, rms, K, dist, rvecs, std_in, per_view, cov_k = _zhang(corners_list, obj, W, H, names, name, fl,
                                                                outlier_factor, outlier_min_px, min_views, drops)
    loo = {}
    if dist_model == "auto":
        dist_model, loo = choose_dist_model([corners_list[i] for i in keep], obj, (W, H))
        log.info("camera %s: distortion model %s (leave-one-view-out RMS %s)", name, dist_model,
                 ", ".join(f"{m} {v:.4f}" for m, v in loo.items()))
        sub_names = [names[i] for i in keep]
        k2, rms, K, dist, rvecs, std_in, per_view, cov_k = _zhang([corners_list[i] for i in keep], obj, W, H, sub_names,
                                                           name, DIST_MODELS[dist_model], outlier_factor,
                                                           outlier_min_px, min_views, drops)
        keep = [keep[i] for i in k2]
    normals = np.array([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
    spread = float(np.degrees(np.arccos(np.clip(np.abs(normals @ normals.T), -1, 1))).max())
    if spread < MIN_TILT_SPREAD_DEG:
        raise CalibrationError(f"camera {name!r}: degenerate view set: all {len(keep)} board views are parallel "
                               f"(normals within {spread:.1f} deg); Zhang's method needs the board tilted "
                               f"differently (> {MIN_TILT_SPREAD_DEG:g} deg) across views")
    cov = coverage_fraction([np.asarray(corners_list[i]) for i in keep], W, H)
    if cov < LOW_COVERAGE:
        log.warning("camera %s: board corners cover only %.0f %% of the image; distortion near the borders is "
                    "poorly constrained, take views nearer the image edges", name, 100 * cov)
    camera = Camera(name=name, width=W, height=H, K=K, dist=dist.ravel())
    return IntrinsicsResult(camera=camera, rms_px=float(rms), views=tuple(names[i] for i in keep),
                            per_view_rms_px=per_view.astype(np.float64), dropped=tuple(drops),
                            std_intrinsics=std_in.ravel().astype(np.float64), coverage=cov,
                            dist_model=dist_model or "", model_loo_rms_px=loo, cov_intrinsics=cov_k)


def detect_in_images(paths: list[Path], cols: int, rows: int, *, detector: str = "auto",
                     progress: bool = True, label: str = "", bayer: str | None = None, cache=None
                     ) -> tuple[dict, list, tuple | None]:
    """Detect the board in each image (raw Bayer mosaics of pattern ``bayer`` demosaiced first), through the
    board detection cache ``cache`` (None: ``detection_cache.default_cache()``).

    Returns ``(corners_by_path, dropped, image_size)``: ``{str(path): (N, 2) float64}`` for images where the
    board was found, ``[(path, reason), ...]`` for the others, and the (width, height) of the first image.
    Raises InputError if two images differ in size.
    """
    from .detection_cache import default_cache

    cache = default_cache() if cache is None else cache
    found, dropped, size = {}, [], None
    for p in tqdm(paths, desc=f"detect {label}".strip(), disable=not progress or len(paths) < 2, leave=False):
        s, c = cache.detect(p, cols, rows, detector=detector, bayer=bayer)
        if size is None:
            size = s
        elif s != size:
            raise InputError(f"image is {s[0]}x{s[1]}, the others are {size[0]}x{size[1]}", p)
        if c is None:
            log.info("%s: board %dx%d not found, image dropped", p, cols, rows)
            dropped.append((str(p), f"board {cols}x{rows} not found"))
        else:
            found[str(p)] = c
    return found, dropped, size


def intrinsics_from_images(paths: list[str | Path], cols: int, rows: int, square_mm: float = 1.0, *,
                           name: str = "camera", detector: str = "auto", flags: int = 0,
                           progress: bool = True, dist_model: str | None = None,
                           bayer: str | None = None, cache=None) -> IntrinsicsResult:
    """Detect a cols x rows board in ``paths`` (``bayer``: the raw Bayer pattern of the images, demosaiced
    as calibrate reads a Bayer camera's photos) and calibrate. Raises CalibrationError naming ``name``."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise CalibrationError(f"camera {name!r}: no board images")
    found, dropped, size = detect_in_images(paths, cols, rows, detector=detector, progress=progress, label=name,
                                            bayer=bayer, cache=cache)
    keys = [str(p) for p in paths if str(p) in found]
    return calibrate_intrinsics([found[k] for k in keys], board_grid_mm(cols, rows, square_mm), size,
                                names=keys, name=name, flags=flags, dropped=tuple(dropped), dist_model=dist_model)


def list_images(folder: str | Path) -> list[Path]:
    """Image files directly in ``folder``, sorted by name."""
    from ..session import IMAGE_SUFFIXES

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder", folder)
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def read_intrinsics_json(path: str | Path, name: str) -> Camera:
    """Read an intrinsics JSON (``multilog intrinsics --json`` output, or any dict with width, height, K,
    dist; or a calibration-like file with ``cameras.<name>``) as the Camera ``name``. Raises InputError naming
    the file."""
    d = read_json(path)
    if isinstance(d, dict) and "K" not in d and isinstance(d.get("cameras"), dict):
        if name not in d["cameras"]:
            raise InputError(f"no camera {name!r} in its 'cameras'", path)
        d = d["cameras"][name]
    if not isinstance(d, dict):
        raise InputError("intrinsics JSON must be an object with width, height, K, dist", path)
    try:
        return Camera.from_dict(name, d)
    except MultilogError as exc:
        raise InputError(exc.message, path) from None
