"""``multilog tune SESSION --calibration calibration.json --out tuned.json [--method optimize|grid]``."""

from __future__ import annotations

from ..choices import TUNE_EVIDENCE, TUNE_METHOD


def register(sub) -> None:
    p = sub.add_parser("tune", help="tune camera poses and clock offsets against hand masks or the photos",
                       description="Match the objects' projected silhouettes at their mocap poses with each "
                                   "camera's hand-drawn masks (masks/<camera>/<image stem>__<object>.png) or "
                                   "with its recording frames' edges, and correct the camera's pose and clock "
                                   "offset. Prints per camera the masks' mean IoU and the contour-to-edge "
                                   "distance before -> after on the fit and the held-out images, and the "
                                   "correction.")
    p.add_argument("session", help="session folder (with session.toml)")
    p.add_argument("--calibration", required=True, help="input calibration JSON (multilog calibrate)")
    p.add_argument("--out", required=True, help="tuned calibration JSON to write")
    p.add_argument("--method", choices=TUNE_METHOD.values, default=TUNE_METHOD.default,
                   help=TUNE_METHOD.help() + " (grid: offsets around the initial pose, accepted above --threshold)")
    p.add_argument("--evidence", choices=TUNE_EVIDENCE.values, default=TUNE_EVIDENCE.default,
                   help=TUNE_EVIDENCE.help() + " (photos and both need --method contour)")
    p.add_argument("--fg-weight", type=float, default=0.0, metavar="W",
                   help="contour method, photo evidence: weight of the foreground-boundary term (default 0)")
    p.add_argument("--workers", type=int, default=1,
                   help="cameras tuned at once in local processes (default 1; --engine local only)")
    p.add_argument("--cameras", help="comma-separated cameras to tune (default: all in the calibration)")
    p.add_argument("--holdout", type=float, default=0.25, metavar="FRACTION",
                   help="fraction of the masked images kept out of the fit (default 0.25)")
    p.add_argument("--report", help="also write the per-camera report as JSON here")
    from .annotate import add_engine_arguments, add_glitch_arguments

    add_engine_arguments(p)  # --engine ray: one Ray task per camera (docs/scale-out.md)
    add_glitch_arguments(p)  # glitch instants are left out of the tuning, as annotate drops them
    g = p.add_argument_group("contour and optimize")
    g.add_argument("--no-clock", action="store_true", help="keep the clock offsets fixed")
    g = p.add_argument_group("optimize")
    g.add_argument("--max-evaluations", type=int, default=4000, help="per camera (default 4000)")
    g.add_argument("--restarts", type=int, default=4,
                   help="extra searches from random nearby starts, the best kept (default 4)")
    g = p.add_argument_group("grid")
    g.add_argument("--grid-translation-mm", type=float, default=30.0, help="half range (default 30 mm)")
    g.add_argument("--grid-rotation-deg", type=float, default=0.6, help="half range (default 0.6 deg)")
    g.add_argument("--grid-clock-ms", type=float, default=0.0,
                   help="half range of the clock offset (default 0: not searched)")
    g.add_argument("--grid-steps", type=int, default=3, help="offsets per degree of freedom (default 3)")
    g.add_argument("--grid-rounds", type=int, default=3, help="refinement rounds (default 3)")
    g.add_argument("--threshold", type=float, default=0.9, help="IoU the best grid pose must reach (default 0.9)")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys

    from ..calibration import read_calibration, write_calibration
    from ..dataset.outdir import require_writable
    from ..errors import InputError
    from ..fileio import write_json
    from ..session_rules import require_valid_session
    from ..tuning import tune_session
    from ..tuning.tune import process_map_cameras
    from .annotate import glitch_overrides

    map_cameras = None
    if args.engine == "ray":
        from ..ray_support import import_ray, ray_map_cameras

        import_ray()  # before any work: a clear error without ray
        map_cameras = ray_map_cameras(args.ray_address)
    elif args.workers > 1:
        map_cameras = process_map_cameras(args.workers)
    require_writable(args.out, what="tuned calibration file")
    if args.report:
        require_writable(args.report, what="report file")
    session = require_valid_session(args.session, "tune")
    calibration = read_calibration(args.calibration)
    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()] if args.cameras else None
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    if args.method == "contour":
        options: dict = dict(tune_clock=not args.no_clock, fg_weight=args.fg_weight)
    elif args.method == "optimize":
        options = dict(tune_clock=not args.no_clock, max_evaluations=args.max_evaluations,
                       restarts=args.restarts)
    else:
        options = dict(translation_mm=args.grid_translation_mm, rotation_deg=args.grid_rotation_deg,
                       clock_ms=args.grid_clock_ms, steps=args.grid_steps, rounds=args.grid_rounds,
                       threshold=args.threshold)
    tuned, report = tune_session(session, calibration, args.method, cameras=cameras,
                                 holdout_fraction=args.holdout, progress=sys.stderr.isatty(),
                                 map_cameras=map_cameras, evidence=args.evidence,
                                 glitch_overrides=glitch_overrides(args), **options)
    write_calibration(args.out, tuned)
    if args.report:
        write_json(args.report, report.to_dict())
    print(report.format_table())
    print(f"wrote {args.out}")
    return 0
