"""Mask IoU between annotations made with an estimated calibration and with the truth (issue 7 goal:
mean IoU >= 0.98).

    .venv/bin/python benchmarks/annotate_iou.py SESSION --calibration calibration.json \
        [--truth SESSION/truth/calibration.json] [--renderer numpy|blender] [--out DIR]

Annotates the session twice (same options, the given renderer) and prints the mean / min IoU of the
visible and amodal masks and the pose differences of matched instances (multilog_bpy.dataset.compare).
Without a session: ``--demo`` uses the dataset tests' synthetic scenario with the truth perturbed by
0.1 deg / 5 mm per camera as the "estimate"; ``--calibrate-demo`` writes a session with rendered board
photos (``calib.simulate``: 3 cameras, 640x480, distortion, 12 board views each, board offset 10 mm / 1 deg
off), calibrates it with ``calibrate_session(joint)`` and compares against the truth: the whole chain
calibrate -> annotate, on clean (noise-free, sharp) board images.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from multilog_bpy.calibration import read_calibration  # noqa: E402
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate  # noqa: E402
from multilog_bpy.dataset.compare import compare_datasets  # noqa: E402
from multilog_bpy.session import load_session  # noqa: E402


def calibrated_demo(root: Path):
    """Write a session (board photos + moving boxes), calibrate it; returns (session, truth, estimate)."""
    import cv2
    import numpy as np
    from test_dataset_kit import OBJECTS, T_mocap_model, box_mesh

    from multilog_bpy.calib.evaluate import evaluate_calibration
    from multilog_bpy.calib.session import calibrate_session
    from multilog_bpy.calib.simulate import render_board_image, simulate_rig
    from multilog_bpy.calibration import Calibration, CameraCalibration, write_calibration
    from multilog_bpy.dataset.raster import rasterize
    from multilog_bpy.dataset.types import RenderObject
    from multilog_bpy.mesh import write_ply
    from multilog_bpy.mocap import trajectory_from_arrays, write_motive_csv
    from multilog_bpy.transforms import invert_T, quat_xyzw_from_T

    clock = {"cam0": 0.0, "cam1": 0.12, "cam2": -0.07}
    rig = simulate_rig(n_cameras=3, n_views=12, width=640, height=480, f_px=600, radius_mm=4000,
                       dist=(-0.08, 0.01, 0.0, 0.0, 0.0), seed=21, scramble_order=False)
    events, t = [], 1.0
    for n in sorted(rig.views):
        for v in rig.views[n]:
            events.append((t, n, v))
            t += 0.5
    t0 = t + 0.5                                   # object frames start here
    n_frames = 8
    frame_t = t0 + 0.1 + 0.2 * np.arange(n_frames)
    times = np.arange(0.0, frame_t[-1] + 0.5, 0.01)
    T_board = np.empty((len(times), 4, 4))
    k = 0
    for i, tt in enumerate(times):
        while k + 1 < len(events) and tt >= (events[k][0] + events[k + 1][0]) / 2:
            k += 1
        T_board[i] = events[k][2].T_mocap_marker
    trajs = {"Board": trajectory_from_arrays("Board", times, quat_xyzw_from_T(T_board), T_board[:, :3, 3])}
    objects = {}
    for name, (obj_id, _cls, size, body, *_r) in OBJECTS.items():
        T = np.stack([T_mocap_model(name, max(0.0, tt - t0)) for tt in times])
        trajs[body] = trajectory_from_arrays(body, times, quat_xyzw_from_T(T), T[:, :3, 3])
        objects[name] = RenderObject(name, obj_id, box_mesh(size))
    (root / "mocap").mkdir(parents=True, exist_ok=True)
    write_motive_csv(root / "mocap" / "take.csv", trajs, up_axis="y", units="mm")
    (root / "meshes").mkdir(exist_ok=True)
    for _obj_id, cls, size, *_r in OBJECTS.values():
        write_ply(root / "meshes" / f"{cls}.ply", box_mesh(size))
    for n, cam in rig.cameras.items():
        d = root / "cameras" / n
        (d / "board").mkdir(parents=True, exist_ok=True)
        (d / "frames").mkdir(exist_ok=True)
        lines = ["image,t_cam_s"]
        for i, (tt, _cn, v) in enumerate(e for e in events if e[1] == n):
            T_cam_c0 = invert_T(rig.T_mocap_cam[n]) @ v.T_mocap_marker @ rig.T_marker_corner0_true
            cv2.imwrite(str(d / "board" / f"{i:04d}.png"),
                        render_board_image(cam, T_cam_c0, rig.cols, rig.rows, rig.square_mm))
            lines.append(f"board/{i:04d}.png,{tt - clock[n]:.6f}")
        pin = cam.pinhole(1.0)
        mx, my = cam.distort_maps(pin)
        for i, tt in enumerate(frame_t):
            poses = {o: invert_T(rig.T_mocap_cam[n]) @ T_mocap_model(o, tt - t0) for o in OBJECTS}
            r = rasterize(pin, objects, poses, with_depth=False)
            img = np.full((cam.height, cam.width, 3), 90, np.uint8)
            for j, inst in enumerate(r.instances):
                img[inst.mask_visib] = ((60 * j + 80) % 255, (140 + 30 * j) % 255, (200 - 40 * j) % 255)
            cv2.imwrite(str(d / "frames" / f"{i:04d}.png"), cv2.remap(img, mx, my, cv2.INTER_LINEAR))
            lines.append(f"frames/{i:04d}.png,{tt - clock[n]:.6f}")
        (d / "timestamps.csv").write_text("\n".join(lines) + "\n")
    cams = "\n".join(f'[[cameras]]\nname = "{n}"\nclock_offset_s = {clock[n]}\n' for n in sorted(rig.cameras))
    objs = "\n".join(f'[[objects]]\nname = "{o}"\nobj_id = {s[0]}\nclass = "{s[1]}"\nmesh = "meshes/{s[1]}.ply"\n'
                     f'body = "{s[3]}"\n' for o, s in OBJECTS.items())
    (root / "session.toml").write_text(
        f'format = "multilog-session/1"\nname = "calibrated_demo"\n\n[mocap]\nfiles = ["mocap/take.csv"]\n'
        f'format = "motive"\nup_axis = "y"\nunits = "auto"\n\n[board]\nbody = "Board"\ncols = {rig.cols}\n'
        f'rows = {rig.rows}\nsquare_mm = {rig.square_mm}\n'
        f'T_marker_corner0 = {json.dumps(np.asarray(rig.T_marker_corner0_nominal).tolist())}\n\n{cams}\n{objs}')
    truth = Calibration(cameras={n: CameraCalibration(camera=rig.cameras[n], T_mocap_cam=rig.T_mocap_cam[n],
                                                      clock_offset_s=clock[n]) for n in rig.cameras},
                        T_marker_corner0=rig.T_marker_corner0_true)
    write_calibration(root / "truth" / "calibration.json", truth)
    session = load_session(root)
    est, _ = calibrate_session(session, "joint", clock="fixed", progress=False)
    write_calibration(root / "calibration.json", est)
    ev = evaluate_calibration(est, truth)
    print("calibration errors:", json.dumps(ev.get("summary", {}), sort_keys=True))
    return session, truth, est



def make_backend(kind: str, inputs):
    """The RenderBackend that ``multilog annotate --renderer KIND`` uses."""
    from multilog_bpy.dataset.annotate import annotation_objects

    objects = annotation_objects(inputs)
    if kind == "numpy":
        from multilog_bpy.dataset.raster import RasterBackend

        return RasterBackend(objects)
    from multilog_bpy.blender.annotate_hook import blender_backend

    return blender_backend(objects)

def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("session", nargs="?")
    ap.add_argument("--calibration")
    ap.add_argument("--truth")
    ap.add_argument("--renderer", choices=("numpy", "blender"), default="numpy")
    ap.add_argument("--out", help="keep the two datasets here (default: a temporary folder)")
    ap.add_argument("--demo", action="store_true")
    ap.add_argument("--calibrate-demo", action="store_true")
    args = ap.parse_args()
    tmp = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="annotate_iou_"))
    if args.calibrate_demo:
        session, truth, est = calibrated_demo(tmp / "session")
    elif args.demo or not args.session:
        from test_dataset_kit import make_scenario

        from multilog_bpy.transforms import T_from_euler

        sc = make_scenario(tmp / "session", n_frames=6, scale=2)
        session, truth = sc.session, sc.calibration
        est = truth
        for name in est.cameras:
            est = est.with_camera(name, T_mocap_cam=est[name].T_mocap_cam
                                  @ T_from_euler("xyz", [0.1, -0.05, 0.05], [5.0, -3.0, 2.0]))
    else:
        session = load_session(args.session)
        est = read_calibration(args.calibration)
        truth = read_calibration(args.truth or Path(args.session) / "truth" / "calibration.json")
    opts = AnnotateOptions(progress=False)
    for label, cal in (("truth", truth), ("estimate", est)):
        inp = [SessionInput(session, cal)]
        backend = make_backend(args.renderer, inp)
        try:
            annotate(inp, tmp / label, backend, opts, overwrite=True)
        finally:
            backend.close()
    for sub in ("mask_visib", "mask"):
        r = compare_datasets(tmp / "truth", tmp / "estimate", sub=sub)
        print(f"{sub}: {json.dumps(r, sort_keys=True)}")
    print(f"datasets in {tmp}")


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
