#!/usr/bin/env python3
"""The README's demo: the whole job on the bundled demo studio, through the ``multilog`` CLI.

    synth -> session check -> calibrate (joint, and the paper's method for comparison) -> evaluate
          -> tune -> annotate -> validate -> report -> scene (.blend)

Every step is the same call a user makes (``multilog_bpy.cli.main``); the demo stops at the first failure
with that step's exit status. Output goes under ``--out`` (default ``demo_out/<size>/``); a rerun reuses a
finished synthetic session and dataset (both are deterministic and resumable).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from multilog_bpy.cli import main as multilog  # noqa: E402


def step(title: str, argv: list[str]) -> None:
    print(f"\n=== {title}: multilog {' '.join(argv)}", flush=True)
    t0 = time.perf_counter()
    rc = multilog(argv)
    print(f"--- {title}: {'ok' if rc == 0 else f'FAILED (exit {rc})'} in {time.perf_counter() - t0:.1f} s",
          flush=True)
    if rc != 0:
        sys.exit(rc)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="output folder (default demo_out/<size>)")
    ap.add_argument("--size", default="demo", choices=["tiny", "demo", "full"], help="synthetic studio size")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = (args.out or REPO / "demo_out" / args.size).resolve()
    session = out / "session"
    cal_joint, cal_paper, cal_tuned = out / "calibration.json", out / "calibration_paper.json", out / "tuned.json"
    dataset, blend = out / "dataset", out / "scene.blend"
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if not (session / "session.toml").is_file():
        step("synthetic studio", ["synth", str(REPO / "scenes" / "demo_warehouse.toml"), "--out", str(session),
                                  "--size", args.size, "--seed", str(args.seed)])
    else:
        print(f"=== synthetic studio: reusing {session}")
    step("session check", ["session", "check", str(session)])
    # 3 folds for the held-out check (the default 10 re-solves the joint problem 22 times: minutes here)
    step("calibrate (joint)", ["calibrate", str(session), "--out", str(cal_joint), "--method", "joint",
                               "--heldout-folds", "3"])
    step("calibrate (paper)", ["calibrate", str(session), "--out", str(cal_paper), "--method", "paper"])
    step("evaluate (joint vs truth)", ["evaluate", str(session), str(cal_joint)])
    step("evaluate (paper vs truth)", ["evaluate", str(session), str(cal_paper)])
    step("tune (from joint)", ["tune", str(session), "--calibration", str(cal_joint), "--out", str(cal_tuned)])
    step("evaluate (tuned vs truth)", ["evaluate", str(session), str(cal_tuned)])
    step("annotate", ["annotate", str(session), "--calibration", str(cal_tuned), "--out", str(dataset)])
    step("validate", ["validate", str(dataset)])
    step("report", ["report", str(dataset), "--out", str(dataset / "report.html")])
    step("Blender scene", ["scene", str(session), "--calibration", str(cal_tuned), "--out", str(blend)])
    print(f"\nDemo finished in {time.perf_counter() - t0:.0f} s.")
    print(f"  session:      {session}")
    print(f"  calibration:  {cal_joint} (paper method: {cal_paper}; tuned: {cal_tuned})")
    print(f"  dataset:      {dataset} (BOP + COCO; stats in {dataset / 'stats.md'})")
    print(f"  report:       {dataset / 'report.html'}")
    print(f"  Blender file: {blend}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
