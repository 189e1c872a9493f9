"""How close are tuned cameras to the truth? For a synthetic session (``multilog synth``, with ``truth/``).

    .venv/bin/python benchmarks/tuning_accuracy.py SESSION CALIBRATION.json [TUNED.json ...]

For every camera of each calibration file it prints the mean reprojection error (px) of the objects' mesh
vertices at their true poses in the session's frames (this camera versus the true camera, both with their own
intrinsics; only vertices the true camera sees in front of it and inside its image), the camera centre error
(mm, total and along the viewing direction), the rotation error (deg) and the clock offset error (ms).
"(masked)" is the same error over the masked objects in their masked frames only (what the masks saw).
Silhouettes pin the centre down poorly along the viewing direction: judge by the reprojection error.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from multilog_bpy.calibration import read_calibration
from multilog_bpy.mesh import read_ply
from multilog_bpy.session import load_session, mask_path
from multilog_bpy.transforms import pose_error


def masked_pairs(session, name: str) -> set:
    """(image path, object) pairs with a hand mask for camera ``name``."""
    out = set()
    for rec in session.images(name):
        stem = Path(rec.path).stem
        for o in session.objects:
            if mask_path(session, name, stem, o.name).is_file():
                out.add((rec.path, o.name))
    return out


def camera_errors(session, truth, calib, name: str, poses: list, only: set | None = None) -> dict:
    true_cc, cc = truth[name], calib[name]
    meshes = {}
    errs = []
    for line in poses:
        for obj_name, T_list in line["T_mocap_obj"].items():
            if only is not None and (line["image"], obj_name) not in only:
                continue
            try:
                obj = session.object(obj_name)
            except Exception:
                continue
            if obj.mesh not in meshes:
                meshes[obj.mesh] = read_ply(obj.mesh).vertices_mm
            v = meshes[obj.mesh]
            T = np.array(T_list, dtype=np.float64)
            uv_t, front = true_cc.camera.project_world(true_cc.T_cam_mocap @ T, v)
            uv_e, _ = cc.camera.project_world(cc.T_cam_mocap @ T, v)
            W, H = true_cc.camera.size
            ok = front & (uv_t[:, 0] >= 0) & (uv_t[:, 0] < W) & (uv_t[:, 1] >= 0) & (uv_t[:, 1] < H)
            ok &= np.isfinite(uv_e).all(1)
            if ok.any():
                errs.append(np.linalg.norm(uv_e[ok] - uv_t[ok], axis=1))
    dt, dR = pose_error(cc.T_mocap_cam, true_cc.T_mocap_cam)
    d = cc.T_mocap_cam[:3, 3] - true_cc.T_mocap_cam[:3, 3]
    return {"reproj_px": float(np.concatenate(errs).mean()) if errs else float("nan"),
            "centre_mm": float(dt), "along_view_mm": float(d @ true_cc.T_mocap_cam[:3, 2]),
            "rotation_deg": float(dR), "clock_ms": (cc.clock_offset_s - true_cc.clock_offset_s) * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session")
    ap.add_argument("calibrations", nargs="+")
    args = ap.parse_args()
    session = load_session(args.session)
    root = Path(args.session)
    truth = read_calibration(root / "truth" / "calibration.json")
    lines = [json.loads(x) for x in (root / "truth" / "image_poses.jsonl").read_text().splitlines() if x.strip()]
    print(f"{'calibration':<28} {'camera':<8} {'reproj px':>9} {'(masked)':>9} {'centre mm':>9} {'(view)':>8} "
          f"{'deg':>7} {'clock ms':>8}")
    for path in args.calibrations:
        calib = read_calibration(path)
        rows = []
        for name in sorted(calib.cameras):
            if name not in truth.cameras:
                continue
            poses = [x for x in lines if x["camera"] == name and "/frames/" in "/" + x["image"]]
            poses = poses or [x for x in lines if x["camera"] == name]
            e = camera_errors(session, truth, calib, name, poses)
            e["masked_px"] = camera_errors(session, truth, calib, name, poses, masked_pairs(session, name))["reproj_px"]
            rows.append(e)
            print(f"{Path(path).name:<28} {name:<8} {e['reproj_px']:9.3f} {e['masked_px']:9.3f} {e['centre_mm']:9.2f} "
                  f"{e['along_view_mm']:8.2f} {e['rotation_deg']:7.4f} {e['clock_ms']:8.2f}")
        if rows:
            print(f"{Path(path).name:<28} {'mean':<8} {np.nanmean([r['reproj_px'] for r in rows]):9.3f} "
                  f"{np.nanmean([r['masked_px'] for r in rows]):9.3f} "
                  f"{np.mean([r['centre_mm'] for r in rows]):9.2f} {'':>8} "
                  f"{np.mean([r['rotation_deg'] for r in rows]):7.4f} "
                  f"{np.mean([abs(r['clock_ms']) for r in rows]):8.2f}")


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
