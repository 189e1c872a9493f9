"""A minimal, hand-made session folder for tests of the session format (no synth, no bpy)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from multilog_bpy.mesh import (
    Mesh,
    box_mesh as mesh_box,  # the one box
    write_ply,
)

BOX_MM = (600.0, 400.0, 280.0)


def box_mesh(size_mm=BOX_MM) -> Mesh:
    """An axis-aligned box centred at the origin (8 vertices, 12 triangles): :func:`multilog_bpy.mesh.box_mesh`."""
    return mesh_box(size_mm)


def motive_csv(bodies: list[str], n_frames: int = 30, rate_hz: float = 120.0) -> str:
    """A Motive 1.23 quaternion export in millimetres, Y-up, all bodies standing still and tracked."""
    meta = ["Format Version", "1.23", "Take Name", "test", "Capture Frame Rate", f"{rate_hz:g}",
            "Export Frame Rate", f"{rate_hz:g}", "Rotation Type", "Quaternion", "Length Units", "Millimeters",
            "Coordinate Space", "Global"]
    rows = [",".join(meta), ""]
    cols = 7 * len(bodies)
    rows.append(",Type," + ",".join(["Rigid Body"] * cols))
    rows.append(",Name," + ",".join(b for b in bodies for _ in range(7)))
    rows.append(",ID," + ",".join(str(i + 1) for i in range(len(bodies)) for _ in range(7)))
    rows.append(",," + ",".join((["Rotation"] * 4 + ["Position"] * 3) * len(bodies)))
    rows.append("Frame,Time (Seconds)," + ",".join(["X", "Y", "Z", "W", "X", "Y", "Z"] * len(bodies)))
    for i in range(n_frames):
        vals = []
        for k, _ in enumerate(bodies):
            vals += ["0", "0", "0", "1", f"{100.0 * k:.6f}", "500.000000", f"{-200.0 * k:.6f}"]
        rows.append(f"{i},{i / rate_hz:.6f}," + ",".join(vals))
    return "\n".join(rows) + "\n"


def write_minimal_session(root: Path, *, n_board: int = 3, n_frames: int = 2, size=(64, 48)) -> Path:
    """Write a valid session with one camera 'cam0', one object 'klt_1' and the board 'Board'."""
    root = Path(root)
    cam = root / "cameras" / "cam0"
    for sub in ("board", "frames"):
        (cam / sub).mkdir(parents=True, exist_ok=True)
    img = np.full((size[1], size[0], 3), 128, np.uint8)
    lines = ["image,t_cam_s"]
    for i in range(n_board):
        cv2.imwrite(str(cam / "board" / f"{i:06d}.png"), img)
        lines.append(f"board/{i:06d}.png,{0.05 + 0.01 * i:.6f}")
    for i in range(n_frames):
        cv2.imwrite(str(cam / "frames" / f"{i:06d}.png"), img)
        lines.append(f"frames/{i:06d}.png,{0.1 + 0.02 * i:.6f}")
    (cam / "timestamps.csv").write_text("\n".join(lines) + "\n")
    (root / "meshes").mkdir(exist_ok=True)
    write_ply(root / "meshes" / "klt.ply", box_mesh())
    (root / "mocap").mkdir(exist_ok=True)
    (root / "mocap" / "take.csv").write_text(motive_csv(["Board", "KLT1"]))
    (root / "session.toml").write_text("""\
format = "multilog-session/1"
name = "minimal"

[mocap]
files = ["mocap/take.csv"]
format = "motive"
up_axis = "y"
units = "auto"

[board]
body = "Board"
cols = 9
rows = 6
square_mm = 100.0
T_marker_corner0 = [[1, 0, 0, 100], [0, 1, 0, 100], [0, 0, 1, 0], [0, 0, 0, 1]]

[[cameras]]
name = "cam0"
clock_offset_s = 0.01

[[objects]]
name = "klt_1"
obj_id = 3
class = "small_load_carrier"
mesh = "meshes/klt.ply"
body = "KLT1"
""")
    return root


def _toml_T(T) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{x:.12g}" for x in row) + "]" for row in T) + "]"


def write_problem_session(root: Path, problem, name: str) -> Path:
    """A session folder for a synthetic tuning problem (``multilog_bpy.tuning.synthetic.make_problem``):
    its tracks as a Motive CSV, its meshes as PLY, ``session.toml`` with one camera ``cam0`` and no images
    yet (the caller adds ``cameras/cam0/``)."""
    from multilog_bpy.mocap import write_motive_csv

    write_motive_csv(root / "mocap" / "take.csv", {n: o.track for n, o in problem.objects.items()})
    objects_toml = []
    for i, (obj_name, obj) in enumerate(sorted(problem.objects.items()), 1):
        write_ply(root / "meshes" / f"{obj_name}.ply", problem.meshes[obj_name])
        objects_toml.append(f'[[objects]]\nname = "{obj_name}"\nobj_id = {i}\nclass = "{obj_name}"\n'
                            f'mesh = "meshes/{obj_name}.ply"\nbody = "{obj_name}"\n'
                            f"T_marker_model = {_toml_T(obj.T_marker_model)}\n")
    (root / "session.toml").write_text(
        f'format = "multilog-session/1"\nname = "{name}"\n\n[mocap]\nfiles = ["mocap/take.csv"]\n\n'
        '[board]\nbody = "Board"\ncols = 9\nrows = 6\nsquare_mm = 100.0\n\n[[cameras]]\nname = "cam0"\n\n'
        + "\n".join(objects_toml))
    return root

