"""``multilog session check SESSION`` and ``multilog session init OUT ...`` (issue 16)."""

from __future__ import annotations

from ..calib.detection_cache import add_cache_arguments, cache_from_arguments
from .annotate import add_glitch_arguments, glitch_overrides


def register(sub) -> None:
    p = sub.add_parser("session", help="inspect a session folder")
    ssub = p.add_subparsers(dest="session_command", metavar="ACTION", required=True)
    c = ssub.add_parser("check", help="validate a session folder; every problem one line, exit 2 if any")
    c.add_argument("session", help="session folder (with session.toml)")
    add_glitch_arguments(c)
    c.set_defaults(func=run_check)
    i = ssub.add_parser("init", help="write a session folder + session.toml from raw exports (docs/session-init.md)")
    i.add_argument("out", help="session folder to write (new or empty)")
    i.add_argument("--from", dest="from_dir", metavar="DIR",
                   help="one folder holding the mocap export(s), cameras/ (a folder or video per camera), meshes/")
    i.add_argument("--mocap", nargs="+", default=[], metavar="FILE", help="mocap export(s)")
    i.add_argument("--camera", nargs="+", default=[], metavar="NAME=PATH",
                   help="per camera a folder of images (optionally board/, frames/ inside) or a video file")
    i.add_argument("--meshes", metavar="DIR", help="folder of PLY meshes, named like the bodies")
    i.add_argument("--board-body", help="the board's rigid-body name (default: the body named like a board)")
    i.add_argument("--square-mm", type=float,
                   help="the board's square size (mm; default: estimated from the photos and the mocap)")
    i.add_argument("--board-size", help="inner corners COLSxROWS (default: found on the photos)")
    i.add_argument("--mocap-units", default="auto", choices=("auto", "mm", "cm", "m"),
                   help="length units of the export where it does not state them")
    i.add_argument("--up-axis", default="auto", choices=("auto", "y", "z"), help="the export's up axis")
    i.add_argument("--fps", nargs="+", default=[], metavar="NAME=RATE",
                   help="frame rate of a camera whose images carry no times (last resort)")
    i.add_argument("--bayer", nargs="+", default=[], metavar="NAME=PATTERN",
                   help="a camera whose frames are raw Bayer mosaics: RGGB, BGGR, GRBG or GBRG")
    i.add_argument("--copy", action="store_true", help="copy the files instead of linking them")
    add_cache_arguments(i)
    i.set_defaults(func=run_init)


def run_check(args) -> int:
    from ..session_check import check_session

    session, problems = check_session(args.session, glitch_overrides(args))
    for p in problems:
        print(p)
    if problems:
        print(f"{len(problems)} problem(s) found")
        return 2
    n_img = sum(len(session.images(c.name)) for c in session.cameras)
    print(f"session {session.name!r}: OK ({len(session.cameras)} cameras, {n_img} images, "
          f"{len(session.objects)} objects)")
    return 0


def _pairs(items: list[str], flag: str) -> dict[str, str]:
    from ..errors import InputError

    out = {}
    for it in items:
        name, sep, value = it.partition("=")
        if not sep or not name or not value:
            raise InputError(f"{flag}: expected NAME=VALUE, got {it!r}")
        out[name] = value
    return out


def run_init(args) -> int:
    from pathlib import Path

    from ..errors import InputError
    from ..session_check import check_session
    from ..sessioninit import InitInputs, find_inputs, init_session

    try:
        fps = {k: float(v) for k, v in _pairs(args.fps, "--fps").items()}
        size = tuple(int(x) for x in args.board_size.lower().split("x")) if args.board_size else None
    except ValueError:
        raise InputError("--fps NAME=RATE and --board-size COLSxROWS take numbers") from None
    opts = dict(board_body=args.board_body, square_mm=args.square_mm, board_size=size, units=args.mocap_units,
                up_axis=args.up_axis, fps=fps, copy=args.copy, cache=cache_from_arguments(args),
                bayer={k: v.upper() for k, v in _pairs(args.bayer, "--bayer").items()})
    if args.from_dir:
        inp = find_inputs(args.from_dir, **opts)
    else:
        if not args.mocap or not args.camera or not args.meshes:
            raise InputError("give --from DIR, or --mocap, --camera and --meshes")
        inp = InitInputs(mocap=tuple(Path(f) for f in args.mocap),
                         cameras={k: Path(v) for k, v in _pairs(args.camera, "--camera").items()},
                         meshes=Path(args.meshes), **opts)
    rep = init_session(args.out, inp)
    print(f"wrote {rep.out / 'session.toml'}")
    for line in rep.decided:
        print(f"  decided: {line}")
    for line in rep.check:
        print(f"  check:   {line}")
    _, problems = check_session(rep.out)
    for p in problems:
        print(p)
    print(f"session check: {'OK' if not problems else f'{len(problems)} problem(s)'}")
    return 2 if problems else 0
