"""A camera's clock (offset and drift) from the recording itself, with no prior.

The clock model is ``mocap.sync.image_t_mocap_s``::

    t_mocap_s = t_cam_s + clock_offset_s + clock_drift_ppm * 1e-6 * (t_cam_s - clock_ref_s)

Evidence that does not depend on the unknown extrinsics ``T_mocap_cam`` nor on the board offset
``T_marker_corner0``: the rotation angle between two board poses. The camera sees
``R_cam_corner(t) = R_cam_mocap @ R_mocap_marker(t) @ R_marker_corner``, so
``R_cam_corner(t_i)^T @ R_cam_corner(t_j)`` is a conjugate of ``R_mocap_marker(t_i)^T @ R_mocap_marker(t_j)``
and has the same rotation angle. A detection read from another start corner of a symmetric grid turns the
camera's pose about the board normal by 180 deg (90 deg for a square grid); the angle of a pair is compared
with every such reading and the closest is taken.

1. Coarse (:func:`coarse_offsets`): every offset that puts the images inside the mocap take, on the mocap's
   own sample grid (nearest sample), scored by a truncated sum of squared angle differences over the pairs.
   Whatever the camera clock's origin (epoch seconds, seconds since boot), the search covers it.
2. The answer must be unique: a second, separate minimum scoring nearly as well (captures of a board held
   still in only a few poses, too few captures), or a flat basin wider than :data:`MAX_BASIN_S` (the board
   still over every capture), refuses the camera with one line saying why and what would fix it.
3. Fine (:func:`estimate_clock`): offset and drift by robust least squares on the same angles with the
   mocap interpolated (SLERP), their 1-sigma from the Jacobian (inflated by pairs / views, as the pairs
   share views); the drift is kept at 0 (and said so) where
   the captures cannot pin it.

Uses: ``multilog calibrate`` (per camera, before the board poses are sampled), and any pair of pose
streams on two clocks (``benchmarks/clock_real.py`` on a real Vicon stream and a camera's target poses).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..errors import CalibrationError
from ..mocap.sync import image_t_mocap_s

COARSE_SIGMA_DEG = 1.0
"""Angle difference (deg) of one pair that counts as one unit of the coarse score (nearest-sample times)."""
COARSE_CAP = 9.0
"""A pair contributes at most this much to the coarse score (a wrong pair never dominates)."""
MIN_MARGIN = 6.0
"""A second minimum must score at least this much worse than the best (in coarse units) to be excluded."""
MAX_BASIN_S = 0.05
"""Widest interval (s) of offsets scoring as well as the best (within 1 unit) still taken as one answer."""
SEPARATE_S = 0.25
"""Minima closer than this (s) are one minimum."""
MAX_PAIR_LAG = 30
"""Pairs of each view with its next MAX_PAIR_LAG views (all pairs for small capture sets)."""
FINE_SCALE_DEG = 0.2
"""Soft-L1 scale (deg) of the fine fit."""
FD_STEP_MS = 0.05
"""Finite-difference step (ms) of the fine fit's Jacobian."""
MAX_DRIFT_SIGMA_PPM = 20.0
"""The drift is solved only where its 1-sigma would be below this; otherwise it is kept at 0."""
DRIFT_BOUND_PPM = 100.0
"""The largest drift assumed where the captures cannot pin it (quartz clocks differ by 20-100 ppm): with the
drift kept at 0, :func:`instant_uncertainty_s` grows by this much per second away from the captures."""


class ClockError(CalibrationError):
    """The clock of a camera cannot be established from its captures (the message says why and the fix)."""


@dataclass(frozen=True)
class ClockFit:
    """A fitted clock model: ``offset_s``, ``drift_ppm``, ``ref_s``, their 1-sigma and whether the drift was
    solved (see :class:`ClockEstimate`, :class:`MotionClock`)."""

    offset_s: float
    drift_ppm: float
    ref_s: float
    sigma_offset_s: float
    sigma_drift_ppm: float
    drift_solved: bool


