"""A camera's clock from its recording frames (issue 13): moving tracked bodies' outlines against the photo.

In a recording frame the annotation puts a tracked body where the mocap had it at the frame's *estimated*
mocap instant; the photo shows it where it was at the *true* one. If the camera's clock is off by
``e(t_cam) = t_true - t_est``, the body's outline in the photo is displaced from the annotation by
``e * v`` to first order, with ``v`` (px/s) the outline's image velocity (from the mocap trajectory and the
calibration). The QA measures that displacement per instance (``shift_px``: the 2D translation of the
projected contour that fits the photo's edges best, :func:`multilog_bpy.dataset.qa.fit_shift`). With the
clock model's correction ``e(t) = d_offset_s + d_drift_ppm * 1e-6 * (t_cam - ref_s)`` the shifts of many
moving instances across the take give the offset and drift corrections by least squares::

    shift_i = b_body + v_i * (d_offset_s + d_drift_ppm * 1e-6 * (t_i - ref_s)) + noise

``b_body`` (2,) px per body and camera: a static misplacement of the body in the image (an extrinsic or a
marker-frame error, a mesh that is not quite the object) that is no clock error; it is an unknown of the fit
with the prior 0 +- :data:`BIAS_PRIOR_PX`: a body's still instances fix it, its changes of velocity tell it
from a clock error, and a body moving at one velocity all the time gives the clock only what the prior
allows. A still instance (``|v|`` below :data:`MIN_SPEED_PX_S`) gives no information on the clock (only on
its body's shift) and is counted as such. The fit is robust: Huber
weights (:data:`HUBER_K`) on each instance's whitened 2D residual, then the instances farther than
:data:`REJECT_SIGMA` are left out (an occluded or misfit outline) and the fit is made again. The shift's noise
is estimated from the residuals (its scale given by the inliers), so the 1-sigma is the data's own.

The fit is in information form (:class:`RecordingClock`: the normal equations of the two clock unknowns with
the bodies' shifts marginalised) so that it combines with the board's estimate by their covariances
(:func:`combine_with_board`): where the board pins the clock over the recording, the recording adds little;
where its views end far from the recording (the drift extrapolated), the recording pins it.

Pure numpy, no bpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MIN_SPEED_PX_S = 5.0
"""An instance whose outline moves slower than this (px/s) is still: at 2 ms it would move 0.01 px."""
HUBER_K = 2.0
"""Huber's threshold on an instance's whitened residual (the 2D norm in units of its sigma)."""
REJECT_SIGMA = 5.0
"""After the Huber fit, an instance whose whitened residual exceeds this is left out, and the fit is redone
(a 2D Gaussian residual exceeds 5 sigma with probability exp(-12.5), 4e-6)."""
MIN_INSTANCES = 4
"""Fewer moving, accepted instances than this on a camera: the recording gives no clock information there."""
SIGMA_PX_FLOOR = 0.05
"""The shift's noise (px, 1-sigma) is never taken below this, whatever the residuals say (sub-pixel edges)."""
BIAS_PRIOR_PX = 1.0
"""1-sigma (px) of the prior on a body's static shift in a camera (at 0): a body that moves at one velocity all
the time cannot tell its shift from a clock error, and with this prior it bounds how much of it the clock
may take (then the recording's information on the clock is about ``(v / BIAS_PRIOR_PX)^2``)."""
ITERATIONS = 20
"""Huber reweighting rounds (the solution stops moving well before)."""


@dataclass(frozen=True)
class ShiftSample:
    """One instance of a recording frame: the photo's displacement of the body's outline against the
    annotation and the outline's image velocity there.

    Attributes:
        body: the tracked body (instance name): its static misplacement ``b_body`` is its own unknown.
        t_cam_s: the image's camera time.
        shift_px: (2,) px, the QA's ``shift_px`` (where the photo's edges put the contour, minus the annotation).
        velocity_px_s: (2,) px/s, the outline's image velocity at the estimated instant.
        sigma_px: the shift's 1-sigma a priori (px, per axis): a relative weight; the fit scales it by the
            residuals.
    """

    body: str
    t_cam_s: float
    shift_px: tuple[float, float]
    velocity_px_s: tuple[float, float]
    sigma_px: float = 0.3


