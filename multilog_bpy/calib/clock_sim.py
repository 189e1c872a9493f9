"""Cheap simulated board views for the clock estimator (:mod:`.clock`): no images, only what PnP would see.

A board body moves in segments, waved (smooth rotations of tens of deg/s) or held still; a camera with a
free-running clock (arbitrary origin, offset, drift) captures it at chosen mocap instants and "sees" the
board's rotation ``R_cam_mocap @ R_mocap_marker(t) @ R_marker_corner0``, read from a random start corner of
the grid and disturbed by PnP-like rotation noise. For tests and ``benchmarks/clock.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..mocap.trajectory import Trajectory, trajectory_from_arrays
from ..transforms import T_from_euler
from .clock import symmetry_rotations


def board_motion(duration_s: float, *, rate_hz: float = 100.0, t0_s: float = 0.0, segment_s: float = 4.0,
                 moving: str = "mixed", seed: int = 0) -> Trajectory:
    """A board body's trajectory: segments of ``segment_s`` alternately waved and held still
    (``moving='mixed'``), always waved (``'waved'``) or still except short moves between poses (``'still'``).

    The rotation vector follows a sum of sinusoids of a warped time that advances only while moving, so a
    still segment keeps its pose exactly; speeds are ~20-60 deg/s while waved."""
    rng = np.random.default_rng(seed)
    t = t0_s + np.arange(int(round(duration_s * rate_hz)) + 1) / rate_hz
    u = (t - t0_s) / segment_s
    if moving == "waved":
        m = np.ones_like(t)
    elif moving == "mixed":
        m = (np.floor(u) % 2 == 0).astype(float)
    elif moving == "still":
        m = ((u % 1.0) < 0.25).astype(float)
    else:
        raise ValueError(f"moving must be mixed, waved or still, got {moving!r}")
    s = np.concatenate([[0.0], np.cumsum(0.5 * (m[1:] + m[:-1]) * np.diff(t))])
    freqs = rng.uniform(0.15, 0.6, (3, 3))
    amps = np.radians(rng.uniform(8.0, 20.0, (3, 3)))
    phases = rng.uniform(0, 2 * np.pi, (3, 3))
    rv = np.stack([(amps[a] * np.sin(2 * np.pi * freqs[a] * s[:, None] + phases[a])).sum(1) for a in range(3)], 1)
    q = (Rotation.from_euler("x", 180, degrees=True) * Rotation.from_rotvec(rv)).as_quat()
    p = np.stack([200 * np.sin(0.3 * s), 150 * np.cos(0.2 * s), 1200 + 100 * np.sin(0.25 * s)], 1)
    return trajectory_from_arrays("board", t, q, p)


@dataclass(frozen=True)
class ClockViews:
    """One camera's simulated board views: camera-clock times (N,), PnP rotations (N, 3, 3) and the true
    mocap instants (N,)."""

    t_cam_s: np.ndarray
    R_cam_board: np.ndarray
    t_mocap_true_s: np.ndarray


def true_t_cam(t_mocap_s, offset_s: float, drift_ppm: float, ref_s: float) -> np.ndarray:
    """Invert the clock model: the camera time whose mocap instant is ``t_mocap_s``."""
    k = drift_ppm * 1e-6
    return (np.asarray(t_mocap_s, np.float64) - offset_s + k * ref_s) / (1.0 + k)


def clock_views(traj: Trajectory, t_mocap_s, *, offset_s: float, drift_ppm: float, ref_s: float,
                noise_deg: float = 0.05, readings: int = 2, seed: int = 0) -> ClockViews:
    """Views of ``traj``'s board at mocap instants ``t_mocap_s`` by a camera whose clock has ``offset_s``,
    ``drift_ppm`` about ``ref_s`` (camera time). Each view is read from a random start corner."""
    rng = np.random.default_rng(seed)
    t_m = np.asarray(t_mocap_s, np.float64)
    R_cm = T_from_euler("xyz", rng.uniform(-np.pi, np.pi, 3))[:3, :3]
    R_mc = T_from_euler("xyz", np.radians(rng.uniform(-5, 5, 3)))[:3, :3]
    s = traj.sample(t_m)
    if not s.valid.all():
        raise ValueError("view instants outside the trajectory")
    sym = symmetry_rotations(readings)
    g = sym[rng.integers(0, len(sym), t_m.size)]
    noise = Rotation.from_rotvec(np.radians(noise_deg) * rng.normal(size=(t_m.size, 3))).as_matrix()
    R = R_cm @ s.T_mocap_body[:, :3, :3] @ R_mc @ g @ noise
    return ClockViews(true_t_cam(t_m, offset_s, drift_ppm, ref_s), R, t_m)
