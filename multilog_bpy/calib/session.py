"""Session glue: ``calibrate_session(session, method=...) -> (Calibration, report)``.

Per camera: intrinsics (the session's intrinsics JSON when given, else Zhang on its ``board/`` +
``intrinsics/`` images), board detection in ``board/`` images, the board's mocap pose at each image's
instant (``t_mocap_s = t_cam_s + clock_offset_s``, ``Trajectory.sample``), corner ordering from the mocap
poses, the paper PnP; then, for ``method="joint"``, the joint robust solve of all cameras and the board
offset. A camera that cannot be solved is reported (and logged) with its reason, the others still are;
when none can be, one CalibrationError lists every camera's problem.
"""

from __future__ import annotations

import logging
import weakref
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from tqdm import tqdm

from ..calibration import Calibration, CameraCalibration
from ..errors import CalibrationError, InputError, MultilogError
from ..plausibility import board_motion_problem
from ..session import POSE_ERROR_SIDES
from ..transforms import T_to_list, make_T, pose_error
from .detection_cache import default_cache
from .handeye import board_offset_start
from .heldout import FOLDS, choose_intrinsics, choose_pose_model, held_out
from .intrinsics import calibrate_intrinsics, read_intrinsics_json
from .joint import BOARD_PRIOR, POSE_SIDES, solve_joint
from .localize import BoardView, orient_views, solve_paper

log = logging.getLogger(__name__)

METHODS = ("joint", "paper")
INTRINSICS_MODES = ("auto", "fixed", "refine")


def _detect_all(session, camera: str, records, detector: str, progress: bool, cache):
    """{record.path: corners or None} and the image size (width, height), through the board detection cache
    ``cache`` (:mod:`.detection_cache`: an image already searched, by this or an earlier run, is not searched
    again). Raw Bayer frames (the camera's ``bayer``) are demosaiced before detection."""
    bayer = session.camera(camera).bayer
    out, size = {}, None
    for r in tqdm(records, desc=f"detect {camera}", disable=not progress or len(records) < 2, leave=False):
        path = session.root / r.path
        if not path.is_file():
            raise CalibrationError(f"camera {camera!r}: image not found", path)
        s, out[r.path] = cache.detect(path, session.board.cols, session.board.rows, detector=detector, bayer=bayer)
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"camera {camera!r}: image {r.path} is {s[0]}x{s[1]}, others "
                                   f"{size[0]}x{size[1]}")
    return out, size


def _zhang_once(corners: list, grid, size, keys: list, name: str, dist_model: str):
    """``calibrate_intrinsics`` of one camera's detections, once per process for the same inputs (the demo's
    paper calibration after the joint one: the distortion model's leave-one-view-out choice is seconds)."""
    import hashlib

    h = hashlib.sha256(repr((size, keys, name, dist_model)).encode())
    for a in (*corners, grid):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    key = h.hexdigest()
    if key not in _ZHANG:
        _ZHANG[key] = calibrate_intrinsics(corners, grid, size, names=keys, name=name, dist_model=dist_model)
    return _ZHANG[key]


_ZHANG: dict = {}
"""Zhang results of this process by the hash of their inputs (:func:`_zhang_once`)."""


def _board_trajectory(session):
    from ..mocap import load_session_trajectories

    trajs = load_session_trajectories(session)
    body = session.board.body
    if body not in trajs:
        raise CalibrationError(f"the mocap data has no rigid body {body!r} for the board (bodies: "
                               f"{', '.join(sorted(trajs)) or 'none'})", session.root / "session.toml")
    return trajs[body]


AVERAGE_S = 0.2
"""Window (s) over which a still board's mocap pose is averaged (see :func:`board_pose_at`)."""
STILL_MM, STILL_DEG = 1.0, 0.2


def board_pose_at(traj, t_mocap_s: float, T_at: np.ndarray, max_gap_s: float, average_s: float = AVERAGE_S
                  ) -> tuple[np.ndarray, bool]:
    """The board's pose at an image instant, averaged over ``average_s`` around it when the board is still.

    Mocap poses are noisy per sample (~0.3 mm, ~0.05 deg); a board held still for the photo gives many
    samples of one pose. Sampled at 25 instants in ``t +- average_s / 2``: when all are valid and their RMS
    deviation from the mean is below STILL_MM and STILL_DEG, their mean (translation mean, rotation chordal
    mean) is returned, else ``T_at`` (the pose at the instant). Returns (T_mocap_marker (4, 4), averaged).
    """
    if average_s <= 0:
        return T_at, False
    ts = t_mocap_s + np.linspace(-average_s / 2, average_s / 2, 25)
    smp = traj.sample(ts, max_gap_s=max_gap_s)
    if not np.all(smp.valid):
        return T_at, False
    T = smp.T_mocap_marker
    p = T[:, :3, 3]
    rot = Rotation.from_matrix(T[:, :3, :3])
    mean_rot = rot.mean()
    dev_mm = float(np.sqrt(np.mean(np.sum((p - p.mean(0)) ** 2, axis=1))))
    dev_deg = float(np.degrees(np.sqrt(np.mean((mean_rot.inv() * rot).magnitude() ** 2))))
    if dev_mm > STILL_MM or dev_deg > STILL_DEG:
        return T_at, False
    return make_T(mean_rot.as_matrix(), p.mean(0)), True


POSE_FIT_HALF_S = 0.05
"""Half the window (s) of the local fit that gives a moving board's pose at an image instant
(:func:`moving_pose_at`)."""
POSE_FIT_MIN_SAMPLES = 5
"""Fewest valid mocap samples in that window (some on each side of the instant) for the fit; else the pose
interpolated between the two neighbours is kept."""


