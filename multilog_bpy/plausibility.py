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
        pts.append(tr.T_mocap_body[tr.valid, :3, 3])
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
