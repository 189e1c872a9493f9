"""Held-out reprojection error (views left out) and the intrinsics decision that rests on it.

:func:`held_out` splits the board captures of a joint solve into folds (a capture = one board pose, seen
by one or more cameras; :func:`.joint.group_captures`), solves again without each fold and predicts the
left-out views from their *measured* tracked poses: each view's corners predicted by a calibration that
never saw them. With one fold per capture this is leave-one-view-out; ``folds`` caps the number of solves
(default 10). The figure needs no truth: a camera whose held-out error is far above its fit is flagged.

:func:`choose_intrinsics` refines a camera's K and distortion only where that lowers its held-out error
significantly (paired over its views: mean gain > 2 standard errors and > 1 % of the held-out RMS with K
fixed), otherwise keeps them.

:func:`choose_pose_model` decides, by the same rule, between the tracked-pose error model (pose noise
estimated, ``pose_noise="estimate"``, the default: tracked poses have errors) and the tracked poses taken as
exact: the exact model is taken only where it lowers the held-out error significantly (paired over all
cameras' views, K fixed). On real robot data the pose corrections can absorb the corner residuals and
predict worse (issue 20: kuka_2 1.27 px exact against 2.10 px estimated); on the studio, whose mocap has
known capture errors, neither is significantly better (0.206 against 0.216 px) and the estimated model is
the closer to the truth (the quick demo's hardware-triggered camera 2.7 mm off against 8.4 mm with the
poses exact, the clocks within their bounds). Before that test it chooses the side of the pose noise
(:data:`.joint.POSE_SIDES`): the tracked body's frame ('marker', a mocap rigid body: the default) or the
tracking system's ('mocap': on a robot hand-eye set the flange, where the robot's errors arise); the 'mocap'
side is taken only where it scores the left-out views significantly better (their log predictive density,
paired over the views, gain > SIGNIFICANCE standard errors) and predicts their pixels no worse (pooled
held-out RMS no higher): where the two disagree (kuka_1: +1.06 +- 0.50 nats per view but 2.661 against
2.609 px) the default stays.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import CalibrationError
from ..transforms import invert_T
from .joint import POSE_SIDES, JointResult, group_captures, solve_joint, view_log_score
from .localize import MIN_VIEWS, reprojection_errors

log = logging.getLogger(__name__)

FOLDS = 10
FLAG_RATIO = 1.5
"""A camera whose held-out RMS exceeds FLAG_RATIO x its fit RMS (measured poses) and the fit by FLAG_MIN_PX
is flagged."""
FLAG_MIN_PX = 0.3
SIGNIFICANCE = 2.0
"""Refined intrinsics are kept when their held-out gain exceeds this many standard errors..."""
MIN_REL_GAIN = 0.01
"""...and this fraction of the held-out RMS without them (a gain of 0.2 % is not worth a K move, however
significant: issue 20, kuka_2)."""


@dataclass(frozen=True, eq=False)
class HeldOut:
    """Held-out figures of one camera.

    Attributes:
        rms_px: RMS over all its held-out corners (px).
        per_view_rms_px: view name -> held-out RMS of that view (px).
        fit_rms_px: the fit's RMS with the tracked poses as measured (px).
        flagged: held-out RMS far above the fit (see FLAG_RATIO, FLAG_MIN_PX).
        jack_center_mm, jack_rotation_deg: delete-a-group jackknife 1-sigma of the camera's centre and
            rotation (root of the covariance trace) from the fold solutions (:func:`jackknife_sigma`; NaN
            below 3 folds).
        jack_board_mm, jack_board_deg: the same for the board offset ``T_marker_corner0`` (NaN when it is
            not refined), from the folds that solved this camera (their clocks fixed at the full solve's: the
            clocks' uncertainty is not in these).
        jack_folds: the number of fold solutions behind them.
        per_view_score: view name -> its negative log predictive density (nats) under the fold's pose-noise
            model (:func:`.joint.view_log_score`); empty where the poses were taken as exact.
    """

    rms_px: float
    per_view_rms_px: dict
    fit_rms_px: float
    flagged: bool
    jack_center_mm: float = float("nan")
    jack_rotation_deg: float = float("nan")
    jack_board_mm: float = float("nan")
    jack_board_deg: float = float("nan")
    jack_folds: int = 0
    per_view_score: dict = field(default_factory=dict)


JACK_MIN_FOLDS = 3


def jackknife_sigma(T_folds, T_full) -> tuple[float, float]:
    """Delete-a-group jackknife 1-sigma (mm, deg; root of the covariance trace) of a pose from its fold
    solutions: deviations d_i of each fold's pose from the full solution (the translation, for T_mocap_cam
    the camera centre, and the rotation vector of R_i R_full^T, deg),
    ``var = (k - 1) / k * sum_i (d_i - mean d)^2`` over the k folds (equal groups). NaN below
    JACK_MIN_FOLDS folds."""
    k = len(T_folds)
    if k < JACK_MIN_FOLDS:
        return float("nan"), float("nan")
    d = np.array([np.r_[T[:3, 3] - T_full[:3, 3],
                        np.degrees(Rotation.from_matrix(T[:3, :3] @ T_full[:3, :3].T).as_rotvec())]
                  for T in T_folds])
    var = (k - 1) / k * np.sum((d - d.mean(axis=0)) ** 2, axis=0)
    return float(np.sqrt(var[:3].sum())), float(np.sqrt(var[3:].sum()))


def held_out(result: JointResult, cameras: dict, grid_corner0_mm, *, folds: int = FOLDS, seed: int = 0,
             **solve_kwargs) -> dict[str, HeldOut]:
    """Held-out errors of every camera of ``result`` (a :func:`solve_joint` result).

    ``cameras`` are the start intrinsics given to that solve, ``solve_kwargs`` its other options (the same
    model is re-solved per fold, started from ``result``, with its estimated pose noise, one round).
    Cameras left with fewer than MIN_VIEWS views in a fold predict nothing for that fold.
    Clocks that were unknowns of that solve (``solve_kwargs['clocks']``) are fixed in the folds at its solved
    values (every view moved to the solved clock, :meth:`.joint.JointCameraResult.at_solved_clock`): the test
    is about the intrinsics and the tracked-pose model, and the folds' clock unknowns were most of the clock
    search's cost at 10 folds (issue 13).
    """
    views = {n: c.at_solved_clock(c.views) for n, c in result.cameras.items()}
    caps = group_captures(views)
    n_caps = int(max((c.max() for c in caps.values() if len(c)), default=-1)) + 1
    k = max(1, min(folds, n_caps))
    fold_of = np.random.default_rng(seed).permutation(n_caps) % k
    kw = dict(solve_kwargs)
    kw["max_rounds"] = 1
    kw["jackknife"] = False  # the full solve's jackknife is the reported one; the folds need none
    kw["clocks"] = None  # fixed at the full solve's (the views are at its clocks)
    if kw.get("pose_noise", "estimate") == "estimate" and np.isfinite(result.pose_sigma_mm):
        kw["pose_noise"] = (result.pose_sigma_mm, result.pose_sigma_deg)
    if np.isfinite(result.corner_sigma_px):
        kw["corner_sigma_px"] = result.corner_sigma_px
    init = {n: c.T_mocap_cam for n, c in result.cameras.items()}
    err = {n: {} for n in views}
    score: dict = {n: {} for n in views}
    fold_T = {n: [] for n in views}  # per camera: (T_mocap_cam, T_marker_corner0) of the folds that solved it
    for f in range(k):
        train = {n: [v for v, c in zip(views[n], caps[n], strict=False) if fold_of[c] != f] for n in views}
        test = {n: [v for v, c in zip(views[n], caps[n], strict=False) if fold_of[c] == f] for n in views}
        solvable = {n for n in views if len(train[n]) >= MIN_VIEWS and test[n]}
        if not solvable:
            continue
        try:
            j = solve_joint({n: cameras[n] for n in views}, {n: train[n] for n in views if len(train[n]) >= MIN_VIEWS},
                            init, result.T_marker_corner0, grid_corner0_mm, **kw)
        except CalibrationError as exc:
            log.info("held-out fold %d not solved: %s", f, exc)
            continue
        for n in set(j.cameras):
            fold_T[n].append((j.cameras[n].T_mocap_cam, j.T_marker_corner0))
        for n in solvable & set(j.cameras):
            c = j.cameras[n]
            tv = test[n]  # already at the full solve's clock
            for v, e in zip(tv, reprojection_errors(c.camera, invert_T(c.T_mocap_cam), tv,
                                                    j.T_marker_corner0, grid_corner0_mm), strict=False):
                err[n][v.name] = e
                if j.n_captures and np.isfinite(j.pose_sigma_mm):
                    score[n][v.name] = view_log_score(c.camera, invert_T(c.T_mocap_cam), v, j.T_marker_corner0,
                                                      grid_corner0_mm, j.corner_sigma_px,
                                                      (j.pose_sigma_mm, np.radians(j.pose_sigma_deg)), j.pose_side)
    out = {}
    for n, c in result.cameras.items():
        if not err[n]:
            continue
        allc = np.concatenate(list(err[n].values()))
        rms = float(np.sqrt(np.mean(np.square(allc))))
        fit = c.rms_measured_poses_px if np.isfinite(c.rms_measured_poses_px) else c.rms_px
        jc, jr = jackknife_sigma([T for T, _ in fold_T[n]], c.T_mocap_cam)
        jb = jackknife_sigma([B for _, B in fold_T[n]], result.T_marker_corner0) \
            if result.board_refined else (float("nan"), float("nan"))
        out[n] = HeldOut(rms_px=rms,
                         per_view_rms_px={v: float(np.sqrt(np.mean(np.square(e)))) for v, e in err[n].items()},
                         fit_rms_px=float(fit), flagged=bool(rms > FLAG_RATIO * fit and rms - fit > FLAG_MIN_PX),
                         jack_center_mm=jc, jack_rotation_deg=jr, jack_board_mm=jb[0], jack_board_deg=jb[1],
                         jack_folds=len(fold_T[n]), per_view_score=score[n])
    return out


def paired_gain(h_a: dict, h_b: dict, names, key: str = "per_view_rms_px") -> tuple[float, float, int]:
    """Mean per-view held-out gain of ``h_b`` over ``h_a`` ({camera: HeldOut}; positive: ``h_b`` predicts
    better), paired over the views both predict of the cameras ``names``, with its standard error and the
    number of views (se inf below 2 views). ``key``: the HeldOut figure per view (the RMS, px, or
    ``per_view_score``, nats)."""
    d = np.array([getattr(h_a[n], key)[v] - getattr(h_b[n], key)[v] for n in sorted(names)
                  if n in h_a and n in h_b
                  for v in sorted(set(getattr(h_a[n], key)) & set(getattr(h_b[n], key)))])
    gain = float(d.mean()) if d.size else 0.0
    se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("inf")
    return gain, se, int(d.size)


def significant(gain: float, se: float, base_px: float) -> bool:
    """The held-out test's rule: the gain exceeds SIGNIFICANCE standard errors and MIN_REL_GAIN x the
    held-out RMS ``base_px`` of the model it is measured against."""
    return bool(gain > SIGNIFICANCE * se and gain > MIN_REL_GAIN * base_px and gain > 0)


@dataclass(frozen=True, eq=False)
class PoseModelDecision:
    """The pose-model test: pooled held-out RMS (px, all cameras, K fixed) with the tracked poses exact and
    with their noise estimated (on the chosen side), the paired gain of the estimated model (px, mean over
    views) with its standard error and view count, the estimated model's pose sigmas, and the model chosen
    ('estimated' or 'exact'). The side test before it: ``side`` (POSE_SIDES: the one whose estimated model
    is compared with the exact one), ``side_px`` and ``side_score`` (side -> pooled held-out RMS, px, and
    mean held-out score per view, nats (:func:`.joint.view_log_score`), of the sides tried; one entry where
    the side was given), and the paired score gain of the 'mocap' side over the 'marker' side (nats per
    view) with its standard error (NaN where only one side was tried)."""

    exact_px: float
    estimated_px: float
    gain_px: float
    gain_se_px: float
    n_views: int
    estimated_sigma_mm: float
    estimated_sigma_deg: float
    chosen: str
    side: str = "marker"
    side_px: dict = field(default_factory=dict)
    side_score: dict = field(default_factory=dict)
    side_gain: float = float("nan")
    side_gain_se: float = float("nan")

    @property
    def side_reason(self) -> str:
        """The side test as text."""
        if len(self.side_px) < 2:
            return f"pose noise in the {self.side} frame (given)"
        if self.side == "mocap":
            verdict = "the tracking system's frame scores significantly better and its RMS is no higher: taken"
        elif self.side_px["mocap"] > self.side_px["marker"] and self.side_gain > SIGNIFICANCE * self.side_gain_se:
            verdict = "the tracking system's frame scores better but its RMS is higher: the marker frame is kept"
        else:
            verdict = "the tracking system's frame does not score significantly better: the marker frame is kept"
        return (f"pose noise side by held-out score (negative log predictive density of each left-out view, "
                f"lower is better): marker frame {self.side_score['marker']:.2f} nats per view "
                f"({self.side_px['marker']:.3f} px), the tracking system's (mocap / flange) frame "
                f"{self.side_score['mocap']:.2f} nats ({self.side_px['mocap']:.3f} px); the tracking system's "
                f"frame's gain {self.side_gain:+.2f} +- {self.side_gain_se:.2f} nats per view, {verdict}")

    @property
    def reason(self) -> str:
        verdict = ("the poses taken as exact do not predict significantly better: the pose-noise model is kept"
                   if self.chosen == "estimated" else
                   "the poses taken as exact predict significantly better: they are taken as exact")
        return (f"{self.side_reason}; tracked-pose model by held-out error: {self.exact_px:.3f} px with the poses "
                f"exact, {self.estimated_px:.3f} px with their noise estimated ({self.side} frame, "
                f"{self.estimated_sigma_mm:.3f} mm, {self.estimated_sigma_deg:.4f} deg); gain {self.gain_px:+.4f} "
                f"+- {self.gain_se_px:.4f} px over {self.n_views} views, {verdict}")

    def as_dict(self) -> dict:
        return {"held_out_exact_px": self.exact_px, "held_out_estimated_px": self.estimated_px,
                "gain_px": self.gain_px, "gain_se_px": self.gain_se_px, "views": self.n_views,
                "estimated_sigma_mm": self.estimated_sigma_mm, "estimated_sigma_deg": self.estimated_sigma_deg,
                "chosen": self.chosen, "side": self.side,
                "held_out_side_px": dict(self.side_px), "held_out_side_score": dict(self.side_score),
                "side_gain": self.side_gain, "side_gain_se": self.side_gain_se, "reason": self.reason}


def _pooled_rms(h: dict) -> float:
    e = [r for x in h.values() for r in x.per_view_rms_px.values()]
    return float(np.sqrt(np.mean(np.square(e)))) if e else float("nan")


def choose_side(h_marker: dict, h_mocap: dict) -> tuple[str, float, float]:
    """The side of the pose noise from the held-out figures ({camera: HeldOut}) of the estimated model on each
    side: 'mocap' where its score gain over 'marker' (nats per view, paired over the views) exceeds
    SIGNIFICANCE standard errors and its pooled held-out RMS is no higher, else 'marker'. Returns (side, gain,
    its standard error)."""
    gain, se, _ = paired_gain(h_marker, h_mocap, set(h_marker) | set(h_mocap), key="per_view_score")
    ok = significant(gain, se, 0.0) and _pooled_rms(h_mocap) <= _pooled_rms(h_marker)
    return ("mocap" if ok else "marker"), gain, se


def _mean_score(h: dict) -> float:
    e = [r for x in h.values() for r in x.per_view_score.values()]
    return float(np.mean(e)) if e else float("nan")


def choose_pose_model(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, candidates, *,
                      folds: int = FOLDS, sides=POSE_SIDES, **solve_kwargs
                      ) -> tuple[JointResult, dict, dict, PoseModelDecision]:
    """Choose the tracked-pose model by held-out error (module docstring): the side of the pose noise among
    ``sides`` (both: 'mocap' only where it scores the left-out views significantly better than 'marker',
    paired over the views, gain > SIGNIFICANCE standard errors, and its pooled held-out RMS is no higher; one:
    given), then the
    estimated noise on that side against the poses exact; then the intrinsics under it
    (:func:`choose_intrinsics`, reusing the K-fixed solve of the chosen model). ``solve_kwargs`` must not
    set ``pose_noise`` or ``pose_side``. Clock unknowns (``solve_kwargs['clocks']``) are unknowns of the first
    solve (the first side, K fixed) only; the other pose models are solved and scored with every view at its
    clocks (as the folds are, :func:`held_out`); the K-refined solve carries them again (it may be kept), and
    a kept K-fixed solve that was scored without them is solved again with them (issue 13: the model choice's
    clock cost is then about one solve's, not four).

    Returns (final JointResult, {camera: HeldOut}, {camera: IntrinsicsDecision}, PoseModelDecision).
    """
    sides = tuple(s for s in POSE_SIDES if s in sides)
    if not sides:
        raise CalibrationError(f"choose_pose_model: sides must be among {', '.join(POSE_SIDES)}")
    base = dict(solve_kwargs, refine_intrinsics=set())
    fixed, at_clock = {}, views
    for i, (mode, pn, side) in enumerate([("estimated", "estimate", s) for s in sides] + [("exact", None, "marker")]):
        kw = dict(base, pose_noise=pn, pose_side=side)
        if i:  # scored at the first solve's clocks (issue 13): only a kept solve carries the clock unknowns
            kw["clocks"] = None
        j = solve_joint(cameras, at_clock, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, **kw)
        if not i:
            at_clock = _at_solved_clocks(j, views)
        fixed[(mode, side) if pn else mode] = (j, held_out(j, cameras, grid_corner0_mm, folds=folds, **kw))
    side, side_gain, side_se = sides[0], float("nan"), float("nan")
    if len(sides) == 2:
        side, side_gain, side_se = choose_side(fixed[("estimated", "marker")][1], fixed[("estimated", "mocap")][1])
    fixed["estimated"] = fixed[("estimated", side)]
    (j_est, h_est), (_, h_ex) = fixed["estimated"], fixed["exact"]
    gain, se, nv = paired_gain(h_ex, h_est, set(h_ex) | set(h_est))
    exact_px = _pooled_rms(h_ex)
    chosen = "exact" if significant(-gain, se, _pooled_rms(h_est)) else "estimated"
    dec = PoseModelDecision(exact_px=exact_px, estimated_px=_pooled_rms(h_est), gain_px=gain,
                            gain_se_px=se, n_views=nv, estimated_sigma_mm=float(j_est.pose_sigma_mm),
                            estimated_sigma_deg=float(j_est.pose_sigma_deg), chosen=chosen, side=side,
                            side_px={s: _pooled_rms(fixed[("estimated", s)][1]) for s in sides},
                            side_score={s: _mean_score(fixed[("estimated", s)][1]) for s in sides},
                            side_gain=side_gain, side_gain_se=side_se)
    log.info(dec.reason)
    j, h, decisions = choose_intrinsics(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm,
                                        candidates, folds=folds, fixed=fixed[chosen],
                                        **dict(solve_kwargs, pose_noise="estimate" if chosen == "estimated" else None,
                                               pose_side=side))
    return j, h, decisions, dec


@dataclass(frozen=True, eq=False)
class IntrinsicsDecision:
    """Per camera: held-out RMS with K fixed / refined, the paired gain (px, mean over views) with its
    standard error, and whether the refined K was kept."""

    fixed_px: float
    refined_px: float
    gain_px: float
    gain_se_px: float
    refined: bool


def choose_intrinsics(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, candidates, *,
                      folds: int = FOLDS, fixed=None, **solve_kwargs) -> tuple[JointResult, dict, dict]:
    """Solve with K fixed and with the ``candidates``' K refined; keep each candidate's refinement only where
    its held-out error drops significantly (see the module docstring). ``fixed``: the K-fixed (JointResult,
    {camera: HeldOut}) of the same model when already solved.

    Returns (final JointResult, {camera: HeldOut} of it, {camera: IntrinsicsDecision} for the candidates).
    """
    kw = dict(solve_kwargs)
    base = dict(kw, refine_intrinsics=set())
    if fixed is None:
        j_fix = solve_joint(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, **base)
        h_fix = held_out(j_fix, cameras, grid_corner0_mm, folds=folds, **base)
    else:
        j_fix, h_fix = fixed
    candidates = set(candidates) & set(j_fix.cameras)
    if not candidates:
        return (*_kept_with_clocks(j_fix, h_fix, cameras, views, T_mocap_cam_init, T_marker_corner0_init,
                                   grid_corner0_mm, folds, base), {})
    ref_kw = dict(kw, refine_intrinsics=candidates)
    j_ref = solve_joint(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, **ref_kw)
    h_ref = held_out(j_ref, cameras, grid_corner0_mm, folds=folds, **ref_kw)
    decisions, keep = {}, set()
    for n in sorted(candidates):
        if n not in h_fix or n not in h_ref:
            continue
        gain, se, _ = paired_gain(h_fix, h_ref, {n})
        ok = significant(gain, se, h_fix[n].rms_px)
        decisions[n] = IntrinsicsDecision(fixed_px=h_fix[n].rms_px, refined_px=h_ref[n].rms_px, gain_px=gain,
                                          gain_se_px=se, refined=ok)
        if ok:
            keep.add(n)
        log.info("camera %s: held-out %.3f px with K fixed, %.3f px refined (gain %.3f +- %.3f px): %s", n,
                 h_fix[n].rms_px, h_ref[n].rms_px, gain, se, "refined" if ok else "kept")
    if keep == candidates:
        return j_ref, h_ref, decisions
    if not keep:
        return (*_kept_with_clocks(j_fix, h_fix, cameras, views, T_mocap_cam_init, T_marker_corner0_init,
                                   grid_corner0_mm, folds, base), decisions)
    fin_kw = dict(kw, refine_intrinsics=keep)
    j = solve_joint(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, **fin_kw)
    return j, held_out(j, cameras, grid_corner0_mm, folds=folds, **fin_kw), decisions


def _at_solved_clocks(j: JointResult, views: dict) -> dict:
    """``views`` ({camera: [BoardView]}) moved to the solved clocks of ``j`` (first order,
    :meth:`.joint.JointCameraResult.at_solved_clock`; unchanged where ``j`` had no clock unknown for a camera)."""
    return {n: j.cameras[n].at_solved_clock(v) if n in j.cameras else list(v) for n, v in views.items()}


def _has_clock_unknowns(j: JointResult, clocks) -> bool:
    return any(n in j.cameras and np.isfinite(j.cameras[n].clock_ref_s) for n in (clocks or {}))


def _kept_with_clocks(j, h, cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, folds, kw):
    """The kept K-fixed solve ``j`` (with its held-out figures ``h``) as the final one: itself where it carries the
    clock unknowns of ``kw['clocks']`` (or there are none), else solved again with them (it was scored at the first
    solve's clocks, :func:`choose_pose_model`) with its held-out figures anew."""
    if not kw.get("clocks") or _has_clock_unknowns(j, kw["clocks"]):
        return j, h
    j = solve_joint(cameras, views, T_mocap_cam_init, T_marker_corner0_init, grid_corner0_mm, **kw)
    return j, held_out(j, cameras, grid_corner0_mm, folds=folds, **kw)
