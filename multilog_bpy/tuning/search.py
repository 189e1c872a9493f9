"""Searches for the camera pose (and clock offset) that best match the hand masks.

The unknowns are a correction ``p = (tx, ty, tz, rx, ry, rz, dt)`` to an initial camera:
translation ``t`` in mm and rotation vector ``r`` in degrees, both in the initial camera's own (OpenCV)
frame, and ``dt`` in ms added to the clock offset::

    T_mocap_cam = T_mocap_cam0 @ [R(r) | t],     clock_offset_s = clock_offset0_s + dt / 1000

so ``tz`` moves the camera along its viewing direction and ``rx``, ``ry`` swing the image up/down and
left/right about the camera centre.

* :func:`grid_search`: the paper's method: every combination of a few offsets per degree of freedom in a
  configured range around the initial pose (optionally repeated around the best with a finer range); the
  best pose is accepted only when its mean IoU passes a threshold.
* :func:`optimize`: coarse-to-fine pattern search (Hooke-Jeeves style compass moves with step expansion
  and halving) over the six degrees of freedom and the clock offset, derivative-free, maximising the mean
  IoU, which is piecewise constant at the pixel scale and so poorly suited to gradients.
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from ..errors import InputError
from ..transforms import invert_T

log = logging.getLogger(__name__)

PARAM_NAMES = ("tx_mm", "ty_mm", "tz_mm", "rx_deg", "ry_deg", "rz_deg", "dt_ms")


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` onto direction ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-15:
        return np.eye(3)
    return Rotation.from_rotvec(axis / s * np.arctan2(s, float(a @ b))).as_matrix()


def correction_T(p, pivot_cam_mm=None) -> np.ndarray:
    """``T_cam0_cam (4, 4)`` of correction ``p (7,)`` (only its first six entries are used).

    Without a pivot this is ``[R(r) | t]``. With ``pivot_cam_mm (3,)`` (a point in the initial camera's
    frame, typically the centre of the observed objects), the translation is an orbit: the camera
    centre moves by ``t`` and turns so that the pivot stays where it was in the image; ``R(r)`` then
    turns about the camera centre. This decouples the six degrees of freedom: translation then mostly
    changes parallax and scale, rotation mostly shifts and rolls the image.
    """
    p = np.asarray(p, dtype=np.float64)
    T = np.eye(4)
    R = Rotation.from_rotvec(np.radians(p[3:6])).as_matrix()
    if pivot_cam_mm is not None and np.any(p[:3]):
        q = np.asarray(pivot_cam_mm, dtype=np.float64)
        R = _align(q, q - p[:3]) @ R
    T[:3, :3] = R
    T[:3, 3] = p[:3]
    return T


def apply_correction(T_mocap_cam0: np.ndarray, clock_offset0_s: float, p,
                     pivot_cam_mm=None) -> tuple[np.ndarray, float]:
    """The corrected ``(T_mocap_cam (4, 4) mm, clock_offset_s)`` for correction ``p (7,)`` (see module
    and :func:`correction_T`)."""
    p = np.asarray(p, dtype=np.float64)
    return (np.asarray(T_mocap_cam0, dtype=np.float64) @ correction_T(p, pivot_cam_mm),
            float(clock_offset0_s) + p[6] / 1000.0)


def correction_from(T_mocap_cam0: np.ndarray, T_mocap_cam: np.ndarray) -> np.ndarray:
    """The plain (pivot-free) six-DoF correction ``(6,)`` taking ``T_mocap_cam0`` to ``T_mocap_cam``."""
    D = invert_T(T_mocap_cam0) @ np.asarray(T_mocap_cam, dtype=np.float64)
    return np.concatenate([D[:3, 3], np.degrees(Rotation.from_matrix(D[:3, :3]).as_rotvec())])


def objects_centre_cam_mm(objective, T_mocap_cam: np.ndarray, clock_offset_s: float) -> np.ndarray | None:
    """Mean position ``(3,)`` mm of the observed objects' origins in the camera frame (None if no pose is
    valid or the centre is not in front of the camera): the pivot for :func:`correction_T`."""
    T_obj, valid = objective.object_poses(clock_offset_s)
    if not np.any(valid):
        return None
    centre = invert_T(T_mocap_cam) @ np.append(T_obj[valid, :3, 3].mean(0), 1.0)
    return centre[:3] if centre[2] > 0 else None


def camera_change(T_mocap_cam0: np.ndarray, T_mocap_cam: np.ndarray) -> dict:
    """How a camera moved: centre shift (mocap frame, mm; its norm; its component along the initial
    viewing direction) and rotation angle (deg)."""
    d = np.asarray(T_mocap_cam, float)[:3, 3] - np.asarray(T_mocap_cam0, float)[:3, 3]
    R = np.asarray(T_mocap_cam0, float)[:3, :3].T @ np.asarray(T_mocap_cam, float)[:3, :3]
    angle = float(np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec())))
    return {"centre_shift_mm": [float(x) for x in d], "translation_mm": float(np.linalg.norm(d)),
            "along_view_mm": float(d @ np.asarray(T_mocap_cam0, float)[:3, 2]), "rotation_deg": angle}


@dataclass(frozen=True, eq=False)
class SearchResult:
    """What a search found for one camera.

    Attributes:
        method: 'grid' or 'optimize'.
        T_mocap_cam: (4, 4) float64 mm, the pose to use (the initial one when not accepted).
        clock_offset_s: the clock offset to use (s).
        correction: (7,) float64, the applied correction ``p`` (zeros when not accepted), see module.
        pivot_cam_mm: (3,) the orbit pivot in the initial camera frame, or None (plain parametrisation).
        iou_before, iou_after: mean IoU over the fit masks at the initial and the returned pose.
        best_iou: best mean IoU seen (equals ``iou_after`` when accepted).
        n_evaluations: objective evaluations spent.
        accepted: whether the search result replaced the initial pose.
        note: why not accepted, or "".
        seconds: wall time.
    """

    method: str
    T_mocap_cam: np.ndarray
    clock_offset_s: float
    correction: np.ndarray
    pivot_cam_mm: np.ndarray | None
    iou_before: float
    iou_after: float
    best_iou: float
    n_evaluations: int
    accepted: bool
    note: str = ""
    seconds: float = 0.0


class _Counter:
    """Wraps ``objective.mean_iou`` over corrections, keeps the best, drives a progress bar."""

    def __init__(self, objective, T0, offset0, bar, pivot=None):
        self.objective, self.T0, self.offset0, self.bar, self.pivot = objective, T0, offset0, bar, pivot
        self.n = 0
        self.best_p = np.zeros(7)
        self.best_f = -np.inf

    def __call__(self, p) -> float:
        T, off = apply_correction(self.T0, self.offset0, p, self.pivot)
        f = self.objective.mean_iou(T, off)
        self.n += 1
        if f > self.best_f:
            self.best_f, self.best_p = f, np.array(p, dtype=np.float64)
            if self.bar is not None:
                self.bar.set_postfix_str(f"IoU {f:.4f}")
        if self.bar is not None:
            self.bar.update(1)
        return f

    def soft(self, p, soft_px: float) -> float:
        """The smooth surrogate at correction ``p`` (counted, but never the best: not an IoU)."""
        T, off = apply_correction(self.T0, self.offset0, p, self.pivot)
        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
        return self.objective.mean_iou(T, off, soft_px=soft_px)


def _result(method, counter, T0, offset0, f0, accepted, note, t_start) -> SearchResult:
    p = counter.best_p if accepted else np.zeros(7)
    T, off = apply_correction(T0, offset0, p, counter.pivot)
    return SearchResult(method=method, T_mocap_cam=T, clock_offset_s=off, correction=p,
                        pivot_cam_mm=counter.pivot, iou_before=f0,
                        iou_after=counter.best_f if accepted else f0, best_iou=counter.best_f,
                        n_evaluations=counter.n, accepted=accepted, note=note,
                        seconds=time.perf_counter() - t_start)


def grid_search(objective, T_mocap_cam0: np.ndarray, clock_offset0_s: float, *,
                translation_mm: float = 30.0, rotation_deg: float = 0.6, clock_ms: float = 0.0,
                steps: int = 3, rounds: int = 3, threshold: float = 0.9, orbit: bool = False,
                progress: bool = True) -> SearchResult:
    """The paper's grid search around the initial camera pose.

    Each round evaluates every combination of ``steps`` evenly spaced offsets in
    ``[-translation_mm, translation_mm]`` for tx, ty, tz, ``[-rotation_deg, rotation_deg]`` for rx, ry, rz
    and ``[-clock_ms, clock_ms]`` for dt (``steps**6`` evaluations with the default ``clock_ms = 0``; a
    range of 0 leaves that degree of freedom out); the next round centres on the best and divides the ranges
    by ``steps - 1``. The best pose is accepted when its mean fit IoU is >= ``threshold`` and better than the
    initial one.

    Args:
        objective: a :class:`~multilog_bpy.tuning.objective.CameraObjective` (or anything with
            ``mean_iou(T_mocap_cam, clock_offset_s)``).
    """
    if steps < 2 or rounds < 1:
        raise InputError(f"grid search needs steps >= 2 and rounds >= 1, got steps={steps}, rounds={rounds}")
    if translation_mm < 0 or rotation_deg < 0 or clock_ms < 0:
        raise InputError("grid ranges must be >= 0")
    t_start = time.perf_counter()
    half_all = np.array([translation_mm] * 3 + [rotation_deg] * 3 + [clock_ms], dtype=np.float64)
    active = np.flatnonzero(half_all > 0)  # a zero range fixes that degree of freedom
    dims = len(active)
    if dims == 0:
        raise InputError("grid search: every range is 0, nothing to search")
    half = half_all[active]
    total = rounds * steps ** dims + 1
    with tqdm(total=total, desc=f"grid {objective.camera.name}", unit="eval", disable=not progress or None,
              leave=False) as bar:
        f = _Counter(objective, T_mocap_cam0, clock_offset0_s, bar,
                     objects_centre_cam_mm(objective, T_mocap_cam0, clock_offset0_s) if orbit else None)
        f0 = f(np.zeros(7))
        centre = np.zeros(7)
        unit = np.linspace(-1.0, 1.0, steps)
        for _ in range(rounds):
            for combo in itertools.product(unit, repeat=dims):
                p = centre.copy()
                p[active] += half * np.array(combo)
                f(p)
            centre = f.best_p.copy()
            half = half / (steps - 1)
    better = f.best_f > f0
    accepted = bool(better and f.best_f >= threshold)
    note = "" if accepted else (f"best fit IoU {f.best_f:.4f} is below the threshold {threshold:.4f}" if better
                                else "no pose in the grid beats the initial one")
    return _result("grid", f, T_mocap_cam0, clock_offset0_s, f0, accepted, note, t_start)


def _pattern_search(fn, counter, x, fx, base, dims, scale, min_scale, max_evaluations, direction):
    """Compass/pattern search maximising ``fn`` from ``x`` (value ``fx``); see :func:`optimize`.
    Returns (x, fx); stops when the scale falls below ``min_scale`` or ``counter.n`` reaches the budget."""
    f = fn
    while scale >= min_scale and counter.n < max_evaluations:
        x_sweep = x.copy()
        improved = False
        for d in dims:
            step = base[d] * scale
            for sign in (direction[d], -direction[d]):
                if counter.n >= max_evaluations:
                    break
                y = x.copy()
                y[d] += sign * step
                fy = f(y)
                if fy > fx + 1e-12:
                    x, fx, improved = y, fy, True
                    direction[d] = sign
                    mult = 2.0  # expand while it keeps improving (up to 32 steps at once)
                    while counter.n < max_evaluations and mult <= 32.0:
                        y = x.copy()
                        y[d] += sign * step * mult
                        fy = f(y)
                        if fy > fx + 1e-12:
                            x, fx = y, fy
                            mult *= 2.0
                        else:
                            break
                    break
        if improved:
            if counter.n < max_evaluations:
                y = x + (x - x_sweep)
                fy = f(y)
                if fy > fx + 1e-12:
                    x, fx = y, fy
        else:
            scale *= 0.5
    return x, fx


def optimize(objective, T_mocap_cam0: np.ndarray, clock_offset0_s: float, *,
             translation_step_mm: float = 16.0, rotation_step_deg: float = 0.16, clock_step_ms: float = 8.0,
             tune_clock: bool = True, min_scale: float = 1.0 / 128, max_evaluations: int = 4000,
             soft_px=(256.0, 64.0, 16.0), soft_below: float = 0.05, orbit: bool = True,
             restarts: int = 4, restart_spread: float = 1.0, seed: int = 0,
             progress: bool = True) -> SearchResult:
    """Coarse-to-fine pattern search maximising the mean IoU over the correction ``p`` (see module).

    Starting from steps ``(translation_step_mm, rotation_step_deg, clock_step_ms)``, each sweep tries
    every degree of freedom in both directions (the last successful direction first), keeps any strict
    improvement and keeps doubling the step in that direction while it improves; after an improving
    sweep it tries the pattern move (repeating the sweep's total displacement). A sweep without
    improvement halves the steps, down to ``min_scale`` times the initial ones. Stops there or after
    ``max_evaluations``. Then ``restarts`` more searches start from random points about
    ``restart_spread`` initial steps around the best so far (seeded by ``seed``: deterministic) with half
    the initial steps: with few masks the IoU has several basins a few pixels apart, and the best is
    kept. The result is always accepted when it beats the initial pose.

    When the initial mean IoU is below ``soft_below`` (silhouettes next to, not on, their masks: the IoU
    is flat there), coarse stages first maximise the smooth surrogate ``mean_iou(..., soft_px=s)`` for
    each ``s`` of ``soft_px`` in turn (masks with a linear fall-off ``s`` px wide, see
    :meth:`CameraObjective.ious`), each down to 1/8 of the steps; the plain IoU then takes over. The
    plain IoU alone recovers errors of ~0.4 m / 4 deg on the synthetic problem as long as the
    silhouettes overlap their masks somewhat.
    """
    if translation_step_mm <= 0 or rotation_step_deg <= 0 or (tune_clock and clock_step_ms <= 0):
        raise InputError("optimizer steps must be > 0")
    t_start = time.perf_counter()
    base = np.array([translation_step_mm] * 3 + [rotation_step_deg] * 3 + [clock_step_ms if tune_clock else 0.0])
    dims = [d for d in range(7) if base[d] > 0]
    pivot = objects_centre_cam_mm(objective, T_mocap_cam0, clock_offset0_s) if orbit else None
    with tqdm(total=max_evaluations, desc=f"optimize {objective.camera.name}", unit="eval",
              disable=not progress or None, leave=False) as bar:
        f = _Counter(objective, T_mocap_cam0, clock_offset0_s, bar, pivot)
        x = np.zeros(7)
        fx = f0 = f(x)
        direction = np.ones(7)
        if f0 < soft_below:
            xs = x
            for sp in np.atleast_1d(soft_px):
                if sp <= 0:
                    continue
                xs, _ = _pattern_search(lambda p, sp=sp: f.soft(p, sp), f, xs, f.soft(xs, sp), base, dims, 1.0,
                                        1.0 / 8, max_evaluations, direction)
            fs = f(xs)
            if fs > fx:
                x, fx = xs, fs
        x, fx = _pattern_search(f, f, x, fx, base, dims, 1.0, min_scale, max_evaluations, direction)
        rng = np.random.default_rng(seed)
        for _ in range(int(restarts)):
            if f.n >= max_evaluations:
                break
            # restart from a random point about one initial step from the best so far (other basins)
            y = f.best_p + rng.normal(0.0, 1.0, 7) * base * restart_spread
            y, fy = _pattern_search(f, f, y, f(y), base, dims, 0.5, min_scale, max_evaluations, np.ones(7))
            if fy > fx:
                x, fx = y, fy
    accepted = bool(f.best_f > f0)
    return _result("optimize", f, T_mocap_cam0, clock_offset0_s, f0, accepted,
                   "" if accepted else "no correction beats the initial pose", t_start)