@dataclass(frozen=True)
class RecordingClock:
    """The recording's evidence on one camera's clock correction ``(d_offset_s, d_drift_ppm)``.

    Attributes:
        ref_s: the clock's reference instant (camera time) the drift is counted from.
        H: (2, 2) the information matrix of the correction (s^-2, ppm^-2, ...), the bodies' shifts marginalised,
            in units of the fitted noise; zeros where the recording gives nothing.
        g: (2,) the information vector: the recording alone says ``H @ x = g``.
        sigma_px: the shift's noise the residuals give (px, 1-sigma per axis; NaN where not estimated).
        n_used, n_still, n_rejected: instances used, still (no information), left out as outliers.
        informative: whether the recording pins the offset (at least MIN_INSTANCES moving instances).
        drift_informative: whether it pins the drift on its own too (moving instances spread in time).
        rejected: (body, t_cam_s, whitened residual) of each instance left out.
        reason: one line saying what the evidence rests on (or why there is none).
    """

    ref_s: float
    H: np.ndarray
    g: np.ndarray
    sigma_px: float
    n_used: int
    n_still: int
    n_rejected: int
    informative: bool
    drift_informative: bool
    reason: str
    rejected: tuple = field(default=())

    def alone(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The recording's own estimate ``(x (2,), covariance (2, 2))`` where it pins both unknowns, else None."""
        if not self.drift_informative:
            return None
        C = np.linalg.inv(self.H)
        return C @ self.g, C

    def offset_alone(self) -> tuple[float, float] | None:
        """The recording's own offset correction and its 1-sigma at zero drift correction, where it pins it."""
        if not self.informative or self.H[0, 0] <= 0:
            return None
        return float(self.g[0] / self.H[0, 0]), float(1.0 / np.sqrt(self.H[0, 0]))


def _design(samples: list[ShiftSample], ref_s: float):
    """Rows (2 per instance) of the clock columns ``(N*2, 2)``, the observations ``(N*2,)``, the body index per
    instance ``(N,)`` and the bodies."""
    bodies = sorted({s.body for s in samples})
    idx = np.array([bodies.index(s.body) for s in samples], np.int64)
    v = np.array([s.velocity_px_s for s in samples], np.float64).reshape(-1, 2)
    tau = np.array([s.t_cam_s - ref_s for s in samples], np.float64)
    A = np.stack([v, v * (1e-6 * tau)[:, None]], axis=2).reshape(-1, 2)    # d shift / d(offset s, drift ppm)
    y = np.array([s.shift_px for s in samples], np.float64).reshape(-1)
    return A, y, idx, bodies


def _solve(A, y, idx, n_bodies, w, prior_H=None, bias_prior_px: float = BIAS_PRIOR_PX, prior_x=None):
    """Weighted least squares of ``y = A x + b[idx]`` (row weights ``w``), each body's shift ``b`` (2,) with
    the prior 0 +- ``bias_prior_px``: the clock unknowns' normal equations with the bodies' shifts eliminated
    (Schur complement) ``(H, g)``, the solution ``x`` (with the prior ``prior_H`` centred at ``prior_x``, 0
    where None, added) and the residuals after the bodies' shifts."""
    N = len(idx)
    H = np.zeros((2, 2))
    g = np.zeros(2)
    Aw = A * w[:, None]
    row_body = np.repeat(idx, 2)
    axis = np.tile([0, 1], N)
    lam = 0.0 if not np.isfinite(bias_prior_px) else 1.0 / bias_prior_px ** 2
    groups = [(row_body == b) & (axis == ax) for b in range(n_bodies) for ax in (0, 1)]
    for sel in groups:
        W = float(w[sel].sum()) + lam
        cb = Aw[sel].sum(0)       # the cross term between the body's shift and the clock unknowns
        H += Aw[sel].T @ A[sel] - (np.outer(cb, cb) / W if W > 0 else 0.0)
        g += Aw[sel].T @ y[sel] - (cb * float((w[sel] * y[sel]).sum()) / W if W > 0 else 0.0)
    Ht = H + (prior_H if prior_H is not None else 0.0)
    gt = g + (prior_H @ prior_x if prior_H is not None and prior_x is not None else 0.0)
    x = np.linalg.lstsq(Ht, gt, rcond=None)[0] if np.linalg.matrix_rank(Ht) < 2 else np.linalg.solve(Ht, gt)
    r = y - A @ x
    for sel in groups:
        W = float(w[sel].sum()) + lam
        if W > 0:
            r[sel] -= float((w[sel] * r[sel]).sum()) / W
    return H, g, x, r


def fit_recording_clock(samples: list[ShiftSample], ref_s: float, *, prior_H: np.ndarray | None = None,
                        prior_x: np.ndarray | None = None, bias_prior_px: float = BIAS_PRIOR_PX) -> RecordingClock:
    """The recording's evidence on a camera's clock correction from its instances (module docstring).

    Every instance with a finite shift enters the fit: a still one tells its body's static shift only (which
    a moving instance of the same body then needs no more), a moving one the clock too. ``prior_H`` (2, 2):
    the board's information on the correction (its covariance's inverse), centred at ``prior_x`` (2,) (the
    board's estimate as a correction of the clock the shifts were measured at; 0 where None), used only while
    finding the outliers (a recording too weak to pin the drift alone is still checked against the board's
    drift); it is not in the returned ``H`` / ``g``, which are the recording's alone (:func:`combine_with_board`
    adds it).
    """
    ok = [s for s in samples if np.all(np.isfinite(s.shift_px)) and np.all(np.isfinite(s.velocity_px_s))]
    speed = np.array([np.hypot(*s.velocity_px_s) for s in ok], np.float64)
    still = speed < MIN_SPEED_PX_S
    n_still, n_moving = int(still.sum()), int((~still).sum())
    if n_moving < MIN_INSTANCES:
        why = (f"recording: {n_moving} moving instance(s) (< {MIN_INSTANCES}; {n_still} still, below "
               f"{MIN_SPEED_PX_S:g} px/s): no clock information")
        return RecordingClock(ref_s, np.zeros((2, 2)), np.zeros(2), float("nan"), 0, n_still, 0, False, False, why)
    A, y, idx, bodies = _design(ok, ref_s)
    sig0 = np.repeat(np.array([max(s.sigma_px, SIGMA_PX_FLOOR) for s in ok], np.float64), 2)
    keep = np.ones(len(ok), bool)
    scale = 1.0
    u = np.ones(len(ok))
    for _ in range(2):                   # Huber fit; then without the outliers it found
        u = np.ones(len(ok))
        for _ in range(ITERATIONS):
            w = np.repeat(u * keep, 2) / (scale * sig0) ** 2
            H, g, x, r = _solve(A, y, idx, len(bodies), w, prior_H, bias_prior_px, prior_x)
            z = np.hypot(*(r / sig0).reshape(-1, 2).T)          # whitened by the a-priori sigma
            k_in = keep & (u > 0)
            dof = 2 * int(k_in.sum()) - 2 - 2 * len({int(i) for i in idx[k_in]})
            if dof > 0:                  # the noise scale from the inliers (Huber-weighted)
                scale = max(float(np.sqrt((u[k_in] * z[k_in] ** 2).sum() / dof)),
                            SIGMA_PX_FLOOR / float(np.median(sig0)))
            zs = z / scale
            u_new = np.where(zs <= HUBER_K, 1.0, HUBER_K / np.maximum(zs, 1e-12))
            if np.allclose(u_new, u, atol=1e-6):
                break
            u = u_new
        out = keep & (z / scale > REJECT_SIGMA)
        if not out.any():
            break
        keep &= ~out
    w = np.repeat(u * keep, 2) / (scale * sig0) ** 2
    H, g, x, r = _solve(A, y, idx, len(bodies), w, None, bias_prior_px)
    rejected = tuple((ok[i].body, float(ok[i].t_cam_s), float(z[i] / scale)) for i in np.flatnonzero(~keep))
    used = keep & ~still
    n_used = int(used.sum())
    informative = bool(n_used >= MIN_INSTANCES and H[0, 0] > 0)
    ev = np.linalg.eigvalsh(H) if informative else np.zeros(2)
    drift_informative = bool(informative and ev[0] > 1e-12 * max(ev[1], 1e-300) and np.linalg.cond(H) < 1e12)
    t = np.array([s.t_cam_s for s, k in zip(ok, used, strict=True) if k])
    sigma_px = float(scale * np.median(sig0))
    why = (f"recording: {n_used} moving instances of {len({s.body for s, k in zip(ok, used, strict=True) if k})}"
           f" bodies over {float(t.max() - t.min()) if t.size else 0.0:.0f} s (outline shift vs image velocity; "
           f"shift noise {sigma_px:.2f} px), {n_still} still, {len(rejected)} rejected as outliers")
    if not informative:
        why += ": no clock information"
    return RecordingClock(ref_s, H, g, sigma_px, n_used, n_still, len(rejected), informative,
                          drift_informative, why, rejected)


@dataclass(frozen=True)
class CombinedClock:
    """The board's clock correction combined with the recording's (:func:`combine_with_board`): the
    correction to add to the board's ``(offset_s, drift_ppm)``, its covariance and the evidence used."""

    d_offset_s: float
    d_drift_ppm: float
    cov: np.ndarray
    evidence: str          # "board" or "board+recording"

    @property
    def sigma_offset_s(self) -> float:
        return float(np.sqrt(self.cov[0, 0]))

    @property
    def sigma_drift_ppm(self) -> float:
        return float(np.sqrt(self.cov[1, 1]))

    @property
    def corr(self) -> float:
        return float(self.cov[0, 1] / np.sqrt(self.cov[0, 0] * self.cov[1, 1]))


def board_covariance(sigma_offset_s: float, sigma_drift_ppm: float, corr: float) -> np.ndarray:
    """The board's (2, 2) covariance of (offset s, drift ppm) from its 1-sigma and their correlation."""
    return np.array([[sigma_offset_s ** 2, corr * sigma_offset_s * sigma_drift_ppm],
                     [corr * sigma_offset_s * sigma_drift_ppm, sigma_drift_ppm ** 2]])


def combine_with_board(board_cov: np.ndarray, rec: RecordingClock, at=(0.0, 0.0)) -> CombinedClock:
    """The board's estimate (correction 0, covariance ``board_cov`` (2, 2): offset s, drift ppm) and the
    recording's evidence ``rec`` combined by their information: where the recording gives none, the board's
    estimate unchanged (evidence "board"). ``at`` (2,): the correction of the board's clock that the
    recording's shifts were measured at (``rec`` says ``H (x - at) = g`` of the correction ``x``)."""
    C = np.asarray(board_cov, np.float64)
    if not rec.informative:
        return CombinedClock(0.0, 0.0, C, "board")
    I_b = np.linalg.inv(C)
    cov = np.linalg.inv(I_b + rec.H)
    x = cov @ (rec.g + rec.H @ np.asarray(at, np.float64))
    return CombinedClock(float(x[0]), float(x[1]), cov, "board+recording")
