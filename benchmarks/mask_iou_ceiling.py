"""What IoU can tuning reach on a synthetic session? The hand masks against the silhouettes at the TRUE
cameras (the tuner's own objective, ``multilog_bpy.tuning``), per camera, with each mask's size.

    .venv/bin/python benchmarks/mask_iou_ceiling.py SESSION [--json]

A mask's IoU with its object's silhouette at the true camera and clock is the best any camera pose can be
expected to give (the masks are ragged like a careful annotator's, ``multilog_bpy.synth.masks``): the
ceiling of the held-out IoU that ``multilog tune`` reports. Per camera: masks, mean IoU, min IoU, mean mask
size (sqrt of area, px); then all masks by size class.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from multilog_bpy.calibration import read_calibration
from multilog_bpy.mocap import load_session_trajectories
from multilog_bpy.session import load_session
from multilog_bpy.tuning import build_camera_objective


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    root = Path(args.session)
    session = load_session(root)
    truth = read_calibration(root / "truth" / "calibration.json")
    trajectories = load_session_trajectories(session)
    meshes: dict = {}
    rows, all_iou, all_size = {}, [], []
    for cam in session.cameras:
        cc = truth[cam.name]
        obj = build_camera_objective(session, truth, cam.name, trajectories, meshes=meshes)
        if not len(obj):
            continue
        ious = obj.ious(cc.T_mocap_cam, cc.clock_offset_s)
        size = np.array([np.sqrt(o.area) for o in obj.observations])
        rows[cam.name] = {"masks": int(len(ious)), "mean_iou": float(ious.mean()), "min_iou": float(ious.min()),
                          "mean_size_px": float(size.mean())}
        all_iou += list(ious)
        all_size += list(size)
    all_iou, all_size = np.array(all_iou), np.array(all_size)
    bins = [(0, 60), (60, 90), (90, 120), (120, 1e9)]
    by_size = {f"{lo:.0f}-{hi:.0f}" if hi < 1e9 else f">={lo:.0f}":
               {"masks": int(((all_size >= lo) & (all_size < hi)).sum()),
                "mean_iou": float(all_iou[(all_size >= lo) & (all_size < hi)].mean())
                if ((all_size >= lo) & (all_size < hi)).any() else float("nan")} for lo, hi in bins}
    if args.json:
        print(json.dumps({"cameras": rows, "by_size_px": by_size, "mean_iou": float(all_iou.mean())}, indent=1))
        return
    print(f"{'camera':<8} {'masks':>5} {'mean IoU':>8} {'min IoU':>8} {'size px':>7}")
    for name, r in rows.items():
        print(f"{name:<8} {r['masks']:5d} {r['mean_iou']:8.4f} {r['min_iou']:8.4f} {r['mean_size_px']:7.1f}")
    print(f"{'all':<8} {len(all_iou):5d} {all_iou.mean():8.4f} {all_iou.min():8.4f} {all_size.mean():7.1f}")
    print("by mask size (sqrt of area, px): " + ", ".join(f"{k}: {v['masks']} masks IoU {v['mean_iou']:.4f}"
                                                          for k, v in by_size.items()))


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
