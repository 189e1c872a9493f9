"""``multilog calibrate SESSION --out calibration.json [--method joint|paper] [--intrinsics auto|fixed|refine]
[--clock estimate|fixed] [--no-recording-clock] [--fixed-board] [--report FILE] [--no-cache] [--cache-dir DIR]``."""

from __future__ import annotations

from ..calib.detection_cache import add_cache_arguments, cache_from_arguments


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="localize every camera in the mocap frame (and the board offset)")
    p.add_argument("session", help="session folder (with session.toml)")
    p.add_argument("--out", required=True, help="calibration JSON to write")
    p.add_argument("--method", choices=("joint", "paper"), default="joint",
                   help="joint: all cameras + board offset by robust least squares (default); paper: one PnP "
                        "per camera with the board offset as given")
    p.add_argument("--detector", choices=("auto", "classic", "sb"), default="auto", help="board corner detector")
    p.add_argument("--fixed-board", action="store_true", help="joint: keep the session's board offset")
    p.add_argument("--intrinsics", choices=("auto", "fixed", "refine"), default="auto",
                   help="joint: refine K and distortion of the cameras calibrated here by Zhang and keep those "
                        "from intrinsics files (auto, default), keep all (fixed), or refine all (refine)")
    p.add_argument("--pose-noise", default="estimate", metavar="estimate|exact|MM,DEG",
                   help="joint: tracked-pose errors per capture, their noise estimated from the residuals "
                        "(estimate, default), given per axis for the mocap system (e.g. 0.3,0.05), or none (exact)")
    p.add_argument("--pose-side", choices=("auto", "marker", "mocap"), default=None,
                   help="joint: the frame of the tracked-pose errors: the tracked body's (marker: a mocap rigid "
                        "body), the tracking system's (mocap: a robot flange playing the mocap frame on a hand-eye "
                        "set) or chosen by held-out error (auto); default: session.toml's [mocap] pose_error_side "
                        "(default auto)")
    p.add_argument("--heldout-folds", type=int, default=10, metavar="N",
                   help="joint: folds of the held-out (views left out) error; 0: none, and --intrinsics auto then "
                        "refines the Zhang cameras untested (default 10)")
    p.add_argument("--dist-model", default="auto", choices=("auto", "k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"),
                   help="distortion model of the cameras calibrated here by Zhang: auto (default, by leave-one-"
                        "view-out error) or forced")
    p.add_argument("--clock", choices=("estimate", "fixed"), default="estimate",
                   help="every camera's clock offset and drift from its board views (estimate, default; a camera "
                        "whose clock cannot be established is left out with the reason) or the session's values "
                        "(fixed); hardware-triggered cameras (mocap_frame) need neither")
    p.add_argument("--no-recording-clock", action="store_true",
                   help="joint, clocks estimated: keep the board's clocks (by default each is combined with its "
                        "recording frames' evidence: moving tracked bodies' outline shifts in the photos against "
                        "their image velocities; docs/calibration.md)")
    p.add_argument("--report", help="also write the full report (views, drops, reasons) as JSON")
    add_cache_arguments(p)
    p.set_defaults(func=run)


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def _k_note(c: dict) -> str:
    """The held-out test of a refined-K candidate and the K change in prior sigmas, as text."""
    out = ""
    d = c.get("intrinsics_decision")
    if d:
        out += (f" [held-out {d['held_out_fixed_px']:.3f} fixed / {d['held_out_refined_px']:.3f} refined, gain "
                f"{d['gain_px']:.3f} +- {_f(d.get('gain_se_px'), '.3f')} px]")
    ch = c.get("K_change_sigma_zhang")
    if ch and c.get("intrinsics_refined"):
        out += " dK/sigma " + " ".join(f"{k} {v:+.1f}" for k, v in ch.items())
    return out


