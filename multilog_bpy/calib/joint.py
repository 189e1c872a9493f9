"""Joint robust localization: every camera's ``T_mocap_cam`` and the board's ``T_marker_corner0`` (one
physical unknown shared by all cameras), optionally the intrinsics, by robust least squares (soft-L1 by
default, as ``scipy.optimize.least_squares`` defines it) on all corner reprojection residuals.

The solver is a small robust Levenberg-Marquardt of our own (IRLS weights, grouped forward differences
over the known sparsity, dense normal equations): ``least_squares`` with a sparse Jacobian must use inexact
LSMR steps, and on 8 cameras with free intrinsics views it stopped at 200 evaluations after ~2 minutes
without converging; the dense normal equations have only a few hundred unknowns.

Parameters are small corrections around a start (the paper solution per camera, the nominal board
offset): ``T_cam_mocap = [Rot(w_c) R0_c | t0_c + v_c]`` and ``T_marker_corner0 = T0 @ [Rot(w_b) | v_b]``.
Uncertainties are 1-sigma values from the Gauss-Newton covariance ``s^2 (J^T J)^+`` at the solution
(``s^2`` = robust cost per degree of freedom); they measure how well the residuals pin the parameters
down, not mocap or model biases.

The board offset is only observable when the board turns about at least two different axes across the
views (as in hand-eye calibration); otherwise it is kept at its start and a warning says so.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.linalg import block_diag, cho_factor, cho_solve
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..errors import CalibrationError
from ..transforms import invert_T, make_T
from .localize import MIN_VIEWS, BoardView

log = logging.getLogger(__name__)

MIN_ROTATION_SPREAD_DEG = 2.0
"""Smallest second principal spread of the board's rotations for the board offset to be solved."""
PRIOR_NOISE_PX = 0.3
"""Corner noise (px) assumed when weighing the board-offset prior against the reprojection residuals."""
BOARD_PRIOR = (15.0, 1.5)
"""Default 1-sigma (mm, deg) of the session's nominal board offset: how far the user's number may be off."""
POSE_SIDES = ("marker", "mocap")
"""Where a capture's tracked-pose error sits (``solve_joint``'s ``pose_side``): 'marker', in the tracked body's
frame, ``T_mocap_marker(true) = T_mocap_marker(measured) @ E`` (a mocap rigid body: its rotation error turns
about the body); 'mocap', in the tracking system's frame, ``T_mocap_marker(true) = E @ T_mocap_marker(measured)``
(a robot hand-eye set with the roles swapped, the flange playing the mocap frame: the robot's error arises at
the flange, ``T_base_flange(true) = T_base_flange(measured) @ E_f``, i.e. ``E = inv(E_f)`` on the left of
``T_flange_base``). The same isotropic prior on E's 6 components is a different noise model on each side."""


@dataclass(frozen=True, eq=False)
class JointCameraResult:
    """One camera of a joint solve.

    Attributes:
        camera: intrinsics (refined when asked, else the input).
        T_mocap_cam: (4, 4) float64 mm.
        rms_px: RMS of this camera's corner residuals (px), with the tracked-pose corrections when modelled.
        rms_measured_poses_px: the same RMS with the tracked poses as measured (no corrections; the figure
            to compare with a solve that treats them as exact).
        views: views used; per_view_rms_px: (len(views),) float64 px.
        dropped: ((view name, reason), ...) dropped by the joint solve.
        sigma_center_mm: 1-sigma of the camera centre (root of the covariance trace, mm).
        sigma_rotation_deg: 1-sigma of the camera rotation (deg).
        sigma_intrinsics: 1-sigma of (fx, fy, cx, cy, dist...) when refined, else None.
        clock_offset_change_s, clock_drift_change_ppm: the change the solve made to the camera's clock (offset
            at its :class:`ClockUnknown`'s ``ref_s``, drift; 0 where its clock was not an unknown).
        sigma_clock_offset_s, sigma_clock_drift_ppm: their 1-sigma (NaN where not solved).
        clock_corr: the correlation of the offset's and the drift's errors (NaN where the drift is not solved).
        clock_ref_s: the clock unknowns' reference instant (NaN where the clock was not an unknown).
        jack_center_mm, jack_rotation_deg: leave-one-capture-out jackknife 1-sigma of the camera centre and
            rotation (:func:`capture_jackknife`; NaN where not computed or below JACK_MIN_CAPTURES captures),
            with the fixed K's share (``consider_*``) added in quadrature: the jackknife holds K fixed.
        consider_center_mm, consider_rotation_deg: the share of the fixed K's uncertainty (``intrinsics_sigma``)
            in ``sigma_*`` and ``jack_*``: the root of the variance it adds (0 where no camera's K is held
            with an ``intrinsics_sigma``; a refined camera coupled to one through the board and shared
            captures gets a share too).
    """

    camera: Camera
    T_mocap_cam: np.ndarray
    rms_px: float
    views: tuple
    per_view_rms_px: np.ndarray
    dropped: tuple
    sigma_center_mm: float
    sigma_rotation_deg: float
    sigma_intrinsics: np.ndarray | None = None
    rms_measured_poses_px: float = float("nan")
    clock_offset_change_s: float = 0.0
    clock_drift_change_ppm: float = 0.0
    sigma_clock_offset_s: float = float("nan")
    sigma_clock_drift_ppm: float = float("nan")
    clock_corr: float = float("nan")
    clock_ref_s: float = float("nan")
    jack_center_mm: float = float("nan")
    jack_rotation_deg: float = float("nan")
    consider_center_mm: float = 0.0
    consider_rotation_deg: float = 0.0

    def at_solved_clock(self, views) -> list:
        """``views`` of this camera (with ``t_cam_s`` and ``twist``) at the instants of the solved clock (first
        order; unchanged where the clock was not an unknown): e.g. held-out views of the same camera."""
        if not np.isfinite(self.clock_ref_s):
            return list(views)
        a, b = self.clock_offset_change_s, self.clock_drift_change_ppm * 1e-6
        return [v.shifted(a + b * (v.t_cam_s - self.clock_ref_s)) for v in views]


@dataclass(frozen=True)
class ClockUnknown:
    """A camera whose clock is an unknown of the joint solve: each of its views' instants moves by
    ``dt = a + b * (t_cam_s - ref_s) / span_s`` (s; ``b`` only with ``drift``), its marker pose along its
    :attr:`~.localize.BoardView.twist` (the board's velocity): the board seen while it moves ties the camera's
    time to space. ``a`` is the offset's change at ``ref_s``, ``b / span_s`` the drift's (x 1e6 ppm).
    ``drift_prior_ppm``: with ``drift``, a Gaussian prior of the whole drift (``drift_ppm0``, the start's, plus
    the change) at 0 with this 1-sigma (quartz clocks differ by tens of ppm), so that views over a short span
    give a drift no wilder than clocks are; None: no prior."""

    ref_s: float
    span_s: float
    drift: bool = False
    drift_ppm0: float = 0.0
    drift_prior_ppm: float | None = None


@dataclass(frozen=True, eq=False)
class JointResult:
    """Result of :func:`solve_joint`.

    Attributes:
        cameras: name -> JointCameraResult.
        T_marker_corner0: (4, 4) float64 mm, the recovered (or kept) board offset.
        board_refined: False when the board offset was kept at its start (not observable / not asked).
        sigma_board_translation_mm, sigma_board_rotation_deg: its 1-sigma (NaN when not refined).
        rms_px: RMS of all residuals (px).
        rotation_spread_deg: the board's rotation spread that decided observability.
        messages: warnings raised while solving.
        pose_sigma_mm, pose_sigma_deg: tracked-pose noise per capture (estimated or given; NaN: poses exact).
        pose_side: the frame of that noise (POSE_SIDES; '' when the poses are exact).
        corner_sigma_px: estimated corner noise (NaN when no variance components were estimated).
        n_captures: distinct board captures (pose errors modelled) in the solve.
        jack_board_mm, jack_board_deg: leave-one-capture-out jackknife 1-sigma of the board offset (NaN when
            not refined or not computed; with the fixed Ks' share added, as the cameras'); jack_captures: the
            captures it left out in turn (0: not computed).
        consider_board_mm, consider_board_deg: the fixed Ks' share in the board offset's sigmas (as the
            cameras' ``consider_*``; 0 where none).
    """

    cameras: dict
    T_marker_corner0: np.ndarray
    board_refined: bool
    sigma_board_translation_mm: float
    sigma_board_rotation_deg: float
    rms_px: float
    rotation_spread_deg: float
    messages: tuple = field(default_factory=tuple)
    pose_sigma_mm: float = float("nan")
    pose_sigma_deg: float = float("nan")
    corner_sigma_px: float = float("nan")
    n_captures: int = 0
    jack_board_mm: float = float("nan")
    jack_board_deg: float = float("nan")
    jack_captures: int = 0
    pose_side: str = ""
    consider_board_mm: float = 0.0
    consider_board_deg: float = 0.0


