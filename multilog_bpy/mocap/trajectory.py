"""One rigid body's trajectory in the mocap world frame, and poses at any instant.

A :class:`Trajectory` holds the samples as the mocap system delivered them (converted once, at import, to
our Z-up world and to mm); :meth:`Trajectory.sample` gives the pose at arbitrary ``t_mocap_s``: linear in
position and SLERP in rotation between the two valid neighbours, never extrapolated past the first or last
valid sample and never interpolated across a gap longer than ``max_gap_s``. Every invalid answer carries its
reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from ..transforms import transform_points

DEFAULT_MAX_GAP_S = 0.05
"""Longest gap (s) between two valid samples that :meth:`Trajectory.sample` interpolates across."""

TIME_EPS_S = 1e-9
"""A query this close (s) to a valid sample takes that sample (absorbs float noise at the ends)."""

C_ZUP_FROM_YUP = np.array([[1.0, 0.0, 0.0, 0.0],
                           [0.0, 0.0, -1.0, 0.0],
                           [0.0, 1.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 1.0]])
"""``C = T_zup_yup``: our Z-up world from a Y-up export's world, ``p_zup = C p_yup = (x, -z, y)``.
Applied to the world only: ``T_mocap_marker = C @ T_yup_marker`` (the marker frame itself is kept)."""


@dataclass(frozen=True, eq=False)
class PoseSamples:
    """Poses of one tracked body's marker frame at requested instants.

    Attributes:
        T_mocap_marker: (M, 4, 4) float64, mm: the marker frame (the rigid body the mocap tracks) in our
            Z-up world; NaN where invalid.
        valid: (M,) bool.
        reasons: M entries, ``None`` where valid, else why not: "before start", "after end",
            "gap of 0.120 s > 0.050 s", "lost tracking", "no valid sample".
    """

    T_mocap_marker: np.ndarray
    valid: np.ndarray
    reasons: tuple

    @property
    def T_mocap_body(self) -> np.ndarray:
        """The old name of :attr:`T_mocap_marker` (read by ``calib/`` until it is renamed there)."""
        return self.T_mocap_marker


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One rigid body's samples.

    Attributes:
        body: rigid-body name as the export spells it (the tracked thing; its frame is the *marker* frame).
        t_mocap_s: (N,) float64 s on the mocap clock, strictly increasing.
        T_mocap_marker: (N, 4, 4) float64, mm: the marker frame in our Z-up world; NaN rows where invalid.
        valid: (N,) bool; lost tracking is False (never zeros).
        source: the file it came from ("" if built in memory).
    """

    body: str
    t_mocap_s: np.ndarray
    T_mocap_marker: np.ndarray
    valid: np.ndarray
    source: str = ""

    @property
    def T_mocap_body(self) -> np.ndarray:
        """The old name of :attr:`T_mocap_marker` (read by ``calib/`` until it is renamed there)."""
        return self.T_mocap_marker

    def __post_init__(self):
        t = np.asarray(self.t_mocap_s, dtype=np.float64)
        T = np.asarray(self.T_mocap_marker, dtype=np.float64)
        v = np.asarray(self.valid, dtype=bool)
        where = f"trajectory {self.body!r}"
        if t.ndim != 1 or T.shape != (t.size, 4, 4) or v.shape != t.shape:
            raise InputError(f"{where}: shapes do not match: t {t.shape}, T {T.shape}, valid {v.shape}",
                             self.source or None)
        if not np.all(np.isfinite(t)):
            raise InputError(f"{where}: non-finite time stamps", self.source or None)
        if t.size > 1 and np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise InputError(f"{where}: time stamps not strictly increasing at sample {i + 1} "
                             f"({t[i]:.6f} s then {t[i + 1]:.6f} s)", self.source or None)
        finite = np.isfinite(T.reshape(-1, 16)).all(axis=1)
        if np.any(v & ~finite):
            raise InputError(f"{where}: a valid sample has non-finite entries", self.source or None)
        if not np.isnan(T[~v]).all():  # invalid samples hold NaN, never numbers (copy only if needed)
            T = T.copy()
            T[~v] = np.nan
        object.__setattr__(self, "t_mocap_s", t)
        object.__setattr__(self, "T_mocap_marker", T)
        object.__setattr__(self, "valid", v)

    def __len__(self) -> int:
        return int(self.t_mocap_s.size)

    # -- summaries ----------------------------------------------------------------------------------------
    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample (valid or not), s."""
        return float(self.t_mocap_s[-1] - self.t_mocap_s[0]) if len(self) else 0.0

    @property
    def rate_hz(self) -> float:
        """Sample rate (Hz): 1 / the mean of the time steps within 1 % of the median step (robust to
        dropped frames, and averaging out time stamps rounded to a few decimals); 0 with < 2 samples."""
        if len(self) < 2:
            return 0.0
        d = np.diff(self.t_mocap_s)
        med = np.median(d)
        return float(1.0 / d[np.abs(d - med) <= 0.01 * med].mean())

    @property
    def longest_gap_s(self) -> float:
        """Longest time between two consecutive valid samples, s (the duration if fewer than 2 are
        valid); a fully tracked trajectory gives its sample period."""
        tv = self.t_mocap_s[self.valid]
        if tv.size < 2:
            return self.duration_s
        return float(np.diff(tv).max())

    # -- sampling -----------------------------------------------------------------------------------------
    @cached_property
    def _valid_index(self) -> np.ndarray:
        return np.flatnonzero(self.valid)

    @cached_property
    def _valid_times(self) -> np.ndarray:
        return self.t_mocap_s[self._valid_index]

    @cached_property
    def _valid_quat_xyzw(self) -> np.ndarray:
        """(V, 4) unit quaternions of the valid samples (computed once, on first use)."""
        if self._valid_index.size == 0:
            return np.zeros((0, 4))
        return Rotation.from_matrix(self.T_mocap_marker[self._valid_index, :3, :3]).as_quat()

    def sample(self, t_mocap_s, max_gap_s: float = DEFAULT_MAX_GAP_S) -> PoseSamples:
        """Poses at ``t_mocap_s: (M,) float64 s`` (a scalar gives M = 1).

        Position is linear and rotation SLERP between the two valid neighbours; a query on a valid sample
        (within 1 ns) takes it. No extrapolation: before the first / after the last valid sample the answer
        is invalid, as it is inside a gap between valid neighbours longer than ``max_gap_s``.
        """
        q_t = np.atleast_1d(np.asarray(t_mocap_s, dtype=np.float64))
        if q_t.ndim != 1:
            raise InputError(f"sample times must be 1-D, got shape {q_t.shape}")
        M = q_t.size
        out = np.full((M, 4, 4), np.nan)
        ok = np.zeros(M, dtype=bool)
        reasons: list = [None] * M
        idx_valid = self._valid_index
        tv = self._valid_times
        finite = np.isfinite(q_t)
        if tv.size == 0:
            for m in range(M):
                reasons[m] = "no valid sample" if finite[m] else "time is not finite"
            return PoseSamples(out, ok, tuple(reasons))

        # Index of the right neighbour among valid samples: tv[j-1] <= t < tv[j].
        qc = np.where(finite, q_t, tv[0] - 1.0)
        j = np.searchsorted(tv, qc, side="right")
        jl = np.clip(j - 1, 0, tv.size - 1)
        jr = np.clip(j, 0, tv.size - 1)
        on_left = np.abs(qc - tv[jl]) <= TIME_EPS_S
        on_right = np.abs(qc - tv[jr]) <= TIME_EPS_S
        exact = finite & (on_left | on_right)
        exact_idx = np.where(on_left, jl, jr)
        inside = finite & ~exact & (j > 0) & (j < tv.size)
        gap = np.where(inside, tv[jr] - tv[jl], 0.0)
        interp = inside & (gap <= max_gap_s + TIME_EPS_S)

        # Exact hits.
        out[exact] = self.T_mocap_marker[idx_valid[exact_idx[exact]]]
        ok[exact] = True

        # Interpolated.
        if np.any(interp):
            ja, jb = jl[interp], jr[interp]
            u = (qc[interp] - tv[ja]) / (tv[jb] - tv[ja])
            quats = self._valid_quat_xyzw
            q = slerp_quat_xyzw(quats[ja], quats[jb], u)
            p0 = self.T_mocap_marker[idx_valid[ja], :3, 3]
            p1 = self.T_mocap_marker[idx_valid[jb], :3, 3]
            Ti = np.zeros((u.size, 4, 4))
            Ti[:, :3, :3] = Rotation.from_quat(q).as_matrix()
            Ti[:, :3, 3] = (1.0 - u)[:, None] * p0 + u[:, None] * p1
            Ti[:, 3, 3] = 1.0
            out[interp] = Ti
            ok[interp] = True

        # Reasons for everything else.
        t_first, t_last = self.t_mocap_s[0], self.t_mocap_s[-1]
        for m in np.flatnonzero(~ok):
            t = q_t[m]
            if not finite[m]:
                reasons[m] = "time is not finite"
            elif t < t_first - TIME_EPS_S:
                reasons[m] = "before start"
            elif t > t_last + TIME_EPS_S:
                reasons[m] = "after end"
            elif j[m] == 0 or j[m] == tv.size:
                reasons[m] = "lost tracking"
            else:
                lost = idx_valid[jr[m]] - idx_valid[jl[m]] > 1
                reasons[m] = (f"gap of {gap[m]:.3f} s > {max_gap_s:.3f} s"
                              + (" (lost tracking)" if lost else ""))
        return PoseSamples(out, ok, tuple(reasons))


def slerp_quat_xyzw(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """SLERP of unit quaternions ``q0, q1: (K, 4)`` (x, y, z, w) at ``u: (K,)``, shorter arc; (K, 4)."""
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def trajectory_from_arrays(body: str, t_mocap_s, quat_xyzw, t_mm, valid=None, *, source: str = "",
                           T_world_fix: np.ndarray | None = None) -> Trajectory:
    """Build a :class:`Trajectory` from ``t_mocap_s (N,)``, ``quat_xyzw (N, 4)`` and ``t_mm (N, 3)``
    (both in the export's world), optionally mapping the world by ``T_world_fix (4, 4)`` (e.g.
    :data:`C_ZUP_FROM_YUP`) as ``T_mocap_marker = T_world_fix @ T_export_marker``.

    ``valid (N,)`` defaults to "all entries finite"; invalid rows may hold anything (NaN).
    Quaternions are normalised; callers must reject zero-norm ones first (with the file's row).
    """
    t = np.asarray(t_mocap_s, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1, 4)
    p = np.asarray(t_mm, dtype=np.float64).reshape(-1, 3)
    if valid is None:
        valid = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(p), axis=1)
    valid = np.asarray(valid, dtype=bool)
    # Whole-array work (no gather/scatter of the valid rows): invalid rows get the identity, then NaN.
    qq = np.where(valid[:, None], q, np.array([0.0, 0.0, 0.0, 1.0]))
    qq = qq / np.linalg.norm(qq, axis=1, keepdims=True)
    R = Rotation.from_quat(qq).as_matrix()
    pp = p
    if T_world_fix is not None:
        F = np.asarray(T_world_fix, dtype=np.float64)
        R = F[:3, :3] @ R
        pp = transform_points(F, p)
    T = np.empty((t.size, 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = pp
    T[:, 3, :3] = 0.0
    T[:, 3, 3] = 1.0
    if not valid.all():
        T[~valid] = np.nan
    return Trajectory(body=body, t_mocap_s=t, T_mocap_marker=T, valid=valid, source=source)
