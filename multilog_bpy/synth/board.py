"""Board photographs through the true lens, the fast OpenCV way, and the sensor model shared by all images.

A board image is the room's Cycles render of that camera (the background) with the printed sheet
composited in: for every pixel of the sheet's footprint, 4 x 4 sub-pixel samples are traced through the
true lens (undistortion of the sample position, then the ray meets the board plane) and the analytic
print is evaluated there (checker squares, white sheet, the grey mocap markers), so the pattern is
anti-aliased by area and distorted exactly as the lens does. Shading is albedo x (ambient + sun), as the
renderer lights the room; objects standing in front of the board stay in front. The sensor model (lens
blur, vignetting, noise, 8-bit quantisation) is then applied to the whole image, as to recording frames.

Units: mm on the board, px in the image (OpenCV convention), colours linear RGB until :func:`sensor`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from ..camera import Camera
from ..transforms import make_T, transform_points
from .spec import BoardStudioSpec, LightSpec

PAPER_ALBEDO = 0.82
INK_ALBEDO = 0.035
MARKER_ALBEDO = 0.55
MARKER_RADIUS_MM = 7.0
SUPERSAMPLE = 4


def _srgb_exact(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * np.power(x, 1 / 2.4) - 0.055)


_SRGB_LUT = _srgb_exact(np.arange(65536) / 65535.0).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values -> sRGB-encoded 0..1 (clipped), through a 16-bit table (error < 2e-4)."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return _SRGB_LUT[(x * 65535.0 + 0.5).astype(np.uint16)]


@dataclass(frozen=True, eq=False)
class BoardPrint:
    """The printed sheet.

    Attributes:
        spec: the board spec (sheet size, pattern).
        T_marker_corner0: (4, 4) true transform corner0 frame -> marker frame (pure translation here: the
            pattern is centred on the sheet, the marker frame at the sheet's top-left corner).
        markers_mm: (M, 2) marker centres on the sheet (marker-frame x, y).
    """

    spec: BoardStudioSpec
    T_marker_corner0: np.ndarray
    markers_mm: np.ndarray

    @property
    def sheet_mm(self) -> tuple[float, float]:
        return self.spec.width_mm, self.spec.height_mm

    def corners_marker_mm(self) -> np.ndarray:
        """Inner corners (cols*rows, 3) in the marker frame, OpenCV order (row by row, x fastest)."""
        s = self.spec.square_mm
        j, i = np.mgrid[0:self.spec.rows, 0:self.spec.cols]
        c0 = np.stack([i.ravel() * s, j.ravel() * s, np.zeros(i.size), np.ones(i.size)], -1)
        return (c0 @ self.T_marker_corner0.T)[:, :3]

    def albedo(self, x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(albedo, on_sheet) of marker-frame points (any shape): the print's reflectance and whether the
        point is on the sheet."""
        sp = self.spec
        s = sp.square_mm
        ox, oy = self.T_marker_corner0[0, 3], self.T_marker_corner0[1, 3]
        X, Y = x_mm - ox, y_mm - oy
        on = (x_mm >= 0) & (x_mm <= sp.width_mm) & (y_mm >= 0) & (y_mm <= sp.height_mm)
        in_pattern = (X >= -s) & (X < sp.cols * s) & (Y >= -s) & (Y < sp.rows * s)
        black = in_pattern & ((np.floor(X / s) + np.floor(Y / s)) % 2 == 0)
        a = np.where(black, INK_ALBEDO, PAPER_ALBEDO).astype(np.float32)
        for mx, my in self.markers_mm:
            a = np.where((x_mm - mx) ** 2 + (y_mm - my) ** 2 <= MARKER_RADIUS_MM ** 2, MARKER_ALBEDO, a)
        return a, on


def make_board_print(spec: BoardStudioSpec, rng: np.random.Generator) -> BoardPrint:
    """The sheet with its pattern centred; three markers at the top-left corner region (the frame-defining
    ones) and five at random places of the white margin."""
    s = spec.square_mm
    ox = (spec.width_mm - (spec.cols + 1) * s) / 2 + s
    oy = (spec.height_mm - (spec.rows + 1) * s) / 2 + s
    T = make_T(np.eye(3), [ox, oy, 0.0])
    mx, my = (ox - s) / 2, (oy - s) / 2                      # middle of the top and left margins
    markers = [[mx, my], [mx + 2.0 * s, my], [mx, my + 2.0 * s]]
    for _ in range(5):
        side = rng.integers(4)
        if side == 0:
            markers.append([rng.uniform(mx, spec.width_mm - mx), my])
        elif side == 1:
            markers.append([rng.uniform(mx, spec.width_mm - mx), spec.height_mm - my])
        elif side == 2:
            markers.append([mx, rng.uniform(my, spec.height_mm - my)])
        else:
            markers.append([spec.width_mm - mx, rng.uniform(my, spec.height_mm - my)])
    return BoardPrint(spec=spec, T_marker_corner0=T, markers_mm=np.array(markers))


def undistortion_map(camera: Camera) -> np.ndarray:
    """(H, W, 2) float32 normalised undistorted coordinates (x/z, y/z) of every pixel centre."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
    if camera.is_pinhole:
        x = (pts[:, 0, 0] - camera.cx - camera.K[0, 1] * 0) / camera.fx
        y = (pts[:, 0, 1] - camera.cy) / camera.fy
        und = np.stack([x, y], -1)
    else:
        und = cv2.undistortPointsIter(pts, camera.K, camera.dist, None, None,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    return und.reshape(camera.height, camera.width, 2).astype(np.float32)


def sun_irradiance(normal_world: np.ndarray, light: LightSpec) -> float:
    """Relative irradiance of a surface with unit ``normal_world``: ambient + sun (as the renderer)."""
    d = -np.asarray(light.sun_direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    return float(light.ambient * 0.8 + light.sun_strength / np.pi * max(0.0, float(np.dot(normal_world, d))))


def composite_board(background_lin: np.ndarray, camera: Camera, und_map: np.ndarray, board: BoardPrint,
                    T_cam_marker: np.ndarray, irradiance: float, occluder_mask: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Paint the board into ``background_lin`` ((H, W, 3) float32 linear RGB, not modified).

    Args:
        camera: the true camera; und_map: its :func:`undistortion_map`.
        T_cam_marker: (4, 4) board marker frame -> OpenCV camera frame (mm).
        irradiance: shading factor of the sheet (see :func:`sun_irradiance`).
        occluder_mask: (H, W) bool pixels where something stands in front of the board (kept as is).
    Returns:
        (image (H, W, 3) float32 linear, coverage (H, W) float32 0..1 of the sheet).
    """
    H, W = camera.height, camera.width
    out = background_lin.copy()
    cover = np.zeros((H, W), np.float32)
    w, h = board.sheet_mm
    outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=np.float64)
    s = np.linspace(0, 1, 17)[:, None]
    pts = np.concatenate([outline[i] + s * (outline[(i + 1) % 4] - outline[i]) for i in range(4)])
    pc = transform_points(T_cam_marker, pts)
    if np.all(pc[:, 2] <= 0):
        return out, cover
    uv, front = camera.project(pc[pc[:, 2] > 1.0])
    if not len(uv):
        return out, cover
    x0 = int(max(0, np.floor(np.nanmin(uv[:, 0])) - 2))
    x1 = int(min(W - 1, np.ceil(np.nanmax(uv[:, 0])) + 2))
    y0 = int(max(0, np.floor(np.nanmin(uv[:, 1])) - 2))
    y1 = int(min(H - 1, np.ceil(np.nanmax(uv[:, 1])) + 2))
    if x0 > x1 or y0 > y1:
        return out, cover
    M = np.stack([T_cam_marker[:3, 0], T_cam_marker[:3, 1], T_cam_marker[:3, 3]], 1)
    Minv = np.linalg.inv(M)
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1, dtype=np.float32), np.arange(y0, y1 + 1, dtype=np.float32))
    acc = np.zeros(xs.shape, np.float32)
    cov = np.zeros(xs.shape, np.float32)
    offs = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    for du in offs:
        for dv in offs:
            sx = cv2.remap(und_map[..., 0], xs + du, ys + dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            sy = cv2.remap(und_map[..., 1], xs + du, ys + dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            q = Minv @ np.stack([sx.ravel(), sy.ravel(), np.ones(sx.size)]).astype(np.float64)
            lam = q[2]
            ok = lam > 1e-12                               # the ray meets the plane in front of the camera
            with np.errstate(divide="ignore", invalid="ignore"):
                bx, by = np.where(ok, q[0] / lam, -1e9), np.where(ok, q[1] / lam, -1e9)
            a, on = board.albedo(bx, by)
            on &= ok
            acc += np.where(on, a, 0.0).reshape(xs.shape)
            cov += on.reshape(xs.shape).astype(np.float32)
    n = SUPERSAMPLE * SUPERSAMPLE
    cov /= n
    refl = np.where(cov > 0, acc / n / np.maximum(cov, 1e-6), 0.0) * irradiance
    if occluder_mask is not None:
        cov = np.where(occluder_mask[y0:y1 + 1, x0:x1 + 1], 0.0, cov)
    region = out[y0:y1 + 1, x0:x1 + 1]
    region[:] = region * (1 - cov[..., None]) + (refl * cov)[..., None]
    cover[y0:y1 + 1, x0:x1 + 1] = cov
    return out, cover


@lru_cache(maxsize=8)
def _vignette(H: int, W: int, vignetting: float) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
    return (1.0 - vignetting * r2 ** 1.5).astype(np.float32)


def sensor(image_lin: np.ndarray, rng: np.random.Generator, *, blur_px: float, vignetting: float,
           noise_dn: float) -> np.ndarray:
    """The camera's sensor and lens: Gaussian blur (sigma ``blur_px``), radial vignetting (``vignetting`` =
    relative loss at the image corners, cos^4-like), Gaussian read noise plus shot noise (``noise_dn`` =
    standard deviation in 8-bit digital numbers at mid grey), sRGB encoding and 8-bit quantisation.

    Args:
        image_lin: (H, W, 3) float32 linear RGB.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    img = image_lin.astype(np.float32)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    H, W = img.shape[:2]
    if vignetting > 0:
        img = img * _vignette(H, W, float(vignetting))[..., None]
    enc = linear_to_srgb(img) * 255.0
    if noise_dn > 0:
        sigma = noise_dn * np.sqrt(0.35 + 0.65 * enc / 128.0)
        enc = enc + rng.standard_normal(enc.shape, dtype=np.float32) * sigma
    return np.clip(np.round(enc), 0, 255).astype(np.uint8)
