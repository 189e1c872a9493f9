"""``multilog calibrate`` (joint) on a real robot-world hand-eye set, against a K-fixed OpenCV-only reference
(issue #20's "real hand-eye data" goals).

The data: a camera on a robot flange photographing a fixed chessboard, one robot pose per image, in the layout
of the public repository ihtishamaliktk/RWHE-Calib (https://github.com/ihtishamaliktk/RWHE-Calib, folder
``Datasets/kuka_1``, ``kuka_2``, ...; Ali et al., "Methods for Simultaneous Robot-World-Hand-Eye Calibration: A
Comparative Study", Sensors 19(12) 2837, 2019). The repository has no licence file, so the data is not copied
here: clone it and give the dataset folder. A folder holds the images (``*.png`` / ``*.bmp``, sorted by name,
one per robot pose), ``RobotPosesVec.txt`` (one row-major 4 x 4 ``T_base_gripper`` per line, metres, in image
order) and ``squaresize.txt`` (e.g. ``20mm``).

The roles are swapped as issue #20 describes: the flange frame plays the mocap frame, the robot base plays the
tracked board's marker frame (``T_mocap_marker(k) = inv(T_base_gripper(k))``), so that ``T_cam_corner0(k) =
inv(T_mocap_cam) T_mocap_marker(k) T_marker_corner0`` with ``T_mocap_cam`` the hand-eye transform and
``T_marker_corner0`` the board in the robot base. :func:`write_session` writes that as a session folder (the
camera hardware-triggered: each image names its mocap frame, so no clock is estimated; no nominal board offset:
calibrate starts from its closed-form hand-eye solution) and the benchmark runs ``calibrate_session`` on it, the
function ``multilog calibrate SESSION`` calls (joint, intrinsics 'auto', pose errors estimated).

The reference (:func:`opencv_reference`, which ``tests/test_calib_reference.py`` uses too; on the same detected
corners and the views the joint solve kept): ``cv2.calibrateCameraExtended`` for K (OpenCV's 5 coefficients,
and again with the distortion model calibrate chose), ``cv2.calibrateRobotWorldHandEye`` for a start,
Levenberg-Marquardt on the two rigid transforms with K fixed.

Prints, with the goals of issue #20:
- RMS per corner of ours (at the measured poses, and with the estimated pose corrections) vs the reference's;
  goal: ours at the measured poses <= 1.02 x the reference;
- K change against Zhang's 1-sigma (our start) and the held-out decision (goal: within 3 sigma unless the
  held-out test kept the change);
- distance of our camera and board offset to the reference's solution in units of our reported 1-sigma
  (goal <= 3), and in units of the jackknife 1-sigma of that difference;
- calibrate's held-out error and the leave-one-view-out error beside the fit RMS, ours and the reference's.

    python benchmarks/calib_real_handeye.py DATASET_DIR... [--pose-noise estimate exact] [--cols C --rows R]
        [--folds F] [--session-out DIR] [--json FILE] [--no-record]

``--cols/--rows`` (inner corners) default to the board of the named RWHE-Calib sets (kuka_1: 28 x 17,
kuka_2: 24 x 17; kuka_3 is a ChArUco board, which the detector does not read) or the toolkit's config;
``--folds`` is calibrate's held-out folds (its default 10); the benchmark's own leave-one-view-out runs
besides, for our model and the reference: its error, and the jackknife 1-sigma of both solutions and of their
difference (``var = (n - 1) / n * sum (d_i - mean)^2`` over the n fold solutions), a scatter over views
that needs no truth, against which the reported sigmas and the distance to the reference are read. Where
calibrate kept K, the folds hold it, so the jackknife of our model gets the kept K's share added in
quadrature (:func:`k_share_by_resolves`: re-solves with K moved along the eigenvectors of Zhang's whole
covariance, so that the coefficients' correlations are tested too; printed beside the share with the
coefficients taken as independent), as calibrate adds its consider covariance's share to its capture jackknife:
both then measure the same thing.
``tests/data/handeye-toolkit`` (6 views, MIT) is a dataset folder too.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results  # noqa: E402

from multilog_bpy.calib.detection_cache import DetectionCache  # noqa: E402
from multilog_bpy.calib.heldout import FOLDS  # noqa: E402
from multilog_bpy.calib.intrinsics import DIST_MODELS, calibrate_intrinsics, detect_in_images  # noqa: E402
from multilog_bpy.calib.joint import solve_joint  # noqa: E402
from multilog_bpy.calib.localize import BoardView, orient_views, reprojection_errors  # noqa: E402
from multilog_bpy.calib.session import calibrate_session  # noqa: E402
from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.errors import InputError  # noqa: E402
from multilog_bpy.fileio import atomic_write_bytes, atomic_write_text  # noqa: E402
from multilog_bpy.mocap import write_motive_csv  # noqa: E402
from multilog_bpy.mocap.trajectory import trajectory_from_arrays  # noqa: E402
from multilog_bpy.session import load_session  # noqa: E402
from multilog_bpy.transforms import invert_T, make_T, pose_error  # noqa: E402

BOARDS = {"kuka_1": (28, 17), "kuka_2": (24, 17)}
"""Inner corners (cols, rows) of the RWHE-Calib sets' chessboards (their MATLAB ``board_size`` minus one)."""
RATE_HZ = 100.0
HOLD_FRAMES = 20
"""Mocap frames each robot pose is held for in the written take; the image is exposed at the middle one."""
IMAGE_SUFFIXES = (".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff")


