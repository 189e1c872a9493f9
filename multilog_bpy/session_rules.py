"""One set of session rules for every command that reads a session.

``multilog session check`` lists every problem of a session (``session_check.check_session``);
``annotate``, ``calibrate``, ``tune`` and ``scene`` call :func:`require_valid_session` first, so that a session
``session check`` rejects (non-increasing timestamps, a mesh in metres, an unknown key, mocap lengths that
cannot be mm, ...) is never half-used by another command. A command tolerates only the kinds of problem
(``session_check.Problem.kind``) about files it does not read, or that it drops itself with their reason:

=============  ==========================================================================
command        tolerates
=============  ==========================================================================
``calibrate``  ``frame`` (photos: not read, only board images), ``mask`` (hand masks: not read),
               ``glitch`` (objects' bodies: not read)
``tune``       ``frame`` (photos: not read), ``board`` (not needed), ``mask`` (dropped by tune with reasons),
               ``glitch`` (a mask at a glitch instant is dropped, a photo frame left out, with the reason)
``annotate``   ``frame`` (the image is dropped, reason in report.json), ``board``, ``mask``, ``glitch``
               (the instances at a glitch instant are dropped, reason in report.json)
``scene``      ``board``, ``mask`` (frames are its camera backgrounds), ``glitch`` (shown as recorded)
=============  ==========================================================================
"""

from __future__ import annotations

from pathlib import Path

from .errors import InputError
from .session import Session


class SessionRuleError(InputError):
    """The session breaks a rule of ``session check``; the message is its first problem line."""


COMMAND_TOLERATES = {"calibrate": ("frame", "mask", "glitch"), "tune": ("frame", "board", "mask", "glitch"),
                     "annotate": ("frame", "board", "mask", "glitch"), "scene": ("board", "mask", "glitch")}


def require_valid_session(root: str | Path | Session, command: str) -> Session:
    """Load the session at ``root`` (or re-check a loaded one) and raise on the first problem that
    ``session check`` reports.

    Args:
        root: session folder, its ``session.toml``, or a loaded Session (checked from its folder).
        command: a key of COMMAND_TOLERATES: which kinds of problem it lets pass.
    Returns:
        the loaded Session.
    Raises:
        SessionRuleError: the first problem line, and how many more there are.
    """
    from .session_check import check_session

    session, problems = check_session(root.root if isinstance(root, Session) else root)
    tolerated = COMMAND_TOLERATES[command]
    fatal = [p for p in problems if getattr(p, "kind", "") not in tolerated]
    if fatal:
        more = f" (and {len(fatal) - 1} more problem(s): run multilog session check)" if len(fatal) > 1 else ""
        raise SessionRuleError(f"{fatal[0]}{more}")
    if session is None:      # check_session reports why a session does not load: a fatal problem above
        raise SessionRuleError(f"{root}: the session does not load")
    return session
