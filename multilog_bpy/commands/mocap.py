"""``multilog mocap info FILE`` and ``multilog mocap sample FILE --body NAME --times T1,T2,...``.

JSON output is a contract (other tools read it):
``info --json``: ``{"bodies": {"<name>": {"frames", "valid", "rate_hz", "duration_s", "longest_gap_s"}}}``;
``sample --json``: ``{"T_mocap_marker": [4x4 or null, ...], "reasons": [null or str, ...]}`` (our Z-up world, mm),
and ``"T_mocap_body"``: the same list under the key of earlier versions, DEPRECATED (read ``T_mocap_marker``;
the old key will be removed in a later release).
"""

from __future__ import annotations

import math

from ..errors import InputError


def _common(p) -> None:
    p.add_argument("file", help="mocap export (Motive CSV, Vicon CSV or TUM)")
    p.add_argument("--format", default="auto", choices=("auto", "motive", "vicon", "tum"),
                   help="file format (default: detect from content)")
    p.add_argument("--units", default="auto", choices=("auto", "mm", "cm", "m"),
                   help="length units where the file does not state them (never guessed)")
    p.add_argument("--up-axis", default="auto", choices=("auto", "y", "z"),
                   help="the export's up axis (auto: Motive y, Vicon/TUM z); y is converted to our Z-up")


def register(sub) -> None:
    p = sub.add_parser("mocap", help="inspect mocap exports, sample poses")
    msub = p.add_subparsers(dest="mocap_command", metavar="ACTION", required=True)
    i = msub.add_parser("info", help="bodies, frames, valid frames, rate, duration, longest gap")
    _common(i)
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.set_defaults(func=run_info)
    s = msub.add_parser("sample", help="poses of one body at given mocap times (lerp + SLERP)")
    _common(s)
    s.add_argument("--body", required=True, help="rigid-body name")
    s.add_argument("--times", required=True, help="comma-separated mocap times in seconds")
    s.add_argument("--max-gap-s", type=float, default=0.05,
                   help="longest gap between valid samples to interpolate across (default 0.05)")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=run_sample)


def _read(args):
    from ..mocap import read_mocap

    # --body names a TUM file's body, and keeps only that body of the other formats.
    return read_mocap(args.file, format=args.format, units=args.units, up_axis=args.up_axis,
                      body=getattr(args, "body", None))


def run_info(args) -> int:
    from ..fileio import dumps_json

    trajs = _read(args)
    info = {name: {"frames": len(t), "valid": t.n_valid, "rate_hz": round(t.rate_hz, 6),
                   "duration_s": round(t.duration_s, 9), "longest_gap_s": round(t.longest_gap_s, 9)}
            for name, t in trajs.items()}
    markers = _markers(args)
    if args.json:
        print(dumps_json({"bodies": info, **({"markers": markers} if markers else {})}), end="")
        return 0
    print(f"{args.file}: {len(info)} bodies" + ("" if info else " (no rigid body in the file)"))
    for name, d in info.items():
        print(f"  {name}: {d['frames']} frames, {d['valid']} valid, {d['rate_hz']:.3f} Hz, "
              f"{d['duration_s']:.3f} s, longest gap {d['longest_gap_s']:.3f} s")
    if markers:
        print(f"  {markers['count']} markers, {markers['frames']} frames at {markers['rate_hz']:.3f} Hz, "
              f"seen {100 * markers['seen_fraction']:.1f} % of marker-frames (mm, our Z-up world)"
              + (f": {', '.join(markers['names'][:6])}{', ...' * (markers['count'] > 6)}" if markers['count'] else ""))
    return 0


def _markers(args) -> dict | None:
    """Labelled markers of a Motive/Vicon export (issue 16): count, names, frames, rate, seen fraction."""
    from ..mocap import detect_format
    from ..mocap._table import read_text
    from ..mocap.markers import read_markers

    text = read_text(args.file)
    if (detect_format(text, args.file) if args.format == "auto" else args.format) not in ("motive", "vicon"):
        return None
    try:
        m = read_markers(args.file, units=args.units, up_axis=args.up_axis, text=text)
    except InputError as exc:
        if "no Trajectories" in str(exc):
            return None
        raise
    seen = m.seen()
    return {"count": len(m.names), "names": list(m.names), "frames": int(m.t_mocap_s.size),
            "rate_hz": m.rate_hz, "seen_fraction": round(float(seen.mean()) if seen.size else 0.0, 6)}


def run_sample(args) -> int:
    from ..fileio import dumps_json
    from ..transforms import T_to_list

    try:
        times = [float(x) for x in args.times.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--times: expected comma-separated numbers, got {args.times!r}") from None
    if not times or not all(math.isfinite(t) for t in times):
        raise InputError(f"--times: expected finite numbers, got {args.times!r}")
    trajs = _read(args)
    if args.body not in trajs:
        raise InputError(f"no rigid body {args.body!r} (bodies: {', '.join(trajs) or 'none'})", args.file)
    ps = trajs[args.body].sample(times, max_gap_s=args.max_gap_s)
    mats = [T_to_list(ps.T_mocap_marker[k]) if ps.valid[k] else None for k in range(len(times))]
    if args.json:
        print(dumps_json({"T_mocap_marker": mats, "T_mocap_body": mats,      # T_mocap_body: deprecated alias
                          "reasons": list(ps.reasons)}, indent=None), end="")
        return 0
    for t, m, r in zip(times, mats, ps.reasons, strict=True):
        if m is None:
            print(f"t={t:.6f} s: invalid ({r})")
        else:
            print(f"t={t:.6f} s: t_mm = ({m[0][3]:.3f}, {m[1][3]:.3f}, {m[2][3]:.3f})")
    return 0