def read_robot_poses(path: Path) -> np.ndarray:
    """``RobotPosesVec.txt``: (M, 4, 4) ``T_base_gripper`` in mm (the file is in metres)."""
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            v = np.array([float(x) for x in line.split()])
        except ValueError:
            raise InputError(f"line {i}: not a list of numbers", path) from None
        if v.shape != (16,) or not np.all(np.isfinite(v)):
            raise InputError(f"line {i}: expected 16 finite numbers (a row-major 4x4), got {v.size}", path)
        T = v.reshape(4, 4)
        if not np.allclose(T[3], [0, 0, 0, 1]) or abs(np.linalg.det(T[:3, :3]) - 1) > 1e-3:
            raise InputError(f"line {i}: not a rigid transform", path)
        T[:3, 3] *= 1000.0
        rows.append(T)
    if not rows:
        raise InputError("no poses", path)
    return np.stack(rows)


def read_square_mm(folder: Path) -> float:
    """The square size from ``squaresize.txt`` (any file named like it: kuka_3 spells it ``sqauresize.txt``)."""
    for p in sorted(folder.glob("s*size*.txt")):
        m = re.fullmatch(r"\s*([0-9.]+)\s*(mm|cm|m)?\s*", p.read_text())
        if m:
            return float(m.group(1)) * {"mm": 1.0, "cm": 10.0, "m": 1000.0, None: 1.0}[m.group(2)]
        raise InputError(f"square size not understood: {p.read_text()!r}", p)
    raise InputError("no squaresize.txt", folder)


def load_rwhe(folder: Path) -> tuple[list[Path], np.ndarray, float, tuple | None]:
    """An RWHE-Calib folder: (images, (M, 4, 4) T_base_gripper mm, square mm, board by name or None)."""
    images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    poses = read_robot_poses(folder / "RobotPosesVec.txt")
    if len(images) != len(poses):
        raise InputError(f"{len(images)} images but {len(poses)} robot poses", folder)
    return images, poses, read_square_mm(folder), BOARDS.get(folder.name)


def load_toolkit(folder: Path) -> tuple[list[Path], np.ndarray, float, tuple | None]:
    """A camera_calibration_toolkit folder (``N.jpg`` + ``N.json`` with ``end2base``, metres, and
    ``chessboard_config.json`` with the inner corners and ``square_size`` in metres)."""
    cfg_path = folder / "chessboard_config.json"
    try:
        par = json.loads(cfg_path.read_text())["parameters"]
        board, square_mm = (int(par["width"]), int(par["height"])), 1000.0 * float(par["square_size"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"not a chessboard config ({exc})", cfg_path) from None
    jsons = sorted((p for p in folder.glob("*.json") if p != cfg_path), key=lambda p: (len(p.stem), p.stem))
    images, poses = [], []
    for j in jsons:
        img = next((j.with_suffix(s) for s in IMAGE_SUFFIXES if j.with_suffix(s).is_file()), None)
        if img is None:
            raise InputError("no image beside this pose file", j)
        try:
            T = np.array(json.loads(j.read_text())["end2base"], np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"no end2base matrix ({exc})", j) from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("end2base is not a finite 4x4 matrix", j)
        T[:3, 3] *= 1000.0
        images.append(img)
        poses.append(T)
    if not poses:
        raise InputError("no pose files", folder)
    return images, np.stack(poses), square_mm, board


def load_dataset(folder: str | Path) -> tuple[list[Path], np.ndarray, float, tuple | None]:
    """(image paths in pose order, (M, 4, 4) T_base_gripper mm, square mm, (cols, rows) or None) of a
    dataset folder: RWHE-Calib (``RobotPosesVec.txt``) or camera_calibration_toolkit (``chessboard_config.json``)."""
    folder = Path(folder)
    if (folder / "RobotPosesVec.txt").is_file():
        return load_rwhe(folder)
    if (folder / "chessboard_config.json").is_file():
        return load_toolkit(folder)
    raise InputError("not a hand-eye dataset folder (no RobotPosesVec.txt or chessboard_config.json; clone "
                     "https://github.com/ihtishamaliktk/RWHE-Calib and give Datasets/kuka_1 or another set)", folder)


def write_session(out: str | Path, images: list[Path], T_base_gripper: np.ndarray, cols: int, rows: int,
                  square_mm: float, name: str = "handeye") -> Path:
    """A session folder of one hand-eye set (roles swapped, see the module docstring): camera ``cam0``
    hardware-triggered, body ``Board`` = ``inv(T_base_gripper)``, each pose held HOLD_FRAMES frames."""
    out = Path(out)
    board = out / "cameras" / "cam0" / "board"
    board.mkdir(parents=True, exist_ok=True)
    T = np.repeat(np.stack([invert_T(P) for P in T_base_gripper]), HOLD_FRAMES, axis=0)
    t = np.arange(len(T)) / RATE_HZ
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    write_motive_csv(out / "mocap" / "take.csv", {"Board": trajectory_from_arrays("Board", t, q, T[:, :3, 3])},
                     up_axis="z", units="mm")
    lines = ["image,t_cam_s,mocap_frame"]
    for k, src in enumerate(images):
        dst = board / f"{k:06d}.png"
        if not dst.exists():
            img = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputError("image does not decode", src)
            ok, png = cv2.imencode(".png", img)  # lossless (the sets' BMPs are not a session image format)
            if not ok:
                raise InputError("image does not encode as PNG", src)
            atomic_write_bytes(dst, png.tobytes())
        lines.append(f"board/{dst.name},,{k * HOLD_FRAMES + HOLD_FRAMES // 2}")
    atomic_write_text(out / "cameras" / "cam0" / "timestamps.csv", "\n".join(lines) + "\n")
    atomic_write_text(out / "session.toml",
        f'format = "multilog-session/1"\nname = "{name}"\n\n[mocap]\nfiles = ["mocap/take.csv"]\nformat = "motive"\n'
        f'up_axis = "z"\nunits = "mm"\n\n[board]\nbody = "Board"\ncols = {cols}\nrows = {rows}\n'
        f'square_mm = {square_mm!r}\n\n[[cameras]]\nname = "cam0"\n')
    return out


def _fit_reference(views, grid, K, dist, p0):
    """LM on (Z = T_cam_mocap, X = T_marker_corner0) with K fixed: (parameters, residuals)."""
    ls = least_squares(lambda p: _reference_residuals(views, grid, K, dist, p), p0, method="lm")
    return ls.x, ls.fun


def _reference_residuals(views, grid, K, dist, p) -> np.ndarray:
    Z, X = _unpack(p)
    out = []
    for v in views:
        T = Z @ v.T_mocap_marker @ X
        uv = cv2.projectPoints(grid, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, dist)[0].reshape(-1, 2)
        out.append((uv - v.corners_px).ravel())
    return np.concatenate(out)


def _unpack(p):
    return (make_T(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:6]),
            make_T(Rotation.from_rotvec(p[6:9]).as_matrix(), p[9:12]))


