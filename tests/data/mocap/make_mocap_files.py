"""Writes the hand-laid-out mocap test files of this folder (run once; the files are committed).

Every file holds the same motion of two bodies, ``Board`` and ``Box``, sampled at 100 Hz for 8 frames
(t = 0.00 .. 0.07 s), with ``Box`` lost at frame 3 (blank cells; TUM: line missing). The truth is
:func:`truth` below, in our Z-up world, mm; tests/test_mocap_readers.py recomputes it independently.
Each layout is written here by hand (not with multilog_bpy's writer), in the quirks of real exports.

    .venv/bin/python tests/data/mocap/make_mocap_files.py
"""

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

HERE = Path(__file__).parent
TIMES = np.arange(8) / 100.0
LOST = {"Box": {3}, "Board": set()}
C = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # p_zup = C p_yup


def truth(body: str, t: float):
    """(R (3, 3), p_mm (3,)) of ``body`` at ``t`` in the Z-up world."""
    if body == "Board":
        axis = np.array([0.3, -0.5, 0.8])
        angle = 0.4 + 1.5 * t
        p = np.array([400.0, -250.0, 900.0]) + np.array([120.0, 60.0, -30.0]) * t
    else:
        axis = np.array([1.0, 0.2, -0.1])
        angle = -2.0 + 3.0 * t
        p = np.array([-300.0, 500.0, 150.0]) + np.array([-50.0, 10.0, 200.0]) * t
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    return R, p


def f(x):
    return f"{x:.12g}"


def motive_quat_m_yup():
    """Motive 1.23, quaternion, metres, Y-up, labels present, Mean Marker Error and a marker column."""
    meta = ("Format Version,1.23,Take Name,Take 001,Take Notes,,Capture Frame Rate,100.000000,Export Frame Rate,"
            "100.000000,Capture Start Time,2024-03-01 10.00.00.000 AM,Capture Start Frame,0,Total Frames in Take,8,"
            "Total Exported Frames,8,Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global")
    n = 2 + 2 * 8 + 3
    rows = [meta, "", ]
    rows.append(",Type," + ",".join(["Rigid Body"] * 16 + ["Marker"] * 3))
    rows.append(",Name," + ",".join(["Board"] * 8 + ["Box"] * 8 + ["Unlabeled 1000"] * 3))
    rows.append(",ID," + ",".join(["1"] * 8 + ["2"] * 8 + ["1000"] * 3))
    prop = ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]
    rows.append(",," + ",".join(prop * 2 + ["Position"] * 3))
    rows.append("Frame,Time (Seconds)," + ",".join((["X", "Y", "Z", "W", "X", "Y", "Z", ""]) * 2 + ["X", "Y", "Z"]))
    for k, t in enumerate(TIMES):
        cells = [str(k), f"{t:.6f}"]
        for body in ("Board", "Box"):
            if k in LOST[body]:
                cells += [""] * 8
                continue
            R, p = truth(body, t)
            Ry = C.T @ R
            q = Rotation.from_matrix(Ry).as_quat()
            py = C.T @ p / 1000.0
            cells += [f(v) for v in q] + [f(v) for v in py] + ["0.000213"]
        cells += ["", "", ""] if k % 2 else ["0.1", "0.2", "0.3"]
        assert len(cells) == n
        rows.append(",".join(cells))
    (HERE / "motive_quat_m_yup.csv").write_text("\n".join(rows) + "\n")


def motive_euler_mm_nolabels():
    """Motive 1.22, Euler ZXY (deg), millimetres, Y-up, empty label cells, CRLF line ends, marker columns
    with blank cells."""
    meta = ("Format Version,1.22,Take Name,Take 002,Capture Frame Rate,240,Export Frame Rate,100,"
            "Capture Start Time,2024-03-01 10.05.00.000 AM,Total Frames in Take,20,Total Exported Frames,8,"
            "Rotation Type,ZXY,Length Units,Millimeters,Coordinate Space,Global")
    nb = 6
    rows = [meta + ",,,", ",,,,,,,,,,,,,,,,,,,"]
    rows.append(",," + ",".join(["Rigid Body"] * 12 + ["Marker"] * 6))
    rows.append(",," + ",".join(["Box"] * 6 + ["Board"] * 6 + ["Box:Marker1"] * 3 + ["Board:Marker1"] * 3))
    rows.append(",," + ",".join(["5CDD43C6"] * 6 + ["751B74DC"] * 6 + ["FB9B0"] * 3 + ["FBAA0"] * 3))
    rows.append(",," + ",".join((["Rotation"] * 3 + ["Position"] * 3) * 2 + ["Position"] * 6))
    rows.append("Frame,Time (Seconds)," + ",".join(["X", "Y", "Z"] * 6))
    for k, t in enumerate(TIMES):
        cells = [str(k * 2), f"{t:.6f}"]
        for body in ("Box", "Board"):
            if k in LOST[body]:
                cells += [""] * nb
                continue
            R, p = truth(body, t)
            Ry = C.T @ R
            e = Rotation.from_matrix(Ry).as_euler("ZXY", degrees=True)  # Motive ZXY: R = Rz Rx Ry
            # Motive lists the angles as X, Y, Z columns; ZXY only names the order.
            ex, ey, ez = e[1], e[2], e[0]
            cells += [f(ex), f(ey), f(ez)] + [f(v) for v in C.T @ p]
        cells += ["", "", ""] + ["12.5", "-3.25", "800.125"]
        rows.append(",".join(cells))
    (HERE / "motive_euler_mm_nolabels.csv").write_bytes(("\r\n".join(rows) + "\r\n").encode())