def format_report(report: dict) -> str:
    """The per-camera table and the board offset as text."""
    lines = [f"method: {report['method']}",
             f"{'camera':<12} {'status':<7} {'used':>5} {'drop':>5} {'RMS px':>8} {'meas px':>8} {'held px':>8} "
             f"{'sigma mm':>9} {'sigma deg':>10}  K"]
    for name, c in sorted(report["cameras"].items()):
        if c.get("status") != "ok":
            lines.append(f"{name:<12} failed: {c.get('error', '')}")
            continue
        lines.append(f"{name:<12} {'ok':<7} {c.get('views_used', 0):>5} {c.get('views_dropped', 0):>5} "
                     f"{_f(c.get('rms_px'), '8.3f')} {_f(c.get('fit_rms_measured_poses_px'), '8.3f')} "
                     f"{_f(c.get('held_out_rms_px'), '8.3f')} {_f(c.get('sigma_center_mm'), '9.3f')} "
                     f"{_f(c.get('sigma_rotation_deg'), '10.4f')}  "
                     f"{'refined' if c.get('intrinsics_refined') else 'fixed'}"
                     f" ({'zhang' if c.get('intrinsics', {}).get('source') == 'zhang' else 'file'})"
                     + _k_note(c) + ("  FLAGGED: held-out far above the fit" if c.get("held_out_flagged") else ""))
    lines.append(f"{'camera':<12} clock: offset s, drift ppm (1-sigma), evidence")
    for name, c in sorted(report["cameras"].items()):
        k = c.get("clock")
        if k:
            drift_sig = (f"+-{k['sigma_drift_ppm']:.1f} ppm" if k.get("sigma_drift_ppm") is not None
                         else "drift not estimated")
            sig = (f" (+-{_f(k.get('sigma_offset_s'), '.4f')} s, {drift_sig})" if k["mode"] == "estimated" else "")
            within = (f"; its images' instants within +-{k['instant_uncertainty_max_s'] * 1e3:.1f} ms"
                      if k.get("instant_uncertainty_max_s") is not None else "")
            used = f" [{k['evidence_used']}]" if k.get("evidence_used") else ""
            lines.append(f"{name:<12} {k['mode']:<9} {k['offset_s']:+.4f} s, {k['drift_ppm']:+.1f} ppm{sig}{used}: "
                         f"{k['evidence']}{within}")
    b = report.get("board", {})
    if b.get("refined"):
        T = b["T_marker_corner0"]
        lines.append(f"board offset T_marker_corner0: moved {b['change_from_nominal_mm']:.2f} mm, "
                     f"{b['change_from_nominal_deg']:.3f} deg from the session's (1-sigma "
                     f"{_f(b.get('sigma_translation_mm'), '.3f')} mm, {_f(b.get('sigma_rotation_deg'), '.4f')} deg); "
                     f"t = ({T[0][3]:.2f}, {T[1][3]:.2f}, {T[2][3]:.2f}) mm")
    else:
        lines.append("board offset: kept as given in the session")
    pn = report.get("pose_noise")
    if pn and pn.get("captures"):
        lines.append(f"tracked-pose noise ({pn['mode']}, {pn.get('side') or 'marker'} frame, {pn['captures']} "
                     f"captures): "
                     f"{_f(pn.get('sigma_mm'), '.3f')} mm, {_f(pn.get('sigma_deg'), '.4f')} deg per axis; "
                     f"corner noise {_f(pn.get('corner_sigma_px'), '.3f')} px")
    if pn and pn.get("choice"):
        lines.append(pn["choice"]["reason"])
    lines.append("RMS px: fit with the tracked-pose corrections; meas px: at the poses as measured; held px: each "
                 "view predicted by a solve without it; sigma: the model's, or the jackknife over the board "
                 "captures (each left out in turn) where that is significantly larger")
    if pn and pn.get("mode") in ("estimated", "given") and pn.get("captures"):
        lines.append("meas px is not what the pose-noise model minimises (it fits the board poses within their "
                     "noise, not the pixels at the measured poses): a K-fixed solve with the poses exact has the "
                     "lower meas px by construction; compare the two by held px")
    for m in report.get("messages", []):
        lines.append(f"note: {m}")
    return "\n".join(lines)


def parse_pose_noise(text: str):
    """'estimate' -> 'estimate', 'exact' -> None, 'MM,DEG' -> (mm, deg); InputError otherwise."""
    from ..errors import InputError

    if text in ("estimate", "exact"):
        return None if text == "exact" else text
    try:
        mm, deg = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--pose-noise must be estimate, exact or MM,DEG, got {text!r}") from None
    if not (mm > 0 and deg > 0):
        raise InputError(f"--pose-noise MM,DEG must both be > 0, got {text!r}")
    return mm, deg


def run(args) -> int:
    from ..calib.session import calibrate_session
    from ..calibration import write_calibration
    from ..dataset.outdir import require_writable
    from ..fileio import write_json
    from ..session_rules import require_valid_session

    require_writable(args.out, what="calibration file")        # before the solve, not after it
    if args.report:
        require_writable(args.report, what="report file")
    session = require_valid_session(args.session, "calibrate")
    calib, report = calibrate_session(session, args.method, detector=args.detector,
                                      refine_board=not args.fixed_board, intrinsics=args.intrinsics,
                                      pose_noise=parse_pose_noise(args.pose_noise),
                                      heldout_folds=max(0, args.heldout_folds), dist_model=args.dist_model,
                                      clock=args.clock, cache=(cache := cache_from_arguments(args)),
                                      pose_side=args.pose_side, recording_clock=not args.no_recording_clock)
    write_calibration(args.out, calib)
    if args.report:
        write_json(args.report, report)
    print(format_report(report))
    print(cache.summary())
    print(f"wrote {args.out}")
    failed = [n for n, c in report["cameras"].items() if c.get("status") != "ok"]
    return 1 if failed else 0
