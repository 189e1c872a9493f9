"""Calibration accuracy and 2-sigma coverage on the demo studio over many seeds, without rendering.

``python benchmarks/calib_coverage.py [--seeds 20] [--start 0] [--size demo] [--no-mocap-errors] [--planned]
[--captures N]``

Per seed: ``calib.simulate.simulate_studio`` (the demo studio's rig, board print, board captures along a walk
(``board.captures``), the mocap's realistic errors from ``scenes/demo_warehouse.toml``: per-capture bias,
outlier captures, averaged white noise; close-ups per camera; corner noise 0.07 px), Zhang intrinsics per
camera from its close-ups + board views, then the session pipeline on plain data: closed-form board offset
start, corner ordering, paper PnP, joint solve with K refined (close-ups as free views) and tracked-pose
errors estimated. Prints per seed the median / worst camera centre and rotation errors and the coverage
(true error within the reported 2-sigma), and over all seeds the issue's goals.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from multilog_bpy.calib.intrinsics import calibrate_intrinsics
from multilog_bpy.calib.joint import solve_joint
from multilog_bpy.calib.localize import orient_views, solve_paper
from multilog_bpy.calib.session import board_start
from multilog_bpy.calib.simulate import simulate_studio
from multilog_bpy.errors import CalibrationError
from multilog_bpy.synth.spec import load_studio
from multilog_bpy.transforms import pose_error

ROOT = Path(__file__).resolve().parents[1]


def run_seed(spec, size, seed, mocap_errors=True):
    st = simulate_studio(spec, size, seed, mocap_errors=mocap_errors)
    rig = st.rig
    g = rig.grid_corner0_mm
    cams, zstd = {}, {}
    for n, cam in rig.cameras.items():
        if len(rig.views[n]) < 3:
            continue
        res = calibrate_intrinsics([v.corners_px for v in rig.views[n]] + st.free_views[n], g, cam.size, name=n)
        cams[n], zstd[n] = res.camera, res.std_intrinsics
    T_start, prior, _ = board_start(cams, rig.views, g, rig.cols, rig.rows, rig.T_marker_corner0_nominal)
    oriented, init = {}, {}
    for n, cam in cams.items():
        try:
            oriented[n], _ = orient_views(cam, rig.views[n], T_start, g, rig.cols, rig.rows, name=n)
            init[n] = solve_paper(cam, oriented[n], T_start, g, name=n).T_mocap_cam
        except CalibrationError:
            oriented.pop(n, None)
    j = solve_joint({n: cams[n] for n in init}, oriented, init, T_start, g, refine_intrinsics=True,
                    free_views=st.free_views, board_prior=prior)
    rows = []
    for n, c in j.cameras.items():
        dt, dr = pose_error(c.T_mocap_cam, rig.T_mocap_cam[n])
        rows.append((n, float(dt), float(dr), c.sigma_center_mm, c.sigma_rotation_deg, len(c.views)))
    bt, br = pose_error(j.T_marker_corner0, rig.T_marker_corner0_true)
    return rows, (float(bt), float(br)), j, st


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--start", type=int, default=0, help="first seed")
    ap.add_argument("--size", default="demo")
    ap.add_argument("--no-mocap-errors", action="store_true")
    ap.add_argument("--planned", action="store_true", help="board captures planned per camera (the old mode)")
    ap.add_argument("--captures", type=int, default=0, help="board captures (default: the size's)")
    args = ap.parse_args(argv)
    spec = load_studio(ROOT / "scenes" / "demo_warehouse.toml")
    sz = spec.size(args.size)
    sz = dataclasses.replace(sz, board_walk=sz.board_walk and not args.planned,
                             board_captures=args.captures or sz.board_captures)
    spec = dataclasses.replace(spec, sizes=dict(spec.sizes, **{args.size: sz}))
    print(f"studio {spec.name}, size {args.size}, {sz.board_captures} captures "
          f"{'along a walk' if sz.board_walk else 'planned'}, mocap errors "
          f"{'off' if args.no_mocap_errors or not sz.mocap_capture_errors else 'on'}: "
          f"bias {spec.mocap.capture_bias_mm} mm / "
          f"{spec.mocap.capture_bias_deg} deg, {spec.mocap.outlier_captures} outliers")
    allr, cov_c, cov_r, meds, worsts = [], [], [], [], []
    for seed in range(args.start, args.start + args.seeds):
        t0 = time.perf_counter()
        rows, (bt, br), j, _ = run_seed(spec, args.size, seed, not args.no_mocap_errors)
        dts, drs = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
        inc = np.array([r[1] < 2 * r[3] for r in rows])
        inr = np.array([r[2] < 2 * r[4] for r in rows])
        cov_c += list(inc)
        cov_r += list(inr)
        allr += rows
        print(f"seed {seed:2d}: {len(rows)} cams, views {min(r[5] for r in rows)}-{max(r[5] for r in rows)}, "
              f"centre med {np.median(dts):.2f} worst {dts.max():.2f} mm, rot med {np.median(drs):.4f} worst "
              f"{drs.max():.4f} deg, board {bt:.2f} mm / {br:.3f} deg, pose sigma {j.pose_sigma_mm:.2f} mm / "
              f"{j.pose_sigma_deg:.3f} deg, 2-sigma coverage centre {inc.mean():.2f} rot {inr.mean():.2f} "
              f"({time.perf_counter() - t0:.1f} s)")
        meds.append((np.median(dts), np.median(drs)))
        worsts.append((dts.max(), drs.max()))
    meds, worsts = np.array(meds), np.array(worsts)
    print(f"\nover {args.seeds} seeds ({len(allr)} cameras):")
    print(f"  median camera centre {np.median([r[1] for r in allr]):.2f} mm (per-seed medians "
          f"{meds[:, 0].min():.2f}-{meds[:, 0].max():.2f}; goal <= 2), rotation {np.median([r[2] for r in allr]):.4f} "
          f"deg ({meds[:, 1].min():.4f}-{meds[:, 1].max():.4f}; goal <= 0.02)")
    print(f"  worst camera centre {worsts[:, 0].max():.2f} mm (per-seed worst median {np.median(worsts[:, 0]):.2f}; "
          f"goal <= 5), rotation {worsts[:, 1].max():.4f} deg (median {np.median(worsts[:, 1]):.4f}; goal <= 0.05)")
    print(f"  2-sigma coverage: centre {np.mean(cov_c):.3f}, rotation {np.mean(cov_r):.3f}, both "
          f"{np.mean(np.array(cov_c) & np.array(cov_r)):.3f} (goal >= 0.90)")


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
