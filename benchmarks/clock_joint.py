"""Issue 13 goal: the joint calibration with estimated clocks is no worse than with the true clocks (centre
+0.2 mm, rotation +0.005 deg at most per camera).

The demo studio (``--size demo``: epoch clocks, offsets over +-10 s, drifts over +-50 ppm, the tracked
close-ups then a 620 s walk, the board waved, cam08 hardware-triggered), rendered by
``calib_synth_flat.FlatRenderer`` (the studio's boards, lens, noise, mocap errors and clocks, a grey room
instead of Cycles), all its cameras or ``--cameras``. Then
``calibrate_session(method="joint")`` up to four times on the same detections, ``clock="estimate"`` (no clock
in session.toml, as the demo) first:

- ``one-pass``: the clocks unknowns of one joint solve (``session.JOINT_CLOCK_PASSES = 1``; ``--no-one-pass``
  skips it);
- ``joint``: calibrate as it is (the second pass, linearised anew at the first one's clocks; then each
  estimated clock combined with its recording frames' evidence, ``session.recording_clock_update``);
- ``board``: the same solve before the recording's evidence (``recording_clock=False``: the board's clocks
  alone). Not a run of its own: ``joint`` is this solve followed by the recording step, timed apart;
- ``rotations``: the clocks as the board rotations estimate them (``joint_clock=False``; ``--no-before``
  skips it);
- ``known``: ``clock="fixed"``, every camera given its true clock.

Prints per camera the centre / rotation / clock errors against the truth and the differences (estimated -
known), the clock error against the reported 1-sigma bound, both readings of the goal (the worst per-camera
difference; the difference of the summary figures, median and worst over cameras) and the clock search's cost
(CPU of ``joint`` minus ``known``; a warm-up, calibrate's paper method, first pays the board detections and
Zhang's intrinsics, which every timed run then reuses).
``--json`` keeps the figures for a table over seeds. The flat renderer draws no tracked object in the
recording frames, so there the recording gives no evidence (``board`` = ``joint``); ``--session DIR`` takes a
session made by ``multilog synth`` instead (Cycles: the objects in the photos; ``DIR/truth`` its truth).

    python benchmarks/clock_joint.py [--size demo] [--cameras all] [--seed 0] [--out /tmp/clock_joint]
                                     [--reuse] [--session DIR] [--heldout-folds 0] [--dist-model auto]
                                     [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

GOAL_MM, GOAL_DEG = 0.2, 0.005
CLOCK_GOAL_S = 0.002


def main() -> int:
    from calib_synth_flat import flat_session, session_arguments

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cameras", default="all", help="comma-separated cameras of the rig, or all (the size's)")
    session_arguments(ap, "/tmp/clock_joint")
    ap.add_argument("--heldout-folds", type=int, default=0,
                    help="calibrate's held-out folds (0, the default here: every Zhang camera's K refined, untested)")
    ap.add_argument("--no-before", action="store_true",
                    help="skip the run with the clocks as the board rotations estimate them (calibrate's "
                         "joint_clock=False)")
    ap.add_argument("--no-one-pass", action="store_true",
                    help="skip the run with the joint solve's first pass only (session.JOINT_CLOCK_PASSES = 1)")
    ap.add_argument("--dist-model", default="auto",
                    help="calibrate's distortion model of the Zhang cameras (auto, calibrate's default: chosen by "
                         "leave-one-view-out error, most of the warm-up's CPU; or one of intrinsics.DIST_MODELS, "
                         "e.g. k1k2p1p2, the studio's lens: the same in every run, so the differences still hold)")
    ap.add_argument("--json", help="also write the per-camera figures of every run to this JSON file")
    ap.add_argument("--session", help="a session made by multilog synth (with truth/) instead of the flat one")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from multilog_bpy.calib import session as calib_session
    from multilog_bpy.calib.session import calibrate_session
    from multilog_bpy.calibration import read_calibration
    from multilog_bpy.session import load_session

    out = Path(args.session) if args.session else flat_session(
        args.out, args.size, args.seed, None if args.cameras == "all" else args.cameras.split(","), args.reuse)
    session = load_session(out)
    if args.cameras != "all":  # a reused session may have more cameras
        session = dataclasses.replace(session, cameras=tuple(c for c in session.cameras
                                                             if c.name in args.cameras.split(",")))
    truth = read_calibration(out / "truth" / "calibration.json")
    known = dataclasses.replace(session, cameras=tuple(dataclasses.replace(
        c, clock_offset_s=truth[c.name].clock_offset_s, clock_drift_ppm=truth[c.name].clock_drift_ppm,
        clock_ref_s=truth[c.name].clock_ref_s, clock_given=True) for c in session.cameras))
    times = {c.name: [r.t_cam_s for r in session.images(c.name) if r.kind != "intrinsics"]  # NaN: mocap_frame
             for c in session.cameras}
    board_times = {c.name: [r.t_cam_s for r in session.images(c.name, "board")] for c in session.cameras}
    # warm the board detection cache and Zhang's intrinsics (kept per process, session._zhang_once) so that no
    # timed run below pays them: the paper method does both and no joint solve
    t, c = time.perf_counter(), time.process_time()
    _, warm = calibrate_session(known, "paper", clock="fixed", dist_model=args.dist_model, progress=False)
    models = {n: r.get("intrinsics", {}).get("dist_model") for n, r in sorted(warm["cameras"].items())}
    print(f"warm-up (detections, Zhang's intrinsics; calibrate paper): {time.perf_counter() - t:.1f} s wall, "
          f"{time.process_time() - c:.1f} s CPU; distortion models ({args.dist_model}): "
          + ", ".join(f"{n} {m}" for n, m in models.items() if m))
    res, bound, cpu, sigma = {}, {}, {}, {}
    runs = (("one-pass", session, "estimate", True, 1), ("joint", session, "estimate", True, 2),
            ("rotations", session, "estimate", False, 1), ("known", known, "fixed", True, 2))
    runs = tuple(r for r in runs if not (r[0] == "rotations" and args.no_before)
                 and not (r[0] == "one-pass" and args.no_one_pass))
    for label, s, clock, joint_clock, passes in runs:
        calib_session.JOINT_CLOCK_PASSES = passes
        t, c = time.perf_counter(), time.process_time()
        calib, report = calibrate_session(s, "joint", clock=clock, heldout_folds=args.heldout_folds, progress=False,
                                          joint_clock=joint_clock, dist_model=args.dist_model,
                                          recording_clock=label != "joint")
        cpu[label] = time.process_time() - c
        if label == "joint":   # calibrate's last step, timed apart: the board's clocks first, as "board"
            _keep(res, bound, sigma, "board", calib, report, truth, times, board_times)
            calib, report = _recording_step(s, calib, report, cpu)
        _keep(res, bound, sigma, label, calib, report, truth, times, board_times)
        print(f"calibrate joint, clocks {label}: {time.perf_counter() - t:.1f} s wall, {cpu[label]:.1f} s CPU")
        if "clock_second_pass" in report and passes > 1:
            sp = report["clock_second_pass"]
            print(f"  second pass {'ran' if sp['ran'] else 'skipped'}: the first-order moves missed the re-sampled "
                  f"poses by up to {sp['max_miss_mm']:.4f} mm, {sp['max_miss_deg']:.5f} deg")
        for n, r in sorted(report["cameras"].items()):
            ck = r.get("clock", {})
            if label != "known":
                print(f"  {n}: clock {ck.get('mode')}: {ck.get('evidence', r.get('error', ''))}")
    k = res["known"]["cameras"]
    worst = {}
    labels = [r[0] for r in runs if r[0] != "known"] + (["board"] if "board" in res else [])
    for label in labels:
        e, eb = res[label]["cameras"], res[label + "/board"]["cameras"]
        print(f"\nclocks {label} (estimated - known; clock error over the recording / over the board views; "
              f"the 1-sigma bound over the recording)")
        print("(spread: the 1-sigma of the difference the clock's uncertainty alone gives, sqrt(sigma^2 - "
              "sigma_known^2) of the solve's centre / rotation)")
        print(f"{'camera':<8} {'centre mm':>9} {'known':>7} {'diff':>7} {'spread':>6}  {'rot deg':>8} {'known':>7} "
              f"{'diff':>8} {'spread':>6}  {'clock ms':>8} {'board':>7} {'bound':>7}")
        wm = wd = -float("inf")
        for n in sorted(set(e) & set(k)):
            dmm = e[n]["center_mm"] - k[n]["center_mm"]
            ddeg = e[n]["rotation_deg"] - k[n]["rotation_deg"]
            wm, wd = max(wm, dmm), max(wd, ddeg)
            b = bound[label].get(n)
            sp = [_spread(sigma[label].get(n, (None, None))[i], sigma["known"].get(n, (None, None))[i])
                  for i in (0, 1)]
            print(f"{n:<8} {e[n]['center_mm']:>9.3f} {k[n]['center_mm']:>7.3f} {dmm:>+7.3f} {sp[0]:>6.3f}  "
                  f"{e[n]['rotation_deg']:>8.4f} {k[n]['rotation_deg']:>7.4f} {ddeg:>+8.4f} {sp[1]:>6.4f}  "
                  f"{e[n]['clock_s'] * 1e3:>8.3f} {eb[n]['clock_s'] * 1e3:>7.3f} "
                  f"{'-' if b is None else f'{b * 1e3:.3f}':>7}")
        worst[label] = (wm, wd)
    for label in labels:
        n_ok = sum(e["clock_s"] <= CLOCK_GOAL_S for n, e in res[label]["cameras"].items() if bound[label].get(n))
        n_est = sum(1 for n in res[label]["cameras"] if bound[label].get(n))
        within = [res[label]["cameras"][n]["clock_s"] / b for n, b in bound[label].items() if b]
        print(f"{label:>9}: clock error <= {CLOCK_GOAL_S * 1e3:.0f} ms over the recording: {n_ok} of {n_est} "
              f"estimated cameras; error / 1-sigma bound {', '.join(f'{w:.2f}' for w in within) or '-'}")
    ks = res["known"]["summary"]
    for label in res:
        if "/" in label:
            continue
        sm, b = res[label]["summary"], res[label]["board"]
        print(f"{label:>9}: median centre {sm['median_center_mm']:.3f} mm, rotation {sm['median_rotation_deg']:.4f} "
              f"deg; worst {sm['max_center_mm']:.3f} mm, {sm['max_rotation_deg']:.4f} deg; board "
              f"{b['translation_mm']:.3f} mm, {b['rotation_deg']:.4f} deg; missing {res[label]['missing'] or 'none'}")
        if label != "known":
            d = {k: sm[k] - ks[k] for k in ("median_center_mm", "median_rotation_deg", "max_center_mm",
                                             "max_rotation_deg")}
            ok = max(d["median_center_mm"], d["max_center_mm"]) <= GOAL_MM and \
                max(d["median_rotation_deg"], d["max_rotation_deg"]) <= GOAL_DEG
            print(f"{'':>11}summary - known: median {d['median_center_mm']:+.3f} mm, {d['median_rotation_deg']:+.4f} "
                  f"deg; worst {d['max_center_mm']:+.3f} mm, {d['max_rotation_deg']:+.4f} deg: "
                  f"{'met' if ok else 'NOT met'}")
    for label, (wm, wd) in worst.items():
        ok = wm <= GOAL_MM and wd <= GOAL_DEG
        print(f"worst camera ({label} - known): centre {wm:+.3f} mm, rotation {wd:+.4f} deg (goal <= +{GOAL_MM} mm, "
              f"+{GOAL_DEG} deg): {'met' if ok else 'NOT met'}")
    _print_cost(runs, cpu)
    if args.json:
        Path(args.json).write_text(json.dumps({"seed": args.seed, "size": args.size, "cpu_s": cpu, "bound_s": bound,
                                               "sigma_model": sigma, "results": res}, indent=1, default=float))
    return 0


def _recording_step(session, calib, report, cpu):
    """calibrate's last step (``session.recording_clock_update``) on the board's calibration, timed apart into
    ``cpu['recording']`` (``cpu['board']`` the solve before it, ``cpu['joint']`` both); prints what each
    camera's recording gave."""
    from multilog_bpy.calib import session as calib_session

    cpu["board"] = cpu["joint"]
    c = time.process_time()
    calib, entries = calib_session.recording_clock_update(session, calib)
    cpu["recording"] = time.process_time() - c
    cpu["joint"] += cpu["recording"]
    print(f"  the recording's clock evidence: {cpu['recording']:.1f} s CPU")
    for n, ck in sorted(entries.items()):
        rc = ck["recording"]
        print(f"  {n}: {ck['evidence_used']}: {rc['evidence']}; passes {rc['passes']}; left out "
              f"{dict(rc['instances_left_out']) or 'none'}")
    return calib, {**report, "cameras": {n: {**r, "clock": entries.get(n, r.get("clock", {}))}
                                         for n, r in report["cameras"].items()}}


