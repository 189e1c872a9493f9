#!/usr/bin/env python3
"""The README's demo: the whole job on the bundled demo studio, through the ``multilog`` CLI.

    synth -> session check -> calibrate (joint, and the paper's method for comparison) -> evaluate
          -> tune -> annotate -> validate -> report -> scene (.blend)

Every step is the same call a user makes (``multilog_bpy.cli.main``); the demo stops at the first failure
with that step's exit status. Output goes under ``--out`` (default ``demo_out/<size>/``); a rerun reuses a
finished synthetic session and dataset (both are deterministic and resumable).

``--raw-export``: the studio's session is first written as a raw export (``synth/raw_export.py``: a video
for the first camera, JPEGs with epoch times in their names for the others, the Motive CSV, one model in
metres, no session.toml), and ``session init`` makes the session the rest runs on, with no hand-written
file: the board body and clock offsets are found from the mocap and the photos, the square size is given
as a person measures it (``--square-mm``). The steps against the truth (``evaluate``) and the paper's
calibration method (it needs the nominal board offset) are left out: the export carries neither. It costs
the export (JPEG and H.264 encoding) and session init's board detection on top of the plain demo.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from multilog_bpy.cli import main as multilog  # noqa: E402


def cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its children that have ended."""
    import resource

    return sum(getattr(resource.getrusage(w), f) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
               for f in ("ru_utime", "ru_stime"))


def step(title: str, argv: list[str]) -> None:
    print(f"\n=== {title}: multilog {' '.join(argv)}", flush=True)
    t0, c0 = time.perf_counter(), cpu_s()
    rc = multilog(argv)
    print(f"--- {title}: {'ok' if rc == 0 else f'FAILED (exit {rc})'} in {time.perf_counter() - t0:.1f} s "
          f"(CPU {cpu_s() - c0:.1f} s)", flush=True)
    if rc != 0:
        sys.exit(rc)


def _from_raw_export(session: Path, out: Path) -> Path:
    """``session`` written as a raw export under ``out/raw_export`` and back through ``session init``
    (``out/from_raw/session``, beside the steps' outputs); both reused when there. Returns the new session folder."""
    from multilog_bpy.synth.raw_export import raw_export

    raw, init = out / "raw_export", out / "from_raw" / "session"
    if not raw.is_dir():
        print(f"\n=== raw export: {session} -> {raw}", flush=True)
        t0 = time.perf_counter()
        first = sorted(p.name for p in (session / "cameras").iterdir())[0]
        raw_export(session, raw, video_cameras=(first,))
        print(f"--- raw export: ok in {time.perf_counter() - t0:.1f} s", flush=True)
    if not (init / "session.toml").is_file():
        # the square size as a person measures it on the print: session init's own estimate (a check line)
        # is only as good as each camera's Zhang focal length, a few % on the tiny studio's small boards
        from multilog_bpy.session import load_session

        square = load_session(session).board.square_mm
        step("session init", ["session", "init", str(init), "--from", str(raw), "--square-mm", f"{square:g}"])
    return init


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="output folder (default demo_out/<size>)")
    ap.add_argument("--size", default="quick", choices=["tiny", "quick", "demo", "full"],
                    help="synthetic studio size (default quick: the README's make demo; demo: all 8 cameras)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--raw-export", action="store_true",
                    help="go through a raw export and session init (no truth: evaluate is left out)")
    args = ap.parse_args(argv)
    out = (args.out or REPO / "demo_out" / args.size).resolve()
    session = out / "session"
    res = out / "from_raw" if args.raw_export else out      # what the steps write
    cal_joint, cal_paper, cal_tuned = res / "calibration.json", res / "calibration_paper.json", res / "tuned.json"
    dataset, blend = res / "dataset", res / "scene.blend"
    t0, c0 = time.perf_counter(), cpu_s()
    res.mkdir(parents=True, exist_ok=True)
    if not (session / "session.toml").is_file():
        step("synthetic studio", ["synth", str(REPO / "scenes" / "demo_warehouse.toml"), "--out", str(session),
                                  "--size", args.size, "--seed", str(args.seed)])
    else:
        print(f"=== synthetic studio: reusing {session}")
    truth = True
    if args.raw_export:
        session, truth = _from_raw_export(session, out), False
    step("session check", ["session", "check", str(session)])
    # 3 folds for the held-out check (the default 10 re-solves the joint problem 22 times: minutes here)
    step("calibrate (joint)", ["calibrate", str(session), "--out", str(cal_joint), "--method", "joint",
                               "--heldout-folds", "3"])
    if truth:  # the paper's method needs the nominal board offset, which a raw export does not carry
        step("calibrate (paper)", ["calibrate", str(session), "--out", str(cal_paper), "--method", "paper"])
        step("evaluate (joint vs truth)", ["evaluate", str(session), str(cal_joint)])
        step("evaluate (paper vs truth)", ["evaluate", str(session), str(cal_paper)])
    # the contour method on the photos themselves (no hand work; issue 14): seconds, two cameras at a time
    step("tune (from joint, photos)", ["tune", str(session), "--calibration", str(cal_joint), "--out", str(cal_tuned),
                                       "--method", "contour", "--evidence", "photos", "--workers", "2"])
    if truth:
        step("evaluate (tuned vs truth)", ["evaluate", str(session), str(cal_tuned)])
    step("annotate", ["annotate", str(session), "--calibration", str(cal_tuned), "--out", str(dataset)])
    step("validate", ["validate", str(dataset)])
    step("report", ["report", str(dataset), "--out", str(dataset / "report.html")])
    step("Blender scene", ["scene", str(session), "--calibration", str(cal_tuned), "--out", str(blend)])
    print(f"\nDemo finished in {time.perf_counter() - t0:.0f} s (CPU {cpu_s() - c0:.0f} s).")
    print(f"  session:      {session}")
    print(f"  calibration:  {cal_joint} (paper method: {cal_paper}; tuned: {cal_tuned})")
    print(f"  dataset:      {dataset} (BOP + COCO; stats in {dataset / 'stats.md'})")
    print(f"  report:       {dataset / 'report.html'}")
    print(f"  Blender file: {blend}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