def apply_pose_error(T_mocap_marker: np.ndarray, d: np.ndarray, side: str) -> np.ndarray:
    """Tracked poses ``T_mocap_marker (V, 4, 4)`` corrected by ``d (V, 6)`` = [v mm, w rad] each:
    ``T @ [Rot(w) | v]`` on the 'marker' side, ``[Rot(w) | v] @ T`` on the 'mocap' side (POSE_SIDES)."""
    d = np.asarray(d, np.float64).reshape(-1, 6)
    E = np.tile(np.eye(4), (len(d), 1, 1))
    E[:, :3, :3] = Rotation.from_rotvec(d[:, 3:6]).as_matrix()
    E[:, :3, 3] = d[:, 0:3]
    return T_mocap_marker @ E if side == "marker" else E @ T_mocap_marker


def view_log_score(camera: Camera, T_cam_mocap: np.ndarray, view: BoardView, T_marker_corner0: np.ndarray,
                   grid_corner0_mm: np.ndarray, corner_sigma_px: float, pose_sigma: tuple, side: str,
                   step: float = 1e-6) -> float:
    """Negative log predictive density (nats) of ``view``'s corners at its measured pose under the pose-noise
    model: the residuals ``r (2N,)`` at the measured pose, marginal over the capture's unknown pose error,
    are ``N(0, C)``, ``C = s^2 I + J P J^T`` (``s`` = ``corner_sigma_px``, ``P`` = diag of ``pose_sigma``
    (mm, rad) squared over [v, w], ``J (2N, 6)`` the residuals' forward-difference derivative in the
    correction on ``side``, linearised at the measured pose); returns ``0.5 (r^T C^-1 r + log det C +
    2N log 2 pi)`` by the Woodbury identity and the determinant lemma (6 x 6). The held-out test of the pose
    noise's side scores each left-out view by it (:func:`.heldout.choose_pose_model`): the RMS weighs
    every pixel alike and cannot tell which 6-dof error shape the data have."""
    M = np.asarray(view.T_mocap_marker, np.float64)[None]
    grid = np.asarray(grid_corner0_mm, np.float64)

    def res(d):
        T = np.asarray(T_cam_mocap) @ apply_pose_error(M, d, side)[0] @ T_marker_corner0
        return _Problem._project_cam(camera, grid @ T[:3, :3].T + T[:3, 3], view.corners_px)

    r = res(np.zeros(6))
    J = np.stack([(res(step * np.eye(6)[k]) - r) / step for k in range(6)], axis=1)
    s2 = float(corner_sigma_px) ** 2
    p = np.array([pose_sigma[0]] * 3 + [pose_sigma[1]] * 3, np.float64) ** 2
    # C^-1 = (I - J (s2 P^-1 + J^T J)^-1 J^T) / s2;  det C = s2^n det(I + P J^T J / s2)
    A = J.T @ J
    u = J.T @ r
    quad = (r @ r - u @ np.linalg.solve(s2 * np.diag(1.0 / p) + A, u)) / s2
    logdet = r.size * np.log(s2) + np.linalg.slogdet(np.eye(6) + (p[:, None] * A) / s2)[1]
    return float(0.5 * (quad + logdet + r.size * np.log(2 * np.pi)))


def rotation_spread_deg(T_mocap_marker: np.ndarray) -> float:
    """Second principal spread (deg) of a set of rotations ``(M, 4, 4)`` about their first: near 0 when the
    board only turned about one axis (or not at all)."""
    R = np.asarray(T_mocap_marker)[:, :3, :3]
    if len(R) < 3:
        return 0.0
    rv = Rotation.from_matrix(np.swapaxes(R[:1], -1, -2) @ R).as_rotvec()
    rv = rv - rv.mean(0)
    s = np.linalg.svd(rv, compute_uv=False)
    return float(np.degrees(s[1] / np.sqrt(len(R))))