def _rms(r) -> float:
    return float(np.sqrt(np.mean(np.sum(np.reshape(r, (-1, 2)) ** 2, axis=1))))


def opencv_reference(views: list[BoardView], grid: np.ndarray, size: tuple, *, flags: int = 0,
                     leave_one_out: bool = True) -> dict:
    """The K-fixed OpenCV-only pipeline of ``tests/test_calib_reference.py`` on ``views`` (corner0 order):
    ``calibrateCameraExtended`` (``flags``: 0 is OpenCV's default 5 coefficients), PnP per view,
    ``calibrateRobotWorldHandEye``, LM on the two rigid transforms. ``leave_one_out``: per view the
    transforms are refitted without it (K kept) and it is predicted from its measured pose
    (``held_out_rms_px``); the fold solutions are kept for the jackknife (``folds``)."""
    obj = [grid.astype(np.float32)] * len(views)
    img = [v.corners_px.astype(np.float32) for v in views]
    _, K, dist, _, _, std, _, _ = cv2.calibrateCameraExtended(obj, img, size, None, None, flags=flags)
    R_w2c, t_w2c = [], []
    for v in views:
        _, rvec, tvec = cv2.solvePnP(grid, v.corners_px, K, dist)
        R_w2c.append(cv2.Rodrigues(rvec)[0])
        t_w2c.append(tvec)
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        R_w2c, t_w2c, [v.T_mocap_marker[:3, :3] for v in views], [v.T_mocap_marker[:3, 3:] for v in views])
    X0 = invert_T(make_T(R_b2w, t_b2w.ravel()))
    p0 = np.r_[Rotation.from_matrix(R_g2c).as_rotvec(), t_g2c.ravel(), Rotation.from_matrix(X0[:3, :3]).as_rotvec(),
               X0[:3, 3]]
    p, fun = _fit_reference(views, grid, K, dist, p0)
    Z, X = _unpack(p)
    held, folds = [np.zeros(0)], []
    for i in range(len(views) if leave_one_out else 0):
        pf, _ = _fit_reference(views[:i] + views[i + 1:], grid, K, dist, p)
        held.append(_reference_residuals(views[i:i + 1], grid, K, dist, pf))
        Zf, Xf = _unpack(pf)
        folds.append((invert_T(Zf), Xf))
    return {"K": K, "dist": dist.ravel(), "std": std.ravel(), "T_mocap_cam": invert_T(Z), "T_marker_corner0": X,
            "rms_px": _rms(fun), "held_out_rms_px": _rms(np.concatenate(held)) if folds else float("nan"),
            "folds": folds}


def ours_leave_one_out(camera: Camera, views: list[BoardView], cam, calib, grid: np.ndarray, refined: bool,
                       std, pose_sigma: tuple, corner_sigma_px: float, pose_side: str = "marker") -> dict:
    """Our joint model without each view in turn, as ``calib.heldout.held_out`` solves a fold (the estimated
    pose and corner noise kept, one round, started from the full solution; K refined with Zhang's prior where
    calibrate refined it, else fixed with its uncertainty considered): the left-out view predicted from its
    measured pose, and the fold solutions for the jackknife."""
    prior = {"cam0": np.where(np.asarray(std) > 0, std, 1e-9).tolist()}
    kw = dict(refine_intrinsics={"cam0"} if refined else set(), board_prior=None, pose_noise=pose_sigma,
              corner_sigma_px=corner_sigma_px, max_rounds=1, intrinsics_prior=prior, intrinsics_sigma=prior,
              jackknife=False, pose_side=pose_side)
    held, folds = [], []
    for i in range(len(views)):
        j = solve_joint({"cam0": camera}, {"cam0": views[:i] + views[i + 1:]}, {"cam0": cam.T_mocap_cam},
                        calib.T_marker_corner0, grid, **kw)
        c = j.cameras["cam0"]
        held.append(reprojection_errors(c.camera, invert_T(c.T_mocap_cam), views[i:i + 1], j.T_marker_corner0,
                                        grid)[0])
        folds.append((c.T_mocap_cam, j.T_marker_corner0))
    return {"held_out_rms_px": float(np.sqrt(np.mean(np.square(np.concatenate(held))))), "folds": folds}


