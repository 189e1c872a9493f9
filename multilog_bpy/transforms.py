"""Rigid transforms ``T_a_b`` (4x4 float64, millimetres) and rotation conversions.

Convention (see ``docs/conventions.md``): ``T_a_b`` maps a point from frame b into frame a,
``p_a = T_a_b @ p_b``; ``T_a_c = T_a_b @ T_b_c``. Quaternion arguments carry their order in the name
(``quat_xyzw`` as scipy, Motive and TUM write them; ``quat_wxyz`` as mathutils). Euler angles always come
with an explicit axis sequence in scipy's notation: upper case = intrinsic (rotating axes), lower case =
extrinsic (fixed axes), e.g. ``"XYZ"`` or ``"xyz"``.

Every function accepts a single transform ``(4, 4)`` or a stack ``(N, 4, 4)`` unless stated otherwise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import GeometryError

ORTHONORMAL_TOL = 1e-6
"""Largest accepted ``|R^T R - I|`` entry (and ``|det R - 1|``) for a rotation matrix."""

CV_FROM_BLENDER_CAM = np.diag([1.0, -1.0, -1.0, 1.0])
"""``T_cvcam_blendercam``: OpenCV camera frame (x right, y down, z forward) from Blender's camera frame
(x right, y up, looking down -z). It is its own inverse."""


def as_rotation_matrix(R, *, what: str = "rotation", tol: float = ORTHONORMAL_TOL) -> np.ndarray:
    """Validate ``R: (3, 3) or (N, 3, 3)`` as proper rotation(s) and return float64.

    Raises GeometryError naming ``what`` if not finite, not orthonormal within ``tol`` or det != +1.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise GeometryError(f"{what}: expected a 3x3 matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise GeometryError(f"{what}: rotation has non-finite entries")
    RtR = np.swapaxes(R, -1, -2) @ R
    err = np.abs(RtR - np.eye(3)).max() if R.size else 0.0
    if err > tol:
        raise GeometryError(f"{what}: matrix is not orthonormal (|R^T R - I| = {err:.2e})")
    det = np.linalg.det(R)
    if np.any(np.abs(det - 1.0) > tol):
        raise GeometryError(f"{what}: rotation has det {np.min(det):+.6f}, expected +1 (a reflection?)")
    return R


def validate_T(T, *, what: str = "transform", tol: float = ORTHONORMAL_TOL) -> np.ndarray:
    """Validate ``T: (4, 4) or (N, 4, 4)`` as rigid transform(s) and return it as float64.

    Checks shape, finiteness, a proper rotation block and the bottom row ``[0, 0, 0, 1]``.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise GeometryError(f"{what}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise GeometryError(f"{what}: transform has non-finite entries")
    if np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(initial=0.0) > tol:
        raise GeometryError(f"{what}: bottom row is not [0, 0, 0, 1]")
    as_rotation_matrix(T[..., :3, :3], what=what, tol=tol)
    return T


def make_T(R, t_mm) -> np.ndarray:
    """Build ``T (..., 4, 4)`` from rotation ``R (..., 3, 3)`` and translation ``t_mm (..., 3)``."""
    R = as_rotation_matrix(R)
    t = np.asarray(t_mm, dtype=np.float64)
    if t.shape[-1:] != (3,):
        raise GeometryError(f"translation: expected 3 components, got shape {t.shape}")
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def translation_T(t_mm) -> np.ndarray:
    """A pure translation ``T (4, 4)`` by ``t_mm (3,)``."""
    return make_T(np.eye(3), t_mm)


def invert_T(T) -> np.ndarray:
    """Inverse of rigid ``T (..., 4, 4)``, exact for rigid transforms: ``[R^T, -R^T t]``."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def compose(*Ts) -> np.ndarray:
    """``T_a_b @ T_b_c @ ...``, left to right, broadcasting over stacks."""
    if not Ts:
        return np.eye(4)
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def transform_points(T_a_b, points_b) -> np.ndarray:
    """Map ``points_b: (N, 3)`` (mm, frame b) into frame a with ``T_a_b (4, 4)``; returns (N, 3)."""
    T = np.asarray(T_a_b, dtype=np.float64)
    p = np.asarray(points_b, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def _rot_to_T(rot: Rotation, t_mm) -> np.ndarray:
    R = rot.as_matrix()
    t = np.zeros(R.shape[:-2] + (3,)) if t_mm is None else t_mm
    return make_T(R, t)


def _check_quat(q, what: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise GeometryError(f"{what}: expected 4 components, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise GeometryError(f"{what}: quaternion has non-finite entries")
    norm = np.linalg.norm(q, axis=-1)
    if np.any(norm < 1e-9):
        raise GeometryError(f"{what}: zero-norm quaternion")
    return q


def T_from_quat_xyzw(quat_xyzw, t_mm=None) -> np.ndarray:
    """``T (..., 4, 4)`` from a unit quaternion in (x, y, z, w) order (normalised here) and ``t_mm``."""
    q = _check_quat(quat_xyzw, "quat_xyzw")
    return _rot_to_T(Rotation.from_quat(q), t_mm)


def T_from_quat_wxyz(quat_wxyz, t_mm=None) -> np.ndarray:
    """``T (..., 4, 4)`` from a unit quaternion in (w, x, y, z) order and ``t_mm``."""
    q = _check_quat(quat_wxyz, "quat_wxyz")
    return T_from_quat_xyzw(np.roll(q, -1, axis=-1), t_mm)


def quat_xyzw_from_T(T) -> np.ndarray:
    """Unit quaternion (x, y, z, w), ``w >= 0``, of the rotation of ``T (..., 4, 4)``."""
    R = as_rotation_matrix(np.asarray(T, dtype=np.float64)[..., :3, :3])
    q = Rotation.from_matrix(R).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_wxyz_from_T(T) -> np.ndarray:
    """Unit quaternion (w, x, y, z), ``w >= 0``, of the rotation of ``T``."""
    return np.roll(quat_xyzw_from_T(T), 1, axis=-1)


def _check_seq(seq: str) -> str:
    if len(seq) != 3 or not (seq.isupper() or seq.islower()) or set(seq.lower()) - set("xyz") \
            or seq[0].lower() == seq[1].lower() or seq[1].lower() == seq[2].lower():
        raise GeometryError(f"Euler axis sequence {seq!r}: expected three axes such as 'XYZ' (intrinsic) "
                            "or 'xyz' (extrinsic)")
    return seq


def T_from_euler(seq: str, angles, t_mm=None, *, degrees: bool = True) -> np.ndarray:
    """``T`` from Euler ``angles (..., 3)`` about axis sequence ``seq`` (scipy notation), degrees default."""
    a = np.asarray(angles, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise GeometryError("Euler angles are not finite")
    return _rot_to_T(Rotation.from_euler(_check_seq(seq), a, degrees=degrees), t_mm)


def euler_from_T(T, seq: str, *, degrees: bool = True) -> np.ndarray:
    """Euler angles ``(..., 3)`` of the rotation of ``T`` for axis sequence ``seq``."""
    R = as_rotation_matrix(np.asarray(T, dtype=np.float64)[..., :3, :3])
    return Rotation.from_matrix(R).as_euler(_check_seq(seq), degrees=degrees)


def T_from_rotvec(rotvec_rad, t_mm=None) -> np.ndarray:
    """``T`` from an axis-angle vector ``rotvec_rad (..., 3)`` (radians; OpenCV's rvec) and ``t_mm``."""
    r = np.asarray(rotvec_rad, dtype=np.float64)
    if not np.all(np.isfinite(r)):
        raise GeometryError("rotation vector is not finite")
    return _rot_to_T(Rotation.from_rotvec(r), t_mm)


def look_at(eye_mm, target_mm, up=(0.0, 0.0, 1.0), roll_deg: float = 0.0) -> np.ndarray:
    """``T_world_cam (4, 4)`` of an OpenCV camera at ``eye_mm (3,)`` looking at ``target_mm (3,)`` (world, mm).

    The camera's z axis points at the target, its x axis is ``z x up`` (image x to the right for a level
    camera), y = z x x (image down). Where ``up`` is (anti)parallel to the viewing direction, x falls back
    to the world x axis (or, if that is parallel too, the world y axis). ``roll_deg`` then rotates the
    camera about its own optical axis (right-handed about +z).
    """
    eye, target = np.asarray(eye_mm, dtype=np.float64), np.asarray(target_mm, dtype=np.float64)
    z = target - eye
    n = np.linalg.norm(z)
    if not n > 0.0:
        raise GeometryError("look_at: the eye and the target coincide")
    z /= n
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = make_T(np.stack([x, y, z], 1), eye)
    if roll_deg:
        T = T @ T_from_rotvec([0.0, 0.0, np.radians(roll_deg)])
    return T


def rotvec_from_T(T) -> np.ndarray:
    """Axis-angle vector (radians) of the rotation of ``T``."""
    R = as_rotation_matrix(np.asarray(T, dtype=np.float64)[..., :3, :3])
    return Rotation.from_matrix(R).as_rotvec()


def rotation_angle_deg(R_or_T) -> np.ndarray:
    """Rotation angle in degrees of ``R (..., 3, 3)`` or ``T (..., 4, 4)`` (0 .. 180)."""
    M = np.asarray(R_or_T, dtype=np.float64)[..., :3, :3]
    cos = np.clip((np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    # arccos is ill-conditioned near 0: use the antisymmetric part for small angles.
    skew = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def pose_error(T_est, T_true) -> tuple[np.ndarray, np.ndarray]:
    """(translation error mm, rotation error deg) between two transforms of the same frames."""
    T_est = np.asarray(T_est, dtype=np.float64)
    T_true = np.asarray(T_true, dtype=np.float64)
    dt = np.linalg.norm(T_est[..., :3, 3] - T_true[..., :3, 3], axis=-1)
    dR = np.swapaxes(T_est[..., :3, :3], -1, -2) @ T_true[..., :3, :3]
    return dt, rotation_angle_deg(dR)


def opencv_to_blender_cam(T_world_cam) -> np.ndarray:
    """``T_world_blendercam`` from ``T_world_cam`` (OpenCV camera): ``T_world_cam @ diag(1, -1, -1, 1)``."""
    return np.asarray(T_world_cam, dtype=np.float64) @ CV_FROM_BLENDER_CAM


def blender_to_opencv_cam(T_world_blendercam) -> np.ndarray:
    """Inverse of :func:`opencv_to_blender_cam` (the frame change is its own inverse)."""
    return np.asarray(T_world_blendercam, dtype=np.float64) @ CV_FROM_BLENDER_CAM


def T_to_list(T) -> list:
    """A transform as nested lists of floats, for JSON."""
    return [[float(v) for v in row] for row in np.asarray(T, dtype=np.float64)]


def T_from_list(value, *, what: str = "transform") -> np.ndarray:
    """Parse and validate a 4x4 nested list (from JSON/TOML)."""
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{what}: not a 4x4 list of numbers ({exc})") from None
    return validate_T(T, what=what)