def _rot(w: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(w).as_matrix()


def _skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


class _Problem:
    """Residual function over all cameras.

    Parameter layout: [board 6 | cam 6 each | intrinsics each | free view 6 each]. Residual layout: per
    camera its mocap views' corners, then (all cameras) the free views' corners. Free views are board
    images without a mocap pose (``intrinsics/`` close-ups) that only constrain the intrinsics, each with
    its own pose ``T_cam_corner0 = [Rot(w) R0 | t0 + v]``; they are used only when refining intrinsics.
    """

    def __init__(self, cameras, views, T_cam_mocap0, T_marker_corner0_start, grid, refine_board, refine_intrinsics,
                 free_views=None, free_T0=None, board_prior=None, captures=None, pose_sigma=None,
                 corner_sigma_px=1.0, intrinsics_prior=None, clocks=None, pose_side="marker"):
        self.names = list(cameras)
        self.cameras = cameras
        self.grid = np.asarray(grid, np.float64)
        self.T_marker_corner0_start = np.asarray(T_marker_corner0_start, np.float64)
        self.T0 = {n: np.asarray(T_cam_mocap0[n], np.float64) for n in self.names}
        self.refine_board = refine_board
        # refine_intrinsics: a set of camera names (those whose K and dist are unknowns)
        self.refine_intrinsics = set(refine_intrinsics)
        self.marker = {n: np.stack([v.T_mocap_marker for v in views[n]]) for n in self.names}
        self.obs = {n: np.concatenate([v.corners_px for v in views[n]]) for n in self.names}
        self.n_views = {n: len(views[n]) for n in self.names}
        nb = 6 if refine_board else 0
        self.cam_slice, k = {}, nb
        for n in self.names:
            self.cam_slice[n] = slice(k, k + 6)
            k += 6
        self.intr_slice = {}
        for n in self.names:
            m = 4 + len(cameras[n].dist) if n in self.refine_intrinsics else 0
            self.intr_slice[n] = slice(k, k + m)
            k += m
        k = self._clock_params(clocks, views, k)
        # free views: (camera, corners (N, 2), T_cam_corner0 start, param slice)
        self.free = []
        if self.refine_intrinsics and free_views:
            for n in sorted(self.refine_intrinsics & set(self.names), key=self.names.index):
                for uv, T0 in zip(free_views.get(n, ()), free_T0.get(n, ()), strict=False):
                    self.free.append((n, np.asarray(uv, np.float64), np.asarray(T0, np.float64), slice(k, k + 6)))
                    k += 6
        # tracked-pose errors: one 6-vector per capture (a board pose seen by one or more cameras),
        # T_mocap_marker(true) = T_mocap_marker(measured) @ [Rot(w) | v] ('marker' side) or
        # [Rot(w) | v] @ T_mocap_marker(measured) ('mocap' side)
        if pose_side not in POSE_SIDES:
            raise CalibrationError(f"pose_side must be one of {', '.join(POSE_SIDES)}, got {pose_side!r}")
        self.pose_side = pose_side
        self.captures = None if captures is None or pose_sigma is None else \
            {n: np.asarray(captures[n], int) for n in self.names}
        self.n_captures = 0 if self.captures is None else int(max(c.max() for c in self.captures.values())) + 1
        self.pose_start = k
        k += 6 * self.n_captures
        self.pose_sigma = pose_sigma  # (sigma_mm, sigma_rad)
        self.corner_sigma_px = float(corner_sigma_px)
        self.n_params = k
        self.res_slice, r = {}, 0
        for n in self.names:
            m = 2 * len(self.obs[n])
            self.res_slice[n] = slice(r, r + m)
            r += m
        self.free_res = []
        for f in self.free:
            self.free_res.append(slice(r, r + 2 * len(f[1])))
            r += 2 * len(f[1])
        self.n_mocap_res = self.res_slice[self.names[-1]].stop if self.names else 0
        # prior on the board offset: 6 residuals PRIOR_NOISE_PX * (v / sigma_mm, w / sigma_rad)
        self.prior = None
        if refine_board and board_prior is not None:
            sig = np.array([board_prior[0]] * 3 + [np.radians(board_prior[1])] * 3)
            self.prior = (slice(r, r + 6), PRIOR_NOISE_PX / sig)
            r += 6
        self.n_robust = self.prior[0].start if self.prior else r
        self.intr_prior = {}
        for n in self.names:
            if n in self.refine_intrinsics and intrinsics_prior and n in intrinsics_prior:
                m = self.intr_slice[n].stop - self.intr_slice[n].start
                std = np.maximum(np.asarray(intrinsics_prior[n], np.float64)[:m], 1e-9)
                self.intr_prior[n] = (slice(r, r + m), std)
                r += m
        self.clock_prior = {}
        for n, c in self.clocks.items():
            if c.drift and c.drift_prior_ppm:
                self.clock_prior[n] = r
                r += 1
        self.pose_res = slice(r, r + 6 * self.n_captures)
        r += 6 * self.n_captures
        self.n_res = r
        self._groups: list | None = None  # the Jacobian's column groups with their residual blocks (built once)
        self._free_stack: dict = {}  # per camera its free views' starts, stacked (residuals_free)

    def _clock_params(self, clocks, views, k: int) -> int:
        """Lay out the clock unknowns from parameter ``k`` on: per camera [a (s), b (s at the end of its span)]
        of its :class:`ClockUnknown`; returns the next free parameter."""
        self.clocks = {n: clocks[n] for n in self.names if clocks and n in clocks}
        self.clock_slice, self.clock_u, self.twist = {}, {}, {}
        for n in self.names:
            c = self.clocks.get(n)
            m = 0 if c is None else (2 if c.drift else 1)
            self.clock_slice[n] = slice(k, k + m)
            k += m
            if c is not None:
                t = np.array([v.t_cam_s for v in views[n]], np.float64)
                if not np.all(np.isfinite(t)) or any(v.twist is None for v in views[n]):
                    raise CalibrationError(f"camera {n!r}: a clock unknown of the joint solve needs every view's "
                                           "t_cam_s and twist")
                self.clock_u[n] = (t - c.ref_s) / max(c.span_s, 1e-9)
                self.twist[n] = np.stack([v.twist for v in views[n]])
        return k

    def pose_delta(self, x):
        """(n_captures, 6) pose corrections [v mm, w rad]."""
        return x[self.pose_start:self.pose_start + 6 * self.n_captures].reshape(-1, 6)

    def marker_T(self, x, n):
        """Camera ``n``'s board marker poses (V, 4, 4), at its views' instants moved by its clock unknowns
        (first order along each view's twist), with the capture corrections when modelled."""
        M = self.marker[n]
        sl = self.clock_slice[n]
        if sl.stop > sl.start:
            p = x[sl]
            dt = p[0] + (p[1] * self.clock_u[n] if p.size > 1 else 0.0) * np.ones(len(M))
            tw = self.twist[n]
            M = M.copy()
            M[:, :3, :3] = Rotation.from_rotvec(tw[:, 3:6] * dt[:, None]).as_matrix() @ M[:, :3, :3]
            M[:, :3, 3] += tw[:, 0:3] * dt[:, None]
        if self.captures is None:
            return M
        return apply_pose_error(M, self.pose_delta(x)[self.captures[n]], self.pose_side)

    def clock_shift_s(self, x, n) -> tuple[float, float]:
        """Camera ``n``'s clock unknowns ``(a s, b s)`` at ``x`` (0 where not unknowns)."""
        p = x[self.clock_slice[n]]
        return (float(p[0]) if p.size else 0.0), (float(p[1]) if p.size > 1 else 0.0)

    def pose_prior_scale(self):
        """(6,) weights of the pose-prior residuals: corner sigma / pose sigma (px per mm, px per rad)."""
        st, sr = self.pose_sigma
        return self.corner_sigma_px / np.array([st] * 3 + [sr] * 3)

    def board_T(self, x):
        if not self.refine_board:
            return self.T_marker_corner0_start
        return self.T_marker_corner0_start @ make_T(_rot(x[3:6]), x[0:3])

    def cam_T(self, x, n):
        p = x[self.cam_slice[n]]
        T0 = self.T0[n]
        return make_T(_rot(p[0:3]) @ T0[:3, :3], T0[:3, 3] + p[3:6])

    def camera(self, x, n):
        cam = self.cameras[n]
        if n not in self.refine_intrinsics:
            return cam
        p = x[self.intr_slice[n]]
        K = cam.K.copy()
        K[0, 0] += p[0]
        K[1, 1] += p[1]
        K[0, 2] += p[2]
        K[1, 2] += p[3]
        return cam.with_(K=K, dist=cam.dist + p[4:])

    @staticmethod
    def _project_cam(cam, pts_cam, obs):
        """Residuals (2N,) of camera-frame points ``pts_cam (N, 3)`` against ``obs (N, 2)``."""
        uv = cv2.projectPoints(pts_cam, np.zeros(3), np.zeros(3), cam.K, cam.dist)[0].reshape(-1, 2)
        r = uv - obs
        r[pts_cam[:, 2] <= 1e-6] = 1e4  # behind the camera: a large, finite residual
        return r.ravel()

    def residuals_camera(self, x, n, T_marker_corner0=None):
        T_marker_corner0 = self.board_T(x) if T_marker_corner0 is None else T_marker_corner0
        T_cam_corner0 = self.cam_T(x, n) @ self.marker_T(x, n) @ T_marker_corner0  # (V, 4, 4)
        pts = (np.einsum("vij,nj->vni", T_cam_corner0[:, :3, :3], self.grid)
               + T_cam_corner0[:, None, :3, 3]).reshape(-1, 3)
        return self._project_cam(self.camera(x, n), pts, self.obs[n])

    def residuals_free(self, x, n):
        """Residuals of camera ``n``'s free views (stacked in order)."""
        if n not in self._free_stack:  # (first parameter, R0 (F, 3, 3), t0 (F, 3), corners): consecutive poses
            items = [f for f in self.free if f[0] == n]
            self._free_stack[n] = (items[0][3].start, np.stack([T0[:3, :3] for _, _, T0, _ in items]),
                                   np.stack([T0[:3, 3] for _, _, T0, _ in items]),
                                   np.concatenate([uv for _, uv, _, _ in items]))
        k, R0, t0, obs = self._free_stack[n]
        p = x[k:k + 6 * len(R0)].reshape(-1, 6)
        R = Rotation.from_rotvec(p[:, 0:3]).as_matrix() @ R0
        pts = (np.einsum("vij,nj->vni", R, self.grid) + (t0 + p[:, 3:6])[:, None, :]).reshape(-1, 3)
        return self._project_cam(self.camera(x, n), pts, obs)

    def __call__(self, x):
        T_marker_corner0 = self.board_T(x)
        parts = [self.residuals_camera(x, n, T_marker_corner0) for n in self.names]
        parts += [self.residuals_free(x, n) for n in self.names if any(f[0] == n for f in self.free)]
        return np.concatenate(parts + self._tail(x))

    def _free_rows(self, n) -> slice:
        """The residual rows of camera ``n``'s free views (contiguous; empty where it has none)."""
        rs = [r for f, r in zip(self.free, self.free_res, strict=True) if f[0] == n]
        return slice(rs[0].start, rs[-1].stop) if rs else slice(0, 0)

    def _tail(self, x) -> list:
        """The prior residuals (board, intrinsics, drift, tracked poses), after the corners' in ``__call__``."""
        parts = []
        if self.prior is not None:
            parts.append(x[0:6] * self.prior[1])
        for n, (_, std) in self.intr_prior.items():
            parts.append(self.corner_sigma_px * x[self.intr_slice[n]] / std)
        for n in self.clock_prior:
            c = self.clocks[n]
            drift = c.drift_ppm0 + self.clock_shift_s(x, n)[1] / max(c.span_s, 1e-9) * 1e6
            parts.append(np.array([self.corner_sigma_px * drift / c.drift_prior_ppm]))
        if self.n_captures:
            parts.append((self.pose_delta(x) * self.pose_prior_scale()).ravel())
        return parts

    def residuals_rows(self, x, f0, blocks):
        """The residuals at ``x`` where only the ``blocks`` (:meth:`_row_blocks`) can differ from ``f0``: those
        evaluated anew, the rest copied (the same values as ``self(x)`` on every row the blocks cover)."""
        f = f0.copy()
        T_marker_corner0 = self.board_T(x) if any(k == "cam" for k, _ in blocks) else None
        for kind, n in blocks:
            if kind == "cam":
                f[self.res_slice[n]] = self.residuals_camera(x, n, T_marker_corner0)
            elif kind == "free":
                f[self._free_rows(n)] = self.residuals_free(x, n)
            else:
                tail = self._tail(x)
                if tail:
                    t = np.concatenate(tail)
                    f[f.size - t.size:] = t
        return f

    def _row_blocks(self, rows: np.ndarray) -> list:
        """The residual blocks that hold any of ``rows``: ('cam', n) corner residuals of camera n, ('free', n)
        its free views', ('tail', None) the priors (evaluated together, cheap)."""
        mark = np.zeros(self.n_res, bool)
        mark[rows] = True
        out = [("cam", n) for n in self.names if mark[self.res_slice[n]].any()]
        out += [("free", n) for n in self.names if mark[self._free_rows(n)].any()]
        tail0 = self.free_res[-1].stop if self.free else self.n_mocap_res
        return out + ([("tail", None)] if mark[tail0:].any() else [])

    def column_groups(self):
        """Groups of structurally orthogonal columns for finite differences: [[(column, rows), ...], ...]."""
        rows = {n: np.arange(self.res_slice[n].start, self.res_slice[n].stop) for n in self.names}
        free_rows = {n: [np.arange(rs.start, rs.stop)
                         for f, rs in zip(self.free, self.free_res, strict=False) if f[0] == n]
                     for n in self.names}
        groups = []
        if self.refine_board:
            mocap_rows = np.concatenate([rows[n] for n in self.names] +
                                        ([np.arange(self.prior[0].start, self.prior[0].stop)] if self.prior else []))
            groups += [[(j, mocap_rows)] for j in range(6)]
        groups += [[(self.cam_slice[n].start + j, rows[n]) for n in self.names] for j in range(6)]
        width = {n: self.intr_slice[n].stop - self.intr_slice[n].start for n in self.names}
        for j in range(max(width.values(), default=0)):
            groups.append([(self.intr_slice[n].start + j, np.concatenate(
                [rows[n]] + free_rows[n] + ([np.arange(self.intr_prior[n][0].start, self.intr_prior[n][0].stop)]
                                            if n in self.intr_prior else [])))
                for n in self.names if j < width[n]])
        cw = {n: self.clock_slice[n].stop - self.clock_slice[n].start for n in self.names}
        for j in range(max(cw.values(), default=0)):
            groups.append([(self.clock_slice[n].start + j, rows[n] if j == 0 or n not in self.clock_prior else
                            np.append(rows[n], self.clock_prior[n])) for n in self.names if j < cw[n]])
        if self.n_captures:
            N2 = 2 * len(self.grid)
            cap_rows = [[] for _ in range(self.n_captures)]
            for n in self.names:
                for i, c in enumerate(self.captures[n]):
                    s0 = self.res_slice[n].start + N2 * i
                    cap_rows[c].append(np.arange(s0, s0 + N2))
            for c in range(self.n_captures):
                cap_rows[c].append(np.arange(self.pose_res.start + 6 * c, self.pose_res.start + 6 * c + 6))
            cap_rows = [np.concatenate(rr) for rr in cap_rows]
            groups += [[(self.pose_start + 6 * c + j, cap_rows[c]) for c in range(self.n_captures)]
                       for j in range(6)]
        if self.free:
            groups += [[(sl.start + j, np.arange(rs.start, rs.stop)) for (_, _, _, sl), rs in
                        zip(self.free, self.free_res, strict=False)] for j in range(6)]
        return groups

    def jacobian(self, x, f0, step: float = 1e-6):
        """Forward-difference Jacobian (sparse CSR, n_res x n_params) at ``x`` with residuals ``f0`` (``self(x)``):
        per group of columns only the residual blocks its columns reach are evaluated (:meth:`residuals_rows`;
        the same numbers as evaluating all: e.g. a clock unknown's column evaluates its camera's corners only, not
        the other cameras' nor the free views)."""
        if self._groups is None:
            self._groups = [(g, self._row_blocks(np.concatenate([rows for _, rows in g])))
                            for g in self.column_groups()]
        ri, ci, vals = [], [], []
        for g, blocks in self._groups:
            x1 = x.copy()
            for c, _ in g:
                x1[c] += step
            f1 = self.residuals_rows(x1, f0, blocks)
            for c, rows in g:
                ri.append(rows)
                ci.append(np.full(rows.size, c))
                vals.append((f1[rows] - f0[rows]) / step)
        return csr_matrix((np.concatenate(vals), (np.concatenate(ri), np.concatenate(ci))),
                          shape=(self.n_res, self.n_params))


def _robust(r: np.ndarray, loss: str, f_scale: float) -> tuple[float, np.ndarray]:
    """Robust cost ``0.5 f^2 sum rho((r/f)^2)`` and the IRLS weights ``rho'`` (as scipy's least_squares)."""
    z = (r / f_scale) ** 2
    if loss == "linear":
        rho, w = z, np.ones_like(z)
    elif loss == "soft_l1":
        rho, w = 2.0 * (np.sqrt(1.0 + z) - 1.0), 1.0 / np.sqrt(1.0 + z)
    elif loss == "huber":
        sz = np.sqrt(np.maximum(z, 1e-300))
        rho, w = np.where(z <= 1.0, z, 2.0 * sz - 1.0), np.where(z <= 1.0, 1.0, 1.0 / sz)
    else:
        raise CalibrationError(f"loss must be linear, soft_l1 or huber, got {loss!r}")
    return 0.5 * f_scale ** 2 * float(rho.sum()), w


def _cost(prob, r, loss, f_scale):
    """Robust cost on the corner residuals, plain squares on the priors' (they are Gaussian by design)."""
    c1, w1 = _robust(r[:prob.n_robust], loss, f_scale)
    tail = r[prob.n_robust:]
    return c1 + 0.5 * float(tail @ tail), np.concatenate([w1, np.ones(tail.size)])


def _cov_scaled(H: np.ndarray) -> np.ndarray:
    """pinv(H) with Jacobi scaling (parameters are px, mm, rad, unitless)."""
    d = np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hs = H / np.outer(d, d)
    try:  # Cholesky when positive definite (fast); the pseudo-inverse where a direction is unobservable
        c = cho_factor(Hs)
        inv = cho_solve(c, np.eye(len(Hs)))
        if np.all(np.isfinite(inv)) and np.abs(inv).max() < 1e10:
            return inv / np.outer(d, d)
    except np.linalg.LinAlgError:
        pass
    return np.linalg.pinv(Hs, rcond=1e-10, hermitian=True) / np.outer(d, d)


POSE_OUTLIER_Z = 5.0
"""A capture whose pose correction exceeds this many sigmas (6-dof Mahalanobis length) is an outlier: its
views are dropped (a wrong or slipped tracked pose)."""
POSE_SIGMA_START = (1.0, 0.1)
"""Start (mm, deg) of the tracked-pose noise estimate."""
POSE_SIGMA_FLOOR = (0.005, 0.0005)
"""Smallest pose noise (mm, deg) the estimate may reach (exact poses would make the prior singular)."""


def _solve_vce(prob, x, loss, f_scale, estimate_pose: bool, max_iter: int = 5):
    """LM solve with variance-component estimation of the corner noise and (``estimate_pose``) the tracked
    pose noise: each group's variance = its weighted squared residuals / its redundancy (Foerstner), the
    redundancy of a group g being ``n_g - trace(N^-1 J_g^T W_g J_g)``. Returns _lm's tuple."""
    vce = prob.n_captures > 0 or bool(prob.intr_prior)
    for _it in range(max_iter if vce else 1):
        x, r, J, w, cost = _lm(prob, x, loss, f_scale)
        if not vce:
            break
        JW = J.multiply(w[:, None]).tocsr()
        Ninv = _cov_scaled((J.T @ JW).toarray())

        def red(rows, J=J, JW=JW, Ninv=Ninv):
            return rows.size - float(np.sum(Ninv * (J[rows].T @ JW[rows]).toarray()))

        rc = np.arange(prob.n_robust)
        s_c = float(np.sqrt(np.sum(w[rc] * r[rc] ** 2) / max(red(rc), 1.0)))
        old = (prob.corner_sigma_px, *(prob.pose_sigma or (1.0, 1.0)))
        new_sig = prob.pose_sigma
        if prob.n_captures and estimate_pose:
            d = prob.pose_delta(x)
            base = prob.pose_res.start + 6 * np.arange(prob.n_captures)[:, None]
            rt, rr = (base + np.arange(3)).ravel(), (base + 3 + np.arange(3)).ravel()
            st = np.sqrt(np.sum(d[:, 0:3] ** 2) / max(red(rt), 1e-3))
            sr = np.sqrt(np.sum(d[:, 3:6] ** 2) / max(red(rr), 1e-3))
            new_sig = (max(float(st), POSE_SIGMA_FLOOR[0]), max(float(sr), np.radians(POSE_SIGMA_FLOOR[1])))
        prob.corner_sigma_px = max(s_c, 1e-3)
        prob.pose_sigma = new_sig
        now = (prob.corner_sigma_px, *(prob.pose_sigma or (1.0, 1.0)))
        if max(abs(a / b - 1.0) for a, b in zip(now, old, strict=False)) < 0.05:
            break
    if vce:  # solution, residuals and Jacobian at the final weights, converged or not: the sigmas ``prob`` keeps
        # (and reports) are those it is solved with (issue 20: on six real views the rotation's estimate was still
        # rising after 5 rounds, and the covariances built later at the kept sigmas, the consider share's among
        # them, then differed from the Jacobian's by a floor of 0.27 mm that was no K uncertainty)
        x, r, J, w, cost = _lm(prob, x, loss, f_scale)
    return x, r, J, w, cost


def _consider_intrinsics(prob, x, views, free_views, free_T0, board_prior, intrinsics_prior, consider, loss,
                         f_scale, s2, clocks=None):
    """The covariance at the solution ``x`` of ``prob`` with the fixed K of the ``consider`` cameras as
    unknowns under their prior (values unchanged): (problem with them, x in its layout, covariance)."""
    refine = prob.refine_intrinsics | set(consider)
    fv = {n: v for n, v in (free_views or {}).items() if n in prob.refine_intrinsics}
    kcov = {n: intrinsics_covariance(consider[n], 4 + len(prob.cameras[n].dist)) for n in consider}
    # (the consider cameras' prior rows touch only their K columns, which the covariance below leaves out)
    p2 = _Problem(prob.cameras, views, prob.T0, prob.T_marker_corner0_start, prob.grid, prob.refine_board, refine,
                  fv, free_T0,
                  board_prior, prob.captures, prob.pose_sigma, prob.corner_sigma_px,
                  {**(intrinsics_prior or {}), **{n: np.sqrt(np.diag(c)).tolist() for n, c in kcov.items()}}, clocks,
                  prob.pose_side)
    x2 = np.zeros(p2.n_params)
    if prob.refine_board:
        x2[0:6] = x[0:6]
    for n in prob.names:
        x2[p2.cam_slice[n]] = x[prob.cam_slice[n]]
        if n in prob.refine_intrinsics:
            x2[p2.intr_slice[n]] = x[prob.intr_slice[n]]
        x2[p2.clock_slice[n]] = x[prob.clock_slice[n]]
    for (_, _, _, s1), (_, _, _, s2_) in zip(prob.free, p2.free, strict=False):
        x2[s2_] = x[s1]
    x2[p2.pose_start:p2.pose_start + 6 * p2.n_captures] = x[prob.pose_start:prob.pose_start + 6 * prob.n_captures]
    r2 = p2(x2)
    J2 = p2.jacobian(x2, r2)
    w2 = _cost(p2, r2, loss, f_scale)[1]
    H2 = (J2.T @ J2.multiply(w2[:, None]).tocsr()).toarray()
    # consider covariance: the others' covariance with K fixed, plus the K covariance carried through the
    # solution's sensitivity to K (dx/dK = -H_xx^-1 H_xK): S C_KK S^T, with C_KK whole (Zhang's coefficients are
    # correlated: fx with fy by 0.98-0.99 on the real sets); the data do not shrink it
    k_idx = np.concatenate([np.arange(p2.intr_slice[n].start, p2.intr_slice[n].stop) for n in consider])
    x_idx = np.setdiff1d(np.arange(p2.n_params), k_idx)
    Cxx = _cov_scaled(H2[np.ix_(x_idx, x_idx)])
    S = -Cxx @ H2[np.ix_(x_idx, k_idx)]
    C_kk = block_diag(*[kcov[n] for n in consider])
    cov = np.zeros((p2.n_params, p2.n_params))
    cov[np.ix_(x_idx, x_idx)] = s2 * Cxx + S @ C_kk @ S.T
    cov[np.ix_(k_idx, k_idx)] = C_kk
    return p2, x2, cov


def intrinsics_covariance(k, m: int) -> np.ndarray:
    """The (m, m) covariance of a camera's (fx, fy, cx, cy, dist...) from ``solve_joint``'s ``intrinsics_sigma``
    entry ``k``: a covariance matrix (Zhang's whole, :func:`.intrinsics.zhang_covariance`; its first m rows and
    columns) or a vector of 1-sigmas (the coefficients independent: the diagonal). A coefficient whose variance
    is below 1e-12 (1-sigma 1e-6: one the distortion model fixes) has none, nor any correlation."""
    a = np.asarray(k, np.float64)
    if a.ndim == 2:
        if a.shape[0] != a.shape[1] or a.shape[0] < m:
            raise CalibrationError(f"intrinsics covariance must be square and at least {m} x {m}, got {a.shape}")
        c = 0.5 * (a[:m, :m] + a[:m, :m].T)
    else:
        c = np.diag(a[:m] ** 2)
    off = np.diag(c) < 1e-12
    c[off, :] = 0.0
    c[:, off] = 0.0
    return c


def _consider_share(prob0: _Problem, cov0: np.ndarray, prob: _Problem, cov: np.ndarray) -> np.ndarray:
    """The fixed K's share of the consider covariance ``cov`` (``prob``'s layout, :func:`_consider_intrinsics`)
    in the layout of ``prob0`` (K fixed, model covariance ``cov0``): each camera's and the board's 6 x 6 block
    of ``cov - cov0``, zero elsewhere. The capture jackknife scatters the captures with K held, so it cannot
    see this share: it is added to it (issue 20)."""
    out = np.zeros_like(cov0)
    blocks = [(prob0.cam_slice[n], prob.cam_slice[n]) for n in prob0.names]
    if prob0.refine_board:
        blocks.append((slice(0, 6), slice(0, 6)))
    for s0, s1 in blocks:
        out[s0, s0] = cov[s1, s1] - cov0[s0, s0]
    return out


def group_captures(views: dict, tol_mm: float = 1.0, tol_deg: float = 0.2) -> dict:
    """Capture index per view: {camera: (V,) int}; views of any cameras whose measured board poses are
    within ``tol_mm`` and ``tol_deg`` of a capture's first view share it (one physical board pose, one
    tracked-pose error)."""
    reps, out = [], {}
    for n in sorted(views):
        ids = []
        for v in views[n]:
            T = v.T_mocap_marker
            for c, R in enumerate(reps):
                if np.linalg.norm(T[:3, 3] - R[:3, 3]) <= tol_mm and \
                        np.degrees(np.arccos(np.clip((np.trace(R[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1))) <= tol_deg:
                    ids.append(c)
                    break
            else:
                ids.append(len(reps))
                reps.append(T)
        out[n] = np.array(ids, int)
    return out


def _lm(prob, x, loss: str, f_scale: float, max_iter: int = 100):
    """Robust Levenberg-Marquardt (IRLS weights, Marquardt damping, dense normal equations: the parameter
    count is small, the residuals many). Returns (x, residuals, sparse Jacobian, weights, cost)."""
    r = prob(x)
    cost, w = _cost(prob, r, loss, f_scale)
    lam = 1e-4
    for _ in range(max_iter):
        J = prob.jacobian(x, r)
        JW = J.multiply(w[:, None]).tocsr()
        A = (J.T @ JW).toarray()
        g = JW.T @ r
        D = np.maximum(np.diag(A), 1e-12)
        accepted = False
        for _try in range(10):
            try:
                delta = np.linalg.solve(A + lam * np.diag(D), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            r_new = prob(x + delta)
            c_new, w_new = _cost(prob, r_new, loss, f_scale)
            if c_new < cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        x, r, w, cost = x + delta, r_new, w_new, c_new
        lam = max(lam / 10.0, 1e-10)
        if rel < 1e-10:
            break
    return x, r, prob.jacobian(x, r), w, cost


def _usable_cameras(cameras: dict, views: dict, T_mocap_cam_init: dict, min_views: int
                    ) -> tuple[list[str], dict[str, list[BoardView]], list[str]]:
    """The cameras with ``min_views`` views (sorted names), their views (copied lists) and a message for each
    camera left out; CalibrationError when none is left."""
    names = sorted(n for n in cameras if n in views and n in T_mocap_cam_init)
    views = {n: list(views[n]) for n in names}
    messages = []
    for n in list(names):
        if len(views[n]) < min_views:
            msg = f"camera {n!r}: only {len(views[n])} view(s), need {min_views}; left out of the joint solve"
            log.warning(msg)
            messages.append(msg)
            names.remove(n)
    if not names:
        raise CalibrationError("joint solve: no camera has enough board views")
    return names, views, messages


def _refined_cameras(refine_intrinsics, names: list[str]) -> set[str]:
    """``refine_intrinsics`` (True, False/None or camera names) as the set of cameras whose K is refined."""
    if refine_intrinsics is True:
        return set(names)
    if refine_intrinsics is False or refine_intrinsics is None:
        return set()
    return set(refine_intrinsics) & set(names)


def _free_view_starts(cameras: dict, names: list[str], free_views: dict, grid_corner0_mm: np.ndarray
                      ) -> tuple[dict[str, list], dict[str, list[np.ndarray]]]:
    """The free (untracked) views PnP can place, per camera, and their start poses ``T_cam_corner0``."""
    grid = np.asarray(grid_corner0_mm, np.float64)
    kept_free: dict[str, list] = {}
    free_T0: dict[str, list[np.ndarray]] = {}
    for n in names:
        kept_free[n], free_T0[n] = [], []
        for uv in free_views.get(n, ()):
            ok, rvec, tvec = cv2.solvePnP(grid, np.asarray(uv, np.float64), cameras[n].K, cameras[n].dist,
                                          flags=cv2.SOLVEPNP_IPPE)
            if ok:
                rvec, tvec = cv2.solvePnPRefineLM(grid, np.asarray(uv, np.float64), cameras[n].K,
                                                  cameras[n].dist, rvec, tvec)
                kept_free[n].append(uv)
                free_T0[n].append(make_T(cv2.Rodrigues(rvec)[0], tvec.ravel()))
    return kept_free, free_T0


def _pose_noise_start(pose_noise) -> tuple[tuple[float, float] | None, bool]:
    """``(sigma_mm, sigma_rad)`` start of the tracked-pose noise (None: poses exact) and whether to estimate
    it, from ``solve_joint``'s ``pose_noise``."""
    if pose_noise is None:
        return None, False
    if isinstance(pose_noise, str):
        if pose_noise != "estimate":
            raise CalibrationError(f"pose_noise must be 'estimate', (mm, deg) or None, got {pose_noise!r}")
        return (POSE_SIGMA_START[0], float(np.radians(POSE_SIGMA_START[1]))), True
    return (float(pose_noise[0]), float(np.radians(float(pose_noise[1])))), False


def _pose_outliers(prob: _Problem, x: np.ndarray) -> dict[int, str]:
    """Captures whose tracked-pose correction exceeds POSE_OUTLIER_Z sigmas: capture -> reason."""
    bad_caps: dict[int, str] = {}
    if not prob.n_captures:
        return bad_caps
    d = prob.pose_delta(x)
    z2 = np.sum((d[:, 0:3] / prob.pose_sigma[0]) ** 2, axis=1) + np.sum((d[:, 3:6] / prob.pose_sigma[1]) ** 2, axis=1)
    for c in np.flatnonzero(z2 > POSE_OUTLIER_Z ** 2):
        bad_caps[int(c)] = (f"joint: tracked pose off by {np.linalg.norm(d[c, 0:3]):.2f} mm / "
                            f"{np.degrees(np.linalg.norm(d[c, 3:6])):.3f} deg "
                            f"({np.sqrt(z2[c]):.1f} sigma > {POSE_OUTLIER_Z:g})")
    return bad_caps


def _drop_outlier_views(prob: _Problem, fun: np.ndarray, n: str, views: list, drops: list, bad_caps: dict,
                        outlier_factor: float, outlier_min_px: float, min_views: int) -> bool:
    """Drop camera ``n``'s outlier views (RMS far above its median, or of an outlier capture) from ``views``
    into ``drops``, keeping ``min_views``; whether any was dropped."""
    r = fun[prob.res_slice[n]].reshape(-1, 2)
    e = np.linalg.norm(r, axis=1).reshape(prob.n_views[n], -1)
    per_view = np.sqrt(np.mean(e ** 2, axis=1))
    limit = max(outlier_factor * float(np.median(per_view)), outlier_min_px)
    caps = prob.captures[n] if prob.n_captures else np.full(len(per_view), -1)
    bad = [i for i in np.argsort(-per_view) if per_view[i] > limit or caps[i] in bad_caps]
    bad = bad[:max(0, len(views) - min_views)]
    for i in sorted(bad, reverse=True):
        reason = bad_caps.get(caps[i]) or \
            f"joint: view RMS {per_view[i]:.2f} px > {limit:.2f} px ({outlier_factor:g} x median)"
        log.info("camera %s: dropping view %s: %s", n, views[i].name, reason)
        drops.append((views[i].name, reason))
        views.pop(i)
    return bool(bad)


def _clock_result(prob: _Problem, x: np.ndarray, cov: np.ndarray, n: str) -> dict:
    """Camera ``n``'s clock fields of :class:`JointCameraResult` (empty where its clock was not an unknown)."""
    sl = prob.clock_slice[n]
    if sl.stop == sl.start:
        return {}
    c = prob.clocks[n]
    a, b = prob.clock_shift_s(x, n)
    sd = np.sqrt(np.maximum(np.diag(cov[sl, sl]), 0.0))
    return {"clock_ref_s": c.ref_s, "clock_offset_change_s": a, "clock_drift_change_ppm": b / max(c.span_s, 1e-9) * 1e6,
            "sigma_clock_offset_s": float(sd[0]),
            "sigma_clock_drift_ppm": float(sd[1]) / max(c.span_s, 1e-9) * 1e6 if c.drift else float("nan"),
            "clock_corr": float(cov[sl, sl][0, 1] / max(sd[0] * sd[1], 1e-300)) if c.drift else float("nan")}


def solve_joint(cameras: dict[str, Camera], views: dict[str, list[BoardView]],
                T_mocap_cam_init: dict[str, np.ndarray], T_marker_corner0_init: np.ndarray,
                grid_corner0_mm: np.ndarray, *, refine_board: bool = True, refine_intrinsics=False,
                loss: str = "soft_l1", f_scale_px: float = 1.0, outlier_factor: float = 4.0,
                outlier_min_px: float = 1.5, max_rounds: int = 4, min_views: int = MIN_VIEWS,
                free_views: dict[str, list[np.ndarray]] | None = None,
                board_prior: tuple | None = BOARD_PRIOR, pose_noise="estimate",
                intrinsics_prior: dict | None = None, corner_sigma_px: float = 1.0,
                intrinsics_sigma: dict | None = None, clocks: dict | None = None,
                jackknife: bool = True, pose_side: str = "marker") -> JointResult:
    """Solve all cameras' poses and the board offset together.

    Args:
        cameras: name -> Camera (intrinsics; refined too where ``refine_intrinsics`` says).
        views: name -> views with corners in corner0 order (see ``localize.orient_views``).
        T_mocap_cam_init: name -> (4, 4) start (e.g. ``solve_paper``'s result).
        T_marker_corner0_init: (4, 4) nominal board offset (mm).
        grid_corner0_mm: (N, 3) board corners in the corner0 frame (mm).
        refine_board: solve the board offset (kept fixed anyway when not observable).
        refine_intrinsics: True (all cameras), False (none) or a collection of camera names whose K and
            dist become unknowns too.
        loss, f_scale_px: robust loss ('soft_l1', 'huber' or 'linear', as in ``least_squares``) and its
            scale (px).
        outlier_factor, outlier_min_px: after a solve, views whose RMS exceeds both ``outlier_factor`` x
            the camera's median view RMS and ``outlier_min_px`` are dropped and the solve is redone.
        max_rounds: most solve / drop rounds.
        free_views: name -> [(N, 2) corners] of board images without a mocap pose (``intrinsics/``
            close-ups, any reading order); with ``refine_intrinsics`` they join the solve with a free board
            pose each, so the intrinsics rest on them as in Zhang's method plus on the mocap views.
        board_prior: (sigma_mm, sigma_deg) of the nominal board offset, a prior that keeps it near the
            nominal value where few views pin it down (and is negligible where many do); None: no prior.
        pose_noise: the tracked board poses are measurements: 'estimate' (default: one 6-dof error per
            capture, i.e. per group of views with the same measured pose (:func:`group_captures`), with an
            isotropic Gaussian prior whose sigmas are estimated from the residuals by variance components),
            (sigma_mm, sigma_deg) given for the mocap system, or None (poses exact, as the paper).
        pose_side: the frame of that per-capture error (POSE_SIDES): 'marker' (default, the tracked body's
            frame: a mocap) or 'mocap' (the tracking system's frame: a robot's flange on a hand-eye set).
        intrinsics_prior: name -> 1-sigma of (fx, fy, cx, cy, dist...) (Zhang's ``std_intrinsics``): a
            Gaussian prior of a refined camera's K and dist at their start values.
        corner_sigma_px: start of the corner-noise estimate (weighs the priors; re-estimated).
        intrinsics_sigma: name -> the K uncertainty of the cameras whose K is kept fixed, included in the
            reported sigmas (consider parameters: K joins the covariance with that prior, at the solution; the
            solution itself is unchanged): the covariance of (fx, fy, cx, cy, dist...) (Zhang's,
            ``IntrinsicsResult.cov_intrinsics``, with the coefficients' correlations) or their 1-sigmas (taken as
            independent); :func:`intrinsics_covariance`.
        clocks: name -> :class:`ClockUnknown`: those cameras' clock offset (and drift) join the unknowns
            (their views need ``t_cam_s`` and ``twist``); a hardware-triggered camera, or one whose clock is
            given, is left out (its instants are what they are).
        jackknife: also the leave-one-capture-out jackknife sigmas (:func:`capture_jackknife`; the ``jack_*``
            fields), a scatter over the captures that does not assume the noise model.
    Raises:
        CalibrationError when no camera has ``min_views`` views.
    """
    names, views, messages = _usable_cameras(cameras, views, T_mocap_cam_init, min_views)
    drops: dict[str, list] = {n: [] for n in names}
    all_markers = np.concatenate([np.stack([v.T_mocap_marker for v in views[n]]) for n in names])
    spread = rotation_spread_deg(all_markers)
    if refine_board and spread < MIN_ROTATION_SPREAD_DEG:
        msg = (f"board offset not observable: the board turned about one axis only (spread {spread:.2f} deg < "
               f"{MIN_ROTATION_SPREAD_DEG} deg); kept at its nominal value")
        log.warning(msg)
        messages.append(msg)
        refine_board = False
    T_cam_mocap0 = {n: invert_T(T_mocap_cam_init[n]) for n in names}
    refine_intrinsics = _refined_cameras(refine_intrinsics, names)
    free_T0: dict[str, list[np.ndarray]] = {}
    if refine_intrinsics and free_views:
        free_views, free_T0 = _free_view_starts(cameras, names, free_views, grid_corner0_mm)
    pose_sigma, estimate_pose = _pose_noise_start(pose_noise)
    x, corner_sigma = None, float(corner_sigma_px)
    for _round in range(max_rounds + 1):
        prob = _Problem({n: cameras[n] for n in names}, views, T_cam_mocap0,
                        T_marker_corner0_init, grid_corner0_mm, refine_board, refine_intrinsics,
                        free_views, free_T0, board_prior, group_captures(views), pose_sigma, corner_sigma,
                        intrinsics_prior, clocks, pose_side)
        x0 = np.zeros(prob.n_params) if x is None or len(x) != prob.n_params else x
        x, fun, J, w, cost = _solve_vce(prob, x0, loss, f_scale_px, estimate_pose)
        pose_sigma, corner_sigma = prob.pose_sigma, prob.corner_sigma_px
        if _round == max_rounds:  # the last round's drops solved for: the result is of the views kept
            break
        bad_caps = _pose_outliers(prob, x)
        changed = False
        for n in names:
            changed |= _drop_outlier_views(prob, fun, n, views[n], drops[n], bad_caps, outlier_factor,
                                           outlier_min_px, min_views)
        if not changed:
            break
    # Uncertainties from the Gauss-Newton covariance.
    m, p = J.shape
    # variance factor: the estimated corner variance when variance components were estimated (the priors are
    # then on the same scale), else the robust cost per degree of freedom
    s2 = prob.corner_sigma_px ** 2 if (prob.n_captures or prob.intr_prior) else 2.0 * cost / max(m - p, 1)
    H = (J.T @ J.multiply(w[:, None]).tocsr()).toarray()
    cov = s2 * _cov_scaled(H)
    jack, n_jack = capture_jackknife(prob, views, J, w, fun, loss, f_scale_px,
                                     (x, outlier_factor, outlier_min_px, min_views) if max_rounds > 0 else None) \
        if jackknife else (None, 0)
    prob0, x0, share = prob, x, np.zeros_like(cov)
    consider = {n: intrinsics_sigma[n] for n in (intrinsics_sigma or {}) if n in names and n not in refine_intrinsics}
    if consider:
        prob, x, cov2 = _consider_intrinsics(prob, x, views, free_views, free_T0, board_prior, intrinsics_prior,
                                             consider, loss, f_scale_px, s2, clocks)
        share, cov = _consider_share(prob0, cov, prob, cov2), cov2
    if jack is not None:
        jack = jack + share
    jack_cam = {n: _pose_sigmas(prob0, x0, n, jack) for n in names} if jack is not None else {}
    share_cam = {n: _pose_sigmas(prob0, x0, n, share) for n in names}
    T_marker_corner0 = prob.board_T(x)
    x_meas = x.copy()  # the tracked poses as measured (no capture corrections)
    x_meas[prob.pose_start:prob.pose_start + 6 * prob.n_captures] = 0.0
    out = {}
    for n in names:
        e_meas = np.linalg.norm(prob.residuals_camera(x_meas, n).reshape(-1, 2), axis=1)
        T_cam_mocap = prob.cam_T(x, n)
        sig_c, sig_r = _pose_sigmas(prob, x, n, cov)
        r = fun[prob.res_slice[n]].reshape(-1, 2)
        e = np.linalg.norm(r, axis=1).reshape(prob.n_views[n], -1)
        out[n] = JointCameraResult(
            **_clock_result(prob, x, cov, n),
            camera=prob.camera(x, n), T_mocap_cam=invert_T(T_cam_mocap), rms_px=float(np.sqrt(np.mean(e ** 2))),
            views=tuple(views[n]), per_view_rms_px=np.sqrt(np.mean(e ** 2, axis=1)), dropped=tuple(drops[n]),
            sigma_center_mm=sig_c, sigma_rotation_deg=sig_r,
            rms_measured_poses_px=float(np.sqrt(np.mean(e_meas ** 2))),
            sigma_intrinsics=np.sqrt(np.maximum(np.diag(cov[prob.intr_slice[n], prob.intr_slice[n]]), 0.0))
            if n in prob.refine_intrinsics else None,
            consider_center_mm=share_cam[n][0], consider_rotation_deg=share_cam[n][1],
            **dict(zip(("jack_center_mm", "jack_rotation_deg"), jack_cam.get(n, ()), strict=False)))
    if refine_board:
        sb_t = float(np.sqrt(max(np.trace(cov[0:3, 0:3]), 0.0)))
        sb_r = float(np.degrees(np.sqrt(max(np.trace(cov[3:6, 3:6]), 0.0))))
    else:
        sb_t = sb_r = float("nan")
    all_r = fun[:prob.n_mocap_res].reshape(-1, 2)
    return JointResult(cameras=out, T_marker_corner0=T_marker_corner0, board_refined=refine_board,
                       sigma_board_translation_mm=sb_t, sigma_board_rotation_deg=sb_r,
                       rms_px=float(np.sqrt(np.mean(np.sum(all_r ** 2, axis=1)))),
                       rotation_spread_deg=spread, messages=tuple(messages),
                       pose_sigma_mm=float(prob.pose_sigma[0]) if prob.n_captures else float("nan"),
                       pose_sigma_deg=float(np.degrees(prob.pose_sigma[1])) if prob.n_captures else float("nan"),
                       corner_sigma_px=prob.corner_sigma_px if (prob.n_captures or prob.intr_prior) else float("nan"),
                       n_captures=prob.n_captures, jack_captures=n_jack if jack is not None else 0,
                       pose_side=prob.pose_side if prob.n_captures else "",
                       **(_board_sigmas(jack) if jack is not None and refine_board else {}),
                       **(_board_sigmas(share, "consider_board") if refine_board else {}))


JACK_MIN_CAPTURES = 3
"""Fewest captures for the leave-one-capture-out jackknife."""


def _solve_scaled(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``H^-1 g`` with Jacobi scaling (Cholesky; the pseudo-inverse where a direction is unobservable)."""
    d = np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hs = H / np.outer(d, d)
    try:
        y = cho_solve(cho_factor(Hs), g / d)
        if np.all(np.isfinite(y)):
            return y / d
    except np.linalg.LinAlgError:
        pass
    return np.linalg.pinv(Hs, rcond=1e-10, hermitian=True) @ (g / d) / d


def capture_jackknife(prob: _Problem, views: dict, J, w: np.ndarray, r: np.ndarray, loss: str = "soft_l1",
                      f_scale: float = 1.0, drop: tuple | None = None) -> tuple[np.ndarray | None, int]:
    """Leave-one-capture-out jackknife covariance of the shared unknowns (all but the tracked-pose
    corrections) at a solution of ``prob`` (its Jacobian ``J``, IRLS weights ``w``, residuals ``r``, robust
    ``loss`` and ``f_scale``): per capture (:func:`group_captures`: one board pose, all
    cameras' views of it, with its pose correction and prior) the solve without it by one Gauss-Newton step
    from the solution (the rest of the model kept: corner and pose noise, free views, priors),
    ``d_c = -(S - S_c)^-1 (g - g_c)`` on the normal equations reduced to the shared unknowns (the corrections
    eliminated, a Schur complement: capture c contributes ``S_c = A_c - B_c P_c^-1 B_c^T``), and
    ``cov = (k - 1) / k * sum_c (d_c - mean d)(d_c - mean d)^T`` over the k captures. A scatter over the
    captures that does not assume the noise model (issue 20: on kuka_1 the 10 held-out folds' jackknife was
    1.59 mm against 2.40 mm over its 29 views solved one by one).

    ``drop``: ``(x, outlier_factor, outlier_min_px, min_views)`` of the solve (its solution and
    :func:`solve_joint`'s drop rules): each fold also takes the solve's outlier-drop round, to first order: the
    other captures' pose corrections (``-P^-1 (g_p + B^T d_c)``) and view residuals (``r + J d``) predicted at
    ``d_c``, the views the rules would drop there (a pose correction beyond POSE_OUTLIER_Z, a view RMS above
    ``outlier_factor`` x its camera's median and ``outlier_min_px``) left out too and the step taken again
    (issue 20: on kuka_1 one fold drops a second capture, which lifts the board rotation's jackknife from
    0.0505 to 0.0557 deg, as solving each fold again with its drop round does). Returns (cov (p, p), 0
    outside the shared unknowns, k), or (None, k) below JACK_MIN_CAPTURES captures."""
    caps = prob.captures if prob.captures is not None else group_captures({n: views[n] for n in prob.names})
    k = int(max((int(c.max()) for c in caps.values() if len(c)), default=-1)) + 1
    if k < JACK_MIN_CAPTURES:
        return None, k
    n2 = 2 * len(prob.grid)
    # each capture's views: (camera, view index, corner rows)
    cviews: list[list[tuple[str, int, np.ndarray]]] = [[] for _ in range(k)]
    where: dict[str, list[tuple[int, int]]] = {}
    for n in prob.names:
        where[n] = []
        for i, c in enumerate(caps[n]):
            s0 = prob.res_slice[n].start + n2 * i
            where[n].append((int(c), len(cviews[c])))
            cviews[c].append((n, i, np.arange(s0, s0 + n2)))
    # the M-estimator's sensitivity: the curvature rho' + 2 z rho'' of the robust loss in the normal
    # matrix (the IRLS weight rho' alone overstates how firmly a large residual holds; seen: 6 % too small a
    # jackknife against solving each fold with the poses exact), rho' in the gradient
    J = J.tocsr()
    Jh = J.multiply(np.sqrt(_curvature(prob, r, loss, f_scale))[:, None]).tocsr()
    wr = w * r
    G = prob.pose_start  # the shared unknowns are the columns before the pose corrections
    JG = Jh[:, :G]

    def term(c: int, keep=None) -> tuple:
        """Capture c's (S_c, g_c) with only the views ``keep`` (indices into cviews[c]; None: all), and its
        pose correction's elimination (P^-1, B, g_p; None without pose corrections)."""
        vs = cviews[c] if keep is None else [cviews[c][i] for i in keep]
        rc = np.concatenate([v[2] for v in vs] + ([np.arange(prob.pose_res.start + 6 * c, prob.pose_res.start
                                                             + 6 * c + 6)] if prob.n_captures else []))
        Jg = JG[rc].toarray()
        Sc, gc = Jg.T @ Jg, J[rc][:, :G].T @ wr[rc]
        if not prob.n_captures:
            return Sc, gc, None
        # eliminate the capture's own correction (it couples only with its own rows)
        Jp = Jh[rc][:, G + 6 * c:G + 6 * c + 6].toarray()
        B, Pi = Jg.T @ Jp, np.linalg.pinv(Jp.T @ Jp, hermitian=True)
        gp = J[rc][:, G + 6 * c:G + 6 * c + 6].T @ wr[rc]
        return Sc - B @ Pi @ B.T, gc - B @ (Pi @ gp), (Pi, B, gp)

    parts = [term(c) for c in range(k)]
    S = (JG.T @ JG).toarray()
    gS = J[:, :G].T @ wr
    for _, _, el in parts:
        if el is not None:
            S -= el[1] @ el[0] @ el[1].T
            gS -= el[1] @ (el[0] @ el[2])
    elim = tuple(np.stack([p[2][i] for p in parts]) for i in range(3)) if prob.n_captures and drop else None
    cols = (J[:, :G], J[:, G:G + 6 * prob.n_captures]) if drop else None
    d = np.zeros((k, prob.n_params))
    for c, (Sc, gc, _) in enumerate(parts):
        d[c, :G] = -_solve_scaled(S - Sc, gS - gc)
        if drop is not None:
            extra = _fold_drops(prob, cviews, where, elim, cols, r, d[c, :G], c, *drop)
            if extra:
                for c2, keep in extra.items():
                    Sk, gk = term(c2, keep)[:2] if keep else (0.0, 0.0)
                    Sc, gc = Sc + parts[c2][0] - Sk, gc + parts[c2][1] - gk
                d[c, :G] = -_solve_scaled(S - Sc, gS - gc)
    d -= d.mean(axis=0)
    return (k - 1) / k * (d.T @ d), k


def _fold_drops(prob: _Problem, cviews: list, where: dict, elim, J, r: np.ndarray, d: np.ndarray, c: int,
                x: np.ndarray, outlier_factor: float, outlier_min_px: float, min_views: int) -> dict[int, list[int]]:
    """The drop round of :func:`solve_joint` in the fold without capture ``c`` (:func:`capture_jackknife`),
    to first order at its step ``d`` of the shared unknowns (``J``: the Jacobian's columns of the shared unknowns
    and of the corrections; ``where``: camera -> (capture, index into its views) per view; ``elim``: the
    captures' stacked corrections' elimination (P^-1, B, g_p), None without corrections): {other capture: the
    indices into its views kept} for the captures that lose a view."""
    r1 = r + J[0] @ d
    bad_caps: set[int] = set()
    if prob.n_captures:  # the other captures' corrections follow d (eliminated: dp = -P^-1 (g_p + B^T d))
        Pi, B, gp = elim
        dp = -np.einsum("kij,kj->ki", Pi, gp + np.einsum("kgi,g->ki", B, d))
        dp[c] = 0.0
        r1 = r1 + J[1] @ dp.ravel()
        pd = prob.pose_delta(x) + dp
        z2 = np.sum((pd[:, 0:3] / prob.pose_sigma[0]) ** 2, axis=1) + \
            np.sum((pd[:, 3:6] / prob.pose_sigma[1]) ** 2, axis=1)
        bad_caps = {int(c2) for c2 in np.flatnonzero(z2 > POSE_OUTLIER_Z ** 2) if c2 != c}
    out: dict[int, list[int]] = {}
    for n in prob.names:
        e = np.linalg.norm(r1[prob.res_slice[n]].reshape(-1, 2), axis=1).reshape(prob.n_views[n], -1)
        rms = np.sqrt(np.mean(e ** 2, axis=1))
        keep = [i for i in range(prob.n_views[n]) if where[n][i][0] != c]
        if not keep:
            continue
        limit = max(outlier_factor * float(np.median(rms[keep])), outlier_min_px)
        bad = [i for i in sorted(keep, key=lambda i: -rms[i]) if rms[i] > limit or where[n][i][0] in bad_caps]
        for i in bad[:max(0, len(keep) - min_views)]:
            c2, j = where[n][i]
            out.setdefault(c2, list(range(len(cviews[c2])))).remove(j)
    return out


def _curvature(prob: _Problem, r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """Per residual ``rho'(z) + 2 z rho''(z)`` (z = (r / f)^2) of the robust loss on the corner residuals,
    1 on the priors' (plain squares)."""
    z = (r[:prob.n_robust] / f_scale) ** 2
    if loss == "soft_l1":
        c = (1.0 + z) ** -1.5
    elif loss == "huber":
        c = (z <= 1.0).astype(np.float64)
    else:
        c = np.ones_like(z)
    return np.concatenate([c, np.ones(r.size - prob.n_robust)])


def _pose_sigmas(prob: _Problem, x: np.ndarray, n: str, cov: np.ndarray) -> tuple[float, float]:
    """Camera ``n``'s centre (mm) and rotation (deg) 1-sigma (root of the covariance trace) from a
    covariance ``cov`` of ``prob``'s parameters."""
    sl = prob.cam_slice[n]
    C6 = cov[sl, sl]
    T = prob.cam_T(x, n)
    JC = np.hstack([-T[:3, :3].T @ _skew(T[:3, 3]), -T[:3, :3].T])
    return (float(np.sqrt(max(np.trace(JC @ C6 @ JC.T), 0.0))),
            float(np.degrees(np.sqrt(max(np.trace(C6[:3, :3]), 0.0)))))


def _board_sigmas(cov: np.ndarray, prefix: str = "jack_board") -> dict:
    """The board offset's ``{prefix}_mm``, ``{prefix}_deg`` fields of :class:`JointResult` (the jackknife's, the
    fixed Ks' share) from a parameter covariance."""
    return {f"{prefix}_mm": float(np.sqrt(max(np.trace(cov[0:3, 0:3]), 0.0))),
            f"{prefix}_deg": float(np.degrees(np.sqrt(max(np.trace(cov[3:6, 3:6]), 0.0))))}