@dataclass(frozen=True)
class ClockEstimate(ClockFit):
    """One camera's clock.

    Attributes:
        offset_s, drift_ppm, ref_s: the clock model's parameters (``ref_s`` = the first image's t_cam_s).
        sigma_offset_s, sigma_drift_ppm: 1-sigma (drift sigma NaN when the drift was not solved).
        drift_solved: False when the captures could not pin the drift (kept at 0).
        n_views, n_pairs: board poses and pairs of them used.
        rms_deg: RMS angle difference of the pairs at the solution (after the robust fit).
        runner_up_s: the best offset of the next separate minimum of the coarse search (None if none).
        margin: its coarse score minus the best's (coarse units).
        evidence: one line saying what the estimate rests on.
        t_mean_s: the mean camera time of the views (where a drift-0 offset is right).
        offset_drift_corr: the correlation of the offset's and the drift's errors where known (the joint
            solve's covariance), else 0.
    """

    n_views: int
    n_pairs: int
    rms_deg: float
    runner_up_s: float | None
    margin: float
    evidence: str
    t_mean_s: float = float("nan")
    offset_drift_corr: float = 0.0

    def to_dict(self) -> dict:
        def f(x):
            return None if x is None or not np.isfinite(x) else float(x)
        return {"offset_s": float(self.offset_s), "drift_ppm": float(self.drift_ppm), "ref_s": float(self.ref_s),
                "sigma_offset_s": f(self.sigma_offset_s), "sigma_drift_ppm": f(self.sigma_drift_ppm),
                "drift_solved": bool(self.drift_solved), "n_views": int(self.n_views),
                "n_pairs": int(self.n_pairs), "rms_deg": f(self.rms_deg), "runner_up_s": f(self.runner_up_s),
                "margin": f(self.margin), "evidence": self.evidence, "t_mean_s": f(self.t_mean_s),
                "offset_drift_corr": float(self.offset_drift_corr)}


def instant_uncertainty_s(est: ClockEstimate, t_cam_s) -> np.ndarray:
    """How far off the estimate's mocap instants of camera times ``t_cam_s`` may be (s, (N,)): with the drift
    solved, the 1-sigma ``sqrt(so^2 + 2 rho so d + d^2)``, ``d = sigma_drift * (t - ref)``, with ``rho`` the
    estimate's ``offset_drift_corr`` (0 where not known); with the drift kept at 0, the offset's 1-sigma
    combined with :data:`DRIFT_BOUND_PPM` times the time from the views' mean (the drift cannot be told from
    the captures, so only its bound is known)."""
    t = np.asarray(t_cam_s, np.float64)
    if est.drift_solved and np.isfinite(est.sigma_drift_ppm):
        d = est.sigma_drift_ppm * 1e-6 * (t - est.ref_s)
        rho = float(getattr(est, "offset_drift_corr", 0.0) or 0.0)
        so = est.sigma_offset_s
        return np.sqrt(np.maximum(so * so + 2.0 * rho * so * d + d * d, 0.0))
    else:
        t0 = est.t_mean_s if np.isfinite(est.t_mean_s) else est.ref_s
        d = DRIFT_BOUND_PPM * 1e-6 * (t - t0)
    return np.hypot(est.sigma_offset_s, d)


def symmetry_rotations(readings: int) -> np.ndarray:
    """Rotations about the board normal (z of corner0) between the ``readings`` readings of a grid (2 for a
    chessboard, 4 for a square one, 1 for an unambiguous target): (readings, 3, 3)."""
    return Rotation.from_euler("z", (np.arange(readings) * 2 * np.pi / readings)[:, None]).as_matrix()