def motive_euler_default_nounits():
    """Motive 1.22 as the real export: no Rotation Type (default Euler XYZ, deg), no Length Units (the
    positions are centimetres: the session must say so), empty label cells."""
    meta = ("Format Version,1.22,Take Name,Test,Capture Frame Rate,100,Export Frame Rate,100,"
            "Capture Start Time,2024-03-01 10.10.00.000 AM,Total Frames in Take,8,Total Exported Frames,8")
    rows = [meta + ",,", ",,,,,,,,,,,,,,"]
    rows.append(",," + ",".join(["Rigid Body"] * 12))
    rows.append(",," + ",".join(["Board"] * 6 + ["Box"] * 6))
    rows.append(",," + ",".join(["1"] * 6 + ["2"] * 6))
    rows.append(",," + ",".join((["Rotation"] * 3 + ["Position"] * 3) * 2))
    rows.append("Frame,Time (Seconds)," + ",".join(["X", "Y", "Z"] * 4))
    for k, t in enumerate(TIMES):
        cells = [str(k), f"{t:.6f}"]
        for body in ("Board", "Box"):
            if k in LOST[body]:
                cells += [""] * 6
                continue
            R, p = truth(body, t)
            e = Rotation.from_matrix(C.T @ R).as_euler("XYZ", degrees=True)
            cells += [f(v) for v in e] + [f(v) for v in C.T @ p / 10.0]
        rows.append(",".join(cells))
    (HERE / "motive_euler_default_nounits.csv").write_text("\n".join(rows) + "\n")


def vicon_tracker():
    """Vicon Tracker: Objects section, helical angles in radians, mm, Z-up, frames from 1."""
    rows = ["Objects", "100", ",,Global Angle Board:Board,,,,,,Global Angle Box:Box,,,,,",
            "Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ,RX,RY,RZ,TX,TY,TZ",
            ",,rad,rad,rad,mm,mm,mm,rad,rad,rad,mm,mm,mm"]
    for k, t in enumerate(TIMES):
        cells = [str(k + 1), "0"]
        for body in ("Board", "Box"):
            if k in LOST[body]:
                cells += [""] * 6
                continue
            R, p = truth(body, t)
            cells += [f(v) for v in Rotation.from_matrix(R).as_rotvec()] + [f(v) for v in p]
        rows.append(",".join(cells))
    (HERE / "vicon_tracker.csv").write_text("\n".join(rows) + "\n")


def vicon_nexus():
    """Vicon Nexus: a marker Trajectories section (skipped) then Segments (helical, degrees, mm)."""
    rows = ["Trajectories", "100", ",,Board:M1,,,Box:M1,,", "Frame,Sub Frame,X,Y,Z,X,Y,Z",
            ",,mm,mm,mm,mm,mm,mm"]
    for k in range(8):
        rows.append(f"{k + 1},0,1.5,2.5,3.5,,,")
    rows += ["", "Segments", "100", ",,Board:Board,,,,,,Box:Box,,,,,",
             "Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ,RX,RY,RZ,TX,TY,TZ",
             ",,deg,deg,deg,mm,mm,mm,deg,deg,deg,mm,mm,mm"]
    for k, t in enumerate(TIMES):
        cells = [str(k + 1), "0"]
        for body in ("Board", "Box"):
            if k in LOST[body]:
                cells += [""] * 6
                continue
            R, p = truth(body, t)
            cells += [f(v) for v in np.degrees(Rotation.from_matrix(R).as_rotvec())] + [f(v) for v in p]
        rows.append(",".join(cells))
    (HERE / "vicon_nexus.csv").write_text("\n".join(rows) + "\n")


def tum():
    """TUM: one file per body, metres, Z-up, comment header; the lost frame is a missing line."""
    for body in ("Board", "Box"):
        lines = ["# timestamp tx ty tz qx qy qz qw"]
        for k, t in enumerate(TIMES):
            if k in LOST[body]:
                continue
            R, p = truth(body, t)
            lines.append(" ".join([f"{t:.6f}"] + [f(v) for v in p / 1000.0]
                                  + [f(v) for v in Rotation.from_matrix(R).as_quat()]))
        (HERE / f"tum_{body}.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    motive_quat_m_yup()
    motive_euler_mm_nolabels()
    motive_euler_default_nounits()
    vicon_tracker()
    vicon_nexus()
    tum()
