"""``multilog evaluate SESSION calibration.json [--json]``: errors against the session's truth/."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="compare a calibration with a synthetic session's truth/")
    p.add_argument("session", help="session folder with truth/calibration.json")
    p.add_argument("calibration", help="calibration JSON to evaluate")
    p.add_argument("--json", action="store_true", help="print the errors as JSON")
    p.set_defaults(func=run)


def format_evaluation(ev: dict) -> str:
    lines = [f"{'camera':<12} {'centre mm':>10} {'rot deg':>9} {'f px':>8} {'c px':>8} {'clock s':>9} "
             f"{'bound s':>9}"]
    for n, c in sorted(ev["cameras"].items()):
        b = c.get("clock_bound_s")
        lines.append(f"{n:<12} {c['center_mm']:>10.3f} {c['rotation_deg']:>9.4f} {c['f_px']:>8.3f} "
                     f"{c['c_px']:>8.3f} {c['clock_s']:>9.4f} {'-' if b is None else f'{b:.4f}':>9}")
    s = ev.get("summary")
    if s:
        lines.append(f"median centre {s['median_center_mm']:.3f} mm, rotation {s['median_rotation_deg']:.4f} deg; "
                     f"worst {s['max_center_mm']:.3f} mm, {s['max_rotation_deg']:.4f} deg")
    lines.append("clock s: the largest |estimated - true| instant over the camera's images; bound s: what calibrate "
                 "said it may be (1-sigma, or the drift's bound where the board could not pin the drift)")
    b = ev["board"]
    lines.append(f"board offset error: {b['translation_mm']:.3f} mm, {b['rotation_deg']:.4f} deg")
    for n in ev.get("missing", []):
        lines.append(f"missing from the calibration: {n}")
    return "\n".join(lines)


def run(args) -> int:
    from ..calib.evaluate import evaluate_session
    from ..fileio import dumps_json

    ev = evaluate_session(args.session, args.calibration)
    print(dumps_json(ev), end="") if args.json else print(format_evaluation(ev))
    return 0
