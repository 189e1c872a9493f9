"""Calibration accuracy and 2-sigma coverage on the demo studio over many seeds, without rendering.

``python benchmarks/calib_coverage.py [--seeds 20] [--start 0] [--size demo] [--no-mocap-errors] [--planned]
[--captures N] [--calibrate [--folds 10]]``

Per seed: ``calib.simulate.simulate_studio`` (the demo studio's rig, board print, board captures along a walk
(``board.captures``), the mocap's realistic errors from ``scenes/demo_warehouse.toml``: per-capture bias,
outlier captures, averaged white noise; close-ups per camera, tracked board captures where the size's
``intrinsics_tracked`` says (``--untracked-closeups``: ``intrinsics/`` images without a mocap pose); corner
noise 0.07 px), Zhang intrinsics per camera from its close-ups + board views, then the session pipeline on
plain data: closed-form board offset start, corner ordering, paper PnP, joint solve with K refined (untracked
close-ups as free views) and tracked-pose errors estimated.

With ``--calibrate``, what ``calibrate`` (joint, its defaults) reports instead: Zhang with the distortion model
chosen by leave-one-view-out error, the tracked-pose model and each camera's K refinement chosen by held-out
error over ``--folds`` folds (the session's ``_joint_models``: ``heldout.choose_pose_model``), and the reported
sigma the model's, or the leave-one-capture-out jackknife where it is significantly larger
(``session._honest_sigma``); the clocks are exact here. Without it the sigma is the model's.

Prints per seed the median / worst camera centre and rotation errors and the coverage (true error within the
reported 2-sigma), and over all seeds the issue's goals.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from multilog_bpy.calib.heldout import FOLDS
from multilog_bpy.calib.intrinsics import calibrate_intrinsics
from multilog_bpy.calib.joint import solve_joint
from multilog_bpy.calib.localize import orient_views, solve_paper
from multilog_bpy.calib.session import _honest_sigma, _joint_models, _k_prior, board_start
from multilog_bpy.calib.simulate import simulate_studio
from multilog_bpy.errors import CalibrationError
from multilog_bpy.synth.spec import load_studio
from multilog_bpy.transforms import pose_error

ROOT = Path(__file__).resolve().parents[1]


def _zhang(st, dist_model):
    """Zhang per camera with >= 3 board views, from its board views + untracked close-ups: (cameras, std)."""
    rig, cams, zstd = st.rig, {}, {}
    for n, cam in rig.cameras.items():
        if len(rig.views[n]) >= 3:
            res = calibrate_intrinsics([v.corners_px for v in rig.views[n]] + st.free_views[n], rig.grid_corner0_mm,
                                       cam.size, name=n, dist_model=dist_model)
            cams[n], zstd[n] = res.camera, res.std_intrinsics
    return cams, zstd


def _solve(st, dist_model, calibrate: bool, folds: int):
    """The session pipeline on ``st`` with Zhang's ``dist_model``: (JointResult, note)."""
    rig = st.rig
    g = rig.grid_corner0_mm
    cams, zstd = _zhang(st, dist_model)
    T_start, prior, _ = board_start(cams, rig.views, g, rig.cols, rig.rows, rig.T_marker_corner0_nominal)
    oriented, init = {}, {}
    for n, cam in cams.items():
        try:
            oriented[n], _ = orient_views(cam, rig.views[n], T_start, g, rig.cols, rig.rows, name=n)
            init[n] = solve_paper(cam, oriented[n], T_start, g, name=n).T_mocap_cam
        except CalibrationError:
            oriented.pop(n, None)
    cams = {n: cams[n] for n in init}
    if not calibrate:
        return solve_joint(cams, oriented, init, T_start, g, refine_intrinsics=True, free_views=st.free_views,
                           board_prior=prior), ""
    # as calibrate_session's joint branch, every camera a Zhang candidate
    kw = dict(refine_board=True, free_views=st.free_views, board_prior=prior, pose_noise="estimate",
              intrinsics_prior={n: _k_prior(zstd[n], bool(st.free_views[n])) for n in cams},
              intrinsics_sigma={n: _k_prior(zstd[n], False) for n in cams}, clocks=None, pose_side="auto")
    j, _, decisions, choice = _joint_models(cams, oriented, init, T_start, g, set(cams), "auto", folds, kw)
    refined = sum(bool(n in decisions and decisions[n].refined) for n in cams)
    side = (f"{choice.side} side, score gain of the mocap side {choice.side_gain:+.2f} +- {choice.side_gain_se:.2f} "
            "nats per view")
    return j, f"pose model {choice.chosen} ({side}), K refined {refined}/{len(cams)}"


