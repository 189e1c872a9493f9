"""Issue 13 goal: the joint calibration with estimated clocks is no worse than with the true clocks (centre
+0.2 mm, rotation +0.005 deg at most per camera).

The demo studio (``--size demo``: epoch clocks, offsets over +-10 s, drifts over +-50 ppm, a 620 s take, the
board waved, cam08 hardware-triggered), rendered by ``calib_synth_flat.FlatRenderer`` (the studio's boards,
lens, noise, mocap errors and clocks, a grey room instead of Cycles), ``--cameras`` of its cameras. Then
``calibrate_session(method="joint")`` twice on the same detections: ``clock="estimate"`` (no clock in
session.toml, as the demo) and ``clock="fixed"`` with every camera given its true clock. Prints per camera the
centre / rotation / clock errors of both against the truth and the differences (estimated - known), and the
times (CPU beside wall: the machine may be shared).

    python benchmarks/clock_joint.py [--cameras cam01,cam03,cam05,cam08] [--seed 0] [--out /tmp/clock_joint]
                                     [--reuse] [--heldout-folds 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from pathlib import Path

GOAL_MM, GOAL_DEG = 0.2, 0.005


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cameras", default="cam01,cam03,cam05,cam08", help="comma-separated cameras of the rig")
    ap.add_argument("--size", default="demo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="/tmp/clock_joint")
    ap.add_argument("--reuse", action="store_true", help="keep an existing session in --out")
    ap.add_argument("--heldout-folds", type=int, default=0,
                    help="calibrate's held-out folds (0, the default here: every Zhang camera's K refined, untested)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from calib_synth_flat import FlatRenderer

    from multilog_bpy.calib.evaluate import evaluate_calibration
    from multilog_bpy.calib.session import calibrate_session
    from multilog_bpy.calibration import read_calibration
    from multilog_bpy.session import load_session
    from multilog_bpy.synth.spec import load_studio
    from multilog_bpy.synth.studio import generate

    out = Path(args.out)
    if not (args.reuse and (out / "session.toml").exists()):
        spec = load_studio(Path(__file__).resolve().parents[1] / "scenes" / "demo_warehouse.toml")
        sz = dataclasses.replace(spec.size(args.size), cameras=tuple(args.cameras.split(",")))
        spec = dataclasses.replace(spec, sizes={**spec.sizes, args.size: sz})
        t = time.perf_counter()
        generate(spec, out, size=args.size, seed=args.seed, renderer_factory=lambda scene, samples: FlatRenderer(),
                 overwrite=True, progress=False)
        print(f"generated {out} ({args.size}, cameras {args.cameras}) in {time.perf_counter() - t:.1f} s")
    session = load_session(out)
    truth = read_calibration(out / "truth" / "calibration.json")
    known = dataclasses.replace(session, cameras=tuple(dataclasses.replace(
        c, clock_offset_s=truth[c.name].clock_offset_s, clock_drift_ppm=truth[c.name].clock_drift_ppm,
        clock_ref_s=truth[c.name].clock_ref_s, clock_given=True) for c in session.cameras))
    times = {c.name: [r.t_cam_s for r in session.images(c.name) if r.kind != "intrinsics"]  # NaN: mocap_frame
             for c in session.cameras}
    res = {}
    for label, s, clock in (("estimated", session, "estimate"), ("known", known, "fixed")):
        t, c = time.perf_counter(), time.process_time()
        calib, report = calibrate_session(s, "joint", clock=clock, heldout_folds=args.heldout_folds, progress=False)
        res[label] = evaluate_calibration(calib, truth, times)
        print(f"calibrate joint, clocks {label}: {time.perf_counter() - t:.1f} s wall, "
              f"{time.process_time() - c:.1f} s CPU")
        for n, r in sorted(report["cameras"].items()):
            ck = r.get("clock", {})
            if label == "estimated":
                print(f"  {n}: clock {ck.get('mode')}: {ck.get('evidence', r.get('error', ''))}")
    e, k = res["estimated"]["cameras"], res["known"]["cameras"]
    print(f"\n{'camera':<8} {'centre mm est':>13} {'known':>7} {'diff':>7}  {'rot deg est':>11} {'known':>7} "
          f"{'diff':>8}  {'clock ms est':>12}")
    worst_mm = worst_deg = -float("inf")
    for n in sorted(set(e) & set(k)):
        dmm = e[n]["center_mm"] - k[n]["center_mm"]
        ddeg = e[n]["rotation_deg"] - k[n]["rotation_deg"]
        worst_mm, worst_deg = max(worst_mm, dmm), max(worst_deg, ddeg)
        print(f"{n:<8} {e[n]['center_mm']:>13.3f} {k[n]['center_mm']:>7.3f} {dmm:>+7.3f}  "
              f"{e[n]['rotation_deg']:>11.4f} {k[n]['rotation_deg']:>7.4f} {ddeg:>+8.4f}  "
              f"{e[n]['clock_s'] * 1e3:>12.3f}")
    for label in ("estimated", "known"):
        sm, b = res[label]["summary"], res[label]["board"]
        print(f"{label:>9}: median centre {sm['median_center_mm']:.3f} mm, rotation {sm['median_rotation_deg']:.4f} "
              f"deg; worst {sm['max_center_mm']:.3f} mm, {sm['max_rotation_deg']:.4f} deg; board "
              f"{b['translation_mm']:.3f} mm, {b['rotation_deg']:.4f} deg; missing {res[label]['missing'] or 'none'}")
    ok = worst_mm <= GOAL_MM and worst_deg <= GOAL_DEG
    print(f"worst (estimated - known): centre {worst_mm:+.3f} mm, rotation {worst_deg:+.4f} deg (goal <= "
          f"+{GOAL_MM} mm, +{GOAL_DEG} deg): {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
