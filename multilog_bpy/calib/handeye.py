"""Closed-form start without a good nominal board offset: robot-world hand-eye per camera.

The calibration equation ``T_cam_corner0(k) = T_cam_mocap @ T_mocap_marker(k) @ T_marker_corner0`` is
OpenCV's robot-world hand-eye problem ``A X = Z B`` (``cv2.calibrateRobotWorldHandEye``, Shah's method):
``A = T_cam_corner0(k)`` (a planar PnP of view k, OpenCV's "world2cam" with the board as the world),
``B = T_mocap_marker(k)`` ("base2gripper", the mocap frame as the gripper), ``X = T_corner0_marker``
("base2world") and ``Z = T_cam_mocap`` ("gripper2cam").

A detection may be read from any of the grid's symmetric corners (see :mod:`.board`). Before the closed
form, each view's reading is chosen so that the relative rotations agree: for two views i, j the angle of
``R_cam_corner0(i) R_cam_corner0(j)^T`` equals the angle of ``R_mocap_marker(i) R_mocap_marker(j)^T``
whatever the two unknown transforms (the camera rotation only conjugates it); a wrong reading of one of
the two turns it by the grid symmetry (180 deg about the board normal), which breaks the equality.

The result is known only up to the grid's symmetry: ``T_marker_corner0 @ S`` (S a symmetry of the grid,
e.g. the 180-degree turn that puts corner0 at the opposite corner) explains the images equally well and
gives the same cameras. :func:`board_offset_start` picks the variant nearest the session's nominal offset,
which therefore only has to be right to within 90 deg.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..errors import CalibrationError
from ..transforms import invert_T, make_T, pose_error
from .board import grid_orderings
from .localize import MIN_VIEWS, BoardView, _planar_pnp

log = logging.getLogger(__name__)

MIN_PAIR_ANGLE_DEG = 3.0
"""View pairs whose board rotation differs by less than this carry no reading information (angle test)."""


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """Closed-form solution of one camera.

    Attributes:
        T_mocap_cam: (4, 4) mm.
        T_marker_corner0: (4, 4) mm, for the readings chosen here (up to the grid symmetry).
        n_views: views used.
        median_error_px: median corner error of the views predicted by the closed form.
    """

    T_mocap_cam: np.ndarray
    T_marker_corner0: np.ndarray
    n_views: int
    median_error_px: float


def grid_symmetries(grid_corner0_mm: np.ndarray, cols: int, rows: int) -> list[tuple[str, np.ndarray]]:
    """The proper (non-mirror) symmetries of the grid as rigid transforms S (4, 4) of the corner0 frame:
    ``grid[perm] = S @ grid`` for the reading ``perm`` of that name (identity first)."""
    g = np.asarray(grid_corner0_mm, np.float64)
    out = []
    for name, perm in grid_orderings(cols, rows, mirrors=False):
        # Kabsch: S maps g onto g[perm]
        a, b = g - g.mean(0), g[perm] - g[perm].mean(0)
        U, _, Vt = np.linalg.svd(b.T @ a)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        out.append((name, make_T(R, g[perm].mean(0) - R @ g.mean(0))))
    return out


def _angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle (deg) of (..., 3, 3) matrices."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _choose_readings(R_cam_corner0: np.ndarray, valid: np.ndarray, R_mocap_marker: np.ndarray) -> np.ndarray:
    """Reading index per view (-1: none) by the relative-rotation angle test (module docstring).

    R_cam_corner0: (V, O, 3, 3) PnP rotation of each view under each reading; valid: (V, O) bool.
    Greedy: the view with the most informative pairs goes first with its first valid reading; every
    other view takes the reading whose angles agree best (median absolute difference) with the views
    already placed, most informative first.
    """
    V = valid.shape[0]
    ang_m = _angle_deg(R_mocap_marker[:, None] @ np.swapaxes(R_mocap_marker[None], -1, -2))  # (V, V)
    info = (ang_m > MIN_PAIR_ANGLE_DEG)
    choice = np.full(V, -1)
    usable = valid.any(axis=1)
    if not usable.any():
        return choice
    order = sorted(np.flatnonzero(usable), key=lambda i: -int(info[i][usable].sum()))
    first = order[0]
    choice[first] = int(np.flatnonzero(valid[first])[0])
    placed = [first]
    for j in order[1:]:
        best, best_s = -1, np.inf
        for o in np.flatnonzero(valid[j]):
            d = []
            for i in placed:
                if not info[i, j]:
                    continue
                a = _angle_deg(R_cam_corner0[i, choice[i]] @ R_cam_corner0[j, o].T)
                d.append(abs(float(a) - float(ang_m[i, j])))
            s = float(np.median(d)) if d else np.inf
            if s < best_s:
                best, best_s = int(o), s
        if best < 0:
            best = int(np.flatnonzero(valid[j])[0]) if not placed else -1
        if best >= 0:
            choice[j] = best
            placed.append(j)
    return choice


def _shah(T_cam_corner0: list[np.ndarray], T_mocap_marker: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(T_cam_mocap, T_marker_corner0) by cv2.calibrateRobotWorldHandEye (Shah)."""
    R_w2c = [T[:3, :3] for T in T_cam_corner0]
    t_w2c = [T[:3, 3].reshape(3, 1) for T in T_cam_corner0]
    R_b2g = [T[:3, :3] for T in T_mocap_marker]
    t_b2g = [T[:3, 3].reshape(3, 1) for T in T_mocap_marker]
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(R_w2c, t_w2c, R_b2g, t_b2g,
                                                                method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH)
    T_c0_marker = make_T(R_b2w, t_b2w.ravel())
    return make_T(R_g2c, t_g2c.ravel()), invert_T(T_c0_marker)


