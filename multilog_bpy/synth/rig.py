"""The camera rig of a studio: concrete cameras (intrinsics, pose, clock) drawn from the spec's ranges.

Cameras hang around the room near the walls (corners and wall midpoints for eight cameras, evenly along
the walls otherwise) at ``mount_height_mm``, looking inward and down at a point near the room centre, with
a small roll. OpenCV camera frame, mm, mocap (Z-up) world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..transforms import look_at
from .spec import CameraRigSpec, RoomSpec

WALL_INSET_MM = 300.0


@dataclass(frozen=True, eq=False)
class RigCamera:
    """One true camera.

    Attributes:
        camera: true intrinsics at the generated size (K, dist in OpenCV order, width, height).
        T_mocap_cam: (4, 4) float64 mm, OpenCV camera frame -> mocap world.
        clock_offset_s, clock_drift_ppm, clock_ref_s: the clock model (``mocap.sync.image_t_mocap_s``).
        trigger_phase_s: this camera's constant trigger delay relative to the nominal snap time.
        hardware: triggered by the mocap (images on mocap frames, stamped with ``mocap_frame``).
    """

    camera: Camera
    T_mocap_cam: np.ndarray
    clock_offset_s: float
    trigger_phase_s: float
    clock_drift_ppm: float = 0.0
    clock_ref_s: float = 0.0
    hardware: bool = False

    @property
    def name(self) -> str:
        return self.camera.name


def mount_positions(n: int, room: RoomSpec) -> np.ndarray:
    """(n, 2) floor positions (mm) of n cameras around the room."""
    hx, hy = room.size_mm[0] / 2 - WALL_INSET_MM, room.size_mm[1] / 2 - WALL_INSET_MM
    if n == 8:
        return np.array([[-hx, -hy], [0, -hy], [hx, -hy], [hx, 0], [hx, hy], [0, hy], [-hx, hy], [-hx, 0]])
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    s = (np.arange(n) / n) * seg.sum()
    out = []
    for si in s:
        k = int(np.searchsorted(np.cumsum(seg), si, side="right"))
        k = min(k, 3)
        u = (si - np.concatenate([[0], np.cumsum(seg)])[k]) / seg[k]
        out.append(corners[k] + u * (corners[k + 1] - corners[k]))
    return np.array(out)


def scaled_camera(camera: Camera, scale: float) -> Camera:
    """The same lens at ``scale`` x the resolution (pixel centres: ``u' = (u + 0.5) s - 0.5``)."""
    if scale == 1.0:
        return camera
    W, H = int(round(camera.width * scale)), int(round(camera.height * scale))
    sx, sy = W / camera.width, H / camera.height
    K = camera.K.copy()
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return camera.with_(width=W, height=H, K=K)


def make_rig(spec: CameraRigSpec, room: RoomSpec, rng: np.random.Generator, *, scale: float = 1.0,
             exact_clocks: bool = False) -> list[RigCamera]:
    """Draw every camera of ``spec`` (all of them, so that a camera is the same whatever subset is used).

    ``exact_clocks`` sets clock offsets and trigger phases to zero.
    """
    n = len(spec.names)
    xy = mount_positions(n, room)
    out = []
    for i, name in enumerate(spec.names):
        u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
        h = u(spec.mount_height_mm)
        fx = u(spec.fx_px)
        fy = fx * u(spec.fy_over_fx)
        off = rng.uniform(-spec.principal_offset_px, spec.principal_offset_px, 2)
        cx, cy = (spec.width - 1) / 2 + off[0], (spec.height - 1) / 2 + off[1]
        k1, k2 = u(spec.k1), u(spec.k2)
        p1, p2 = rng.uniform(-spec.p_max, spec.p_max, 2)
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        cam = Camera(name=name, width=spec.width, height=spec.height, K=K,
                     dist=np.array([k1, k2, p1, p2, spec.k3]))
        target = np.array([rng.uniform(-0.12, 0.12) * room.size_mm[0], rng.uniform(-0.12, 0.12) * room.size_mm[1],
                           rng.uniform(0.0, 300.0)])
        T = look_at([xy[i, 0], xy[i, 1], h], target, roll_deg=float(rng.uniform(-2.0, 2.0)))
        offset = float(rng.uniform(-spec.clock_offset_max_s, spec.clock_offset_max_s))
        phase = float(rng.uniform(-spec.trigger_phase_max_s, spec.trigger_phase_max_s))
        if exact_clocks:
            offset = phase = 0.0
        out.append(RigCamera(camera=scaled_camera(cam, scale), T_mocap_cam=T, clock_offset_s=offset,
                             trigger_phase_s=phase))
    return out
