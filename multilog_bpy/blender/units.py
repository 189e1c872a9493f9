"""The mm <-> m boundary: core transforms (4x4, mm) to Blender matrices (metres) and back."""

from __future__ import annotations

import mathutils
import numpy as np

MM_PER_M = 1000.0


def matrix_from_T_mm(T_mm) -> mathutils.Matrix:
    """A Blender ``Matrix`` (metres) from a rigid 4x4 transform in mm."""
    T = np.array(T_mm, dtype=np.float64)
    T[:3, 3] /= MM_PER_M
    return mathutils.Matrix(T.tolist())


def T_mm_from_matrix(matrix) -> np.ndarray:
    """A 4x4 float64 transform in mm from a Blender ``Matrix`` (metres)."""
    T = np.array([list(row) for row in matrix], dtype=np.float64)
    T[:3, 3] *= MM_PER_M
    return T
