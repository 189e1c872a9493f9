"""The board detector on a synthetic session's board images (rendered, with ``truth/``): recall, CPU time and
sub-pixel accuracy against the true corner projections.

    python benchmarks/calib_detector.py SESSION [--union] [--limit N]

Per board image: ``calib.board.detect_corners`` (CPU time), and the true corners (the truth's camera,
``T_mocap_marker`` of the image and ``T_marker_corner0``) projected through the true lens. Prints the boards
found, CPU seconds per image (found and not found), the mean corner error per found board against the truth
(the better of the two readings, identity and 180-degree turn; by square size in px), and with ``--union``
how many of the images any of OpenCV's plain calls finds (classic with the detector's flags and without
FAST_CHECK, SB plain / ACCURACY | NORMALIZE_IMAGE / EXHAUSTIVE | ACCURACY, the classic detector on the 2x
upsampled image): the recall to keep.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from multilog_bpy.calib.board import CLASSIC_FLAGS, detect_corners, read_gray
from multilog_bpy.calibration import read_calibration
from multilog_bpy.session import load_session
from multilog_bpy.transforms import invert_T


def _union(gray: np.ndarray, size: tuple) -> bool:
    classic = (*CLASSIC_FLAGS, cv2.CALIB_CB_ADAPTIVE_THRESH)
    if any(cv2.findChessboardCorners(gray, size, flags=f)[0] for f in classic):
        return True
    sb = (0, cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    if any(cv2.findChessboardCornersSB(gray, size, flags=f)[0] for f in sb):
        return True
    big = cv2.resize(gray, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
    return any(cv2.findChessboardCorners(big, size, flags=f)[0] for f in classic)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", type=Path)
    ap.add_argument("--union", action="store_true", help="also count what OpenCV's plain calls find together")
    ap.add_argument("--limit", type=int, default=0, help="first N board images only")
    args = ap.parse_args(argv)
    session = load_session(args.session)
    truth = read_calibration(args.session / "truth" / "calibration.json")
    poses = {}
    for line in (args.session / "truth" / "image_poses.jsonl").read_text().splitlines():
        d = json.loads(line)
        if "/board/" in d["image"]:
            poses[d["image"]] = np.array(d["T_mocap_marker"])
    b = session.board
    grid = b.corners_corner0_mm()
    size = (b.cols, b.rows)
    images = sorted(poses)[: args.limit or None]
    found = union = 0
    t_found, t_miss, errs, squares, missed = [], [], [], [], []
    for rel in images:
        cam = truth.cameras[rel.split("/")[1]]
        gray = read_gray(args.session / rel)
        t0 = time.process_time()
        c = detect_corners(gray, b.cols, b.rows)
        dt = time.process_time() - t0
        if args.union:
            union += _union(gray, size)
        if c is None:
            t_miss.append(dt)
            missed.append(rel)
            continue
        found += 1
        t_found.append(dt)
        T_cam_corner0 = invert_T(cam.T_mocap_cam) @ poses[rel] @ truth.T_marker_corner0
        uv, _ = cam.camera.project(grid @ T_cam_corner0[:3, :3].T + T_cam_corner0[:3, 3])
        errs.append(min(np.linalg.norm(c - uv, axis=1).mean(), np.linalg.norm(c[::-1] - uv, axis=1).mean()))
        g = uv.reshape(b.rows, b.cols, 2)
        squares.append(float(np.median(np.linalg.norm(np.diff(g, axis=1), axis=-1))))
    n = len(images)
    print(f"{n} board images of {args.session}: {found} boards found"
          + (f", {union} found by any of OpenCV's plain calls" if args.union else ""))
    print("not found:", " ".join(m.split("/", 1)[1] for m in missed) or "none")
    tf, tm = np.array(t_found), np.array(t_miss)
    print(f"CPU per image: {(tf.sum() + tm.sum()) / max(n, 1):.3f} s (found {tf.mean() if tf.size else 0:.3f} s, "
          f"not found {tm.mean() if tm.size else 0:.3f} s over {tm.size} images)")
    e, sq = np.array(errs), np.array(squares)
    if e.size:
        print(f"mean corner error against the truth: median {np.median(e):.3f} px, 90 % {np.quantile(e, 0.9):.3f} px, "
              f"worst {e.max():.3f} px")
        for lo, hi in ((0, 15), (15, 25), (25, 40), (40, 1e9)):
            m = (sq >= lo) & (sq < hi)
            if m.any():
                print(f"  squares {lo:.0f}-{hi:.0f} px: {m.sum()} boards, median {np.median(e[m]):.3f} px, "
                      f"worst {e[m].max():.3f} px")


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
