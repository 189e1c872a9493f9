"""Are the mocap lengths really millimetres? Evidence that does not trust the export's header.

A Motive export whose header says ``Length Units,Millimeters`` while its numbers are metres (an exporter
setting changed between takes) reads without complaint: every body lands within a few mm of the origin.
The session holds lengths the header cannot touch: the board's size (``square_mm`` x corners, measured on
the board) and the meshes' extents (PLY, mm, checked by ``session check``). Rigid objects and a board that is
carried around the room cannot all stay within a ball far smaller than the board or the largest object:

    ratio = (diagonal of the box holding every tracked position of every body)
            / max(board extent, largest mesh extent)

A real take has ratio >~ 0.2 (objects stand side by side, the board is moved between cameras); metres read as
millimetres give ~0.001-0.01. Below :data:`MIN_SPAN_RATIO` the check says which unit the data look like:
the factor (1000 or 10) that brings the ratio into the plausible range.
"""

from __future__ import annotations

import numpy as np

MIN_SPAN_RATIO = 0.02
"""Below this, the tracked positions span implausibly little for the session's board and meshes."""

UNIT_FACTORS = (("metres", 1000.0), ("centimetres", 10.0))


def tracked_span_mm(trajectories: dict, bodies) -> tuple[float, int]:
    """(diagonal of the bounding box of all valid positions of ``bodies`` in mm, how many bodies had any)."""
    pts = []
    for b in bodies:
        tr = trajectories.get(b)
        if tr is None or not np.any(tr.valid):
            continue
        pts.append(tr.T_mocap_marker[tr.valid, :3, 3])
    if not pts:
        return 0.0, 0
    p = np.concatenate(pts)
    return float(np.linalg.norm(p.max(0) - p.min(0))), len(pts)


def units_problem(session, trajectories: dict, mesh_extents_mm: dict) -> str | None:
    """One line naming the mocap file when its lengths cannot be millimetres, else None.

    Args:
        session: the Session (board size and bodies).
        trajectories: body -> Trajectory, as read with the session's units (mm).
        mesh_extents_mm: object name -> largest bounding-box side of its mesh (mm), for the meshes that read.
    """
    board = session.board
    board_mm = float(max(board.cols - 1, board.rows - 1) * board.square_mm)
    scale_mm = max([board_mm] + [float(e) for e in mesh_extents_mm.values()])
    bodies = [board.body] + [o.body for o in session.objects]
    span, n_bodies = tracked_span_mm(trajectories, bodies)
    if n_bodies < 2 and span == 0.0:
        return None                 # one body that never moves: nothing to judge by
    ratio = span / scale_mm
    if ratio >= MIN_SPAN_RATIO:
        return None
    unit = next((name for name, f in UNIT_FACTORS if ratio * f >= MIN_SPAN_RATIO * 5), "metres")
    source = session.mocap.files[0] if session.mocap.files else session.root / "session.toml"
    return (f"{source}: the tracked positions of {n_bodies} bodies span only {span:.3g} mm while the board is "
            f"{board_mm:g} mm and the meshes up to {scale_mm:g} mm: the lengths look like {unit}, not mm "
            f"(correct the export's length units, or mocap.units where the file states none)")


BOARD_FACTORS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
"""Unit mix-ups tried: the factor the mocap lengths would need (1000: metres read as mm)."""
BOARD_MAX_REL_ERROR = 0.2
"""Median relative disagreement of the board's displacements above which factor 1 is rejected."""


def board_motion_problem(camera, views, T_marker_corner0: np.ndarray, grid_corner0_mm: np.ndarray,
                         source) -> str | None:
    """Compare how far the board's centre moved between its images as the camera sees it (PnP with the
    camera's intrinsics and the board's own square size) and as the mocap says, in mm both.

    Camera side: the centre of the grid (the same point for every reading of a symmetric grid, so the corners
    need not be ordered yet). Mocap side: ``t + R @ o`` with the marker pose (R, t) and ``o`` the centre in the
    marker frame from the nominal board offset (errors of ~10 mm are harmless). Rotations carry no unit, so
    the mocap side is evaluated for lengths scaled by each factor of :data:`BOARD_FACTORS`,
    ``|F (t_i - t_j) + (R_i - R_j) o|``: in mm the factor 1 agrees within the nominal offset's error; a header
    stating the wrong unit makes another factor agree (1000: metres read as mm).

    Args:
        camera: the camera's intrinsics (Camera: K, dist).
        views: board views (``T_mocap_marker`` (4, 4) mm, ``corners_px`` (N, 2) as detected).
        T_marker_corner0: (4, 4) nominal board offset (mm).
        grid_corner0_mm: (N, 3) corners in the corner0 frame (mm).
        source: the mocap file, named in the line.
    Returns:
        one line naming ``source`` when another factor explains the displacements and factor 1 does not; None
        otherwise (also when the board moved too little between the images to tell).
    """
    import cv2

    grid = np.asarray(grid_corner0_mm, np.float64)
    centre_c0 = grid.mean(0)
    o = T_marker_corner0[:3, :3] @ centre_c0 + T_marker_corner0[:3, 3]
    board_mm = float(np.linalg.norm(grid.max(0) - grid.min(0)))
    cam_pts, Ts = [], []
    for v in views:
        ok, rvec, tvec = cv2.solvePnP(grid, np.asarray(v.corners_px, np.float64).reshape(-1, 1, 2), camera.K,
                                      camera.dist if camera.dist.size else np.zeros(5))
        if ok:
            cam_pts.append(cv2.Rodrigues(rvec)[0] @ centre_c0 + tvec.ravel())
            Ts.append(np.asarray(v.T_mocap_marker, np.float64))
    if len(cam_pts) < 2:
        return None
    c, T = np.array(cam_pts), np.array(Ts)
    i, j = np.triu_indices(len(c), 1)
    d_cam = np.linalg.norm(c[i] - c[j], axis=1)
    moved = d_cam > 0.5 * board_mm
    if not moved.any():
        return None
    i, j, d_cam = i[moved], j[moved], d_cam[moved]
    dt = T[i, :3, 3] - T[j, :3, 3]
    dRo = (T[i, :3, :3] - T[j, :3, :3]) @ o
    err = {F: float(np.median(np.abs(np.linalg.norm(F * dt + dRo, axis=1) / d_cam - 1.0))) for F in BOARD_FACTORS}
    best = min(err, key=err.__getitem__)
    if err[1.0] <= BOARD_MAX_REL_ERROR or best == 1.0 or err[best] > BOARD_MAX_REL_ERROR:
        return None
    k = int(np.argmax(d_cam))
    d_mocap = float(np.linalg.norm(dt[k] + dRo[k]))
    return (f"{source}: between two board images camera {camera.name!r} sees the board's centre move "
            f"{d_cam[k]:.0f} mm but the mocap says {d_mocap:.3g} mm; over {len(d_cam)} pairs the mocap lengths fit "
            f"x{best:g} (median error {100 * err[best]:.0f} %, as read {100 * err[1.0]:.0f} %): is the file's "
            "length unit what its header (or mocap.units) says?")


def check_board_motion(camera, views, T_marker_corner0, grid_corner0_mm, source) -> None:
    """:func:`board_motion_problem` as an InputError (the line as its message)."""
    from .errors import InputError

    problem = board_motion_problem(camera, views, T_marker_corner0, grid_corner0_mm, source)
    if problem:
        raise InputError(problem)
