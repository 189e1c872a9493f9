"""``multilog session check SESSION``."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("session", help="inspect a session folder")
    ssub = p.add_subparsers(dest="session_command", metavar="ACTION", required=True)
    c = ssub.add_parser("check", help="validate a session folder; every problem one line, exit 2 if any")
    c.add_argument("session", help="session folder (with session.toml)")
    c.set_defaults(func=run_check)


def run_check(args) -> int:
    from ..session_check import check_session

    session, problems = check_session(args.session)
    for p in problems:
        print(p)
    if problems:
        print(f"{len(problems)} problem(s) found")
        return 2
    n_img = sum(len(session.images(c.name)) for c in session.cameras)
    print(f"session {session.name!r}: OK ({len(session.cameras)} cameras, {n_img} images, "
          f"{len(session.objects)} objects)")
    return 0