def run_seed(spec, size, seed, mocap_errors=True, *, calibrate=False, folds=FOLDS):
    """One seed: {mode: (rows, (board error mm, deg), JointResult, note)} for 'solve_joint' (K refined, pose noise
    estimated, Zhang's 5 coefficients) and with ``calibrate`` also 'calibrate' (module docstring); rows are
    (camera, centre error mm, rotation error deg, reported 1-sigma mm, deg, views)."""
    st = simulate_studio(spec, size, seed, mocap_errors=mocap_errors)
    out = {}
    for mode, dist_model in (("solve_joint", None), ("calibrate", "auto"))[:2 if calibrate else 1]:
        j, note = _solve(st, dist_model, mode == "calibrate", folds)
        rows = []
        for n, c in j.cameras.items():
            dt, dr = pose_error(c.T_mocap_cam, st.rig.T_mocap_cam[n])
            sig = ({"sigma_center_mm": c.sigma_center_mm, "sigma_rotation_deg": c.sigma_rotation_deg}
                   if mode == "solve_joint" else
                   _honest_sigma(c.sigma_center_mm, c.sigma_rotation_deg, c.jack_center_mm, c.jack_rotation_deg,
                                 len(c.views), "center", c.consider_center_mm, c.consider_rotation_deg))
            rows.append((n, float(dt), float(dr), sig["sigma_center_mm"], sig["sigma_rotation_deg"], len(c.views)))
        bt, br = pose_error(j.T_marker_corner0, st.rig.T_marker_corner0_true)
        out[mode] = (rows, (float(bt), float(br)), j, note)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--start", type=int, default=0, help="first seed")
    ap.add_argument("--size", default="demo")
    ap.add_argument("--no-mocap-errors", action="store_true")
    ap.add_argument("--planned", action="store_true", help="board captures planned per camera (the old mode)")
    ap.add_argument("--captures", type=int, default=0, help="board captures (default: the size's)")
    ap.add_argument("--untracked-closeups", action="store_true",
                    help="the close-ups without mocap poses (intrinsics/ images), whatever the size says")
    ap.add_argument("--calibrate", action="store_true",
                    help="also what calibrate reports: its pose-model and K choices, the jackknife in the sigma")
    ap.add_argument("--folds", type=int, default=FOLDS, help="held-out folds with --calibrate (calibrate's default)")
    args = ap.parse_args(argv)
    spec = load_studio(ROOT / "scenes" / "demo_warehouse.toml")
    sz = spec.size(args.size)
    sz = dataclasses.replace(sz, board_walk=sz.board_walk and not args.planned,
                             board_captures=args.captures or sz.board_captures,
                             intrinsics_tracked=sz.intrinsics_tracked and not args.untracked_closeups)
    spec = dataclasses.replace(spec, sizes=dict(spec.sizes, **{args.size: sz}))
    print(f"studio {spec.name}, size {args.size}, {sz.board_captures} captures "
          f"{'along a walk' if sz.board_walk else 'planned'}, mocap errors "
          f"{'off' if args.no_mocap_errors or not sz.mocap_capture_errors else 'on'}: "
          f"bias {spec.mocap.capture_bias_mm} mm / "
          f"{spec.mocap.capture_bias_deg} deg, {spec.mocap.outlier_captures} outliers; {sz.intrinsics_views} close-ups "
          f"per camera {'tracked' if sz.intrinsics_tracked else 'untracked'}"
          f"{f'; calibrate with {args.folds} held-out folds' if args.calibrate else ''}")
    acc: dict = {}
    for seed in range(args.start, args.start + args.seeds):
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_seed(spec, args.size, seed, not args.no_mocap_errors, calibrate=args.calibrate, folds=args.folds)
        for mode, (rows, (bt, br), j, note) in res.items():
            a = acc.setdefault(mode, {"rows": [], "med": [], "worst": []})
            dts, drs = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
            inc, inr = np.array([r[1] < 2 * r[3] for r in rows]), np.array([r[2] < 2 * r[4] for r in rows])
            a["rows"] += rows
            a["med"].append((np.median(dts), np.median(drs)))
            a["worst"].append((dts.max(), drs.max()))
            print(f"seed {seed:2d}{' ' + mode if args.calibrate else ''}: {len(rows)} cams, views "
                  f"{min(r[5] for r in rows)}-{max(r[5] for r in rows)}, centre med {np.median(dts):.2f} worst "
                  f"{dts.max():.2f} mm, rot med {np.median(drs):.4f} worst {drs.max():.4f} deg, board {bt:.2f} mm / "
                  f"{br:.3f} deg, pose sigma {j.pose_sigma_mm:.2f} mm / {j.pose_sigma_deg:.3f} deg, 2-sigma coverage "
                  f"centre {inc.mean():.2f} rot {inr.mean():.2f}{', ' + note if note else ''}")
        print(f"  ({time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU)")
    for mode, a in acc.items():
        _summary(f"{mode}, " if args.calibrate else "", args.seeds, a)


def _summary(label: str, seeds: int, a: dict) -> None:
    rows, meds, worsts = a["rows"], np.array(a["med"]), np.array(a["worst"])
    cov_c = np.array([r[1] < 2 * r[3] for r in rows])
    cov_r = np.array([r[2] < 2 * r[4] for r in rows])
    print(f"\n{label}over {seeds} seeds ({len(rows)} cameras):")
    print(f"  median camera centre {np.median([r[1] for r in rows]):.2f} mm (per-seed medians "
          f"{meds[:, 0].min():.2f}-{meds[:, 0].max():.2f}; goal <= 2), rotation {np.median([r[2] for r in rows]):.4f} "
          f"deg ({meds[:, 1].min():.4f}-{meds[:, 1].max():.4f}; goal <= 0.02)")
    print(f"  worst camera centre {worsts[:, 0].max():.2f} mm (per-seed worst median {np.median(worsts[:, 0]):.2f}; "
          f"goal <= 5), rotation {worsts[:, 1].max():.4f} deg (median {np.median(worsts[:, 1]):.4f}; goal <= 0.05)")
    print(f"  2-sigma coverage: centre {cov_c.mean():.3f}, rotation {cov_r.mean():.3f}, both "
          f"{(cov_c & cov_r).mean():.3f} (goal >= 0.90)")


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