def moving_pose_at(traj, t_mocap_s: float, T_at: np.ndarray, half_s: float = POSE_FIT_HALF_S
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """The board's pose and velocity at an instant while it moves: a local quadratic fit in time of the mocap
    samples within ``t +- half_s`` (translation, and the rotation as rotation vectors about the interpolated
    one ``T_at``), and its slope, taken at ``t``. Issue 13: the pose interpolated between the two neighbouring
    samples carries their white noise with weights that change with the instant (the mocap sampled 2 ms later
    moved a demo camera by up to 1 mm at the same clock); the fit averages ~12 samples at 120 Hz (noise ~0.5 of
    one sample's, about the same at any instant, the slope ~4x less noisy than a central difference over
    TWIST_HALF_S) and follows a hand's motion (its curvature). Returns (T_mocap_marker (4, 4), twist ``[v mm/s,
    w rad/s]`` in the mocap frame as :func:`board_twists`), or (``T_at``, None) where the window holds fewer
    than POSE_FIT_MIN_SAMPLES valid samples or none on one side of ``t``."""
    tv = np.asarray(traj.t_mocap_s, np.float64)
    lo, hi = np.searchsorted(tv, [t_mocap_s - half_s, t_mocap_s + half_s + 1e-9])
    sel = np.arange(lo, hi)
    sel = sel[np.asarray(traj.valid, bool)[sel]]
    tau = tv[sel] - t_mocap_s
    if sel.size < POSE_FIT_MIN_SAMPLES or not (tau.min() < 0 < tau.max()):
        return T_at, None
    T = np.asarray(traj.T_mocap_marker, np.float64)[sel]
    R_c = Rotation.from_matrix(T_at[:3, :3])
    r = (Rotation.from_matrix(T[:, :3, :3]) * R_c.inv()).as_rotvec()  # world-frame turn from T_at's rotation
    A = np.stack([np.ones_like(tau), tau, tau * tau], axis=1)
    coef, *_ = np.linalg.lstsq(A, np.concatenate([T[:, :3, 3], r], axis=1), rcond=None)
    return make_T((Rotation.from_rotvec(coef[0, 3:6]) * R_c).as_matrix(), coef[0, 0:3]), coef[1].copy()


POSE_FIT_CHOICES = (0.03, POSE_FIT_HALF_S)
"""Half windows (s) :func:`pose_fit_half_s` chooses among, beside the interpolation between the neighbours."""
_FIT_CHOICE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def pose_fit_half_s(traj, n: int = 300, lever_mm: float = 1000.0, seed: int = 0) -> float | None:
    """The window of :func:`moving_pose_at` for this trajectory, chosen from the data: each of ``n`` moving
    samples (over 50 mm/s) left out in turn is predicted from the others by the interpolation between its
    neighbours and by the fit at each of POSE_FIT_CHOICES; the one with the smallest RMS error (translation and
    ``lever_mm`` x rotation) wins; None: the interpolation. The fit averages the mocap's noise but bends a real
    motion: on the studio's mocap (0.3 mm / 0.05 deg white) +-50 ms wins, on a real hand-held Vicon stream at
    100 Hz (`../shared/data/vicon-ros-poses`) +-30 ms, where +-50 ms predicted the rotations 16 % worse than
    the interpolation. Cached per trajectory."""
    try:
        return _FIT_CHOICE[traj]
    except (KeyError, TypeError):
        pass
    tv = np.asarray(traj.t_mocap_s, np.float64)
    T = np.asarray(traj.T_mocap_marker, np.float64)
    ok = np.asarray(traj.valid, bool)
    best = POSE_FIT_HALF_S
    if tv.size >= 3:
        idx = np.flatnonzero(ok[1:-1] & ok[:-2] & ok[2:]) + 1
        speed = np.linalg.norm(T[idx + 1, :3, 3] - T[idx - 1, :3, 3], axis=1) / (tv[idx + 1] - tv[idx - 1])
        idx = idx[speed > 50.0]
        if idx.size:
            ks = np.random.default_rng(seed).choice(idx, min(n, idx.size), replace=False)
            err: dict = {h: 0.0 for h in (None,) + POSE_FIT_CHOICES}
            for k in ks:
                keep = np.r_[0:k, k + 1:tv.size]
                tr = SimpleNamespace(t_mocap_s=tv[keep], valid=ok[keep], T_mocap_marker=T[keep])
                w = (tv[k] - tv[k - 1]) / (tv[k + 1] - tv[k - 1])
                R0, R1 = Rotation.from_matrix(T[k - 1, :3, :3]), Rotation.from_matrix(T[k + 1, :3, :3])
                Ti = make_T((R0 * Rotation.from_rotvec(w * (R0.inv() * R1).as_rotvec())).as_matrix(),
                            (1 - w) * T[k - 1, :3, 3] + w * T[k + 1, :3, 3])
                Rk = Rotation.from_matrix(T[k, :3, :3]).inv()
                for h in err:
                    P = Ti if h is None else moving_pose_at(tr, tv[k], Ti, h)[0]
                    dr = np.linalg.norm((Rotation.from_matrix(P[:3, :3]) * Rk).as_rotvec())
                    err[h] += float(np.sum((P[:3, 3] - T[k, :3, 3]) ** 2) + (lever_mm * dr) ** 2)
            best = min(err, key=lambda h: err[h])
    try:
        _FIT_CHOICE[traj] = best
    except TypeError:
        pass
    return best


TWIST_HALF_S = 0.02
"""Half the window (s) over which a board view's velocity is taken (central difference of the mocap poses)."""


def board_twists(traj, t_mocap_s, max_gap_s: float, half_s: float = TWIST_HALF_S) -> np.ndarray:
    """(N, 6) the board marker's velocity ``[v mm/s, w rad/s]`` (both in the mocap frame) at ``t_mocap_s``:
    central differences of the poses ``half_s`` before and after (0 where either is invalid), as
    :attr:`.localize.BoardView.twist` takes it where :func:`moving_pose_at` gives no slope."""
    t = np.asarray(t_mocap_s, np.float64)
    a = traj.sample(t - half_s, max_gap_s=max_gap_s)
    b = traj.sample(t + half_s, max_gap_s=max_gap_s)
    Ta, Tb = np.asarray(a.T_mocap_marker), np.asarray(b.T_mocap_marker)
    ok = np.asarray(a.valid, bool) & np.asarray(b.valid, bool)
    out = np.zeros((t.size, 6))
    if ok.any():
        out[ok, 0:3] = (Tb[ok, :3, 3] - Ta[ok, :3, 3]) / (2 * half_s)
        dR = Tb[ok, :3, :3] @ np.swapaxes(Ta[ok, :3, :3], -1, -2)  # R(t + h) R(t - h)^T: world-frame turn
        out[ok, 3:6] = Rotation.from_matrix(dR).as_rotvec() / (2 * half_s)
    return out


def camera_clock(session, spec, camera, found, corners, traj, clock: str) -> dict:
    """The clock of one camera as the report's ``clock`` entry: ``mode`` 'hardware' (every board image names
    its ``mocap_frame``: exact, nothing estimated), 'fixed' (the session's values) or 'estimated'
    (:func:`.clock.estimate_clock` on the PnP rotations of its board views) or 'given' (the board cannot
    establish it but session.toml gives a clock: kept, with a ``message`` saying it was not verified; an
    estimate that a given clock disagrees with carries a ``message`` too, :func:`given_clock_disagreement`), with
    ``offset_s``, ``drift_ppm``, ``ref_s`` (and sigmas and evidence). Raises ClockError when the board cannot
    establish it and session.toml gives none."""
    from .clock import ClockError, estimate_clock
    from .localize import _planar_pnp

    if found and all(r.mocap_frame is not None for r in found):
        return {"mode": "hardware", "offset_s": spec.clock_offset_s, "drift_ppm": spec.clock_drift_ppm,
                "ref_s": spec.clock_ref_s, "evidence": "hardware-triggered: board images give mocap_frame"}
    if clock == "fixed":
        return {"mode": "fixed", "offset_s": spec.clock_offset_s, "drift_ppm": spec.clock_drift_ppm,
                "ref_s": spec.clock_ref_s, "evidence": "session.toml (--clock fixed)"}
    grid = session.board.corners_corner0_mm()
    ts, Rs = [], []
    for r in found:
        if r.mocap_frame is None:
            T = _planar_pnp(camera, grid, corners[r.path])
            if T is not None:
                ts.append(r.t_cam_s)
                Rs.append(T[:3, :3])
    try:
        est = estimate_clock(np.array(ts), np.array(Rs).reshape(-1, 3, 3), traj,
                             readings=4 if session.board.cols == session.board.rows else 2, name=spec.name,
                             max_gap_s=session.mocap.max_gap_s)
    except ClockError as exc:
        if not spec.clock_given:  # nothing to fall back on: the camera is left out, with the reason and the fix
            raise
        msg = (f"{exc}: kept session.toml's clock (clock_offset_s = {spec.clock_offset_s:+.6f} s, "
               f"drift {spec.clock_drift_ppm:+.1f} ppm), NOT verified by the board")
        log.warning(msg)
        return {"mode": "given", "offset_s": spec.clock_offset_s, "drift_ppm": spec.clock_drift_ppm,
                "ref_s": spec.clock_ref_s, "evidence": "session.toml (not verifiable from the board)",
                "message": msg}
    out = {"mode": "estimated", **est.to_dict()}
    bound = clock_bound(session, spec, est)
    if bound is not None:
        out["instant_uncertainty_max_s"], why = bound
        if why:
            log.warning(why)
            out["message"] = why
    if spec.clock_given:
        msg = given_clock_disagreement(spec, est, np.array(ts))
        if msg:
            log.warning(msg)
            out["message"] = f"{out['message']}; {msg}" if out.get("message") else msg
    return out


CLOCK_GOAL_S = 0.002
"""Issue 13's goal: every image's instant within 2 ms; a camera whose images' instants are uncertain by more
(its drift not observable from the board) gets one line saying so."""


def clock_bound(session, spec, est) -> tuple[float, str | None] | None:
    """(the largest :func:`.clock.instant_uncertainty_s` over the camera's board and recording images, the line
    saying it exceeds CLOCK_GOAL_S because the drift could not be observed, or None), or None without images
    on the camera's clock."""
    from .clock import DRIFT_BOUND_PPM, instant_uncertainty_s

    t = np.array([r.t_cam_s for r in session.images(spec.name) if r.kind != "intrinsics"], np.float64)
    t = t[np.isfinite(t)]
    if t.size == 0:
        return None
    u = instant_uncertainty_s(est, t)
    k = int(np.argmax(u))
    if est.drift_solved or u[k] <= CLOCK_GOAL_S:
        return float(u[k]), None
    return float(u[k]), (
        f"{spec.name}: clock drift not observable from the board's rotations (kept at 0; the joint solve may still "
        f"pin it: see its clock line): at up to +-{DRIFT_BOUND_PPM:.0f} ppm, its image "
        f"{abs(t[k] - est.t_mean_s):.0f} s from the board views' mean instant may be {u[k] * 1e3:.1f} ms off "
        f"(goal {CLOCK_GOAL_S * 1e3:.0f} ms); "
        "capture the board across the whole take, near the recording too")


DISAGREE_SIGMA = 3.0
"""A session.toml clock farther than this many of the estimate's 1-sigma from it is said to disagree."""


def given_clock_disagreement(spec, est, t_cam_s: np.ndarray) -> str | None:
    """One line when session.toml's clock (``spec``) puts the board views' instants (camera times
    ``t_cam_s``) farther from the estimate's than DISAGREE_SIGMA x the estimate's 1-sigma at those times
    (offset and, where solved, drift) plus the given offset's own ``clock_offset_tolerance_s``; None when they
    agree (or there are no views)."""
    from ..mocap.sync import image_t_mocap_s

    t = np.asarray(t_cam_s, np.float64)
    if t.size == 0:
        return None
    d = image_t_mocap_s(t, spec.clock_offset_s, spec.clock_drift_ppm, spec.clock_ref_s) - \
        image_t_mocap_s(t, est.offset_s, est.drift_ppm, est.ref_s)
    k = int(np.argmax(np.abs(d)))
    sig_drift = est.sigma_drift_ppm if est.drift_solved and np.isfinite(est.sigma_drift_ppm) else 0.0
    sigma = float(np.hypot(est.sigma_offset_s, sig_drift * 1e-6 * (t[k] - est.ref_s)))
    tol = float(spec.clock_offset_tolerance_s)
    if not abs(d[k]) > DISAGREE_SIGMA * sigma + tol:
        return None
    given_tol = f" +- {tol:.3f} s" if tol > 0 else ""
    return (f"{spec.name}: session.toml's clock (clock_offset_s = {spec.clock_offset_s:+.6f} s{given_tol}, drift "
            f"{spec.clock_drift_ppm:+.1f} ppm) puts the board views {d[k] * 1e3:+.1f} ms from the board's estimate "
            f"({est.offset_s:+.6f} s, drift {est.drift_ppm:+.1f} ppm; 1-sigma {sigma * 1e3:.1f} ms): the estimate "
            f"is used, as it is {abs(d[k]) / max(sigma, 1e-12):.0f} sigma away (calibrate --clock fixed keeps "
            "session.toml's)")


JOINT_DRIFT_MIN_SPAN_S = 30.0
"""The joint solve takes a camera's drift as an unknown where its board views span at least this long."""
DRIFT_PRIOR_PPM = 50.0
"""1-sigma (ppm) of the joint solve's prior on a camera's drift (at 0; quartz clocks differ by 20-100 ppm)."""


def _clock_unknowns(report: dict, views: dict) -> dict:
    """name -> :class:`.joint.ClockUnknown` of the cameras whose clock was estimated (``mode`` 'estimated'):
    the offset at the clock's ``ref_s``, and the drift (prior 0 +- DRIFT_PRIOR_PPM) where the views span
    JOINT_DRIFT_MIN_SPAN_S or more, also where the board rotations could not pin it."""
    from .joint import ClockUnknown

    out = {}
    for n, vs in views.items():
        ck = report["cameras"][n].get("clock", {})
        t = np.array([v.t_cam_s for v in vs], np.float64)
        if ck.get("mode") == "estimated" and t.size and np.all(np.isfinite(t)):
            span = float(t.max() - t.min())
            out[n] = ClockUnknown(ref_s=float(ck["ref_s"]), span_s=max(span, 1.0),
                                  drift=span >= JOINT_DRIFT_MIN_SPAN_S, drift_ppm0=float(ck["drift_ppm"]),
                                  drift_prior_ppm=DRIFT_PRIOR_PPM)
    return out


JOINT_CLOCK_PASSES = 2
"""Joint solves with the clocks unknowns: the second is linearised anew at the first one's clocks (the mocap
re-sampled there), :func:`_clock_second_pass`; 1: the first solve's only."""
SECOND_PASS_MIN_MISS = (0.2, 0.02)
"""(mm, deg): the second pass runs only where a view's first-order move misses the curve by more (its
second-order term, half the twist's change over the move times the move): about half the mocap's per-capture
error, and the spread the clock's own uncertainty gives a camera's pose at demo size (0.17-0.20 mm). Below it
the re-sampled poses change the result by no more than noise: on the studios (misses 0.05 mm / 0.008 deg) a
second pass moved cameras by up to 1 mm and clocks by up to 2 ms in both directions, for +13 s CPU on the quick
demo (docs/calibration.md, section 3b); the first solve stands."""


def _clock_second_pass(session, traj, report, cams, views, init, T_start, grid, refine, kw, pose_choice, j,
                       average_s):
    """The joint solve again, its clocks' start the first solve ``j``'s (each view's marker pose and twist
    re-sampled from the mocap at the instant of ``j``'s clock, instead of moved to first order along the start's
    twist) and its clocks unknowns again: where the board turns fast and the start is ms off, the first-order
    move misses the curve and the miss goes into the poses; the re-sampled poses do not. Run only where some
    view's miss (the move's second-order term) exceeds SECOND_PASS_MIN_MISS (``report['clock_second_pass']``:
    the largest miss and whether it ran). The tracked-pose model and the refined intrinsics are the first
    solve's choice (its held-out test stands). Returns the :class:`.joint.JointResult` (``j`` itself where it
    did not run) with the clock changes counted from the rotations' estimate (the report's ``clock``, as
    :func:`_joint_clock_update` takes them)."""
    from ..mocap.sync import image_t_mocap_s

    moved, first, miss = dict(views), {}, [0.0, 0.0]
    for n, c in j.cameras.items():
        if not np.isfinite(c.clock_ref_s) or n not in views:
            continue
        ck = report["cameras"][n]["clock"]
        d1 = c.clock_drift_change_ppm if np.isfinite(c.sigma_clock_drift_ppm) else 0.0
        first[n] = (c.clock_offset_change_s, d1)
        t_cam = np.array([v.t_cam_s for v in views[n]], np.float64)
        t = image_t_mocap_s(t_cam, float(ck["offset_s"]) + first[n][0], float(ck["drift_ppm"]) + d1,
                            float(ck["ref_s"]))
        moved[n] = []
        for v, (T, tw, _, why) in zip(views[n], _marker_poses_at(session, traj, t, average_s), strict=True):
            dt = c.clock_offset_change_s + d1 * 1e-6 * (v.t_cam_s - c.clock_ref_s)
            if why:  # no valid pose there: the first-order move stays
                moved[n].append(v.shifted(dt))
                continue
            # the move's second-order term (the twist's change over it, half of it times the move), not the
            # mocap noise that re-sampling at another instant also changes
            d = 0.5 * abs(dt) * (np.asarray(tw) - np.asarray(v.twist))
            miss = [max(miss[0], float(np.linalg.norm(d[0:3]))),
                    max(miss[1], float(np.degrees(np.linalg.norm(d[3:6]))))]
            moved[n].append(replace(v, T_mocap_marker=T, twist=tw))
    report["clock_second_pass"] = {"max_miss_mm": float(miss[0]), "max_miss_deg": float(miss[1]),
                                   "ran": bool(first) and (miss[0] > SECOND_PASS_MIN_MISS[0]
                                                           or miss[1] > SECOND_PASS_MIN_MISS[1])}
    if not report["clock_second_pass"]["ran"]:
        return j
    rep = {"cameras": {n: {"clock": {**report["cameras"][n]["clock"]}} for n in first}}
    for n, (a, d) in first.items():
        ck = rep["cameras"][n]["clock"]
        ck["offset_s"], ck["drift_ppm"] = float(ck["offset_s"]) + a, float(ck["drift_ppm"]) + d
    kw2 = {**kw, "clocks": _clock_unknowns(rep, {n: moved[n] for n in first})}
    if pose_choice is not None:
        kw2["pose_noise"] = None if pose_choice.chosen == "exact" else "estimate"
    j2 = solve_joint(cams, moved, {n: c.T_mocap_cam for n, c in j.cameras.items()} | {
        n: T for n, T in init.items() if n not in j.cameras}, T_start, grid, refine_intrinsics=refine, **kw2)
    out = {}
    for n, c in j2.cameras.items():
        if n in first and np.isfinite(c.clock_ref_s):
            c = replace(c, clock_offset_change_s=first[n][0] + c.clock_offset_change_s,
                        clock_drift_change_ppm=first[n][1] + c.clock_drift_change_ppm)
        out[n] = c
    return replace(j2, cameras=out)


def _joint_clock_update(session, report: dict, j) -> None:
    """Each camera's report ``clock`` after the joint solve ``j`` changed it: offset, drift, their 1-sigma and
    the instant bound from the solve; the estimate from the rotations kept as ``board_rotations``; the
    bound's line in the camera's clock message (and ``report['messages']``) replaced."""
    for n, c in j.cameras.items():
        if np.isfinite(c.clock_ref_s):
            _joint_clock_camera(session, session.camera(n), report, c)


def _clock_estimate(ck: dict):
    """The :class:`.clock.ClockEstimate` of a report's ``clock`` entry (None read as NaN)."""
    from dataclasses import fields

    from .clock import ClockEstimate

    return ClockEstimate(**{f.name: (float("nan") if ck.get(f.name) is None else ck[f.name])
                            for f in fields(ClockEstimate)})


def _joint_clock_camera(session, spec, report: dict, c) -> None:
    ck = report["cameras"][spec.name]["clock"]
    old = clock_bound(session, spec, _clock_estimate(ck))
    ck["board_rotations"] = {k: ck[k] for k in ("offset_s", "drift_ppm", "sigma_offset_s", "sigma_drift_ppm",
                                                "drift_solved")}
    ck["offset_s"] = float(ck["offset_s"]) + c.clock_offset_change_s
    ck["sigma_offset_s"] = c.sigma_clock_offset_s
    what = f"offset {c.clock_offset_change_s * 1e3:+.2f} ms (1-sigma {c.sigma_clock_offset_s * 1e3:.2f} ms)"
    if np.isfinite(c.sigma_clock_drift_ppm):
        ck["drift_ppm"] = float(ck["drift_ppm"]) + c.clock_drift_change_ppm
        ck["sigma_drift_ppm"] = c.sigma_clock_drift_ppm
        ck["drift_solved"] = True
        ck["offset_drift_corr"] = c.clock_corr
        what += (f", drift {c.clock_drift_change_ppm:+.1f} ppm to {ck['drift_ppm']:+.1f} +- "
                 f"{c.sigma_clock_drift_ppm:.1f} ppm (prior 0 +- {DRIFT_PRIOR_PPM:.0f} ppm)")
    ck["evidence"] = f"{ck['evidence']}; then unknowns of the joint solve (board corners while it moves): {what}"
    bound = clock_bound(session, spec, _clock_estimate(ck))
    if bound is None:
        return
    ck["instant_uncertainty_max_s"], why = bound
    old_why = old[1] if old else None
    msg = ck.get("message")
    if msg and old_why and old_why in msg:
        new = msg.replace(old_why + "; ", "").replace(old_why, "") if not why else msg.replace(old_why, why)
    else:
        new = "; ".join(m for m in (why, msg) if m)
    if msg in report["messages"]:
        report["messages"].remove(msg)
    if new:
        ck["message"] = new
        report["messages"].append(new)
        if why and why != old_why:
            log.warning(why)
    else:
        ck.pop("message", None)


RECORDING_CLOCK = True
"""calibrate's default: after the joint solve, each estimated clock is combined with its recording frames'
evidence (:func:`recording_clock_update`)."""


RECORDING_PASSES = 3
"""At most this many measurements of the recording's shifts (each at the clocks the last one gave): the QA's
shift fit under-reads large shifts (a 30 ms error on the test kit came back as 27 ms from one pass), so the
combination is iterated until it moves by less than RECORDING_STOP_SIGMA of its 1-sigma."""
RECORDING_STOP_SIGMA = 0.3


def _board_clock_cov(ck: dict) -> np.ndarray:
    """The joint solve's (2, 2) covariance of a camera's (offset s, drift ppm); the drift's prior
    (DRIFT_PRIOR_PPM, uncorrelated) where the solve did not solve it."""
    from .clock_recording import board_covariance

    s_off = float(ck.get("sigma_offset_s") or 0.0)
    solved = bool(ck.get("drift_solved")) and ck.get("sigma_drift_ppm") is not None
    s_drift = float(ck["sigma_drift_ppm"]) if solved else DRIFT_PRIOR_PPM
    return board_covariance(max(s_off, 1e-9), max(s_drift, 1e-9),
                            float(ck.get("offset_drift_corr") or 0.0) if solved else 0.0)


def recording_clock_update(session, calib: Calibration, trajectories=None, cameras=None
                           ) -> tuple[Calibration, dict[str, dict]]:
    """Each estimated clock of ``calib`` (``extra['clock']`` mode 'estimated', the joint solve's) combined with
    its recording frames' evidence by their covariances (issue 13; ``calib.clock_recording``): the moving
    tracked bodies' outline shifts in the photos, measured by the annotation QA at the calibration's clocks
    (``dataset.annotate.clock_evidence``), against their image velocities; measured again at the combined
    clocks while the combination still moves (RECORDING_PASSES). Always combined, not only where the board
    leaves the clock unpinned: where the board views pin it over the recording, the recording's information
    moves it by little; where they end far from the recording (the drift extrapolated), the recording pins
    the drift. A camera whose recording gives no information keeps the board's clock (evidence ``board``, with
    the reason). Returns the calibration with the new clocks and per camera its new ``clock`` entry
    (``evidence_used`` 'board' or 'board+recording', ``recording`` the evidence's numbers, the combined 1-sigma
    and ``instant_uncertainty_max_s``)."""
    from ..dataset.annotate.clock_evidence import recording_samples
    from .clock_recording import combine_with_board, fit_recording_clock

    names = [n for n, c in calib.cameras.items() if (c.extra.get("clock") or {}).get("mode") == "estimated"
             and (cameras is None or n in cameras)]
    if not names:
        return calib, {}
    if trajectories is None:   # read once, not at every pass
        from ..mocap import load_session_trajectories

        trajectories = load_session_trajectories(session)
    board = {n: dict(calib.cameras[n].extra["clock"]) for n in names}
    cov = {n: _board_clock_cov(board[n]) for n in names}
    at = {n: np.zeros(2) for n in names}
    result: dict = {}
    active = list(names)
    passes = 0
    while active and passes < RECORDING_PASSES:
        passes += 1
        cur = calib
        for n in active:
            cur = cur.with_camera(n, clock_offset_s=float(board[n]["offset_s"]) + at[n][0],
                                  clock_drift_ppm=float(board[n]["drift_ppm"]) + at[n][1])
        try:
            samples, skipped = recording_samples(session, cur, active, trajectories)
        except MultilogError as exc:   # the recording cannot be read: the board's clocks stand, with the reason
            log.warning("recording frames' clock evidence not used: %s", exc)
            samples, skipped = {}, {n: {f"recording not read: {exc}": 1} for n in active}
        moved = []
        for n in active:
            Ib = np.linalg.inv(cov[n])
            rec = fit_recording_clock(samples.get(n, []), float(calib.cameras[n].clock_ref_s), prior_H=Ib,
                                      prior_x=-at[n])
            comb = combine_with_board(cov[n], rec, at[n])
            result[n] = (rec, comb, dict(skipped.get(n, {})), passes)
            x = np.array([comb.d_offset_s, comb.d_drift_ppm])
            step = np.abs(x - at[n]) / np.sqrt(np.diag(comb.cov))
            if comb.evidence == "board+recording" and np.any(step > RECORDING_STOP_SIGMA):
                moved.append(n)
            at[n] = x
        active = moved
    entries = {}
    for n in names:
        rec, comb, left, npass = result[n]
        ck = dict(board[n])
        ck["recording"] = {"instances_used": rec.n_used, "instances_still": rec.n_still,
                           "instances_rejected": rec.n_rejected, "instances_left_out": left,
                           "shift_noise_px": None if not np.isfinite(rec.sigma_px) else rec.sigma_px,
                           "drift_pinned": rec.drift_informative, "passes": npass, "evidence": rec.reason}
        ck["evidence_used"] = comb.evidence
        if comb.evidence == "board+recording":
            ck["board_joint"] = {k: ck.get(k) for k in ("offset_s", "drift_ppm", "sigma_offset_s", "sigma_drift_ppm",
                                                        "offset_drift_corr", "drift_solved",
                                                        "instant_uncertainty_max_s")}
            ck["offset_s"] = float(ck["offset_s"]) + comb.d_offset_s
            ck["drift_ppm"] = float(ck["drift_ppm"]) + comb.d_drift_ppm
            ck["sigma_offset_s"], ck["sigma_drift_ppm"] = comb.sigma_offset_s, comb.sigma_drift_ppm
            ck["offset_drift_corr"], ck["drift_solved"] = comb.corr, True
            ck["evidence"] = (f"{ck['evidence']}; then combined with the {rec.reason}: offset "
                              f"{comb.d_offset_s * 1e3:+.2f} ms, drift {comb.d_drift_ppm:+.2f} ppm")
            bound = clock_bound(session, session.camera(n), _clock_estimate(ck))
            if bound is not None:
                ck["instant_uncertainty_max_s"] = bound[0]
        entries[n] = ck
        calib = calib.with_camera(n, clock_offset_s=float(ck["offset_s"]), clock_drift_ppm=float(ck["drift_ppm"]),
                                  extra={**calib.cameras[n].extra, "clock": ck})
    return calib, entries


def _clock_fields(rep: dict) -> dict:
    c = rep["clock"]
    return {"clock_offset_s": float(c["offset_s"]), "clock_drift_ppm": float(c["drift_ppm"]),
            "clock_ref_s": float(c["ref_s"])}


def _marker_poses_at(session, traj, t, average_s=AVERAGE_S) -> list:
    """Per mocap instant of ``t`` (s): (the board's marker pose (4, 4) there, :func:`board_pose_at` where it is
    still, else :func:`moving_pose_at` (its window from :func:`pose_fit_half_s`, or the interpolation where that
    chooses it); its twist, that fit's slope or else :func:`board_twists`; whether it was
    averaged; None, or the reason why there is no valid pose)."""
    t = np.asarray(t, np.float64)
    if not t.size:
        return []
    samples = traj.sample(t, max_gap_s=session.mocap.max_gap_s)
    twists = board_twists(traj, t, session.mocap.max_gap_s)
    half = pose_fit_half_s(traj)
    out = []
    for i in range(t.size):
        if not samples.valid[i]:
            out.append((None, None, False, f"no valid mocap pose of {session.board.body!r} at t_mocap {t[i]:.3f} s "
                                           f"({samples.reasons[i]})"))
            continue
        T, averaged = board_pose_at(traj, t[i], samples.T_mocap_marker[i], session.mocap.max_gap_s, average_s)
        tw = None
        if not averaged and half is not None:
            T, tw = moving_pose_at(traj, t[i], T, half)
        out.append((T, twists[i] if tw is None else tw, averaged, None))
    return out


def _camera_views(session, spec, traj, detector, progress, report, average_s=AVERAGE_S, dist_model="auto",
                  clock="estimate", cache=None):
    """Intrinsics, board views (corners as detected), drops and the ``intrinsics/`` detections (for the
    joint solve's free views) of one camera; fills ``report`` (with its ``clock``, :func:`camera_clock`)."""
    from ..mocap.sync import export_frame_times_s, records_t_mocap_s

    name = spec.name
    board_recs = session.images(name, "board")
    intr_recs = session.images(name, "intrinsics") if spec.intrinsics is None else []
    corners, size = _detect_all(session, name, board_recs + intr_recs, detector, progress,
                                default_cache() if cache is None else cache)
    dropped = [(p, f"board {session.board.cols}x{session.board.rows} not found")
               for p, c in corners.items() if c is None]
    for p, why in dropped:
        log.info("camera %s: dropping %s: %s", name, p, why)
    grid = session.board.corners_corner0_mm()
    if spec.intrinsics is not None:
        camera = read_intrinsics_json(spec.intrinsics, name)
        report["intrinsics"] = {"source": str(spec.intrinsics)}
        std = _file_std(spec.intrinsics, name)
        if std is not None:
            report["intrinsics"]["std_intrinsics"] = std
            cov = _file_cov(spec.intrinsics, name, len(camera.dist))
            if cov is not None:
                report["intrinsics"]["cov_intrinsics"] = cov
        if size is not None and camera.size != size:
            raise CalibrationError(f"camera {name!r}: intrinsics are for {camera.width}x{camera.height}, the "
                                   f"images are {size[0]}x{size[1]}", spec.intrinsics)
    else:
        keys = [r.path for r in board_recs + intr_recs if corners.get(r.path) is not None]
        if size is None:
            raise CalibrationError(f"camera {name!r}: no board or intrinsics images")
        res = _zhang_once([corners[k] for k in keys], grid, size, keys, name, dist_model)
        camera = res.camera
        report["intrinsics"] = {"source": "zhang", "rms_px": res.rms_px, "n_views": res.n_views,
                                "dropped": [{"view": v, "reason": r} for v, r in res.dropped if
                                            not r.startswith("board")],
                                "std_intrinsics": res.std_intrinsics.tolist(),
                                **({"cov_intrinsics": res.cov_intrinsics.tolist()}
                                   if res.cov_intrinsics is not None else {}), "coverage": res.coverage,
                                "dist_model": res.dist_model, "model_loo_rms_px": res.model_loo_rms_px}
    found = [r for r in board_recs if corners.get(r.path) is not None]
    report["clock"] = camera_clock(session, spec, camera, found, corners, traj, clock)
    t = records_t_mocap_s(found, replace(spec, **_clock_fields(report)), export_frame_times_s([traj]),
                          session.camera_dir(name) / "timestamps.csv")
    views, n_avg = [], 0
    for r, (T, tw, averaged, why) in zip(found, _marker_poses_at(session, traj, t, average_s), strict=True):
        if why:
            log.info("camera %s: dropping %s: %s", name, r.path, why)
            dropped.append((r.path, why))
            continue
        n_avg += averaged
        views.append(BoardView(name=r.path, T_mocap_marker=T, corners_px=corners[r.path], t_cam_s=r.t_cam_s,
                               twist=tw))
    report["board_images"] = len(board_recs)
    report["board_poses_averaged"] = n_avg
    free = [corners[r.path] for r in intr_recs if corners.get(r.path) is not None]
    return camera, views, dropped, free


def _file_std(path, name):
    """``std_intrinsics`` of an intrinsics JSON (``multilog intrinsics --json`` writes it), or None."""
    from ..fileio import read_json

    d = read_json(path)
    if isinstance(d, dict) and "K" not in d and isinstance(d.get("cameras"), dict):
        d = d["cameras"].get(name, {})
    std = d.get("std_intrinsics") if isinstance(d, dict) else None
    try:
        std = [float(v) for v in std] if std is not None else None
    except (TypeError, ValueError):
        raise CalibrationError("std_intrinsics must be a list of numbers", path) from None
    return std if std and all(np.isfinite(std)) and min(std[:4]) > 0 else None


def _file_cov(path, name, n_dist: int):
    """``cov_intrinsics`` of an intrinsics JSON (``multilog intrinsics --json`` writes it: the covariance of
    (fx, fy, cx, cy, dist...)), or None where absent. One that is not a square, symmetric, positive
    semi-definite matrix of numbers of at least ``4 + n_dist`` rows is one error naming the file."""
    from ..fileio import read_json

    d = read_json(path)
    if isinstance(d, dict) and "K" not in d and isinstance(d.get("cameras"), dict):
        d = d["cameras"].get(name, {})
    cov = d.get("cov_intrinsics") if isinstance(d, dict) else None
    if cov is None:
        return None
    m = 4 + n_dist
    try:
        c = np.asarray(cov, np.float64)
    except (TypeError, ValueError):
        raise CalibrationError("cov_intrinsics must be a square matrix of numbers", path) from None
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] < m or not np.all(np.isfinite(c)):
        raise CalibrationError(f"cov_intrinsics must be a finite square matrix of at least {m} x {m} (fx, fy, cx, "
                               f"cy and the {n_dist} distortion coefficients)", path)
    c = c[:m, :m]
    if not np.allclose(c, c.T, rtol=1e-6, atol=1e-12) or np.linalg.eigvalsh(0.5 * (c + c.T)).min() < \
            -1e-9 * max(float(np.abs(c).max()), 1e-300):
        raise CalibrationError("cov_intrinsics is not a covariance (not symmetric positive semi-definite)", path)
    return c.tolist()