def k_share_by_resolves(camera: Camera, views: list[BoardView], cam, calib, grid: np.ndarray, cov,
                        pose_sigma: tuple, corner_sigma_px: float, pose_side: str = "marker") -> dict:
    """The share of a fixed K's uncertainty in the camera's and the board offset's sigma, computed apart from
    calibrate's consider covariance: the joint model (as the folds of :func:`ours_leave_one_out`, all views, no
    drop round) solved again with K (fx, fy, cx, cy, dist...) moved along each eigenvector ``u_i`` of its
    covariance ``cov`` (Zhang's whole, with the coefficients' correlations; a vector: 1-sigmas, independent) by
    ``sqrt(lambda_i)`` (K fixed there), the variances of the solution's changes summed over the eigenvectors: to
    first order ``sum_i S (lambda_i u_i u_i^T) S^T = S cov S^T``, the consider share, whose correlations this
    then tests (moving each coefficient by its own 1-sigma would assume them away). The leave-one-view-out
    folds hold K, so their jackknife lacks this share, as calibrate's capture jackknife does: both add it in
    quadrature. Returns {"camera": (mm, deg), "board": (mm, deg)}."""
    kw = dict(refine_intrinsics=set(), board_prior=None, pose_noise=pose_sigma, corner_sigma_px=corner_sigma_px,
              max_rounds=0, jackknife=False, pose_side=pose_side)

    def solve(c: Camera) -> tuple:
        j = solve_joint({"cam0": c}, {"cam0": views}, {"cam0": cam.T_mocap_cam}, calib.T_marker_corner0, grid, **kw)
        return j.cameras["cam0"].T_mocap_cam, j.T_marker_corner0

    T0, B0 = solve(camera)
    m = 4 + len(camera.dist)
    C = np.asarray(cov, np.float64)
    C = C[:m, :m] if C.ndim == 2 else np.diag(np.where(C[:m] > 0, C[:m], 0.0) ** 2)
    lam, U = np.linalg.eigh(0.5 * (C + C.T))
    d = []
    for li, u in zip(lam, U.T, strict=True):
        if li <= 1e-12 * max(lam.max(), 1e-300):  # the coefficients the distortion model fixes
            continue
        e = np.sqrt(li) * u
        K, dist = camera.K.copy(), camera.dist + e[4:]
        K[0, 0] += e[0]
        K[1, 1] += e[1]
        K[0, 2] += e[2]
        K[1, 2] += e[3]
        T, B = solve(camera.with_(K=K, dist=dist))
        d.append(np.r_[_deviation(T, T0), _deviation(B, B0)])
    v = np.sum(np.square(d), axis=0) if d else np.zeros(12)
    return {"camera": (float(np.sqrt(v[3:6].sum())), float(np.sqrt(v[0:3].sum()))),
            "board": (float(np.sqrt(v[9:12].sum())), float(np.sqrt(v[6:9].sum())))}


def _with_share(sig: tuple, share: tuple) -> tuple[float, float]:
    """A (mm, deg) 1-sigma with a share added in quadrature to each."""
    return float(np.hypot(sig[0], share[0])), float(np.hypot(sig[1], share[1]))


