"""Board captures as a person makes them: carried through the hall along a walk (a size's ``board_walk``).

Instead of planning poses per camera (``studio._board_poses``), a person walks a closed loop through six random
waypoints around the hall and stops ``n`` times at even spacing along it. At each stop they hold the board beside
them at 0.5-2.2 m, turned roughly towards one of the cameras (each camera in turn, in a new random order every
round; nothing planned about where in its image or how far) and tilted and rolled at random (up to ``oblique_deg``
off that camera); the capture is kept when that camera sees the board (they check its live view), and every other
camera that sees it too gets a view, so that far, small and oblique views are common. A stop where no turn (of
``tries``) is seen is skipped and the walk goes on (around the loop again if need be).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from ..transforms import make_T

WAYPOINTS = 6
INSET_MM = 1200.0
"""Distance of the walk from the walls."""


def _loop(half_room: tuple, rng: np.random.Generator) -> np.ndarray:
    """(WAYPOINTS + 1, 2) closed polyline through the hall: one waypoint per sector of 360 / WAYPOINTS deg
    about the centre (a loop, no crossing), 30-100 % of the way to the inset walls."""
    hx, hy = half_room[0] - INSET_MM, half_room[1] - INSET_MM
    a = (np.arange(WAYPOINTS) + rng.uniform(0.1, 0.9, WAYPOINTS)) * 2 * np.pi / WAYPOINTS
    r = rng.uniform(0.3, 1.0, WAYPOINTS)
    p = np.column_stack([r * hx * np.cos(a), r * hy * np.sin(a)])
    return np.vstack([p, p[:1]])


def _along(loop: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` (mm, modulo the loop length) of the closed polyline."""
    seg = np.linalg.norm(np.diff(loop, axis=0), axis=1)
    s = s % seg.sum()
    i = int(np.searchsorted(np.cumsum(seg), s, side="right"))
    i = min(i, len(seg) - 1)
    u = (s - (np.cumsum(seg)[i] - seg[i])) / max(seg[i], 1e-9)
    return loop[i] + u * (loop[i + 1] - loop[i])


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
                     step_mm: float | None = None) -> list[tuple[int, np.ndarray]]:
    """``n`` board poses along a walk (module docstring) as (index of the camera turned to, T_mocap_marker).

    Args:
        cams: RigCameras (``T_mocap_cam``, ``camera``).
        detectable: ``(cam, T) -> bool``, whether a camera would find the board (e.g. ``studio.board_detectable``).
        clear: ``T -> bool``, the sheet clear of objects and props.
        step_mm: spacing of the stops (default: the loop length / n).
    Raises:
        InputError when the walk has not made ``n`` captures after 8 rounds of the loop.
    """
    loop = _loop(half_room, rng)
    length = float(np.sum(np.linalg.norm(np.diff(loop, axis=0), axis=1)))
    step = step_mm or length / max(n, 1)
    pos = np.array([c.T_mocap_cam[:3, 3] for c in cams])
    out, s, stops, turn, failed = [], 0.0, 0, [], 0
    per_loop = max(round(length / step), 1)
    while len(out) < n:
        if not turn or failed > per_loop // 2:  # the cameras in turn, each round in a new random order (a
            # camera not seen for half a loop: next round
            turn, failed = [int(i) for i in rng.permutation(len(cams))], 0
        if stops > 8 * max(n, per_loop):
            raise InputError(f"board path: only {len(out)} of {n} captures seen by a camera along the walk")
        stops += 1
        p = _along(loop, s + rng.uniform(-0.2, 0.2) * step)
        s += step
        for a in range(tries):
            side = rng.normal(size=2)
            centre = np.r_[p + 400.0 * side / np.linalg.norm(side), rng.uniform(*z_range)]
            ci = turn[a % len(turn)]  # the next camera in turn; if it cannot see from here, the one after
            T = board_pose_towards(centre, pos[ci], sheet_mm, rng, oblique_deg=oblique_deg)
            corners = (np.array([[0, 0, 0, 1], [sheet_mm[0], 0, 0, 1], [sheet_mm[0], sheet_mm[1], 0, 1],
                                 [0, sheet_mm[1], 0, 1]], float) @ T.T)[:, :3]
            if corners[:, 2].min() < 80.0 or not clear(T):
                continue
            if detectable(cams[ci], T):
                out.append((ci, T))
                turn.remove(ci)
                failed = -1
                break
        failed += 1
    return out