def _k_sigma(intr: dict) -> list:
    """A kept K's uncertainty for ``solve_joint(intrinsics_sigma=...)``: Zhang's whole covariance (``cov_intrinsics``
    of the report's intrinsics, with the coefficients' correlations) where known, else the 1-sigmas of
    ``std_intrinsics`` (independent)."""
    return intr["cov_intrinsics"] if "cov_intrinsics" in intr else _k_prior(intr["std_intrinsics"], False)


def _k_prior(std, has_free_views: bool) -> list:
    """1-sigma prior of a refined camera's (fx, fy, cx, cy, dist...): Zhang's standard deviations; the
    coefficients the distortion model keeps fixed (OpenCV reports 0) stay fixed (1e-9); with close-ups joining
    the solve as free views the others get no prior (1e12: those views are the data the prior summarises)."""
    std = np.asarray(std, np.float64)
    return np.where(std > 0, 1e12 if has_free_views else std, 1e-9).tolist()


def _fail(name, exc, errors, rep):
    log.error("camera %s not calibrated: %s", name, exc)
    errors[name] = str(exc)
    rep.update({"status": "failed", "error": str(exc)})


NOMINAL_TRUST = (3.0 * BOARD_PRIOR[0], 3.0 * BOARD_PRIOR[1])
"""(mm, deg): a nominal board offset farther than this from the closed-form start is not used (3 x the prior's
1-sigma)."""