def pair_indices(n: int, max_lag: int = MAX_PAIR_LAG) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j), i < j <= i + max_lag, of n views in time order."""
    ii, jj = [], []
    for lag in range(1, min(n - 1, max_lag) + 1):
        ii.append(np.arange(n - lag))
        jj.append(np.arange(lag, n))
    if not ii:
        return np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(ii), np.concatenate(jj)


def _angle_deg(tr: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def camera_pair_angles(R_cam_board: np.ndarray, i: np.ndarray, j: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Angles (P, G) deg of ``R_i^T R_j g`` for every pair and every symmetry ``g``."""
    rel = np.einsum("pki,pkj->pij", R_cam_board[i], R_cam_board[j])  # R_i^T R_j
    return _angle_deg(np.einsum("pij,gji->pg", rel, sym))


def _pair_cost(a_cam: np.ndarray, a_moc: np.ndarray, sigma_deg: float) -> np.ndarray:
    """Per pair, the squared difference to the closest symmetric reading, in sigma units (truncated)."""
    d = np.abs(a_cam[..., 0] - a_moc)
    for g in range(1, a_cam.shape[-1]):  # (a loop over the few readings: a reduce over a short last axis is slow)
        np.minimum(d, np.abs(a_cam[..., g] - a_moc), out=d)
    d /= sigma_deg
    d *= d
    return np.minimum(d, COARSE_CAP, out=d)


