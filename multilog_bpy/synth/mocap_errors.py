"""Realistic tracked-pose errors of the board (options in :class:`.spec.MocapSpec`).

Besides the white per-sample noise of :func:`.motion.mocap_samples`, a real mocap system reports a board
held still with an error that stays constant while it is held: the markers are re-seen slightly differently
each time the board stops (a per-capture bias), now and then one capture is far off (a marker swapped or
half occluded: an outlier capture), and its rotation and translation errors are correlated (the rigid
body's pose is fitted to a marker cluster: a rotation error about the cluster's centre moves the body's
origin by ``w x (origin - centre)``). The latency (samples showing the pose of ``t - latency_s``) is applied
where the true poses are sampled (``studio._write_mocap``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..transforms import make_T


def capture_errors(n_captures: int, rng: np.random.Generator, *, bias_mm: float, bias_deg: float,
                   outliers: int = 0, outlier_mm: float = 4.0, outlier_deg: float = 0.4,
                   cluster_centre_mm=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(n_captures, 4, 4) error transforms ``E`` in the marker frame: reported = true @ E.

    Rotation vector w ~ N(0, bias_deg) per axis about the marker cluster's centre c (marker frame), plus a
    translation N(0, bias_mm) per axis: ``E = [R(w) | c - R(w) c + v]``. ``outliers`` captures (drawn at
    random) use ``outlier_mm`` / ``outlier_deg`` instead.
    """
    c = np.asarray(cluster_centre_mm, np.float64)
    sd_mm = np.full(n_captures, float(bias_mm))
    sd_deg = np.full(n_captures, float(bias_deg))
    if outliers > 0 and n_captures:
        idx = rng.choice(n_captures, size=min(int(outliers), n_captures), replace=False)
        sd_mm[idx], sd_deg[idx] = outlier_mm, outlier_deg
    out = np.empty((n_captures, 4, 4))
    for k in range(n_captures):
        R = Rotation.from_rotvec(rng.normal(0.0, np.radians(sd_deg[k]), 3)).as_matrix()
        out[k] = make_T(R, c - R @ c + rng.normal(0.0, sd_mm[k], 3))
    return out


def apply_hold_errors(t_s: np.ndarray, T_samples: np.ndarray, capture_t_s: np.ndarray, hold_s: float,
                      E: np.ndarray) -> np.ndarray:
    """Samples (N, 4, 4) with capture k's error ``E[k]`` applied (right-multiplied) while the board is held
    for it (``|t - capture_t_s[k]| <= hold_s / 2``); samples outside every hold are returned unchanged."""
    out = np.array(T_samples, dtype=np.float64, copy=True)
    t = np.asarray(t_s, np.float64)
    for k, tc in enumerate(np.asarray(capture_t_s, np.float64)):
        m = np.abs(t - tc) <= hold_s / 2
        out[m] = out[m] @ E[k]
    return out


def board_hold_errors(t_s: np.ndarray, T_samples: np.ndarray, board_motion, spec, mocap,
                      rng: np.random.Generator) -> np.ndarray:
    """The studio's board samples with the per-capture errors of ``mocap`` (a MocapSpec) applied while each
    capture is held; the marker cluster's centre is taken at the sheet's centre (``spec`` a
    BoardStudioSpec). Unchanged when ``capture_bias_*`` and ``outlier_captures`` are all 0."""
    if not (mocap.capture_bias_mm or mocap.capture_bias_deg or mocap.outlier_captures):
        return T_samples
    E = capture_errors(len(board_motion.capture_t_s), rng, bias_mm=mocap.capture_bias_mm,
                       bias_deg=mocap.capture_bias_deg, outliers=mocap.outlier_captures,
                       outlier_mm=mocap.outlier_mm, outlier_deg=mocap.outlier_deg,
                       cluster_centre_mm=(spec.width_mm / 2, spec.height_mm / 2, 0.0))
    return apply_hold_errors(t_s, T_samples, board_motion.capture_t_s, board_motion.hold_s, E)