def _check_units(cameras: dict, raw_views: dict, T_nominal: np.ndarray, grid: np.ndarray, source) -> None:
    """The board's motion seen by each camera against the mocap's (``plausibility.board_motion_problem``,
    evaluated with the session's nominal board offset: the closed-form start is fitted to the mocap's lengths
    and cannot judge them). A wrong length unit is a property of the export: InputError when at least half
    of the cameras with board views say so; a minority is logged (a far-off nominal offset can mislead it)."""
    found = {n: board_motion_problem(cameras[n], raw_views[n], T_nominal, grid, source)
             for n in cameras if raw_views.get(n)}
    flagged = [p for p in found.values() if p]
    if flagged and 2 * len(flagged) >= len(found):
        raise InputError(flagged[0])
    for n, p in found.items():
        if p:
            log.warning("camera %s: %s (the other cameras disagree; is the nominal board offset far off?)", n, p)


def board_start(cameras, raw_views, grid, cols, rows, T_nominal):
    """Start and prior of the joint solve's board offset: (T_start, board_prior or None, note dict).

    The closed-form hand-eye offset (:func:`.handeye.board_offset_start`, the grid-symmetric variant nearest
    the nominal) is compared with the nominal: within NOMINAL_TRUST the nominal is the start and its prior
    is kept (the session's number is trusted); farther, the closed form is the start and there is no prior
    (a message says so). When no camera gives a closed form, the nominal is used as before.
    """
    try:
        T_marker_corner0_cf, res, _ = board_offset_start(cameras, raw_views, grid, cols, rows, T_nominal)
    except CalibrationError as exc:
        return T_nominal, BOARD_PRIOR, {"closed_form": False, "message": f"no closed-form board offset ({exc}); "
                                        "started from the session's nominal offset"}
    dt, dr = pose_error(T_marker_corner0_cf, T_nominal)
    note = {"closed_form": True, "nominal_vs_closed_form_mm": float(dt), "nominal_vs_closed_form_deg": float(dr),
            "closed_form_T_marker_corner0": T_to_list(T_marker_corner0_cf),
            "closed_form_median_error_px": {n: r.median_error_px for n, r in res.items()}}
    if dt <= NOMINAL_TRUST[0] and dr <= NOMINAL_TRUST[1]:
        note["nominal_used"] = True
        return T_nominal, BOARD_PRIOR, note
    note["nominal_used"] = False
    note["message"] = (f"the session's nominal board offset is {dt:.0f} mm / {dr:.1f} deg from the closed-form "
                       "hand-eye solution: not used (started from the closed form, no prior)")
    log.warning(note["message"])
    return T_marker_corner0_cf, None, note


