"""Board captures as a person makes them: carried through the hall along a walk (a size's ``board_walk``).

Instead of planning poses per camera (``studio._board_poses``), a person walks a closed loop past every camera
and stops ``n`` times along it, as often on every leg between two cameras' waypoints. The loop goes through
one waypoint per camera (in the order the cameras hang around the hall), 2.5-4.5 m in front of it across the
floor and up to 1 m to its side: where a person who knows that far boards calibrate poorly walks to show a
camera the board (at 4-6 m a 120 mm square is 15-25 px; from across the hall, 7-8 m, 11-13 px). At each stop
they hold the board beside them at 0.5-2.2 m, turned roughly towards the camera they are passing (the nearest
waypoint's; 30 % of the time the next nearest; nothing planned about where in its image or how far) and
tilted and rolled at random (up to ``oblique_deg`` off that camera); the capture is kept when that camera
sees the board (they check its live view), and every other camera that sees it too gets a view, so that far,
small and oblique views are still common. A stop where no turn (of ``tries``) is seen is skipped and the walk
goes on (around the loop again if need be).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from ..transforms import make_T

INSET_MM = 1200.0
"""Distance of the walk from the walls."""
IN_FRONT_MM = (2500.0, 4500.0)
"""How far in front of each camera (across the floor) the walk passes it ..."""
ASIDE_MM = 1000.0
"""... and how far to its side at most."""
TRIES_PER_CAMERA = 10
"""Board poses a person tries for one camera at a stop before turning to the next nearest."""


def _loop(cams, half_room: tuple, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A closed polyline through the hall, (len(cams) + 1, 2) mm, and its waypoints' cameras (len(cams),):
    one waypoint per camera, IN_FRONT_MM in front of it along its viewing direction on the floor and up to
    ASIDE_MM to its side, inside the walls' inset; in the order of the cameras' azimuths about the hall
    centre (a loop past every camera)."""
    hx, hy = half_room[0] - INSET_MM, half_room[1] - INSET_MM
    pts, az = [], []
    for c in cams:
        pos, z = c.T_mocap_cam[:3, 3], c.T_mocap_cam[:3, 2]
        ahead = z[:2] / max(np.linalg.norm(z[:2]), 1e-9)
        side = np.array([-ahead[1], ahead[0]])
        p = pos[:2] + rng.uniform(*IN_FRONT_MM) * ahead + rng.uniform(-ASIDE_MM, ASIDE_MM) * side
        pts.append(np.clip(p, [-hx, -hy], [hx, hy]))
        az.append(np.arctan2(pos[1], pos[0]))
    order = np.argsort(az)
    p = np.array(pts)[order]
    return np.vstack([p, p[:1]]), order


def _along(loop: np.ndarray, u: float) -> np.ndarray:
    """The point at parameter ``u`` (modulo the number of legs) of the closed polyline: leg ``floor(u)``, the
    fraction ``u - floor(u)`` of the way along it (each leg, from one camera's waypoint to the next, gets the
    same share of the stops whatever its length)."""
    legs = len(loop) - 1
    u = u % legs
    i = min(int(u), legs - 1)
    return loop[i] + (u - i) * (loop[i + 1] - loop[i])


def board_pose_towards(centre_mm: np.ndarray, target_mm: np.ndarray, sheet_mm: tuple, rng: np.random.Generator, *,
                       oblique_deg: float, roll_max_deg: float = 15.0) -> np.ndarray:
    """``T_mocap_marker`` of an upright sheet centred at ``centre_mm`` whose front faces ``target_mm`` within
    ``oblique_deg`` (a random turn) and rolled by up to ``roll_max_deg``. Marker frame: x along the sheet's
    width, y down its height, z into the board (away from its front)."""
    d = np.asarray(target_mm, float) - centre_mm
    z = -d / np.linalg.norm(d)
    down = np.array([0.0, 0.0, -1.0])
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-6:  # facing straight up or down: any in-plane direction
        y = np.cross(z, [1.0, 0.0, 0.0])
    y /= np.linalg.norm(y)
    R = np.column_stack([np.cross(y, z), y, z])
    axis = np.r_[rng.normal(size=2), 0.0]
    axis /= np.linalg.norm(axis)
    R = R @ Rotation.from_rotvec(axis * np.radians(rng.uniform(0.0, oblique_deg))).as_matrix()
    R = R @ Rotation.from_rotvec([0.0, 0.0, np.radians(rng.uniform(-roll_max_deg, roll_max_deg))]).as_matrix()
    half = np.array([sheet_mm[0] / 2, sheet_mm[1] / 2, 0.0])
    return make_T(R, centre_mm - R @ half)


def board_path_poses(cams, sheet_mm: tuple, n: int, half_room: tuple, rng: np.random.Generator, *, detectable,
                     clear=lambda T: True, z_range=(500.0, 2200.0), oblique_deg: float = 40.0, tries: int = 30,
                     ) -> list[tuple[int, np.ndarray]]:
    """``n`` board poses along a walk (module docstring) as (index of the camera turned to, T_mocap_marker).

    Args:
        cams: RigCameras (``T_mocap_cam``, ``camera``).
        detectable: ``(cam, T) -> bool``, whether a camera would find the board (e.g. ``studio.board_detectable``).
        clear: ``T -> bool``, the sheet clear of objects and props.
    Raises:
        InputError when the walk has not made ``n`` captures after 8 rounds of the loop (8 n stops).
    """
    loop, loop_cams = _loop(cams, half_room, rng)
    step = (len(loop) - 1) / max(n, 1)  # n stops per round of the loop, the same number on every leg
    pos = np.array([c.T_mocap_cam[:3, 3] for c in cams])
    out, s, stops = [], 0.0, 0
    while len(out) < n:
        if stops > 8 * n:
            raise InputError(f"board path: only {len(out)} of {n} captures seen by a camera along the walk")
        stops += 1
        p = _along(loop, s + rng.uniform(-0.2, 0.2) * step)
        s += step
        # turned to the camera being passed (the nearest waypoint's) or, less often, the next; where neither
        # sees the board from here, the camera of the next nearest waypoint
        near = [int(loop_cams[i]) for i in np.argsort(np.linalg.norm(loop[:-1] - p, axis=1))]
        if rng.uniform() < 0.3:
            near[:2] = near[1::-1]
        for a in range(tries):
            side = rng.normal(size=2)
            centre = np.r_[p + 400.0 * side / np.linalg.norm(side), rng.uniform(*z_range)]
            ci = near[(a // TRIES_PER_CAMERA) % len(near)]
            T = board_pose_towards(centre, pos[ci], sheet_mm, rng, oblique_deg=oblique_deg)
            corners = (np.array([[0, 0, 0, 1], [sheet_mm[0], 0, 0, 1], [sheet_mm[0], sheet_mm[1], 0, 1],
                                 [0, sheet_mm[1], 0, 1]], float) @ T.T)[:, :3]
            if corners[:, 2].min() < 80.0 or not clear(T):
                continue
            if detectable(cams[ci], T):
                out.append((ci, T))
                break
    return out
