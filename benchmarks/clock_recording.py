"""Issue 13 goal, its clock half, on a calibration already made: every camera's clock error over the whole
recording (max over its images of |estimated - true instant|, as ``multilog evaluate`` takes it) with the
board's clocks alone (the calibration as given, e.g. ``multilog calibrate --no-recording-clock`` or a file
from before the recording step) and after the recording frames' evidence (``calib.session.
recording_clock_update``, calibrate's last step), each against its reported 1-sigma bound; per camera what
the recording gave; the step's CPU (it adds to calibrate's clock search). The step changes clocks only, so
the centre / rotation errors are the calibration's (printed; ``benchmarks/clock_joint.py`` compares them
with known clocks).

    python benchmarks/clock_recording.py SESSION CALIBRATION.json [--json FILE] [--out CAL.json]

SESSION must be a synthetic one (``SESSION/truth/calibration.json``) made by ``multilog synth`` (the flat
renderer of the other clock benchmarks draws no object in the recording frames).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

CLOCK_GOAL_S = 0.002


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session")
    ap.add_argument("calibration", help="the calibration with the board's clocks")
    ap.add_argument("--json", help="also write the per-camera figures to this JSON file")
    ap.add_argument("--out", help="also write the calibration after the recording step")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from multilog_bpy.calib.evaluate import evaluate_calibration
    from multilog_bpy.calib.session import recording_clock_update
    from multilog_bpy.calibration import read_calibration, write_calibration
    from multilog_bpy.mocap import load_session_trajectories
    from multilog_bpy.session import load_session

    session = load_session(args.session)
    truth = read_calibration(Path(args.session) / "truth" / "calibration.json")
    board = read_calibration(args.calibration)
    times = {c.name: [r.t_cam_s for r in session.images(c.name) if r.kind != "intrinsics"] for c in session.cameras}
    trajs = load_session_trajectories(session)
    t, c = time.perf_counter(), time.process_time()
    rec, entries = recording_clock_update(session, board, trajs)
    cpu, wall = time.process_time() - c, time.perf_counter() - t
    if args.out:
        write_calibration(args.out, rec)
    eb, er = evaluate_calibration(board, truth, times), evaluate_calibration(rec, truth, times)
    print(f"the recording's clock evidence: {cpu:.1f} s CPU, {wall:.1f} s wall (mocap read before)")
    print(f"{'camera':<7} {'mode':<9} {'board ms':>8} {'bound':>6} {'ratio':>5}  {'+rec ms':>7} {'bound':>6} "
          f"{'ratio':>5}  {'evidence':<15} {'used':>4} {'still':>5} {'rej':>3} {'noise px':>8} {'pass':>4}  "
          f"centre mm  rot deg")
    rows = {}
    for n in sorted(er["cameras"]):
        ck = rec[n].extra.get("clock") or {}
        b0 = (board[n].extra.get("clock") or {}).get("instant_uncertainty_max_s")
        b1 = ck.get("instant_uncertainty_max_s")
        e0, e1 = eb["cameras"][n]["clock_s"], er["cameras"][n]["clock_s"]
        r = ck.get("recording") or {}
        rows[n] = {"mode": ck.get("mode"), "board_s": e0, "board_bound_s": b0, "recording_s": e1,
                   "recording_bound_s": b1, "evidence_used": ck.get("evidence_used", "-"), "recording": r,
                   "center_mm": er["cameras"][n]["center_mm"], "rotation_deg": er["cameras"][n]["rotation_deg"]}

        def ms(x):
            return "-" if x is None else f"{x * 1e3:.3f}"

        def ratio(e, b):
            return "-" if not b else f"{e / b:.2f}"

        noise = r.get("shift_noise_px")
        print(f"{n:<7} {ck.get('mode', '-'):<9} {e0 * 1e3:>8.3f} {ms(b0):>6} {ratio(e0, b0):>5}  {e1 * 1e3:>7.3f} "
              f"{ms(b1):>6} {ratio(e1, b1):>5}  {rows[n]['evidence_used']:<15} {r.get('instances_used', '-'):>4} "
              f"{r.get('instances_still', '-'):>5} {r.get('instances_rejected', '-'):>3} "
              f"{'-' if noise is None else f'{noise:.3f}':>8} {r.get('passes', '-'):>4}  "
              f"{rows[n]['center_mm']:>9.3f} {rows[n]['rotation_deg']:>8.4f}")
    est = [n for n in rows if rows[n]["mode"] == "estimated"]
    for label, key in (("board's clocks", "board_s"), ("with the recording", "recording_s")):
        ok = sum(rows[n][key] <= CLOCK_GOAL_S for n in est)
        worst = max((rows[n][key] for n in est), default=float("nan"))
        print(f"{label}: clock error <= {CLOCK_GOAL_S * 1e3:.0f} ms over the recording: {ok} of {len(est)} "
              f"estimated cameras (worst {worst * 1e3:.2f} ms)")
    for n in sorted(entries):
        print(f"  {n}: {entries[n]['recording']['evidence']}; left out {entries[n]['recording']['instances_left_out']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"cpu_s": cpu, "cameras": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