def _camera_checks(name, c, cam0, held, decision, zhang_std) -> dict:
    """Per-camera verification figures for the calibration file and the report: fit RMS at the measured
    poses, held-out RMS and its flag, and for a refined camera the K change in Zhang's sigmas."""
    out = {"fit_rms_measured_poses_px": _json_clean(c.rms_measured_poses_px)}
    if held is not None:
        out.update({"held_out_rms_px": held.rms_px, "held_out_views": len(held.per_view_rms_px),
                    "held_out_flagged": held.flagged})
    if decision is not None:
        out["intrinsics_decision"] = {"held_out_fixed_px": decision.fixed_px,
                                      "held_out_refined_px": decision.refined_px,
                                      "gain_px": decision.gain_px, "gain_se_px": _json_clean(decision.gain_se_px),
                                      "refined": decision.refined}
    if c.sigma_intrinsics is not None:
        d = np.array([c.camera.K[0, 0] - cam0.K[0, 0], c.camera.K[1, 1] - cam0.K[1, 1],
                      c.camera.K[0, 2] - cam0.K[0, 2], c.camera.K[1, 2] - cam0.K[1, 2]])
        out["K_change_px"] = dict(zip(("fx", "fy", "cx", "cy"), d.tolist(), strict=True))
        if zhang_std is not None:
            out["K_change_sigma_zhang"] = dict(zip(("fx", "fy", "cx", "cy"),
                                                   (d / np.asarray(zhang_std[:4])).tolist(), strict=True))
    return out