def _deviation(T: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """(rotation vector deg, translation mm) of ``T`` relative to ``T0``: (6,)."""
    return np.r_[np.degrees(Rotation.from_matrix(T[:3, :3] @ T0[:3, :3].T).as_rotvec()), T[:3, 3] - T0[:3, 3]]


def jackknife_sigma(d: np.ndarray) -> tuple[float, float]:
    """Leave-one-out jackknife 1-sigma (root of the covariance trace: mm, deg) from per-fold deviations
    ``d (n, 6)`` (rotation deg, translation mm): ``var = (n - 1) / n * sum (d_i - mean)^2``."""
    n = len(d)
    var = (n - 1) / n * np.sum((d - d.mean(axis=0)) ** 2, axis=0)
    return float(np.sqrt(var[3:].sum())), float(np.sqrt(var[:3].sum()))


def _num(x) -> float:
    """A report figure as a float (the report writes NaN as None)."""
    return float("nan") if x is None else float(x)


def _K4(K) -> np.ndarray:
    K = np.asarray(K)
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def _versus(r: dict, ref: dict, cam, calib, ours_folds: list) -> dict:
    """Distances of our camera and board offset to one reference solution (mm / deg, our reported sigmas, the
    jackknife sigmas of the paired leave-one-view-out differences) and the reference's own jackknife sigmas."""
    dt, dr = pose_error(cam.T_mocap_cam, ref["T_mocap_cam"])
    bt, br = pose_error(calib.T_marker_corner0, ref["T_marker_corner0"])
    jack = {}
    for k, i in (("camera", 0), ("board", 1)):
        jack[f"{k}_jack_ref"] = jackknife_sigma(np.array([_deviation(f[i], ref["folds"][0][i]) for f in ref["folds"]]))
        jack[f"{k}_jack_diff"] = jackknife_sigma(np.array([_deviation(o[i], f[i])
                                                          for o, f in zip(ours_folds, ref["folds"], strict=True)]))
    return {"rms_px": ref["rms_px"], "held_out_rms_px": ref["held_out_rms_px"], "K": _K4(ref["K"]).tolist(),
            "K_std": ref["std"][:4].tolist(), "camera_mm": dt, "camera_deg": dr, "board_mm": bt, "board_deg": br,
            "camera_sigmas": [dt / r["sigma_center_mm"], dr / r["sigma_rotation_deg"]],
            "board_sigmas": [bt / r["sigma_board_mm"], br / r["sigma_board_deg"]],
            "camera_jack_sigmas": [dt / jack["camera_jack_diff"][0], dr / jack["camera_jack_diff"][1]],
            "board_jack_sigmas": [bt / jack["board_jack_diff"][0], br / jack["board_jack_diff"][1]],
            **jack, "rms_ratio": r["rms_measured_poses_px"] / ref["rms_px"],
            "held_out_ratio": r["lovo_rms_px"] / ref["held_out_rms_px"]}


def run(folder: Path, session_dir: Path, *, cols: int | None = None, rows: int | None = None,
        folds: int = FOLDS, pose_noise="estimate", pose_side: str = "auto") -> dict:
    """Write the session, calibrate it, build the references; return the figures (printed by main)."""
    images, poses, square_mm, board = load_dataset(folder)
    if cols is None or rows is None:
        if board is None:
            raise InputError("board unknown: give --cols and --rows (inner corners)", folder)
        cols, rows = board
    write_session(session_dir, images, poses, cols, rows, square_mm, name=folder.name)
    session = load_session(session_dir)
    cache = DetectionCache(session_dir / ".detections")
    n_views = len(images)
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF).ru_utime
    calib, report = calibrate_session(session, "joint", heldout_folds=folds, pose_noise=pose_noise, progress=False,
                                      cache=cache, pose_side=pose_side)
    t_cal = time.perf_counter() - t0
    cpu_cal = resource.getrusage(resource.RUSAGE_SELF).ru_utime - c0
    cam = calib.cameras["cam0"]
    rep = report["cameras"]["cam0"]
    # the references on the same corners (the cache holds the calibrate run's detections) and the same views
    paths = [session_dir / "cameras" / "cam0" / "board" / f"{k:06d}.png" for k in range(n_views)]
    found, _, size = detect_in_images(paths, cols, rows, progress=False, cache=cache)
    frame = {str(p): k for k, p in enumerate(paths)}
    raw = [BoardView(Path(p).name, invert_T(poses[frame[p]]), c) for p, c in found.items()]
    grid = session.board.corners_corner0_mm()
    # Zhang's solution calibrate started from (the same corners, the distortion model it chose)
    model = rep["intrinsics"]["dist_model"]
    zres = calibrate_intrinsics([v.corners_px for v in raw], grid, size, names=[v.name for v in raw],
                                dist_model=model)
    start = np.asarray(report["board_start"]["closed_form_T_marker_corner0"]) \
        if report.get("board_start", {}).get("closed_form") else calib.T_marker_corner0
    oriented, _ = orient_views(zres.camera, raw, start, grid, cols, rows, name="cam0")
    dropped = {Path(d[0]).name for d in rep["dropped"]}
    kept = [v for v in oriented if v.name not in dropped]
    std_z = np.asarray(rep["intrinsics"]["std_intrinsics"][:4])
    dK = _K4(cam.camera.K) - _K4(zres.camera.K)
    r = {"dataset": str(folder), "images": n_views, "board": f"{cols}x{rows} @ {square_mm:g} mm",
         "image_size": list(size), "views_detected": len(found), "views_used": rep["views_used"],
         "views_dropped": rep["dropped"], "reference_views": len(kept),
         "calibrate_wall_s": t_cal, "calibrate_cpu_s": cpu_cal,
         "rms_fit_px": rep["rms_px"], "rms_measured_poses_px": rep["fit_rms_measured_poses_px"],
         "pose_model": report["pose_noise"]["mode"], "pose_model_choice": report["pose_noise"].get("choice"),
         "pose_side": report["pose_noise"].get("side") or "marker",
         "pose_sigma_mm": _num(report["pose_noise"]["sigma_mm"]),
         "pose_sigma_deg": _num(report["pose_noise"]["sigma_deg"]),
         "corner_sigma_px": _num(report["pose_noise"]["corner_sigma_px"]), "dist_model": model,
         "K_zhang": _K4(zres.camera.K).tolist(), "K_zhang_std": std_z.tolist(), "K_ours": _K4(cam.camera.K).tolist(),
         "K_change_px": dK.tolist(), "K_change_sigma": (dK / std_z).tolist(),
         "intrinsics_refined": rep["intrinsics_refined"], "intrinsics_decision": rep.get("intrinsics_decision"),
         "sigma_center_mm": rep["sigma_center_mm"], "sigma_rotation_deg": rep["sigma_rotation_deg"],
         "sigma_board_mm": report["board"]["sigma_translation_mm"],
         "sigma_board_deg": report["board"]["sigma_rotation_deg"],
         "sigma_model": [rep["sigma_center_model_mm"], rep["sigma_rotation_model_deg"],
                         report["board"]["sigma_translation_model_mm"], report["board"]["sigma_rotation_model_deg"]],
         "sigma_jack": [_num(rep["sigma_center_jackknife_mm"]), _num(rep["sigma_rotation_jackknife_deg"]),
                        _num(report["board"]["sigma_translation_jackknife_mm"]),
                        _num(report["board"]["sigma_rotation_jackknife_deg"])],
         "held_out_rms_px": rep.get("held_out_rms_px"), "held_out_views": rep.get("held_out_views"),
         "held_out_folds": folds, "held_out_flagged": rep.get("held_out_flagged"),
         "board_start": {k: v for k, v in report.get("board_start", {}).items() if not k.startswith("closed_form_T")},
         "messages": report["messages"]}
    t0 = time.perf_counter()
    noise = (None if pose_noise is None or report["pose_noise"]["mode"] == "exact" else
             (r["pose_sigma_mm"], r["pose_sigma_deg"]),
             r["corner_sigma_px"] if np.isfinite(r["corner_sigma_px"]) else 1.0, r["pose_side"])
    lovo = ours_leave_one_out(zres.camera, kept, cam, calib, grid, rep["intrinsics_refined"],
                              rep["intrinsics"]["std_intrinsics"], *noise)
    r["lovo_wall_s"] = time.perf_counter() - t0
    r["lovo_rms_px"] = lovo["held_out_rms_px"]
    r["lovo_folds"] = len(lovo["folds"])
    # the folds hold a kept K: its share (by re-solves with K moved, apart from calibrate's consider covariance)
    # is added to their jackknife, as calibrate adds its own to the capture jackknife
    # (Zhang's whole covariance, recomputed here with Zhang; its diagonal is OpenCV's own 1-sigmas)
    r["zhang_cov_vs_opencv_std"] = float(np.max(np.abs(np.sqrt(np.diag(zres.cov_intrinsics)) -
                                                       zres.std_intrinsics[:len(zres.cov_intrinsics)])))
    r["zhang_corr_fx_fy"] = float(zres.cov_intrinsics[0, 1] / np.sqrt(zres.cov_intrinsics[0, 0] *
                                                                       zres.cov_intrinsics[1, 1]))
    share = {"camera": (0.0, 0.0), "board": (0.0, 0.0)} if rep["intrinsics_refined"] else k_share_by_resolves(
        zres.camera, kept, cam, calib, grid, zres.cov_intrinsics, *noise)
    r["k_share_independent"] = [0.0] * 4 if rep["intrinsics_refined"] else [
        *(x for part in k_share_by_resolves(zres.camera, kept, cam, calib, grid, rep["intrinsics"]["std_intrinsics"],
                                            *noise).values() for x in part)]
    r["k_share"] = [*share["camera"], *share["board"]]
    r["k_share_calibrate"] = [_num(rep.get("sigma_center_intrinsics_mm")),
                              _num(rep.get("sigma_rotation_intrinsics_deg")),
                              _num(report["board"].get("sigma_translation_intrinsics_mm")),
                              _num(report["board"].get("sigma_rotation_intrinsics_deg"))]
    r["camera_jack"] = _with_share(jackknife_sigma(np.array([_deviation(f[0], cam.T_mocap_cam)
                                                             for f in lovo["folds"]])), share["camera"])
    r["board_jack"] = _with_share(jackknife_sigma(np.array([_deviation(f[1], calib.T_marker_corner0)
                                                            for f in lovo["folds"]])), share["board"])
    r["reference"] = _versus(r, opencv_reference(kept, grid, size), cam, calib, lovo["folds"])
    same = opencv_reference(kept, grid, size, flags=DIST_MODELS[model])
    r["reference_same_model"] = _versus(r, same, cam, calib, lovo["folds"])
    # the plain-RMS minimum at our own K and distortion, started from our solution: where it lands says whether
    # our RMS at the measured poses is above the reference's by our estimator (it lands on the reference) or by
    # a different K, model or an early stop (it does not)
    Z = invert_T(cam.T_mocap_cam)
    p, fun = _fit_reference(kept, grid, cam.camera.K, cam.camera.dist,
                            np.r_[Rotation.from_matrix(Z[:3, :3]).as_rotvec(), Z[:3, 3],
                                  Rotation.from_matrix(calib.T_marker_corner0[:3, :3]).as_rotvec(),
                                  calib.T_marker_corner0[:3, 3]])
    r["plain_min_px"] = _rms(fun)
    r["plain_min_to_same_model_ref"] = list(pose_error(invert_T(_unpack(p)[0]), same["T_mocap_cam"]))
    return r


