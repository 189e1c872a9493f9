"""Synthetic calibration data as plain arrays (no images): a ring of cameras looking at a mocap-tracked board.

For tests and benchmarks of :mod:`.localize` and :mod:`.joint`: true cameras and board offset, board views
whose corners are the true projections plus Gaussian noise, read from a random grid corner (as a detector
may) when ``scramble_order`` is set. The mocap frame is Z-up, mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..transforms import T_from_euler, invert_T, look_at, make_T
from .board import grid_orderings
from .intrinsics import board_grid_mm
from .localize import BoardView, board_points_mocap


@dataclass(frozen=True, eq=False)
class SimRig:
    """Truth and observations of a simulated calibration.

    Attributes:
        cameras: name -> true Camera.
        T_mocap_cam: name -> true (4, 4) pose (mm).
        T_marker_corner0_true: true board offset; T_marker_corner0_nominal: what the user believes.
        grid_corner0_mm: (N, 3) board corners; cols, rows, square_mm: board.
        views: name -> [BoardView] with noisy, possibly re-ordered detections.
    """

    cameras: dict
    T_mocap_cam: dict
    T_marker_corner0_true: np.ndarray
    T_marker_corner0_nominal: np.ndarray
    grid_corner0_mm: np.ndarray
    cols: int
    rows: int
    square_mm: float
    views: dict


def simulate_rig(*, n_cameras: int = 4, n_views: int = 12, radius_mm: float = 5000.0, height_mm: float = 2800.0,
                 cols: int = 8, rows: int = 5, square_mm: float = 100.0, noise_px: float = 0.3,
                 offset_error_mm: float = 10.0, offset_error_deg: float = 1.0, scramble_order: bool = True,
                 width: int = 1280, height: int = 800, f_px: float = 1000.0, dist=(-0.1, 0.02, 0.0, 0.0, 0.0),
                 distance_mm: tuple = (1500.0, 3500.0), pose_noise_mm: float = 0.0, pose_noise_deg: float = 0.0,
                 pose_noise_side: str = "marker", seed: int = 0) -> SimRig:
    """Simulate ``n_cameras`` on a ring looking at the room centre and ``n_views`` board views each.

    The board (marker frame ~ at its centre, 30 mm behind the pattern) is held 1.5 .. 3.5 m from each
    camera (``distance_mm``), facing it within +-35 deg of tilt and +-25 deg of in-plane roll. The nominal
    board offset is the true one times an error of ``offset_error_mm`` and ``offset_error_deg``. The views'
    ``T_mocap_marker`` are the true poses times a Gaussian error of ``pose_noise_mm`` per axis and
    ``pose_noise_deg`` per axis (a rotation vector), the tracked-pose error of each capture, in the marker frame
    (``pose_noise_side`` 'marker': ``T_true @ E``) or the mocap frame ('mocap': ``E @ T_true``; see
    ``joint.POSE_SIDES``).
    """
    rng = np.random.default_rng(seed)
    grid = board_grid_mm(cols, rows, square_mm)
    centre_corner0 = np.array([(cols - 1) * square_mm / 2, (rows - 1) * square_mm / 2, 0.0])
    # marker frame: z up out of the board back, origin 30 mm behind the board centre
    T_marker_corner0_true = make_T(Rotation.from_euler("x", 180, degrees=True).as_matrix(), [0, 0, 0]) @ \
        make_T(np.eye(3), -centre_corner0 - np.array([0, 0, -30.0]))
    T_marker_corner0_true = T_from_euler("xyz", [0.3, -0.2, 0.5], [5.0, -3.0, 2.0]) @ T_marker_corner0_true
    ax = rng.normal(size=3)
    ax /= np.linalg.norm(ax)
    tr = rng.normal(size=3)
    tr *= offset_error_mm / np.linalg.norm(tr)
    T_err = make_T(Rotation.from_rotvec(ax * np.radians(offset_error_deg)).as_matrix(), tr)
    T_marker_corner0_nominal = T_marker_corner0_true @ T_err
    orders = grid_orderings(cols, rows, mirrors=False)
    cameras, poses, views = {}, {}, {}
    for k in range(n_cameras):
        name = f"cam{k}"
        a = 2 * np.pi * k / n_cameras + 0.3
        centre = np.array([radius_mm * np.cos(a), radius_mm * np.sin(a), height_mm])
        T_mocap_cam = look_at(centre, [0.0, 0.0, 1000.0])
        K = np.array([[f_px * (1 + 0.01 * k), 0, width / 2 + 7 * k], [0, f_px * (1 + 0.01 * k), height / 2 - 5 * k],
                      [0, 0, 1]])
        cam = Camera(name, width, height, K, np.asarray(dist, float))
        cameras[name], poses[name] = cam, T_mocap_cam
        vs = []
        tries = 0
        while len(vs) < n_views:
            tries += 1
            if tries > 1000 * n_views:
                raise RuntimeError("could not place the board in view")
            d = rng.uniform(*distance_mm)
            u = rng.uniform(-0.25, 0.25) * width / f_px
            v = rng.uniform(-0.2, 0.2) * height / f_px
            p_cam = np.array([u, v, 1.0]) * d
            # board corner0 frame facing the camera: z along +z_cam (into the board), tilted and rolled
            R_cam_corner0 = Rotation.from_euler("zxy", [rng.uniform(-25, 25), rng.uniform(-35, 35),
                                                   rng.uniform(-35, 35)], degrees=True).as_matrix()
            T_cam_corner0 = make_T(R_cam_corner0, p_cam - R_cam_corner0 @ centre_corner0)
            T_mocap_corner0 = T_mocap_cam @ T_cam_corner0
            T_mocap_marker = T_mocap_corner0 @ invert_T(T_marker_corner0_true)
            pts = board_points_mocap(T_mocap_marker, T_marker_corner0_true, grid)
            uv, front = cam.project_world(invert_T(T_mocap_cam), pts)
            if not front.all() or uv.min() < 5 or uv[:, 0].max() > width - 6 or uv[:, 1].max() > height - 6:
                continue
            uv = uv + rng.normal(scale=noise_px, size=uv.shape)
            if pose_noise_mm or pose_noise_deg:
                T_mocap_marker = _pose_error(rng, T_mocap_marker, pose_noise_mm, pose_noise_deg, pose_noise_side)
            if scramble_order:
                _, perm = orders[rng.integers(len(orders))]
                inv = np.empty_like(perm)
                inv[perm] = np.arange(len(perm))
                uv = uv[inv]
            vs.append(BoardView(name=f"{name}/board/{len(vs):04d}.png", T_mocap_marker=T_mocap_marker,
                                corners_px=uv))
        views[name] = vs
    return SimRig(cameras=cameras, T_mocap_cam=poses, T_marker_corner0_true=T_marker_corner0_true,
                  T_marker_corner0_nominal=T_marker_corner0_nominal, grid_corner0_mm=grid, cols=cols, rows=rows,
                  square_mm=square_mm, views=views)


def _pose_error(rng, T_true: np.ndarray, sigma_mm: float, sigma_deg: float, side: str) -> np.ndarray:
    """``T_true`` with a Gaussian error ``E`` (``sigma_mm``, ``sigma_deg`` per axis) in the marker frame
    (``side`` 'marker': ``T_true @ E``) or the mocap frame ('mocap': ``E @ T_true``)."""
    E = make_T(Rotation.from_rotvec(rng.normal(scale=np.radians(sigma_deg), size=3)).as_matrix(),
               rng.normal(scale=sigma_mm, size=3))
    if side not in ("marker", "mocap"):
        raise ValueError(f"pose noise side must be marker or mocap, got {side!r}")
    return T_true @ E if side == "marker" else E @ T_true


def simulate_handeye(*, n_views: int = 24, cols: int = 10, rows: int = 7, square_mm: float = 25.0,
                     noise_px: float = 0.2, pose_noise_mm: float = 0.0, pose_noise_deg: float = 0.0,
                     pose_noise_side: str = "mocap", width: int = 1280, height: int = 960, f_px: float = 1400.0,
                     dist=(-0.08, 0.05, 0.0, 0.0, 0.0), distance_mm: tuple = (450.0, 900.0),
                     seed: int = 0) -> SimRig:
    """A robot-world hand-eye set in the roles of a session (issue 20; ``benchmarks/calib_real_handeye.py``):
    one camera ``cam0`` on a robot flange photographing a board fixed in the robot base. The flange plays the
    mocap frame, the base the board's marker frame: ``T_mocap_cam`` is the hand-eye transform (camera ~90 mm
    off the flange), ``T_marker_corner0`` the board in the base (on the table, 700 mm in front of the base),
    each view's ``T_mocap_marker = inv(T_base_flange)``. The camera looks at the board from ``distance_mm``
    within 40 deg of its normal, rolled by up to +-180 deg. The robot's pose error of each view (``pose_noise_mm``,
    ``pose_noise_deg`` per axis) is in the flange frame (``pose_noise_side`` 'mocap': ``E @ T_flange_base``)
    or in the base frame ('marker'). ``T_marker_corner0_nominal`` is the true offset (the hand-eye start does
    not need one). Corners in corner0 order (no scrambling)."""
    rng = np.random.default_rng(seed)
    grid = board_grid_mm(cols, rows, square_mm)
    centre = np.array([700.0, 0.0, 0.0])
    T_base_corner0 = make_T(np.diag([1.0, -1.0, -1.0]), centre - np.diag([1.0, -1.0, -1.0]) @ grid.mean(0))
    T_flange_cam = T_from_euler("xyz", [4.0, -3.0, 90.0], [60.0, -70.0, 35.0])
    K = np.array([[f_px, 0, (width - 1) / 2 + 9.0], [0, f_px, (height - 1) / 2 - 6.0], [0, 0, 1]])
    cam = Camera("cam0", width, height, K, np.asarray(dist, float))
    vs, tries = [], 0
    while len(vs) < n_views:
        tries += 1
        if tries > 1000 * n_views:
            raise RuntimeError("could not place the camera")
        tilt, az = np.radians(rng.uniform(0, 40)), rng.uniform(-np.pi, np.pi)
        eye = centre + rng.uniform(*distance_mm) * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az),
                                                             np.cos(tilt)])
        target = centre + np.r_[rng.normal(scale=30.0, size=2), 0.0]
        T_base_cam = look_at(eye, target, up=(1.0, 0.0, 0.0), roll_deg=rng.uniform(-180, 180))
        T_cam_corner0 = invert_T(T_base_cam) @ T_base_corner0
        uv, front = cam.project_world(T_cam_corner0, grid)
        if not front.all() or uv.min() < 5 or uv[:, 0].max() > width - 6 or uv[:, 1].max() > height - 6:
            continue
        T_flange_base = T_flange_cam @ invert_T(T_base_cam)
        if pose_noise_mm or pose_noise_deg:
            T_flange_base = _pose_error(rng, T_flange_base, pose_noise_mm, pose_noise_deg, pose_noise_side)
        vs.append(BoardView(name=f"cam0/board/{len(vs):04d}.png", T_mocap_marker=T_flange_base,
                            corners_px=uv + rng.normal(scale=noise_px, size=uv.shape)))
    return SimRig(cameras={"cam0": cam}, T_mocap_cam={"cam0": T_flange_cam}, T_marker_corner0_true=T_base_corner0,
                  T_marker_corner0_nominal=T_base_corner0, grid_corner0_mm=grid, cols=cols, rows=rows,
                  square_mm=square_mm, views={"cam0": vs})


def render_board_image(camera: Camera, T_cam_corner0: np.ndarray, cols: int, rows: int, square_mm: float, *,
                       background: int = 90, texels_per_square: int = 24) -> np.ndarray:
    """A (H, W) uint8 image of the checkerboard seen by ``camera`` (distortion included).

    The board has (cols+1) x (rows+1) squares, the square diagonally before corner0 (x, y < 0) black, and
    a white margin of one square; ``T_cam_corner0`` is its pose (mm). Rendered as a pinhole warp of a
    texture, then remapped through the distortion model (``Camera.distort_maps``).
    """
    s = float(square_mm) / texels_per_square  # mm per texel
    n_x, n_y = (cols + 3) * texels_per_square, (rows + 3) * texels_per_square
    ix = np.floor((np.arange(n_x) + 0.5) / texels_per_square).astype(int) - 2  # square index, corner0 at 0
    iy = np.floor((np.arange(n_y) + 0.5) / texels_per_square).astype(int) - 2
    black = ((ix[None, :] + iy[:, None]) % 2 == 0)
    inside = (ix[None, :] >= -1) & (ix[None, :] <= cols - 1) & (iy[:, None] >= -1) & (iy[:, None] <= rows - 1)
    tex = np.where(black & inside, 20, 235).astype(np.uint8)
    # texel (u, v) -> board mm: x = u * s - 2 * square, y = v * s - 2 * square (texel centres at +0.5)
    A = np.array([[s, 0, -2 * square_mm + 0.5 * s], [0, s, -2 * square_mm + 0.5 * s], [0, 0, 1.0]])
    T = np.asarray(T_cam_corner0, float)
    pin = camera.with_(dist=np.zeros(0))
    H = pin.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ A
    img = cv2.warpPerspective(tex, H, camera.size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=background)
    if not camera.is_pinhole:
        mx, my = camera.distort_maps(pin)
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    return img


@dataclass(frozen=True, eq=False)
class SimStudio:
    """A studio's board captures as plain data (:func:`simulate_studio`): ``rig`` (SimRig with the views'
    measured poses), ``free_views`` (camera -> [(N, 2)] close-up corners), ``n_captures``, ``capture_errors``
    ((K, 4, 4) the mocap errors E, reported = true @ E) and ``outliers`` (indices of outlier captures)."""

    rig: SimRig
    free_views: dict
    n_captures: int
    capture_errors: np.ndarray


def simulate_studio(spec, size: str = "demo", seed: int = 0, *, corner_noise_px: float = 0.07,
                    mocap_errors: bool = True) -> SimStudio:
    """The studio's calibration data without rendering: its rig, board print, board captures (planned or
    along a walk, as the size's ``board_walk`` says), the mocap's errors (white noise averaged over a still
    board's 25 samples, and where the size's ``mocap_capture_errors`` says, per-capture bias and outliers as
    ``spec.mocap`` says; all off with ``mocap_errors`` False) and ``intrinsics_views`` close-ups per camera. A
    capture gives a view in every camera where ``studio.board_detectable`` holds (no occluders); corners are the
    true projections plus ``corner_noise_px`` (the detector's accuracy on rendered boards is 0.05-0.07 px,
    docs/calibration.md).
    """
    from ..synth.board import make_board_print
    from ..synth.board_path import board_path_poses
    from ..synth.mocap_errors import capture_errors
    from ..synth.rig import make_rig
    from ..synth.studio import DETECT_MIN_PX, _board_poses, _rng, board_detectable

    sz = spec.size(size)
    rig_all = make_rig(spec.cameras, spec.room, _rng(seed, "rig"), scale=sz.scale)
    cams = [c for c in rig_all if not sz.cameras or c.name in sz.cameras]
    board = make_board_print(spec.board, _rng(seed, "board_print"))
    sheet = board.sheet_mm
    half = (spec.room.size_mm[0] / 2, spec.room.size_mm[1] / 2)
    rng = _rng(seed, "board_poses")

    def det(c, T):
        return board_detectable(c, T, sheet, [], min_px=DETECT_MIN_PX * sz.scale)
    if sz.board_walk:
        poses = board_path_poses(cams, sheet, sz.board_captures, half, rng, detectable=det)
    else:
        poses = _board_poses(cams, board, sz.board_captures, sz.board_distance_mm, [], half, rng, boxes=[],
                             min_px=DETECT_MIN_PX * sz.scale)
    grid = board_grid_mm(spec.board.cols, spec.board.rows, spec.board.square_mm)
    T_marker_corner0 = board.T_marker_corner0
    closeups = _closeup_poses(cams, sz, sheet, T_marker_corner0, grid, _rng(seed, "intrinsics_poses"))
    if sz.intrinsics_tracked:  # issue 20: taken while the mocap records, before the walk: board captures
        poses = [(c.name, T) for c in cams for T in closeups[c.name]] + [(None, T) for _, T in poses]
    m = spec.mocap
    erng = _rng(seed, "mocap_errors")
    K = len(poses)
    if mocap_errors and sz.mocap_capture_errors:
        centre = np.r_[np.mean(board.markers_mm, axis=0)[:2], 0.0]
        E = capture_errors(K, erng, bias_mm=m.capture_bias_mm, bias_deg=m.capture_bias_deg,
                           outliers=m.outlier_captures, outlier_mm=m.outlier_mm, outlier_deg=m.outlier_deg,
                           cluster_centre_mm=centre)
    else:
        E = np.tile(np.eye(4), (K, 1, 1))
    if mocap_errors:
        E = E @ capture_errors(K, erng, bias_mm=m.noise_mm / 5.0, bias_deg=m.noise_deg / 5.0)  # 25-sample mean
    else:
        E = np.tile(np.eye(4), (K, 1, 1))
    nrng = _rng(seed, "corner_noise")
    views = {c.name: [] for c in cams}
    for k, (owner, T) in enumerate(poses):
        for c in cams:
            if c.name == owner or det(c, T):  # a close-up is placed for its camera (grid in view, facing it)
                uv = _project(c, T, T_marker_corner0, grid)
                views[c.name].append(BoardView(name=f"{c.name}/board/{k:04d}.png", T_mocap_marker=T @ E[k],
                                               corners_px=uv + nrng.normal(0.0, corner_noise_px, uv.shape)))
    free = {c.name: [] if sz.intrinsics_tracked else
            [_project(c, T, T_marker_corner0, grid) + nrng.normal(0.0, corner_noise_px, (len(grid), 2))
             for T in closeups[c.name]] for c in cams}
    R_nom = Rotation.from_rotvec(_unit(erng) * np.radians(spec.board.nominal_error_deg)).as_matrix()
    T_nom = T_marker_corner0 @ make_T(R_nom,
                          _unit(erng) * spec.board.nominal_error_mm)
    rig = SimRig(cameras={c.name: c.camera for c in cams}, T_mocap_cam={c.name: c.T_mocap_cam for c in cams},
                 T_marker_corner0_true=T_marker_corner0, T_marker_corner0_nominal=T_nom, grid_corner0_mm=grid,
                 cols=spec.board.cols, rows=spec.board.rows, square_mm=spec.board.square_mm, views=views)
    return SimStudio(rig=rig, free_views=free, n_captures=K, capture_errors=E)


def _project(c, T_mocap_marker, T_marker_corner0, grid) -> np.ndarray:
    return c.camera.project_world(invert_T(c.T_mocap_cam), board_points_mocap(T_mocap_marker, T_marker_corner0,
                                                                                grid))[0]


def _closeup_poses(cams, sz, sheet, T_marker_corner0, grid, irng) -> dict:
    """camera -> the size's ``intrinsics_views`` close-up board poses (T_mocap_marker), two per cell of a 3 x 3
    image grid, the whole grid in view with a 5 px margin (a cell where 200 tries fail gets none)."""
    from ..synth.motion import board_pose_facing

    out = {}
    for c in cams:
        out[c.name] = []
        for i in range(sz.intrinsics_views):
            gx, gy = i % 3, (i // 3) % 3
            for _ in range(200):
                uv0 = [(0.12 + 0.29 * gx + irng.uniform(0, 0.18)) * c.camera.width,
                       (0.12 + 0.29 * gy + irng.uniform(0, 0.18)) * c.camera.height]
                T = board_pose_facing(c.camera, c.T_mocap_cam, uv0, irng.uniform(*sz.intrinsics_distance_mm), sheet,
                                      irng, tilt_min_deg=sz.intrinsics_tilt_deg[0],
                                      tilt_max_deg=sz.intrinsics_tilt_deg[1])
                uv, front = c.camera.project_world(invert_T(c.T_mocap_cam),
                                                   board_points_mocap(T, T_marker_corner0, grid))
                if front.all() and uv.min() > 5 and uv[:, 0].max() < c.camera.width - 6 and \
                        uv[:, 1].max() < c.camera.height - 6:
                    out[c.name].append(T)
                    break
    return out


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