def _orient_and_solve_paper(session, cams: dict, raw: dict, dropped0: dict, T_start: np.ndarray,
                            grid: np.ndarray, report: dict, errors: dict) -> tuple[dict, dict]:
    """Each camera's views in corner0 order and its paper (PnP) solution; a camera that fails is reported
    and removed from ``cams``. Returns (oriented views, paper results) by camera."""
    oriented, paper = {}, {}
    for n in list(cams):
        rep = report["cameras"][n]
        try:
            views, d2 = orient_views(cams[n], raw[n], T_start, grid, session.board.cols, session.board.rows,
                                     name=n) if raw[n] else ([], [])
            res = solve_paper(cams[n], views, T_start, grid, name=n, dropped=dropped0[n] + d2)
        except MultilogError as exc:
            _fail(n, exc, errors, rep)
            del cams[n]
            continue
        oriented[n], paper[n] = views, res
        rep.update({"status": "ok", "paper_rms_px": res.rms_px, "paper_views_used": len(res.views),
                    "orderings": {o: sum(v.ordering == o for v in views)
                                  for o in sorted({v.ordering for v in views})}})
    return oriented, paper


def _paper_calibrations(session, cams: dict, paper: dict, report: dict) -> dict[str, CameraCalibration]:
    """The paper method's result: each camera's PnP pose, its views used and dropped in the report."""
    out = {}
    for n, res in paper.items():
        out[n] = CameraCalibration(
            camera=cams[n], T_mocap_cam=res.T_mocap_cam, **_clock_fields(report["cameras"][n]),
            rms_px=res.rms_px, n_views=len(res.views),
            extra={"method": "paper", "clock": report["cameras"][n]["clock"],
                   "dropped_views": [{"view": v, "reason": r} for v, r in res.dropped]})
        report["cameras"][n].update({"views_used": len(res.views), "views_dropped": len(res.dropped),
                                     "rms_px": res.rms_px, "dropped": [list(d) for d in res.dropped]})
    return out