def solve_handeye(camera: Camera, views: list[BoardView], grid_corner0_mm: np.ndarray, cols: int, rows: int,
                  *, name: str = "camera") -> HandEyeResult:
    """Closed-form camera pose and board offset of one camera from its views (corners as detected).

    Raises CalibrationError naming the camera when fewer than MIN_VIEWS views give a front-facing PnP or the
    board's rotations do not span two axes (the hand-eye problem is then degenerate).
    """
    grid = np.asarray(grid_corner0_mm, np.float64)
    orders = grid_orderings(cols, rows, mirrors=False)
    V, n_orders = len(views), len(orders)
    T_cam_corner0_pnp = np.tile(np.eye(4), (V, n_orders, 1, 1))
    valid = np.zeros((V, n_orders), bool)
    for i, v in enumerate(views):
        for k, (_, perm) in enumerate(orders):
            T = _planar_pnp(camera, grid, v.corners_px[perm])
            if T is not None and T[:3, 2] @ T[:3, 3] > 0:  # board's front to the camera
                T_cam_corner0_pnp[i, k], valid[i, k] = T, True
    R_m = np.stack([v.T_mocap_marker[:3, :3] for v in views]) if views else np.zeros((0, 3, 3))
    choice = _choose_readings(T_cam_corner0_pnp[:, :, :3, :3], valid, R_m)
    use = np.flatnonzero(choice >= 0)
    if len(use) < MIN_VIEWS:
        raise CalibrationError(f"camera {name!r}: only {len(use)} board view(s) give a pose, the closed-form "
                               f"hand-eye start needs {MIN_VIEWS}")
    rv = Rotation.from_matrix(R_m[use]).as_rotvec()
    if np.linalg.svd(rv - rv.mean(0), compute_uv=False)[1] < np.radians(1.0):
        raise CalibrationError(f"camera {name!r}: the board turned about one axis only in its views; the "
                               "closed-form hand-eye start is degenerate")
    T_cam_mocap_cf, T_marker_corner0 = None, None
    for _round in range(3):
        T_cam_mocap_cf, T_marker_corner0 = _shah([T_cam_corner0_pnp[i, choice[i]] for i in use],
                                                 [views[i].T_mocap_marker for i in use])
        # re-read every view against the closed-form prediction (repairs greedy mistakes)
        new = choice.copy()
        for i in range(V):
            pred = T_cam_mocap_cf @ views[i].T_mocap_marker @ T_marker_corner0
            errs = [pose_error(T_cam_corner0_pnp[i, k], pred)[1] if valid[i, k] else np.inf for k in range(n_orders)]
            new[i] = int(np.argmin(errs)) if np.isfinite(min(errs)) else -1
        if np.array_equal(new, choice):
            break
        choice = new
        use = np.flatnonzero(choice >= 0)
    errs = []
    T_cam_mocap = T_cam_mocap_cf
    for i in use:
        v = views[i]
        uv, front = camera.project_world(T_cam_mocap, (v.T_mocap_marker @ T_marker_corner0
                                                       @ np.c_[grid, np.ones(len(grid))].T
                                                       ).T[:, :3])
        e = np.linalg.norm(uv - v.corners_px[orders[choice[i]][1]], axis=1)
        errs.append(float(np.median(e)) if front.all() else np.inf)
    return HandEyeResult(T_mocap_cam=invert_T(T_cam_mocap), T_marker_corner0=T_marker_corner0, n_views=len(use),
                         median_error_px=float(np.median(errs)))


def nearest_symmetric(T_marker_corner0: np.ndarray, T_target: np.ndarray, symmetries) -> np.ndarray:
    """The variant ``T_marker_corner0 @ S`` (S from :func:`grid_symmetries`) whose rotation is nearest
    ``T_target``'s."""
    cands = [T_marker_corner0 @ S for _, S in symmetries]
    return cands[int(np.argmin([pose_error(T, T_target)[1] for T in cands]))]


def board_offset_start(cameras: dict[str, Camera], views: dict[str, list[BoardView]], grid_corner0_mm, cols: int,
                       rows: int, T_nominal: np.ndarray | None = None) -> tuple[np.ndarray, dict, list[str]]:
    """A board offset start from the closed-form solutions of all cameras.

    Each camera with enough views gives a closed-form ``T_marker_corner0`` (up to the grid symmetry); the
    camera with the smallest median prediction error (ties: more views) is the reference; the variant of it
    nearest ``T_nominal`` (identity when None) is returned.

    Returns:
        (T_marker_corner0 (4, 4), {camera: HandEyeResult}, [camera: reason] of the cameras that gave none).
    Raises:
        CalibrationError when no camera gives a closed-form solution (each camera's reason).
    """
    results, failed = {}, []
    for n in sorted(cameras):
        try:
            results[n] = solve_handeye(cameras[n], views.get(n, []), grid_corner0_mm, cols, rows, name=n)
        except CalibrationError as exc:
            failed.append(str(exc))
    if not results:
        raise CalibrationError("closed-form board offset: no camera gives one: " + "; ".join(failed))
    ref = min(results, key=lambda n: (results[n].median_error_px, -results[n].n_views))
    T_target = np.eye(4) if T_nominal is None else np.asarray(T_nominal, np.float64)
    T = nearest_symmetric(results[ref].T_marker_corner0, T_target, grid_symmetries(grid_corner0_mm, cols, rows))
    log.info("closed-form board offset from camera %s (%d views, median error %.2f px)", ref, results[ref].n_views,
             results[ref].median_error_px)
    return T, results, failed
