"""OpenCV's lens-distortion model on normalised coordinates, and the radius where it folds back.

The model (``cv2.projectPoints`` with ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``)::

    r2 = x^2 + y^2,  radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2),  yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

Beyond the *fold-back radius* the radial polynomial ``r radial(r)`` decreases: points far outside the field
of view would land inside the image. Rasterisers skip (``raster.select_faces``) or clamp
(``tuning.silhouette.project_clamped``) there. Thin-prism / tilt terms (more than 8 coefficients) are left to
OpenCV (``Camera.project``).
"""

from __future__ import annotations

import numpy as np


def _coefficients(dist: np.ndarray) -> np.ndarray:
    d = np.zeros(8)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    d[:min(8, dist.size)] = dist[:8]
    return d


def distort_normalised(dist: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's distortion of normalised coordinates ``x = X / Z``, ``y = Y / Z`` (arrays of one shape)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(dist)
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy = x * y
    xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy
    return xd, yd


def fold_back_radius(dist: np.ndarray, r_max: float, n: int = 20001) -> float:
    """The first normalised radius in ``[0, r_max]`` (sampled at ``n`` points) where the distorted radius
    ``r radial(r)`` stops increasing; ``inf`` when it increases over the whole range."""
    k1, k2, _, _, k3, k4, k5, k6 = _coefficients(dist)
    r = np.linspace(0.0, r_max, n)
    r2 = r * r
    rd = r * (1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3) / (1 + k4 * r2 + k5 * r2 ** 2 + k6 * r2 ** 3)
    bad = np.flatnonzero(np.diff(rd) <= 0)
    return float(r[bad[0]]) if bad.size else float("inf")
