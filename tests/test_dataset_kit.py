"""A synthetic scenario for the dataset tests, with known truth (no synth module, no bpy).

Three cameras look at a small scene of boxes from 2.5 m up; one camera has radial distortion. Objects
move linearly and turn at a constant rate about z, so that the mocap interpolation (lerp + SLERP) is
exact and annotations can be compared with the analytic truth. One object loses tracking for a while,
one stands far outside every view. The mocap goes through a real Motive CSV file (mm, Y-up), read back
by ``load_session_trajectories``. The photos are flat-coloured renders of the truth (distorted for the
distorted camera), so reports show something.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from multilog_bpy.calibration import Calibration, CameraCalibration, write_calibration
from multilog_bpy.camera import Camera
from multilog_bpy.dataset.raster import RasterBackend, rasterize
from multilog_bpy.dataset.types import RenderObject
from multilog_bpy.mesh import box_mesh, write_ply
from multilog_bpy.mocap import Trajectory, write_motive_csv
from multilog_bpy.session import load_session
from multilog_bpy.transforms import T_from_euler, invert_T, make_T

SIZE = (320, 240)
RATE_HZ = 100.0
OFFSETS = {"cam_a": 0.0, "cam_b": 0.013, "cam_c": -0.021}
OBJECTS = {  # name: (obj_id, class, size_mm, body, p0_mm, v_mm_s, yaw0_deg, yaw_rate_deg_s)
    "klt_1": (1, "klt", (600.0, 400.0, 280.0), "KLT1", (-1100.0, 800.0, 140.0), (300.0, 0.0, 0.0), 10.0, 20.0),
    "klt_2": (1, "klt", (600.0, 400.0, 280.0), "KLT2", (1100.0, -900.0, 140.0), (0.0, 200.0, 0.0), -30.0, 0.0),
    "pallet_1": (2, "pallet", (1200.0, 800.0, 144.0), "PAL1", (0.0, -200.0, 72.0), (0.0, 0.0, 0.0), 5.0, 10.0),
    "far_box": (3, "far", (300.0, 300.0, 300.0), "FAR", (20000.0, 0.0, 150.0), (0.0, 0.0, 0.0), 0.0, 0.0),
}
LOST = ("KLT2", 0.28, 0.52)      # body, lost from, to (s)


def look_at(pos_mm, target_mm) -> np.ndarray:
    """T_mocap_cam of an OpenCV camera at ``pos`` looking at ``target`` (world z up)."""
    z = np.asarray(target_mm, float) - np.asarray(pos_mm, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], 1), pos_mm)


def T_mocap_model(name: str, t: float) -> np.ndarray:
    """The truth: the model frame's pose in the mocap world at ``t`` (s)."""
    _, _, _, _, p0, v, yaw0, rate = OBJECTS[name]
    return T_from_euler("xyz", [0.0, 0.0, yaw0 + rate * t], np.asarray(p0) + np.asarray(v) * t)


@dataclass
class Scenario:
    root: Path
    session: object
    calibration: Calibration
    calibration_path: Path
    objects: dict            # name -> RenderObject
    trajectories: dict       # body -> Trajectory (in memory, what was written)
    frame_t_mocap: dict      # camera -> (N,) mocap times of its frames
    marker_model: dict       # name -> T_marker_model (as in session.toml)

    def truth_T_cam_obj(self, camera: str, t_mocap_s: float, name: str) -> np.ndarray:
        cal = self.calibration[camera]
        return invert_T(cal.T_mocap_cam) @ T_mocap_model(name, t_mocap_s)

    def backend(self) -> RasterBackend:
        return RasterBackend(list(self.objects.values()))


def cameras(scale: int = 1) -> dict[str, tuple[Camera, np.ndarray]]:
    """Three cameras of SIZE * scale px around the scene (cam_c with radial distortion)."""
    W, H = SIZE[0] * scale, SIZE[1] * scale
    K = np.array([[420.0 * scale, 0.0, (W - 1) / 2], [0.0, 420.0 * scale, (H - 1) / 2], [0.0, 0.0, 1.0]])
    out = {}
    for i, (name, ang) in enumerate((("cam_a", 0.0), ("cam_b", 120.0), ("cam_c", 240.0))):
        a = np.radians(ang)
        pos = [3800.0 * np.cos(a), 3800.0 * np.sin(a), 2500.0]
        dist = np.array([-0.12, 0.02, 0.0, 0.0, 0.0]) if name == "cam_c" else np.zeros(0)
        Ki = K.copy()
        Ki[0, 2] += 3.0 * i
        out[name] = (Camera(name, W, H, Ki, dist), look_at(pos, [0.0, 0.0, 150.0]))
    return out