def coarse_offsets(t_cam_s: np.ndarray, R_cam_board: np.ndarray, t_mocap_s: np.ndarray, R_mocap: np.ndarray,
                   sym: np.ndarray, max_lag: int = MAX_PAIR_LAG) -> tuple[np.ndarray, np.ndarray]:
    """Score every candidate offset (on the mocap sample grid) that puts all views inside the take.

    Args:
        t_cam_s: (N,) camera times of the views, sorted.
        R_cam_board: (N, 3, 3) board rotations seen by PnP.
        t_mocap_s: (M,) valid mocap sample times (sorted); R_mocap: (M, 3, 3) the board body's rotations.
    Returns:
        (offsets (K,) s, scores (K,)) where score = sum over pairs of the truncated squared angle difference.
    """
    t = np.asarray(t_cam_s, np.float64)
    tm = np.asarray(t_mocap_s, np.float64)
    step = float(np.median(np.diff(tm)))
    lo, hi = tm[0], tm[-1] - (t[-1] - t[0])  # the first view's mocap instant
    if hi < lo:
        return np.zeros(0), np.zeros(0)
    rel = np.arange(lo, hi + 0.5 * step, step)  # t_mocap of the first view
    i, j = pair_indices(t.size, max_lag)
    a_cam = camera_pair_angles(R_cam_board, i, j, sym)
    tau = t - t[0]
    scores = np.zeros(rel.size)
    # the pairs' mocap angles from the samples' quaternions: trace(Ri^T Rj) = 4 (qi . qj)^2 - 1; per lag (the
    # pairs of pair_indices, lag by lag) two slices of the views' samples, per block of candidate offsets
    q_m = Rotation.from_matrix(np.asarray(R_mocap, np.float64)).as_quat()
    lag_start = np.concatenate([[0], np.cumsum([t.size - lag for lag in range(1, min(t.size - 1, max_lag) + 1)])])
    block = max(1, int(2e6 // max(1, t.size)))
    for b0 in range(0, rel.size, block):
        r = rel[b0:b0 + block]
        Q = np.empty((t.size, r.size, 4))
        for v in range(t.size):
            q = r + tau[v]
            k = np.clip(np.searchsorted(tm, q), 1, tm.size - 1)
            Q[v] = q_m[np.where(np.abs(tm[k - 1] - q) <= np.abs(tm[k] - q), k - 1, k)]
        for lag in range(1, lag_start.size):
            d = np.einsum("vkc,vkc->vk", Q[:-lag], Q[lag:])
            a = a_cam[lag_start[lag - 1]:lag_start[lag]]
            a_moc = _angle_deg(4.0 * d * d - 1.0)
            scores[b0:b0 + block] += _pair_cost(a[:, None, :], a_moc, COARSE_SIGMA_DEG).sum(0)
    return rel - t[0], scores


def _minima(offsets: np.ndarray, scores: np.ndarray) -> tuple[int, int | None, tuple[float, float]]:
    """(index of the best, index of the best separate minimum or None, basin (lo, hi) s of the best)."""
    b = int(np.argmin(scores))
    near = scores <= scores[b] + 1.0
    lo = hi = b
    while lo > 0 and near[lo - 1]:
        lo -= 1
    while hi < scores.size - 1 and near[hi + 1]:
        hi += 1
    far = np.abs(offsets - offsets[b]) > SEPARATE_S
    far[lo:hi + 1] = False
    second = int(np.flatnonzero(far)[np.argmin(scores[far])]) if far.any() else None
    return b, second, (float(offsets[lo]), float(offsets[hi]))


def estimate_clock(t_cam_s, R_cam_board, trajectory, *, readings: int = 2, name: str = "camera",
                   solve_drift: bool = True, max_gap_s: float = 0.1, max_lag: int = MAX_PAIR_LAG) -> ClockEstimate:
    """A camera's clock from its board views and the board body's trajectory (see the module docstring).

    Args:
        t_cam_s: (N,) camera-clock times of the views.
        R_cam_board: (N, 3, 3) board rotations in the camera (PnP), corners in any of the grid's readings.
        trajectory: the board body's ``Trajectory`` (mocap clock).
        readings: the grid's readings about its normal (:func:`symmetry_rotations`): 2 for a chessboard, 4
            for a square grid, 1 for a target whose pose is unambiguous.
    Raises:
        ClockError (one line: why and what would fix it) when the clock cannot be established.
    """
    t = np.asarray(t_cam_s, np.float64)
    R = np.asarray(R_cam_board, np.float64)
    order = np.argsort(t, kind="stable")
    t, R = t[order], R[order]
    sym = symmetry_rotations(readings)
    fix = "capture the board while moving it (or in more poses), or give clock_offset_s"
    if t.size < 3:
        raise ClockError(f"{name}: board seen in {t.size} capture(s) only: clock offset ambiguous; {fix}")
    valid = trajectory.valid
    tm = trajectory.t_mocap_s[valid]
    Rm = trajectory.T_mocap_body[valid][:, :3, :3]
    if tm.size < 2:
        raise ClockError(f"{name}: the board body has no valid mocap samples: no clock can be found")
    offsets, scores = coarse_offsets(t, R, tm, Rm, sym, max_lag)
    if offsets.size == 0:
        raise ClockError(f"{name}: the captures span {t[-1] - t[0]:.1f} s, longer than the mocap take "
                         f"({tm[-1] - tm[0]:.1f} s): no offset puts them inside it; give clock_offset_s")
    b, second, (blo, bhi) = _minima(offsets, scores)
    margin = float(scores[second] - scores[b]) if second is not None else float("inf")
    if second is not None and margin < MIN_MARGIN:
        raise ClockError(f"{name}: board seen in {t.size} captures: offset ambiguous between "
                         f"{offsets[b]:+.3f} s and {offsets[second]:+.3f} s; {fix}")
    if bhi - blo > MAX_BASIN_S:
        raise ClockError(f"{name}: board still over every capture: offset known only within "
                         f"{blo:+.3f} .. {bhi:+.3f} s; {fix}")
    i, j = pair_indices(t.size, max_lag)
    a_cam = camera_pair_angles(R, i, j, sym)
    ref = float(t[0])
    tau = t - ref
    ok_fit = []

    span = float(tau[-1])
    off0 = float(offsets[b])
    u = tau / max(span, 1e-9)  # 0..1 over the captures

    # unknowns in ms: the offset's change from the coarse answer and the drift's effect at the last capture
    def residuals(p, drift: bool):
        shift = 1e-3 * (p[0] + (p[1] * u if drift else 0.0))
        s = trajectory.sample(t + off0 + shift, max_gap_s=max_gap_s)
        ok = s.valid[i] & s.valid[j]
        Rs = np.where(s.valid[:, None, None], s.T_mocap_body[:, :3, :3], np.eye(3))
        a_moc = _angle_deg(np.einsum("pab,pab->p", Rs[i], Rs[j]))
        d = np.min(np.abs(a_cam - a_moc[:, None]), axis=1)
        ok_fit.append(ok)
        return np.where(ok, d, 0.0)

    def jac(p, drift: bool):
        # central differences with a fixed step of FD_STEP_MS (a relative step would vanish at p = 0 and
        # be lost against epoch-second times)
        cols = []
        for k in range(p.size):
            e = np.zeros(p.size)
            e[k] = FD_STEP_MS
            cols.append((residuals(p + e, drift) - residuals(p - e, drift)) / (2 * FD_STEP_MS))
        return np.stack(cols, 1)

    def fit(drift: bool):
        p0 = np.zeros(2 if drift else 1)
        sol = least_squares(residuals, p0, jac=jac, args=(drift,), loss="soft_l1", f_scale=FINE_SCALE_DEG,
                            x_scale=10.0)
        r = residuals(sol.x, drift)
        ok = ok_fit[-1]
        n = int(ok.sum())
        dof = max(1, n - sol.x.size)
        s2 = float((r[ok] ** 2).sum() / dof)
        J = sol.jac[ok]
        try:
            # pairs share views: the data are N poses, not P pairs; inflate by P / N (conservative)
            cov = np.linalg.inv(J.T @ J) * s2 * max(1.0, n / t.size)
        except np.linalg.LinAlgError:
            cov = np.full((sol.x.size, sol.x.size), np.inf)
        # back to (offset s, drift ppm): offset = off0 + p0 ms, drift = p1 ms / span
        A = np.diag([1e-3, 1e-3 / max(span, 1e-9) * 1e6][:sol.x.size])
        return sol.x @ A + np.array([off0, 0.0][:sol.x.size]), A @ cov @ A, \
            float(np.sqrt((r[ok] ** 2).mean())) if n else float("nan"), n

    x, cov, rms, n = fit(False)
    drift_solved, sig_ppm, ppm = False, float("nan"), 0.0
    why_drift = "drift kept at 0"
    if solve_drift:
        xd, covd, rmsd, nd = fit(True)
        sd = float(np.sqrt(max(covd[1, 1], 0.0))) if np.isfinite(covd[1, 1]) else float("inf")
        if sd < MAX_DRIFT_SIGMA_PPM:
            x, cov, rms, n, ppm, sig_ppm, drift_solved = xd, covd, rmsd, nd, float(xd[1]), sd, True
        else:
            why_drift = f"drift not observable (1-sigma {sd:.0f} ppm over {span:.1f} s of captures): kept at 0"
    if n < 2:
        raise ClockError(f"{name}: fewer than 2 pairs of captures have mocap poses at the solution; {fix}")
    sig_off = float(np.sqrt(max(cov[0, 0], 0.0)))
    how = f"rotation angles of {n} pairs of {t.size} board poses"
    vec = _vector_refit(t, R, trajectory, float(x[0]), sym, max_gap_s, solve_drift)
    if vec is not None and vec.sigma_offset_s < sig_off:  # the whole rotations: 3 components per view
        x, ppm, sig_off, sig_ppm, drift_solved = [vec.offset_s], vec.drift_ppm, vec.sigma_offset_s, \
            vec.sigma_drift_ppm, vec.drift_solved
        why_drift = "drift not observable: kept at 0" if solve_drift else why_drift
        how = f"whole rotations of {vec.n_used} of {t.size} board poses (camera and board-offset rotations " \
              f"unknown; pair angles gave the start)"
    evidence = (f"{how} over {span:.1f} s (coarse margin "
                f"{'inf' if not np.isfinite(margin) else f'{margin:.0f}'}); "
                + ("drift solved" if drift_solved else why_drift))
    return ClockEstimate(offset_s=float(x[0]), drift_ppm=ppm, ref_s=ref, sigma_offset_s=sig_off,
                         sigma_drift_ppm=sig_ppm, drift_solved=drift_solved, n_views=int(t.size), n_pairs=n,
                         rms_deg=rms, runner_up_s=None if second is None else float(offsets[second]),
                         margin=margin, evidence=evidence, t_mean_s=float(np.mean(t)))


MIN_VECTOR_VIEWS = 6
"""The whole-rotation refit (:func:`_vector_refit`) needs this many views (8 unknowns, 3 residuals a view)."""


def _vector_refit(t, R, trajectory, offset_s, sym, max_gap_s, solve_drift) -> MotionClock | None:
    """The fine clock from the board views' whole rotations (:func:`estimate_clock_motion`: the camera's
    rotation and the board's marker-to-corner rotation as unknowns), each view's grid reading resolved first
    (the one whose angle to the first view agrees with the mocap's at ``offset_s``), then again at the fit.
    None with too few views or mocap poses, or when a fit fails."""
    s = trajectory.sample(t + offset_s, max_gap_s=max_gap_s)
    if t.size < MIN_VECTOR_VIEWS or s.valid.sum() < MIN_VECTOR_VIEWS:
        return None
    keep = s.valid
    t, R, Rm = t[keep], R[keep], s.T_mocap_body[keep][:, :3, :3]
    Rc = np.einsum("nab,gbc->ngac", R, sym)  # every view in every reading
    moc = _angle_deg(np.einsum("ab,nab->n", Rm[0], Rm))  # angle of view 0 to each view, mocap
    g = np.argmin(np.abs(_angle_deg(np.einsum("ab,ngab->ng", R[0], Rc)) - moc[:, None]), axis=1)
    fit = None
    try:
        for _ in range(2):
            fit = estimate_clock_motion(t, Rc[np.arange(t.size), g], trajectory, offset_s, max_gap_s=max_gap_s,
                                        solve_drift=solve_drift)
            sm = trajectory.sample(image_t_mocap_s(t, fit.offset_s, fit.drift_ppm, fit.ref_s), max_gap_s=max_gap_s)
            Rs = np.where(sm.valid[:, None, None], sm.T_mocap_body[:, :3, :3], np.eye(3))
            pred = np.einsum("ab,nbc,cd->nad", fit.R_wa_wb, Rs, fit.R_b_a)
            g_new = np.argmin(_angle_deg(np.einsum("nab,ngab->ng", pred, Rc)), axis=1)
            if (g_new == g).all():
                break
            g = g_new
    except (np.linalg.LinAlgError, ValueError, ClockError):
        return None
    return fit


MOTION_SCALE_DEG = 1.0
"""Soft-L1 scale (deg) of :func:`estimate_clock_motion`'s orientation residuals."""


@dataclass(frozen=True)
class MotionClock(ClockFit):
    """The clock between two orientation streams of one rigid rig, with the rotations that align them.

    Attributes:
        offset_s, drift_ppm, ref_s: the clock model (``ref_s``: the first sample of stream a).
        sigma_offset_s, sigma_drift_ppm: 1-sigma (drift sigma NaN when not solved).
        drift_solved: False when the span cannot pin the drift (kept at 0).
        R_b_a: (3, 3) the rig's rotation from stream a's body to stream b's (hand-eye rotation).
        R_wa_wb: (3, 3) stream b's world in stream a's world.
        rms_deg: RMS orientation residual (deg) of the samples kept; n_used, n: samples used / given.
    """

    R_b_a: np.ndarray
    R_wa_wb: np.ndarray
    rms_deg: float
    n_used: int
    n: int


def _rotvec_deg(R: np.ndarray) -> np.ndarray:
    return np.degrees(Rotation.from_matrix(R).as_rotvec())


def _kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotation X minimising sum w |a - X b|^2 over rows of a, b (N, 3)."""
    w = np.ones(len(a)) if w is None else w
    U, _, Vt = np.linalg.svd((a * w[:, None]).T @ b)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def estimate_clock_motion(t_a, R_a, trajectory, offset0_s: float, *, max_gap_s: float = 0.1,
                          solve_drift: bool = True) -> MotionClock:
    """Fine clock of orientation stream a (``t_a`` (N,) s on its own clock, ``R_a`` (N, 3, 3)) against
    ``trajectory`` (stream b, the mocap clock), both of one rigid rig, near ``offset0_s`` (a coarse answer,
    e.g. :func:`estimate_clock`'s, within the rig's motion's correlation time).

    Model: ``R_a(t) = R_wa_wb @ R_b(t_mocap(t)) @ R_b_a`` with the clock model's ``t_mocap`` and two unknown
    constant rotations (the worlds', the bodies'). Unlike the angle of a pair of poses, every orientation
    residual is sensitive to the offset through the whole angular-velocity vector (3 components, not its
    norm) at its instant, stream b continuous between its samples (SLERP). The rotations start from the
    relative rotations of nearby pairs (the hand-eye rotation by Kabsch on their rotation vectors, the
    worlds' as the chordal mean); then offset, drift and both rotations are fitted together by robust least
    squares (soft-L1, :data:`MOTION_SCALE_DEG`), so that outlier poses (mis-detections) weigh little.
    The 1-sigma comes from the Jacobian with the residual scale of the inliers."""
    t = np.asarray(t_a, np.float64)
    R = np.asarray(R_a, np.float64)
    ref = float(t[0])
    span = max(float(t[-1] - t[0]), 1e-9)
    u = (t - ref) / span

    # both clocks rebased near 0: a shift of microseconds is not lost against epoch-second times
    from dataclasses import replace as _replace

    base = ref + offset0_s
    traj = _replace(trajectory, t_mocap_s=trajectory.t_mocap_s - base)
    t_rel = t - ref

    def sample(shift_s):
        s = traj.sample(t_rel + shift_s, max_gap_s=max_gap_s)
        return np.where(s.valid[:, None, None], s.T_mocap_body[:, :3, :3], np.eye(3)), s.valid

    # start: relative rotations of consecutive poses, a's = X^T b's X -> rotation vectors r_a = X^T r_b (any
    # angle; those near 180 deg, whose axis flips sign, are left out)
    Rb, ok = sample(0.0)
    i = np.arange(t.size - 1)
    j = i + 1
    ra = Rotation.from_matrix(np.einsum("nba,nbc->nac", R[i], R[j])).as_rotvec()
    rb = Rotation.from_matrix(np.einsum("nba,nbc->nac", Rb[i], Rb[j])).as_rotvec()
    near = ok[i] & ok[j] & (np.maximum(np.linalg.norm(ra, axis=1), np.linalg.norm(rb, axis=1)) < np.radians(150))
    if near.sum() < 3:
        raise ClockError(f"only {int(near.sum())} pairs of consecutive poses have mocap poses near the start offset")
    ra, rb = ra[near], rb[near]
    X = _kabsch(rb, ra)  # r_b ~ X r_a: X = R_b_a
    for _ in range(3):  # reweight: pairs far off (outlier poses) drop out
        e = np.linalg.norm(rb - ra @ X.T, axis=1)
        w = 1.0 / (1.0 + (e / max(np.median(e), 1e-6)) ** 2)
        X = _kabsch(rb, ra, w)
    Y0 = np.einsum("nab,bc,ndc->nad", R[ok], X.T, Rb[ok])  # R_a X^T R_b^T
    Y = Rotation.from_matrix(Y0).mean().as_matrix()

    def residuals(p, drift: bool):
        shift = 1e-3 * (p[0] + (p[1] * u if drift else 0.0))
        k = 2 if drift else 1
        Xp = Rotation.from_rotvec(np.radians(p[k:k + 3])).as_matrix() @ X
        Yp = Rotation.from_rotvec(np.radians(p[k + 3:k + 6])).as_matrix() @ Y
        Rbs, v = sample(shift)
        pred = np.einsum("ab,nbc,cd->nad", Yp, Rbs, Xp)
        r = _rotvec_deg(np.einsum("nba,nbc->nac", pred, R)) @ W.T  # W: whitening (body frame of a)
        return np.where(v[:, None], r, 0.0).ravel()

    def valid_at(p, drift: bool) -> np.ndarray:
        v = sample(1e-3 * (p[0] + (p[1] * u if drift else 0.0)))[1]
        if v.sum() < MIN_VECTOR_VIEWS:
            raise ClockError(f"only {int(v.sum())} of {t.size} poses have a mocap pose at the solution")
        return v

    def fit(drift: bool):
        p0 = np.zeros(8 if drift else 7)
        sol = least_squares(residuals, p0, args=(drift,), loss="soft_l1", f_scale=MOTION_SCALE_DEG,
                            diff_step=1e-4, x_scale=1.0)
        r = residuals(sol.x, drift).reshape(-1, 3)
        e = np.linalg.norm(r, axis=1)
        v = valid_at(sol.x, drift)
        inl = v & (e < 3.0 * np.sqrt(3.0) * max(MOTION_SCALE_DEG, float(np.median(e[v]))))
        J = sol.jac.reshape(t.size, 3, -1)[inl].reshape(-1, sol.x.size)
        s2 = float((r[inl] ** 2).sum() / max(1, r[inl].size - sol.x.size))
        try:
            cov = np.linalg.inv(J.T @ J) * s2
        except np.linalg.LinAlgError:
            cov = np.full((sol.x.size, sol.x.size), np.inf)
        return sol.x, cov, float(np.sqrt((e[inl] ** 2).mean())), int(inl.sum())

    # pose streams are noisier about some body axes (a camera's tilt against its roll): a first fit gives the
    # inliers' residual covariance, the second weighs by its inverse (scaled to keep MOTION_SCALE_DEG in deg)
    W = np.eye(3)
    p, cov, rms, n_used = fit(False)
    r0 = residuals(p, False).reshape(-1, 3)
    e0 = np.linalg.norm(r0, axis=1)
    v0 = valid_at(p, False)
    sel = v0 & (e0 < 3.0 * np.median(e0[v0]))
    if sel.sum() >= 10:
        evals, evecs = np.linalg.eigh(np.cov(r0[sel].T))
        W = evecs @ np.diag(np.sqrt(evals.mean() / np.maximum(evals, 1e-12))) @ evecs.T
        p, cov, rms, n_used = fit(False)
    drift_solved, ppm, sig_ppm = False, 0.0, float("nan")
    k = 1
    if solve_drift:
        pd, covd, rmsd, nd = fit(True)
        sd = float(np.sqrt(max(covd[1, 1], 0.0))) * 1e3 / span if np.isfinite(covd[1, 1]) else float("inf")
        if sd < MAX_DRIFT_SIGMA_PPM:
            p, cov, rms, n_used, k = pd, covd, rmsd, nd, 2
            drift_solved, ppm, sig_ppm = True, float(pd[1]) * 1e3 / span, sd
    Xf = Rotation.from_rotvec(np.radians(p[k:k + 3])).as_matrix() @ X
    Yf = Rotation.from_rotvec(np.radians(p[k + 3:k + 6])).as_matrix() @ Y
    return MotionClock(offset_s=offset0_s + 1e-3 * float(p[0]), drift_ppm=ppm, ref_s=ref,
                       sigma_offset_s=1e-3 * float(np.sqrt(max(cov[0, 0], 0.0))), sigma_drift_ppm=sig_ppm,
                       drift_solved=drift_solved, R_b_a=Xf, R_wa_wb=Yf, rms_deg=rms, n_used=n_used, n=int(t.size))