def goals(r: dict, which: str = "reference") -> dict:
    """The three goals of issue #20 on one result of :func:`run` against ``r[which]``: name -> (met, text).

    "fit" (the issue's "fit no worse than plain OpenCV", <= 1.02 x): the figure each estimator minimises. With
    the poses taken as exact ours and the reference minimise the same corner residuals at the measured poses
    (ours with a robust loss): their RMS ratio. With the pose-noise model ours minimises the corner residuals
    *with* per-capture pose corrections plus the corrections' prior, i.e. it fits the board poses within the
    estimated pose noise, not the pixels at the measured poses; its plain RMS at the measured poses is then
    above the reference's by construction (the reference is that figure's minimum at the same K and model:
    kuka_1 1.054 x, RESULTS.md), so the like-for-like figure is the prediction of left-out views from their
    measured poses: the leave-one-view-out RMS ratio. The reference lines print the plain RMS ratio either way."""
    ref = r[which]
    refined = bool(r["intrinsics_refined"])
    worst = float(np.max(np.abs(r["K_change_sigma"])))
    k_ok = refined or worst <= 3.0
    exact = r.get("pose_model") == "exact"
    fit = ref["rms_ratio"] if exact else ref["held_out_ratio"]
    return {
        "fit": (fit <= 1.02, (f"RMS at the measured poses / reference = {fit:.4f} (<= 1.02; poses exact: the "
                              "same objective)") if exact else
                (f"leave-one-view-out RMS / reference's = {fit:.4f} (<= 1.02; the pose-noise model does not "
                 f"minimise the RMS at the measured poses, {ref['rms_ratio']:.4f} x: each view predicted from "
                 "its measured pose is the like-for-like figure)")),
        "K": (k_ok, ("K refined: the held-out test kept the change" if refined else "K kept at Zhang's")
              + f" (largest change {worst:.2f} Zhang sigma)"),
        "distance": (max(ref["camera_sigmas"] + ref["board_sigmas"]) <= 3.0,
                     "camera {:.2f} / {:.2f} sigma, board {:.2f} / {:.2f} sigma from the K-fixed reference (<= 3)"
                     .format(*ref["camera_sigmas"], *ref["board_sigmas"])),
        "distance_jackknife": (max(ref["camera_jack_sigmas"] + ref["board_jack_sigmas"]) <= 3.0,
                               "camera {:.2f} / {:.2f}, board {:.2f} / {:.2f} jackknife sigmas of the difference (<= 3;"
                               " not a goal of the issue: whether the two solutions differ beyond their noise)"
                               .format(*ref["camera_jack_sigmas"], *ref["board_jack_sigmas"])),
    }


