"""True motion of everything in the studio, as exact functions of ``t_mocap_s``.

* Objects stand on the floor (``z`` of the model origin = half the model height) and move in the floor
  plane: ``static``; ``random``, a smooth closed loop (a random Fourier curve) driven along its tangent; or
  ``scripted``, back and forth along a line with a cosine speed profile. Moving objects start at
  ``t_start_s`` (smoothly, with a speed ramp) and never exceed their top speed. Paths are drawn so that
  footprints keep clear of each other and of the walls.
* The board is held still at each capture pose for ``hold_s`` and carried between poses in ``move_s``
  (smoothstep in position, SLERP in rotation); after the last capture it leaves the tracked volume.
* :func:`mocap_samples` turns truth into what a mocap system delivers: samples at ``rate_hz`` with white
  noise and lost-tracking spans.

Frames: mocap world, Z up, mm; ``T_mocap_model`` for objects (model frame), ``T_mocap_marker`` for the board
(marker frame at the sheet's top-left corner).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..camera import Camera
from ..mesh import Mesh
from ..transforms import invert_T, make_T, transform_points

log = logging.getLogger(__name__)

RAMP_S = 1.0
"""Speed ramp of moving objects after ``t_start_s``."""
CLEARANCE_MM = 150.0
"""Gap kept between two footprints (circles around the model's horizontal extent)."""


def _rot_z(yaw_rad) -> np.ndarray:
    yaw = np.atleast_1d(np.asarray(yaw_rad, dtype=np.float64))
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((yaw.size, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


@dataclass(frozen=True, eq=False)
class ObjectPath:
    """The true pose of one object over time (see the module docstring).

    Attributes:
        kind: 'static', 'random' (Fourier loop) or 'scripted' (line).
        z_mm: height of the model origin above the floor.
        xy0_mm: (2,) start position; yaw0_rad: start heading (static objects keep it).
        centre_mm, cos_mm, sin_mm: loop ``p(s) = centre + sum_k cos_k cos(k s) + sin_k sin(k s)`` (K, 2).
        line_end_mm: (2,) far end of the scripted line.
        omega: rad/s of the loop parameter or of the line's cosine profile.
        t_start_s: when moving starts.
        yaw_offset_rad: heading relative to the path tangent (loop) or the line direction.
    """

    kind: str
    z_mm: float
    xy0_mm: np.ndarray
    yaw0_rad: float = 0.0
    centre_mm: np.ndarray | None = None
    cos_mm: np.ndarray | None = None
    sin_mm: np.ndarray | None = None
    line_end_mm: np.ndarray | None = None
    omega: float = 0.0
    t_start_s: float = 0.0
    yaw_offset_rad: float = 0.0

    def _s(self, t: np.ndarray) -> np.ndarray:
        tau = np.maximum(t - self.t_start_s, 0.0)
        ramp = np.where(tau < RAMP_S, tau ** 2 / (2 * RAMP_S), tau - RAMP_S / 2)
        return self.omega * ramp

    def xy_yaw(self, t_mocap_s) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 2) mm and headings (N,) rad at ``t_mocap_s (N,)``."""
        t = np.atleast_1d(np.asarray(t_mocap_s, dtype=np.float64))
        if self.kind == "static" or self.omega == 0.0:
            return np.tile(self.xy0_mm, (t.size, 1)), np.full(t.size, self.yaw0_rad)
        if self.kind == "random":
            s = self._s(t)
            k = np.arange(1, len(self.cos_mm) + 1)
            ks = s[:, None] * k[None, :]
            p = self.centre_mm + np.cos(ks) @ self.cos_mm + np.sin(ks) @ self.sin_mm
            dp = (-np.sin(ks) * k) @ self.cos_mm + (np.cos(ks) * k) @ self.sin_mm
            return p, np.arctan2(dp[:, 1], dp[:, 0]) + self.yaw_offset_rad
        tau = np.maximum(t - self.t_start_s, 0.0)
        u = (1.0 - np.cos(self.omega * tau)) / 2.0
        p = self.xy0_mm + u[:, None] * (self.line_end_mm - self.xy0_mm)
        d = self.line_end_mm - self.xy0_mm
        return p, np.full(t.size, np.arctan2(d[1], d[0]) + self.yaw_offset_rad)

    def T_at(self, t_mocap_s) -> np.ndarray:
        """``T_mocap_model (N, 4, 4)`` at ``t_mocap_s (N,)``."""
        p, yaw = self.xy_yaw(t_mocap_s)
        t3 = np.concatenate([p, np.full((len(p), 1), self.z_mm)], axis=1)
        return make_T(_rot_z(yaw), t3)

    def max_speed_mm_s(self, t0: float, t1: float) -> float:
        """Largest speed over [t0, t1] (numerically, 200 Hz)."""
        t = np.arange(t0, t1, 0.005)
        p, _ = self.xy_yaw(t)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).max() / 0.005) if len(t) > 1 else 0.0


def footprint_radius_mm(mesh: Mesh) -> float:
    """Radius of the circle around the model's horizontal bounding box."""
    lo, hi = mesh.bounds_mm
    return float(0.5 * np.hypot(hi[0] - lo[0], hi[1] - lo[1]))


def plan_paths(kinds: list[str], meshes: list[Mesh], max_speeds: list[float], region_mm: tuple[float, float],
               t_start_s: float, t_end_s: float, rng: np.random.Generator, *, tries: int = 400) -> list[ObjectPath]:
    """Draw collision-free paths for objects in the floor region ``|x| <= region[0]``, ``|y| <= region[1]``.

    Static objects are placed first, then moving ones (checked every 0.1 s over [t_start_s, t_end_s]).
    A moving object whose path cannot be fitted after ``tries`` draws stands still (logged).
    """
    radii = [footprint_radius_mm(m) for m in meshes]
    zs = [float(-m.bounds_mm[0][2]) for m in meshes]
    t_check = np.arange(t_start_s, t_end_s + 0.1, 0.1)
    placed: list[tuple[int, ObjectPath]] = []
    paths: list[ObjectPath | None] = [None] * len(kinds)
    order = [i for i, k in enumerate(kinds) if k == "static"] + [i for i, k in enumerate(kinds) if k != "static"]

    def inside(xy: np.ndarray, r: float) -> bool:
        return bool(np.all(np.abs(xy[:, 0]) <= region_mm[0] - r) and np.all(np.abs(xy[:, 1]) <= region_mm[1] - r))

    def clear(path: ObjectPath, i: int) -> bool:
        xy, _ = path.xy_yaw(t_check)
        if not inside(xy, radii[i]):
            return False
        for j, other in placed:
            oxy, _ = other.xy_yaw(t_check)
            if np.min(np.linalg.norm(xy - oxy, axis=1)) < radii[i] + radii[j] + CLEARANCE_MM:
                return False
        return True

    for i in order:
        kind, r = kinds[i], radii[i]
        chosen = None
        for attempt in range(tries):
            shrink = 1.0 - 0.6 * attempt / tries
            xy0 = rng.uniform([-region_mm[0] + r, -region_mm[1] + r], [region_mm[0] - r, region_mm[1] - r])
            yaw0 = float(rng.uniform(-np.pi, np.pi))
            if kind == "static":
                cand = ObjectPath("static", zs[i], xy0, yaw0)
            elif kind == "random":
                amp = rng.uniform(700.0, 1800.0) * shrink
                cos_k = rng.normal(0, 1, (3, 2)) * (amp * np.array([1.0, 0.35, 0.15]))[:, None]
                sin_k = rng.normal(0, 1, (3, 2)) * (amp * np.array([1.0, 0.35, 0.15]))[:, None]
                centre = xy0 - cos_k.sum(axis=0)         # p(0) = xy0
                k = np.arange(1, 4)
                s = np.linspace(0, 2 * np.pi, 721)
                dp = (-np.sin(np.outer(s, k)) * k) @ cos_k + (np.cos(np.outer(s, k)) * k) @ sin_k
                v_per_rad = float(np.linalg.norm(dp, axis=1).max())
                omega = max_speeds[i] * rng.uniform(0.6, 0.95) / v_per_rad
                cand = ObjectPath("random", zs[i], xy0, 0.0, centre_mm=centre, cos_mm=cos_k, sin_mm=sin_k,
                                  omega=omega, t_start_s=t_start_s,
                                  yaw_offset_rad=float(rng.choice([0.0, np.pi / 2, np.pi, -np.pi / 2])))
                cand = ObjectPath("random", zs[i], cand.xy_yaw(np.array([t_start_s]))[0][0],
                                  float(cand.xy_yaw(np.array([t_start_s]))[1][0]), centre_mm=centre,
                                  cos_mm=cos_k, sin_mm=sin_k, omega=omega, t_start_s=t_start_s,
                                  yaw_offset_rad=cand.yaw_offset_rad)
            else:
                length = rng.uniform(1500.0, 4000.0) * shrink
                ang = rng.uniform(-np.pi, np.pi)
                end = xy0 + length * np.array([np.cos(ang), np.sin(ang)])
                omega = 2 * max_speeds[i] * rng.uniform(0.6, 0.95) / length
                cand = ObjectPath("scripted", zs[i], xy0, float(ang), line_end_mm=end, omega=omega,
                                  t_start_s=t_start_s, yaw_offset_rad=float(rng.choice([0.0, np.pi])))
                cand = ObjectPath("scripted", zs[i], xy0, float(cand.xy_yaw(np.array([t_start_s]))[1][0]),
                                  line_end_mm=end, omega=omega, t_start_s=t_start_s,
                                  yaw_offset_rad=cand.yaw_offset_rad)
            if clear(cand, i):
                chosen = cand
                break
        if chosen is None:
            log.warning("object %d: no collision-free %s path after %d tries; it stands still", i, kind, tries)
            for _ in range(tries * 5):
                xy0 = rng.uniform([-region_mm[0] + r, -region_mm[1] + r], [region_mm[0] - r, region_mm[1] - r])
                chosen = ObjectPath("static", zs[i], xy0, float(rng.uniform(-np.pi, np.pi)))
                if clear(chosen, i):
                    break
        paths[i] = chosen
        placed.append((i, chosen))
    return paths


# -- the board ------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BoardMotion:
    """The board's true marker pose over time.

    Attributes:
        capture_t_s: (K,) instants (mocap clock) in the middle of each hold.
        T_mocap_marker: (K, 4, 4) held poses.
        hold_s, move_s: hold and move durations.
        leave_s: after the last hold ends, the board leaves the tracked volume this much later.
    """

    capture_t_s: np.ndarray
    T_mocap_marker: np.ndarray
    hold_s: float
    move_s: float
    leave_s: float = 0.5
    wobble_deg: float = 0.0
    """Issue 13: a hand's wobble on top of holds and moves, up to this per axis (0 = held still)."""
    wobble_seed: int = 0

    def _wobble(self, t: np.ndarray) -> np.ndarray:
        """(N, 3, 3) wobble rotations (about the marker frame's axes) at ``t``."""
        rng = np.random.default_rng(self.wobble_seed)
        f = rng.uniform(0.2, 0.5, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        rv = np.radians(self.wobble_deg) * np.sin(2 * np.pi * f * t[:, None] + ph)
        return Rotation.from_rotvec(rv).as_matrix()

    @property
    def end_s(self) -> float:
        """When the board leaves the tracked volume."""
        return float(self.capture_t_s[-1] + self.hold_s / 2 + self.leave_s)

    def T_at(self, t_mocap_s) -> tuple[np.ndarray, np.ndarray]:
        """(T_mocap_marker (N, 4, 4), in_volume (N,) bool) at ``t_mocap_s (N,)``."""
        t = np.atleast_1d(np.asarray(t_mocap_s, dtype=np.float64))
        K = len(self.capture_t_s)
        starts = self.capture_t_s - self.hold_s / 2
        ends = self.capture_t_s + self.hold_s / 2
        T_k = self.T_mocap_marker
        k = np.searchsorted(starts, t, side="right") - 1
        kc = np.maximum(k, 0)
        out = T_k[kc].copy()                        # before the first hold: the first hold's pose
        moving = (k >= 0) & (t > ends[kc]) & (k < K - 1)
        rots = Rotation.from_matrix(T_k[:, :3, :3])
        for j in np.unique(k[moving]):              # moving from hold j to hold j+1: one Slerp per move
            idx = np.flatnonzero(moving & (k == j))
            u = np.clip((t[idx] - ends[j]) / (starts[j + 1] - ends[j]), 0.0, 1.0)
            u = u * u * (3 - 2 * u)
            R = Slerp([0.0, 1.0], rots[[j, j + 1]])(u).as_matrix()
            p = (1 - u)[:, None] * T_k[j, :3, 3] + u[:, None] * T_k[j + 1, :3, 3]
            out[idx] = make_T(R, p)
        if self.wobble_deg > 0:
            out[:, :3, :3] = out[:, :3, :3] @ self._wobble(t)
        return out, t <= self.end_s


def board_pose_facing(camera: Camera, T_mocap_cam: np.ndarray, uv_px, distance_mm: float, sheet_mm: tuple,
                      rng: np.random.Generator, *, tilt_max_deg: float = 35.0, roll_max_deg: float = 20.0,
                      landscape_p: float = 0.3, face_from_mm=None, tilt_min_deg: float = 0.0) -> np.ndarray:
    """A board marker pose ``T_mocap_marker`` whose sheet centre lies on the ray through pixel ``uv_px`` at
    ``distance_mm`` from the camera, its front facing the camera (or the world point ``face_from_mm``, e.g.
    between two cameras), tilted by ``tilt_min_deg`` to ``tilt_max_deg`` (uniform), the sheet upright in the
    image (rolled up to ``roll_max_deg``, or turned to landscape)."""
    import cv2

    und = cv2.undistortPointsIter(np.asarray(uv_px, dtype=np.float64).reshape(1, 1, 2), camera.K, camera.dist,
                                  None, None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    ray_cam = np.array([und[0, 0, 0], und[0, 0, 1], 1.0])
    ray_cam /= np.linalg.norm(ray_cam)
    R_wc = T_mocap_cam[:3, :3]
    centre = T_mocap_cam[:3, 3] + distance_mm * (R_wc @ ray_cam)
    # board axes in the camera frame: z into the board (away from the camera), y down the sheet
    z = ray_cam.copy()
    if face_from_mm is not None:
        z = R_wc.T @ (centre - np.asarray(face_from_mm, dtype=np.float64))
        z /= np.linalg.norm(z)
    # x = (0, 1, 0) x z (the image's down cross z), y = z x x: written out, the same operations as np.cross
    # (a1*b2 - a2*b1, ...), bit for bit, without its overhead (this runs ~40000 times in a tiny synth)
    x = np.array([1.0 * z[2] - 0.0 * z[1], 0.0 * z[0] - 0.0 * z[2], 0.0 * z[1] - 1.0 * z[0]])
    x /= np.linalg.norm(x)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    R_cam_board = np.stack([x, y, z], 1)
    roll = np.radians(rng.uniform(-roll_max_deg, roll_max_deg))
    if rng.uniform() < landscape_p:
        roll += np.pi / 2 * rng.choice([-1.0, 1.0])
    R_cam_board = R_cam_board @ Rotation.from_rotvec([0, 0, roll]).as_matrix()
    axis = np.r_[rng.normal(size=2), 0.0]
    axis /= np.linalg.norm(axis)
    tilt = np.radians(rng.uniform(tilt_min_deg, tilt_max_deg))
    R_cam_board = R_cam_board @ Rotation.from_rotvec(axis * tilt).as_matrix()
    R = R_wc @ R_cam_board
    half = np.array([sheet_mm[0] / 2, sheet_mm[1] / 2, 0.0])
    T = np.eye(4)         # make_T without its orthonormality check: R is a product of rotations by construction
    T[:3, :3] = R
    T[:3, 3] = centre - R @ half
    return T


def sheet_corners_marker(sheet_mm: tuple) -> np.ndarray:
    """The sheet's four corners (4, 3) in the marker frame (mm)."""
    w, h = sheet_mm
    return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=np.float64)


def board_view_quality(camera: Camera, T_cam_marker: np.ndarray, sheet_mm: tuple, margin_px: float = 8.0):
    """(fully_inside, facing_cos, any_inside) of the sheet in ``camera`` at ``T_cam_marker``.

    ``facing_cos`` is the cosine between the sheet's front normal (-z) and the direction to the camera.
    """
    pts = sheet_corners_marker(sheet_mm)
    pc = transform_points(T_cam_marker, pts)
    centre = pc.mean(0)
    normal_front = -T_cam_marker[:3, 2]
    facing = float(np.dot(normal_front, -centre / np.linalg.norm(centre)))
    if np.any(pc[:, 2] <= 100.0):
        return False, facing, bool(np.any(pc[:, 2] > 100.0))
    # sample the sheet outline densely: distortion bends the edges
    s = np.linspace(0, 1, 9)[:, None]
    outline = np.concatenate([pc[i] + s * (pc[(i + 1) % 4] - pc[i]) for i in range(4)])
    uv, _ = camera.project(outline)
    ok = (uv[:, 0] >= margin_px) & (uv[:, 0] <= camera.width - 1 - margin_px) & \
         (uv[:, 1] >= margin_px) & (uv[:, 1] <= camera.height - 1 - margin_px)
    return bool(ok.all()), facing, bool(ok.any())


def mocap_samples(t_s: np.ndarray, T_true: np.ndarray, in_volume: np.ndarray, rng: np.random.Generator, *,
                  noise_mm: float, noise_deg: float, dropouts_per_min: float, dropout_s: tuple[float, float]):
    """What the mocap delivers for one body: (T_measured (N, 4, 4) NaN where lost, valid (N,) bool).

    White noise per sample: translation N(0, noise_mm) per world axis, rotation by a rotation vector
    N(0, noise_deg) per body axis; lost tracking outside ``in_volume`` and in Poisson-drawn spans.
    """
    n = len(t_s)
    T = T_true.copy()
    if noise_mm > 0:
        T[:, :3, 3] += rng.normal(0.0, noise_mm, (n, 3))
    if noise_deg > 0:
        dR = Rotation.from_rotvec(rng.normal(0.0, np.radians(noise_deg), (n, 3))).as_matrix()
        T[:, :3, :3] = T[:, :3, :3] @ dR
    valid = np.asarray(in_volume, dtype=bool).copy()
    duration_min = (t_s[-1] - t_s[0]) / 60.0 if n > 1 else 0.0
    for _ in range(rng.poisson(dropouts_per_min * duration_min) if dropouts_per_min > 0 else 0):
        t0 = rng.uniform(t_s[0], t_s[-1])
        valid &= ~((t_s >= t0) & (t_s < t0 + rng.uniform(*dropout_s)))
    T[~valid] = np.nan
    return T, valid


def marker_poses(T_mocap_model: np.ndarray, T_marker_model: np.ndarray) -> np.ndarray:
    """Mocap body (marker frame) poses from model poses: ``T_mocap_marker = T_mocap_model @ T_model_marker``."""
    return T_mocap_model @ invert_T(T_marker_model)