def calibrate_session(session, method: str = "joint", *, detector: str = "auto", refine_board: bool = True,
                      intrinsics: str = "auto", average_s: float = AVERAGE_S, pose_noise="estimate",
                      heldout_folds: int = FOLDS, dist_model: str = "auto", clock: str = "estimate",
                      progress: bool = True, cache=None, joint_clock: bool = True,
                      pose_side: str | None = None, recording_clock: bool = RECORDING_CLOCK
                      ) -> tuple[Calibration, dict]:
    """Calibrate every camera of ``session`` (a loaded Session) in its mocap frame.

    Args:
        method: 'joint' (all cameras + board offset by robust least squares, started from the paper
            solution) or 'paper' (one PnP per camera, board offset as given).
        detector: board corner detector ('auto', 'classic', 'sb').
        refine_board: joint only: solve the board offset (else keep the session's).
        intrinsics: joint only: 'fixed' (keep every camera's K and dist), 'refine' (make them unknowns of
            the joint solve for every camera) or 'auto' (the cameras calibrated here by Zhang are candidates,
            refined only where that lowers their held-out error significantly; those that came with an
            intrinsics file are kept). A refined camera's ``intrinsics/`` images join the solve as views with
            free board poses; without them its K has a prior from Zhang's covariance.
        pose_noise: joint only: the tracked-pose error model (``solve_joint``): 'estimate', (mm, deg) or None.
        pose_side: joint only: the frame of that error, 'marker', 'mocap' or 'auto' (with ``pose_noise``
            'estimate' and held-out folds: chosen by held-out error, ``heldout.choose_pose_model``; else
            'marker'); None: the session's ``[mocap] pose_error_side`` (default 'auto').
        dist_model: distortion model of the cameras calibrated here by Zhang ('auto': by leave-one-view-out
            error; or one of ``intrinsics.DIST_MODELS``).
        heldout_folds: joint only: folds of the held-out error (0: no held-out error, 'auto' refines all
            candidates untested).
        clock: 'estimate' (default: every camera's clock offset and drift from its board views,
            :func:`camera_clock`; a camera whose clock cannot be established fails with the reason) or
            'fixed' (the session's clock values). Hardware-triggered cameras (``mocap_frame``) need none.
        joint_clock: joint only, with ``clock='estimate'``: the estimated clocks' offsets (and drifts where the
            board rotations solved them) become unknowns of the joint solve (:class:`.joint.ClockUnknown`),
            started from the rotation estimate; False: they stay as estimated (the solve before issue 13's
            point 1).
        recording_clock: joint only, with ``clock='estimate'``: after the solve, each estimated clock is
            combined with its recording frames' evidence (:func:`recording_clock_update`; the report's
            ``clock.evidence_used``); False: the board's alone.
        cache: the board detection cache (:class:`.detection_cache.DetectionCache`; None: the default one,
            ``detection_cache.default_cache()``; ``DetectionCache(None)`` keeps nothing between runs).
    Returns:
        (Calibration, report): the report is a JSON-serialisable dict with per camera status, views
        used / dropped (with reasons), RMS, uncertainties, and the board offset found.
    Raises:
        CalibrationError when no camera at all could be solved (naming each camera's problem).
    """
    if method not in METHODS:
        raise CalibrationError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if clock not in ("estimate", "fixed"):
        raise CalibrationError(f"clock must be estimate or fixed, got {clock!r}")
    if intrinsics not in INTRINSICS_MODES:
        raise CalibrationError(f"intrinsics must be one of {', '.join(INTRINSICS_MODES)}, got {intrinsics!r}")
    pose_side = _pose_side(session, pose_side)
    traj = _board_trajectory(session)
    grid = session.board.corners_corner0_mm()
    T_marker_corner0_nominal = session.board.T_marker_corner0
    report = {"method": method, "session": session.name, "cameras": {}, "messages": []}
    cams, raw, dropped0, errors, free = {}, {}, {}, {}, {}
    for spec in session.cameras:
        rep = report["cameras"].setdefault(spec.name, {})
        try:
            cams[spec.name], raw[spec.name], dropped0[spec.name], free[spec.name] = _camera_views(
                session, spec, traj, detector, progress, rep, average_s, dist_model, clock, cache)
        except MultilogError as exc:
            _fail(spec.name, exc, errors, rep)
    report["messages"] += [r["clock"]["message"] for r in report["cameras"].values()
                           if r.get("clock", {}).get("message")]
    _check_units(cams, raw, T_marker_corner0_nominal, grid, traj.source or session.mocap.files[0])
    T_start, prior = T_marker_corner0_nominal, BOARD_PRIOR
    if method == "joint" and refine_board and cams:
        T_start, prior, note = board_start(cams, raw, grid, session.board.cols, session.board.rows,
                                           T_marker_corner0_nominal)
        report["board_start"] = note
        if note.get("message"):
            report["messages"].append(note["message"])
    oriented, paper = _orient_and_solve_paper(session, cams, raw, dropped0, T_start, grid, report, errors)
    if not cams:
        raise CalibrationError("no camera could be calibrated: " + "; ".join(errors[n] for n in sorted(errors)))

    out, T_marker_corner0 = {}, T_marker_corner0_nominal
    if method == "paper":
        out = _paper_calibrations(session, cams, paper, report)
        report["board"] = {"refined": False, "T_marker_corner0": T_to_list(T_marker_corner0)}
    else:
        candidates = {"fixed": set(), "refine": set(cams)}.get(intrinsics) if intrinsics != "auto" else \
            {n for n in cams if session.camera(n).intrinsics is None}
        # K priors (Zhang's covariance) where the close-ups do not join the solve as free views (they are
        # the data the prior would summarise)
        priors = {n: _k_prior(report["cameras"][n]["intrinsics"]["std_intrinsics"], bool(free.get(n)))
                  for n in candidates if "std_intrinsics" in report["cameras"][n]["intrinsics"]}
        # a camera whose K stays fixed still has Zhang's K uncertainty: it enters its reported sigmas
        # (Zhang's whole covariance: its coefficients are correlated, fx with fy by 0.98-0.99 on the real sets)
        zsig = {n: _k_sigma(report["cameras"][n]["intrinsics"]) for n in cams
                if "std_intrinsics" in report["cameras"][n]["intrinsics"]}
        kw = dict(refine_board=refine_board, free_views=free, board_prior=prior, pose_noise=pose_noise,
                  intrinsics_prior=priors, intrinsics_sigma=zsig,
                  clocks=_clock_unknowns(report, oriented) if joint_clock else None, pose_side=pose_side)
        init = {n: r.T_mocap_cam for n, r in paper.items()}
        j, held, decisions, pose_choice = _joint_models(cams, oriented, init, T_start, grid, candidates, intrinsics,
                                                        heldout_folds, kw)
        kw["pose_side"] = j.pose_side or "marker"  # the side chosen (the clocks' second pass solves on it)
        refine = {n for n in candidates if n not in decisions or decisions[n].refined}
        if kw["clocks"] and JOINT_CLOCK_PASSES > 1:
            j = _clock_second_pass(session, traj, report, cams, oriented, init, T_start, grid, refine, kw,
                                   pose_choice, j, average_s)
        report["messages"] += list(j.messages)
        _joint_clock_update(session, report, j)
        report["pose_noise"] = _pose_noise_report(pose_noise, pose_choice, j)
        T_marker_corner0 = j.T_marker_corner0
        for n in cams:
            if n not in j.cameras:
                report["cameras"][n].update({"status": "failed", "error": "too few views for the joint solve"})
                continue
            c = j.cameras[n]
            # views dropped before the joint solve (detection, mocap, ordering) + by it
            before = [d for d in paper[n].dropped if not d[1].startswith("paper")]
            drops = before + list(c.dropped)
            check = _camera_checks(n, c, cams[n], held.get(n), decisions.get(n),
                                   report["cameras"][n]["intrinsics"].get("std_intrinsics"))
            if check.get("held_out_flagged"):
                msg = (f"camera {n!r}: held-out error {check['held_out_rms_px']:.2f} px is far above its fit "
                       f"({check['fit_rms_measured_poses_px']:.2f} px): check its views and intrinsics")
                log.warning(msg)
                report["messages"].append(msg)
            sig = _honest_sigma(c.sigma_center_mm, c.sigma_rotation_deg, c.jack_center_mm, c.jack_rotation_deg,
                                len(c.views), "center", c.consider_center_mm, c.consider_rotation_deg)
            out[n] = CameraCalibration(
                camera=c.camera, T_mocap_cam=c.T_mocap_cam, **_clock_fields(report["cameras"][n]),
                rms_px=c.rms_px, n_views=len(c.views),
                extra={"method": "joint", "clock": report["cameras"][n]["clock"], "intrinsics_refined": n in refine,
                       **check, **_json_clean(sig),
                       "dropped_views": [{"view": v, "reason": r} for v, r in drops]})
            report["cameras"][n].update({"views_used": len(c.views), "views_dropped": len(drops), "rms_px": c.rms_px,
                                         "intrinsics_refined": n in refine, **check, **sig,
                                         "dropped": [list(d) for d in drops]})
        dt, dr = pose_error(T_marker_corner0, T_marker_corner0_nominal)
        report["board"] = {"refined": j.board_refined, "T_marker_corner0": T_to_list(T_marker_corner0),
                           "change_from_nominal_mm": float(dt), "change_from_nominal_deg": float(dr),
                           **_honest_sigma(j.sigma_board_translation_mm, j.sigma_board_rotation_deg,
                                           j.jack_board_mm, j.jack_board_deg, j.jack_captures, "translation",
                                           j.consider_board_mm, j.consider_board_deg),
                           "jackknife_captures": j.jack_captures,
                           "rotation_spread_deg": j.rotation_spread_deg, "rms_px": j.rms_px}
    if not out:
        raise CalibrationError("no camera could be calibrated: " + "; ".join(errors[n] for n in sorted(errors)))
    calib = Calibration(cameras=out, T_marker_corner0=T_marker_corner0,
                        extra={"method": method, "session": session.name,
                               **({"pose_noise": report["pose_noise"]} if "pose_noise" in report else {})})
    return _with_recording_clocks(session, calib, report, method == "joint" and clock == "estimate"
                                  and recording_clock)


