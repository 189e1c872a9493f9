"""Convex-hull vertices with the fallback for flat or degenerate point sets."""

from __future__ import annotations

import numpy as np


def hull_vertices(points: np.ndarray, min_points: int = 4) -> np.ndarray:
    """The vertices of the convex hull of ``points (N, 3)`` (a subset, in scipy's order); all points when
    there are fewer than ``min_points`` or the set is flat/degenerate (qhull fails): their projections and
    distances bound the same things, only slower."""
    v = np.asarray(points)
    if len(v) >= min_points:
        try:
            from scipy.spatial import ConvexHull

            return v[ConvexHull(v).vertices]
        except Exception:  # flat or degenerate: all points
            pass
    return v
