"""The camera model: OpenCV intrinsics, projection, undistortion, and Blender camera settings as numbers.

Frames and units: points are in millimetres in the OpenCV camera frame (x right, y down, z forward);
pixels follow OpenCV (integer coordinates at pixel centres, the image spans -0.5 .. W-0.5).
Distortion coefficients are in OpenCV's order ``(k1, k2, p1, p2, k3[, k4, k5, k6])``.

Blender's camera (sensor fit, lens, shift, pixel aspect) is derived here as plain numbers so that the
conversion can be tested without bpy; ``multilog_bpy.blender.camera`` applies them. The principal point maps
to Blender's shift around ``((W - 1) / 2, (H - 1) / 2)``; ``fx != fy`` goes through the pixel aspect ratio
(as BlenderProc's ``CameraUtility.set_intrinsics_from_K_matrix``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from .errors import GeometryError
from .transforms import transform_points

SENSOR_SIZE_MM = 36.0
"""Sensor size we give Blender cameras along the fitted axis; only the ratio lens / sensor matters."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Camera:
    """An intrinsically calibrated camera.

    Attributes:
        name: camera name as in the session.
        width, height: image size in px.
        K: (3, 3) float64 camera matrix (px).
        dist: (n,) float64 distortion coefficients in OpenCV order, n in {0, 4, 5, 8}; empty = pinhole.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise GeometryError(f"camera {self.name!r}: K must be a finite 3x3 matrix, got {K.tolist()}")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or K[1, 0] or K[2, 0] or K[2, 1]:
            raise GeometryError(f"camera {self.name!r}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
                                f"fx, fy > 0, got {K.tolist()}")
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise GeometryError(f"camera {self.name!r}: dist must have 0, 4, 5, 8, 12 or 14 finite "
                                f"coefficients (OpenCV order), got {dist.tolist()}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise GeometryError(f"camera {self.name!r}: image size {self.width}x{self.height} is not positive")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "K", _readonly(K))
        object.__setattr__(self, "dist", _readonly(dist))

    # -- basic properties -------------------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in px, as OpenCV wants it."""
        return self.width, self.height

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def is_pinhole(self) -> bool:
        """True when there is no distortion."""
        return not np.any(self.dist)

    def with_(self, **changes) -> "Camera":
        """A copy with some fields replaced."""
        values: dict[str, Any] = dict(name=self.name, width=self.width, height=self.height, K=self.K,
                                      dist=self.dist)
        values.update(changes)
        return Camera(**values)

    # -- projection -------------------------------------------------------------------------------------
    def project(self, points_cam_mm, *, distort: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points to pixels.

        Args:
            points_cam_mm: (N, 3) float64, OpenCV camera frame, mm.
            distort: apply the distortion model (``cv2.projectPoints``); False gives the pinhole projection.
        Returns:
            uv_px: (N, 2) float64 pixel coordinates (NaN for points with z <= 0).
            in_front: (N,) bool, z > 0.
        """
        p = np.asarray(points_cam_mm, dtype=np.float64).reshape(-1, 3)
        in_front = p[:, 2] > 1e-9
        uv = np.full((len(p), 2), np.nan)
        if in_front.any():
            q = p[in_front]
            if distort and not self.is_pinhole:
                uv[in_front] = cv2.projectPoints(q, np.zeros(3), np.zeros(3), self.K, self.dist)[0].reshape(-1, 2)
            else:
                h = q @ self.K.T
                uv[in_front] = h[:, :2] / h[:, 2:3]
        return uv, in_front

    def project_world(self, T_cam_world, points_world_mm, *, distort: bool = True):
        """Project world points with the camera's extrinsics ``T_cam_world (4, 4)``; see :meth:`project`."""
        T = np.asarray(T_cam_world, dtype=np.float64)
        p = np.asarray(points_world_mm, dtype=np.float64).reshape(-1, 3)
        return self.project(transform_points(T, p), distort=distort)

    # -- undistortion -----------------------------------------------------------------------------------
    def pinhole(self, alpha: float = 0.0) -> "Camera":
        """The pinhole camera for undistorted images (``cv2.getOptimalNewCameraMatrix``).

        ``alpha = 0`` keeps only valid pixels (no black borders), ``1`` keeps every source pixel. The
        principal point is not forced to the centre. A pinhole camera returns itself.
        """
        if self.is_pinhole:
            return self
        K_new, _ = cv2.getOptimalNewCameraMatrix(self.K, self.dist, self.size, float(alpha), self.size)
        return self.with_(K=K_new, dist=np.zeros(0))

    def undistort_maps(self, pinhole: "Camera") -> tuple[np.ndarray, np.ndarray]:
        """Maps for ``cv2.remap`` from this (distorted) image to the ``pinhole`` image.

        Returns ``map_x, map_y: (H_p, W_p) float32``: for each pinhole pixel, where to sample this image.
        """
        return cv2.initUndistortRectifyMap(self.K, self.dist, np.eye(3), pinhole.K, pinhole.size, cv2.CV_32FC1)

    def distort_maps(self, pinhole: "Camera") -> tuple[np.ndarray, np.ndarray]:
        """Maps for ``cv2.remap`` from the ``pinhole`` image back onto this (distorted) image.

        Returns ``map_x, map_y: (H, W) float32``: for each pixel of this image, its position in the pinhole
        image (use nearest-neighbour interpolation for masks).
        """
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
        und = cv2.undistortPointsIter(pts, self.K, self.dist, np.eye(3), pinhole.K,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6))
        und = und.reshape(self.height, self.width, 2).astype(np.float32)
        return und[..., 0].copy(), und[..., 1].copy()

    def undistort_image(self, image: np.ndarray, pinhole: "Camera", interpolation=cv2.INTER_LINEAR) -> np.ndarray:
        """Resample a raw image of this camera into the ``pinhole`` camera's image."""
        mx, my = self.undistort_maps(pinhole)
        return cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT)

    # -- serialisation ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "K": self.K.tolist(), "dist": self.dist.tolist()}

    @classmethod
    def from_dict(cls, name: str, d: dict) -> "Camera":
        try:
            return cls(name=name, width=d["width"], height=d["height"], K=d["K"], dist=d.get("dist", []))
        except KeyError as exc:
            raise GeometryError(f"camera {name!r}: missing key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"camera {name!r}: {exc}") from None


@dataclass(frozen=True)
class BlenderCameraSettings:
    """A pinhole camera as Blender expresses it (all plain numbers).

    ``sensor_fit`` is 'HORIZONTAL' or 'VERTICAL' (never AUTO, so that the meaning cannot flip with the
    aspect); the sensor size along that axis is ``sensor_mm``. Shifts are in units of the larger
    pixel-aspect-corrected image side, as Blender defines them.
    """

    resolution_x: int
    resolution_y: int
    lens_mm: float
    sensor_fit: str
    sensor_mm: float
    shift_x: float
    shift_y: float
    pixel_aspect_x: float
    pixel_aspect_y: float


def _view_factor_px(sensor_fit: str, res_x: int, res_y: int, pax: float, pay: float) -> float:
    """Pixels spanned by the sensor along the fitted axis, in x-pixel units (BlenderProc's view_fac_in_px)."""
    if sensor_fit == "HORIZONTAL":
        return float(res_x)
    if sensor_fit == "VERTICAL":
        return float(res_y) * pay / pax
    raise GeometryError(f"sensor_fit must be HORIZONTAL or VERTICAL, got {sensor_fit!r}")


def blender_settings_from_camera(camera: Camera) -> BlenderCameraSettings:
    """Blender camera settings reproducing the pinhole part of ``camera`` (K; distortion is not modelled).

    Raises GeometryError if K has skew (Blender cannot represent it).
    """
    K = camera.K
    if abs(K[0, 1]) > 1e-9:
        raise GeometryError(f"camera {camera.name!r}: K has skew {K[0, 1]}, which Blender cannot represent")
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    pax, pay = (1.0, fx / fy) if fx >= fy else (fy / fx, 1.0)
    W, H = camera.width, camera.height
    fit = "HORIZONTAL" if W * pax >= H * pay else "VERTICAL"
    view = _view_factor_px(fit, W, H, pax, pay)
    ratio = pay / pax
    return BlenderCameraSettings(
        resolution_x=W, resolution_y=H,
        lens_mm=fx * SENSOR_SIZE_MM / view,
        sensor_fit=fit, sensor_mm=SENSOR_SIZE_MM,
        shift_x=-(cx - (W - 1) / 2.0) / view,
        shift_y=(cy - (H - 1) / 2.0) / view * ratio,
        pixel_aspect_x=pax, pixel_aspect_y=pay,
    )


def K_from_blender_settings(s: BlenderCameraSettings) -> np.ndarray:
    """The camera matrix (3, 3) that Blender settings ``s`` render with (inverse of the function above)."""
    view = _view_factor_px(s.sensor_fit, s.resolution_x, s.resolution_y, s.pixel_aspect_x, s.pixel_aspect_y)
    ratio = s.pixel_aspect_y / s.pixel_aspect_x
    fx = s.lens_mm * view / s.sensor_mm
    fy = fx / ratio
    cx = (s.resolution_x - 1) / 2.0 - s.shift_x * view
    cy = (s.resolution_y - 1) / 2.0 + s.shift_y * view / ratio
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