def _keep(res, bound, sigma, label, calib, report, truth, times, board_times) -> None:
    """One run's figures: its errors over the recording and over the board views, the reported instant bounds
    and the model sigmas."""
    from multilog_bpy.calib.evaluate import evaluate_calibration

    res[label] = evaluate_calibration(calib, truth, times)
    res[label + "/board"] = evaluate_calibration(calib, truth, board_times)
    bound[label] = {n: r.get("clock", {}).get("instant_uncertainty_max_s") for n, r in report["cameras"].items()}
    sigma[label] = {n: (r.get("sigma_center_model_mm"), r.get("sigma_rotation_model_deg"))
                    for n, r in report["cameras"].items()}


def _print_cost(runs, cpu) -> None:
    """The clock search's cost: calibrate CPU of ``joint`` (and ``one-pass``) minus ``known``, all after the
    warm-up (detections and Zhang cached in every timed run)."""
    if "joint" in cpu and "known" in cpu:
        print(f"clock search cost (calibrate CPU, clocks estimated - known, after the warm-up): "
              f"{cpu['joint'] - cpu['known']:+.1f} s" + (f"; the first pass alone {cpu['one-pass'] - cpu['known']:+.1f}"
                                                          " s" if "one-pass" in cpu else "")
              + (f"; of it the recording's evidence {cpu['recording']:.1f} s (the board's alone "
                 f"{cpu['board'] - cpu['known']:+.1f} s)" if "recording" in cpu else ""))


def _spread(s, s_known) -> float:
    """sqrt(s^2 - s_known^2) (NaN where either is missing; 0 where s is the smaller)."""
    if s is None or s_known is None:
        return float("nan")
    return max(s * s - s_known * s_known, 0.0) ** 0.5


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