def make_scenario(root: Path, *, n_frames: int = 4, name: str = "scen1", marker_offset: bool = True,
                  scale: int = 1) -> Scenario:
    """Write the scenario's session under ``root`` (frames every 0.2 s from 0.1 s; images SIZE * scale)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    cams = cameras(scale)
    # The marker frame is offset from the model frame for one object: T_marker_model != I.
    marker_model = {n: np.eye(4) for n in OBJECTS}
    if marker_offset:
        marker_model["klt_1"] = T_from_euler("xyz", [0.0, 0.0, 90.0], [50.0, -20.0, 10.0])
    # Mocap: 100 Hz, one body losing tracking; the body (marker) pose is model @ inv(T_marker_model).
    t = np.arange(0, int(RATE_HZ * (0.2 * n_frames + 0.3))) / RATE_HZ
    trajs = {}
    for oname, spec in OBJECTS.items():
        body = spec[3]
        T = np.stack([T_mocap_model(oname, x) @ invert_T(marker_model[oname]) for x in t])
        valid = np.ones(t.size, bool)
        if body == LOST[0]:
            valid = ~((t > LOST[1]) & (t < LOST[2]))
        trajs[body] = Trajectory(body=body, t_mocap_s=t, T_mocap_marker=T, valid=valid)
    trajs["Board"] = Trajectory(body="Board", t_mocap_s=t, T_mocap_marker=np.repeat(np.eye(4)[None], t.size, 0),
                                valid=np.ones(t.size, bool))
    (root / "mocap").mkdir(exist_ok=True)
    write_motive_csv(root / "mocap" / "take.csv", trajs, up_axis="y", units="mm")
    # Meshes, objects.
    (root / "meshes").mkdir(exist_ok=True)
    objects = {}
    obj_toml = []
    for oname, (obj_id, cls, size, body, *_rest) in OBJECTS.items():
        mesh = box_mesh(size)
        write_ply(root / "meshes" / f"{cls}.ply", mesh)
        objects[oname] = RenderObject(oname, obj_id, mesh)
        M = marker_model[oname]
        obj_toml.append(f'[[objects]]\nname = "{oname}"\nobj_id = {obj_id}\nclass = "{cls}"\n'
                        f'mesh = "meshes/{cls}.ply"\nbody = "{body}"\n'
                        f'T_marker_model = {[[float(x) for x in row] for row in M]}\n')
    # Frames: on the mocap sample grid, each camera with its own clock offset.
    frame_t = {}
    cam_toml = []
    cal = {}
    for cname, (cam, T_mocap_cam) in cams.items():
        cdir = root / "cameras" / cname / "frames"
        cdir.mkdir(parents=True, exist_ok=True)
        tm = 0.1 + 0.2 * np.arange(n_frames)
        frame_t[cname] = tm
        lines = ["image,t_cam_s"]
        render_cam = cam.pinhole(1.0) if not cam.is_pinhole else cam
        for k, tk in enumerate(tm):
            poses = {n: invert_T(T_mocap_cam) @ T_mocap_model(n, tk) for n in OBJECTS}
            r = rasterize(render_cam, objects, poses, with_depth=False)
            img = np.full((cam.height, cam.width, 3), 90, np.uint8)
            for j, inst in enumerate(r.instances):
                img[inst.mask_visib] = ((60 * j + 80) % 255, (140 + 50 * j) % 255, (200 - 40 * j) % 255)
            if not cam.is_pinhole:
                mx, my = cam.distort_maps(render_cam)
                img = cv2.remap(img, mx, my, cv2.INTER_LINEAR)
            fname = f"{k:06d}.png"
            cv2.imwrite(str(cdir / fname), img)
            lines.append(f"frames/{fname},{tk - OFFSETS[cname]:.9f}")
        (root / "cameras" / cname / "timestamps.csv").write_text("\n".join(lines) + "\n")
        cam_toml.append(f'[[cameras]]\nname = "{cname}"\nclock_offset_s = 0.0\n')
        cal[cname] = CameraCalibration(camera=cam, T_mocap_cam=T_mocap_cam, clock_offset_s=OFFSETS[cname],
                                       rms_px=0.1, n_views=10)
    (root / "session.toml").write_text(
        f'format = "multilog-session/1"\nname = "{name}"\n\n[mocap]\nfiles = ["mocap/take.csv"]\n'
        'format = "motive"\nup_axis = "y"\nunits = "auto"\nmax_gap_s = 0.05\n\n'
        '[board]\nbody = "Board"\ncols = 9\nrows = 6\nsquare_mm = 100.0\n\n'
        + "\n".join(cam_toml) + "\n" + "\n".join(obj_toml))
    calibration = Calibration(cameras=cal)
    cal_path = root / "calibration.json"
    write_calibration(cal_path, calibration)
    return Scenario(root=root, session=load_session(root), calibration=calibration, calibration_path=cal_path,
                    objects=objects, trajectories=trajs, frame_t_mocap=frame_t, marker_model=marker_model)


def paint_occluder(scen: Scenario, camera: str, frame: int, frac: float = 0.45) -> np.ndarray:
    """Paint a magenta rectangle ("a person", untracked) over the left ``frac`` of the largest object seen in
    frame ``frame`` of ``camera`` (the kit paints object j in a flat colour); returns the rectangle's
    (H, W) bool mask on the photo."""
    path = scen.root / "cameras" / camera / "frames" / f"{frame:06d}.png"
    img = cv2.imread(str(path))
    colours = [((60 * j + 80) % 255, (140 + 50 * j) % 255, (200 - 40 * j) % 255) for j in range(len(OBJECTS))]
    largest = max((np.all(img == c, axis=2) for c in colours), key=lambda m: int(m.sum()))
    ys, xs = np.nonzero(largest)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    rect = np.zeros(largest.shape, bool)
    rect[max(y0 - 5, 0):y1 + 5, max(x0 - 5, 0):x0 + int(frac * (x1 - x0))] = True
    img[rect] = (255, 0, 255)
    cv2.imwrite(str(path), img)
    return rect