def _f(v) -> str:
    return ", ".join(f"{x:.2f}" for x in v)


def _f4(v) -> str:
    return " / ".join(f"{x:.4f}" for x in v)


def _reference_text(label: str, ref: dict) -> list[str]:
    return [
        f"{label}: RMS {ref['rms_px']:.4f} px (ours at the measured poses / it: {ref['rms_ratio']:.4f}); "
        f"leave-one-view-out {ref['held_out_rms_px']:.4f} px (ours / it: {ref['held_out_ratio']:.4f}); K "
        f"{_f(ref['K'])} (1-sigma {_f(ref['K_std'])}); its jackknife camera {_f4(ref['camera_jack_ref'])}, board "
        f"{_f4(ref['board_jack_ref'])}",
        f"  ours vs it: camera {ref['camera_mm']:.3f} mm / {ref['camera_deg']:.4f} deg = {_f(ref['camera_sigmas'])} "
        f"reported sigma; board offset {ref['board_mm']:.3f} mm / {ref['board_deg']:.4f} deg = "
        f"{_f(ref['board_sigmas'])} reported sigma",
        f"  the difference's own jackknife sigma: camera {_f4(ref['camera_jack_diff'])}, board "
        f"{_f4(ref['board_jack_diff'])} -> camera {_f(ref['camera_jack_sigmas'])}, board "
        f"{_f(ref['board_jack_sigmas'])} of them"]


