"""``multilog calibrate SESSION --out calibration.json [--method joint|paper] [--intrinsics auto|fixed|refine]
[--fixed-board] [--report FILE]``."""

from __future__ import annotations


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
    p.add_argument("--report", help="also write the full report (views, drops, reasons) as JSON")
    p.set_defaults(func=run)


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def format_report(report: dict) -> str:
    """The per-camera table and the board offset as text."""
    lines = [f"method: {report['method']}",
             f"{'camera':<12} {'status':<7} {'used':>5} {'drop':>5} {'RMS px':>8} {'sigma mm':>9} {'sigma deg':>10}"
             f"  K"]
    for name, c in sorted(report["cameras"].items()):
        if c.get("status") != "ok":
            lines.append(f"{name:<12} failed: {c.get('error', '')}")
            continue
        lines.append(f"{name:<12} {'ok':<7} {c.get('views_used', 0):>5} {c.get('views_dropped', 0):>5} "
                     f"{_f(c.get('rms_px'), '8.3f')} {_f(c.get('sigma_center_mm'), '9.3f')} "
                     f"{_f(c.get('sigma_rotation_deg'), '10.4f')}  "
                     f"{'refined' if c.get('intrinsics_refined') else 'fixed'}"
                     f" ({'zhang' if c.get('intrinsics', {}).get('source') == 'zhang' else 'file'})")
    b = report.get("board", {})
    if b.get("refined"):
        T = b["T_marker_corner0"]
        lines.append(f"board offset T_marker_corner0: moved {b['change_from_nominal_mm']:.2f} mm, "
                     f"{b['change_from_nominal_deg']:.3f} deg from the session's (1-sigma "
                     f"{_f(b.get('sigma_translation_mm'), '.3f')} mm, {_f(b.get('sigma_rotation_deg'), '.4f')} deg); "
                     f"t = ({T[0][3]:.2f}, {T[1][3]:.2f}, {T[2][3]:.2f}) mm")
    else:
        lines.append("board offset: kept as given in the session")
    for m in report.get("messages", []):
        lines.append(f"note: {m}")
    return "\n".join(lines)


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
                                      refine_board=not args.fixed_board, intrinsics=args.intrinsics)
    write_calibration(args.out, calib)
    if args.report:
        write_json(args.report, report)
    print(format_report(report))
    print(f"wrote {args.out}")
    failed = [n for n, c in report["cameras"].items() if c.get("status") != "ok"]
    return 1 if failed else 0