def _with_recording_clocks(session, calib: Calibration, report: dict, use: bool) -> tuple[Calibration, dict]:
    """calibrate's answer, its estimated clocks combined with the recording's evidence where ``use``
    (:func:`recording_clock_update`; the report's camera ``clock`` entries replaced)."""
    if use:
        calib, entries = recording_clock_update(session, calib)
        for n, ck in entries.items():
            report["cameras"][n]["clock"] = ck
    return calib, _json_clean(report)


def _pose_side(session, pose_side: str | None) -> str:
    """The pose-noise side asked for (``calibrate_session``'s ``pose_side``, None: the session's ``[mocap]
    pose_error_side``), checked."""
    side = session.mocap.pose_error_side if pose_side is None else pose_side
    if side not in POSE_ERROR_SIDES:
        raise CalibrationError(f"pose_side must be one of {', '.join(POSE_ERROR_SIDES)}, got {side!r}")
    return side


def _joint_models(cams, views, init, T_start, grid, candidates, intrinsics, heldout_folds, kw):
    """The joint solve with its held-out test: with ``intrinsics`` 'auto' and held-out folds, the tracked-pose
    model ('estimate' in ``kw``: chosen by held-out error, ``choose_pose_model``) and the intrinsics
    (``choose_intrinsics``); else one solve with ``candidates`` refined. Returns (JointResult, {camera:
    HeldOut}, {camera: IntrinsicsDecision}, PoseModelDecision or None). ``kw['pose_side']`` 'auto' is the held-out
    test's choice there, else 'marker'."""
    side = kw.get("pose_side", "auto")
    if intrinsics == "auto" and heldout_folds > 0 and kw["pose_noise"] == "estimate":
        kw = {k: v for k, v in kw.items() if k not in ("pose_noise", "pose_side")}
        return choose_pose_model(cams, views, init, T_start, grid, candidates, folds=heldout_folds,
                                 sides=POSE_SIDES if side == "auto" else (side,), **kw)
    kw = dict(kw, pose_side="marker" if side == "auto" else side)
    if intrinsics == "auto" and heldout_folds > 0:
        return (*choose_intrinsics(cams, views, init, T_start, grid, candidates, folds=heldout_folds, **kw), None)
    j = solve_joint(cams, views, init, T_start, grid, refine_intrinsics=candidates, **kw)
    held = held_out(j, cams, grid, folds=heldout_folds, refine_intrinsics=candidates, **kw) \
        if heldout_folds > 0 else {}
    return j, held, {}, None


JACK_LEVEL = 0.95
"""The jackknife replaces the model's sigma where it is larger at this one-sided level."""


def jackknife_threshold(groups: int) -> float:
    """How far a jackknife sigma over ``groups`` groups must exceed the model's to say the model is too small
    (a one-sided test at JACK_LEVEL): the jackknife variance has about ``groups - 1`` degrees of freedom, so
    under the model ``jack^2 / model^2 ~ chi2(groups - 1) / (groups - 1)``: the root of that quantile (29
    groups: 1.22; 9 views: 1.41; 5 views: 1.54). inf below 2 groups."""
    nu = int(groups) - 1
    return float(np.sqrt(chi2.ppf(JACK_LEVEL, nu) / nu)) if nu >= 1 else float("inf")


def _honest_sigma(model_t, model_r, jack_t, jack_r, groups: int, name: str, share_t: float = 0.0,
                  share_r: float = 0.0) -> dict:
    """Reported 1-sigma: the model's (normal equations), or the leave-one-capture-out jackknife (``jack_t``
    mm, ``jack_r`` deg; :func:`.joint.capture_jackknife`, over ``groups`` views or captures) where it exceeds
    the model's by more than its own scatter allows (:func:`jackknife_threshold`), each of the two on its own.
    The model's sigma assumes its noise model, the scatter over the captures does not (issue 20: with the
    tracked poses exact the model's sigma is 3-20x too small on real data); where they agree within the
    jackknife's noise the model's stands (a camera of the studio sees 5-12 captures: the larger of the two
    would inflate sigmas whose coverage is right). ``share_t``, ``share_r``: a fixed K's share in both
    (``consider_*`` of :class:`.joint.JointCameraResult`, added in quadrature to each): the test compares the
    parts without it (the data's), which the jackknife's scatter is about. Keys ``sigma_{name}_mm``,
    ``sigma_rotation_deg``, the parts (``..._model``, ``..._jackknife``, ``..._intrinsics``: the K share) and
    the test's factor ``jackknife_threshold``."""
    k = jackknife_threshold(groups)

    def pick(m, jk, s):
        if not np.isfinite(jk):
            return float(m)
        if not np.isfinite(m):
            return float(jk)
        return float(jk) if jk ** 2 - s ** 2 > k ** 2 * max(m ** 2 - s ** 2, 0.0) else float(m)

    return {f"sigma_{name}_mm": pick(model_t, jack_t, share_t), "sigma_rotation_deg": pick(model_r, jack_r, share_r),
            f"sigma_{name}_model_mm": model_t, "sigma_rotation_model_deg": model_r,
            f"sigma_{name}_jackknife_mm": jack_t, "sigma_rotation_jackknife_deg": jack_r,
            f"sigma_{name}_intrinsics_mm": share_t, "sigma_rotation_intrinsics_deg": share_r,
            "jackknife_threshold": k}


def _pose_noise_report(pose_noise, choice, j) -> dict:
    """The tracked-pose model of the joint solve for the report and the calibration file: the mode
    ('estimated', 'exact' or 'given'; with ``choice``, a :class:`.heldout.PoseModelDecision`, the one the
    held-out test chose, and the test as ``choice``), the estimated sigmas and the corner noise."""
    if choice is not None:
        mode = choice.chosen
    else:
        mode = "estimated" if pose_noise == "estimate" else ("exact" if pose_noise is None else "given")
    out = {"mode": mode, "side": j.pose_side or None, "sigma_mm": j.pose_sigma_mm, "sigma_deg": j.pose_sigma_deg,
           "corner_sigma_px": j.corner_sigma_px, "captures": j.n_captures}
    if choice is not None:
        out["choice"] = choice.as_dict()
    return _json_clean(out)


def _json_clean(x):
    """NaN/inf -> None, numpy scalars -> Python, recursively (the report must be strict JSON)."""
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