def report_text(r: dict) -> str:
    d = r["intrinsics_decision"]
    lines = [
        f"dataset {r['dataset']}: {r['images']} images {r['image_size'][0]}x{r['image_size'][1]}, board {r['board']}",
        f"views: {r['views_detected']} detected, {r['views_used']} used by the joint solve "
        f"(dropped: {r['views_dropped'] or 'none'}); the references use the same {r['reference_views']}",
        f"calibrate (joint, intrinsics auto, held-out {r['held_out_folds']} folds): {r['calibrate_wall_s']:.1f} s "
        f"wall, {r['calibrate_cpu_s']:.1f} s CPU",
        f"ours: distortion model {r['dist_model']}; " + (
            f"tracked poses taken as exact ({(r['pose_model_choice'] or {}).get('reason', 'as asked')})"
            if r["pose_model"] == "exact" else
            f"estimated noise: corners {r['corner_sigma_px']:.3f} px, tracked poses {r['pose_sigma_mm']:.3f} mm / "
            f"{r['pose_sigma_deg']:.4f} deg per axis and capture in the {r['pose_side']} frame"
            + (f" ({r['pose_model_choice']['reason']})" if r["pose_model_choice"] else "")),
        f"ours: RMS per corner {r['rms_measured_poses_px']:.4f} px at the measured poses ({r['rms_fit_px']:.4f} px "
        f"with the pose corrections); held-out {r['held_out_rms_px']:.4f} px over {r['held_out_views']} views "
        f"(flagged: {r['held_out_flagged']})",
        f"ours: K (fx, fy, cx, cy) {_f(r['K_ours'])}; Zhang ({r['dist_model']}) {_f(r['K_zhang'])} "
        f"(1-sigma {_f(r['K_zhang_std'])}); change {_f(r['K_change_sigma'])} sigma; refined: {r['intrinsics_refined']}"
        + (f" (held-out K fixed {d['held_out_fixed_px']:.4f} px, refined {d['held_out_refined_px']:.4f} px, gain "
           f"{d['gain_px']:+.4f} +- {d['gain_se_px']:.4f} px)" if d else ""),
        f"ours: reported 1-sigma camera {r['sigma_center_mm']:.3f} mm / {r['sigma_rotation_deg']:.4f} deg, board "
        f"offset {r['sigma_board_mm']:.3f} mm / {r['sigma_board_deg']:.4f} deg (the model's, camera "
        f"{_f4(r['sigma_model'][:2])}, board {_f4(r['sigma_model'][2:])}, or calibrate's leave-one-capture-out "
        f"jackknife where significantly larger, camera {_f4(r['sigma_jack'][:2])}, board "
        f"{_f4(r['sigma_jack'][2:])}; both with the fixed K's share, camera {_f4(r['k_share_calibrate'][:2])}, "
        f"board {_f4(r['k_share_calibrate'][2:])}); the benchmark's "
        f"jackknife of {r['lovo_folds']} views solved one by one: camera {_f4(r['camera_jack'])}, board offset "
        f"{_f4(r['board_jack'])} (mm / deg; with the fixed K's share by re-solves with K moved, camera "
        f"{_f4(r['k_share'][:2])}, board {_f4(r['k_share'][2:])})",
        f"ours: the kept K's share by re-solves along the eigenvectors of Zhang's covariance (fx-fy correlation "
        f"{r['zhang_corr_fx_fy']:+.3f}; its diagonal against OpenCV's 1-sigmas: {r['zhang_cov_vs_opencv_std']:.1e} "
        f"px at most): camera {_f4(r['k_share'][:2])}, board {_f4(r['k_share'][2:])}; with the coefficients "
        f"taken as independent (each moved by its 1-sigma): camera {_f4(r['k_share_independent'][:2])}, board "
        f"{_f4(r['k_share_independent'][2:])}",
        f"ours: leave-one-view-out RMS {r['lovo_rms_px']:.4f} px beside the fit {r['rms_measured_poses_px']:.4f} px at "
        f"the measured poses ({r['lovo_wall_s']:.0f} s wall)",
        f"ours: the plain RMS at the measured poses minimised from our solution with our K and distortion: "
        f"{r['plain_min_px']:.4f} px, camera {r['plain_min_to_same_model_ref'][0]:.3f} mm / "
        f"{r['plain_min_to_same_model_ref'][1]:.4f} deg from the reference on our model" + (
            " (on it: the same K and model and no early stop; our RMS at the measured poses differs by the "
            "estimator: " + ("the robust loss)" if r["pose_model"] == "exact" else
                             "the pose-noise model and the robust loss)")
            if r["plain_min_to_same_model_ref"][0] < 0.1 and
            abs(r["plain_min_px"] / r["reference_same_model"]["rms_px"] - 1) < 1e-3 else
            " (NOT on it: K, the distortion or the start differ)"),
    ]
    lines += _reference_text("K-fixed OpenCV reference (5 coefficients)", r["reference"])
    lines += _reference_text(f"K-fixed OpenCV reference ({r['dist_model']}, our model)", r["reference_same_model"])
    lines += [f"message: {m}" for m in r["messages"]]
    for which, label in (("reference", "5 coefficients"), ("reference_same_model", r["dist_model"])):
        lines += [f"goal {k} (vs {label}): {'MET' if ok else 'NOT MET'}: {text}"
                  for k, (ok, text) in goals(r, which).items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="+", type=Path, help="RWHE-Calib dataset folder(s), e.g. Datasets/kuka_1")
    ap.add_argument("--cols", type=int, help="inner corners along x (default: by dataset name)")
    ap.add_argument("--rows", type=int)
    ap.add_argument("--folds", type=int, default=FOLDS, help=f"calibrate's held-out folds (default {FOLDS}, as "
                    "multilog calibrate); the benchmark's own leave-one-view-out runs besides")
    ap.add_argument("--pose-noise", choices=("estimate", "exact"), nargs="+", default=["estimate"],
                    help="calibrate's tracked-pose error model(s), each run in turn (default estimate, as "
                    "multilog calibrate; exact: the poses as measured, the reference's model)")
    ap.add_argument("--pose-side", choices=("auto", "marker", "mocap"), default="auto",
                    help="the frame of the tracked-pose errors (default auto: chosen by held-out error, as multilog "
                    "calibrate; mocap: the flange on these sets)")
    ap.add_argument("--session-out", type=Path, help="keep the written session(s) here (default: a temp folder)")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for folder in a.dataset:
            for mode in a.pose_noise:
                out = (a.session_out or Path(tmp)) / f"{folder.name}-{mode}"
                r = run(folder, out, cols=a.cols, rows=a.rows, folds=a.folds,
                        pose_noise=None if mode == "exact" else "estimate", pose_side=a.pose_side)
                r["pose_noise"] = mode
                print(f"== {folder.name}, tracked poses: {mode}")
                print(report_text(r), flush=True)
                print()
                results.append(r)
    if a.json:
        atomic_write_text(a.json, json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(_results.run(main))
