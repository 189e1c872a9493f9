"""One set of session rules for every command that reads a session.

``multilog session check`` lists every problem of a session (``session_check.check_session``);
``annotate``, ``calibrate``, ``tune`` and ``scene`` call :func:`require_valid_session` first, so that a session
``session check`` rejects (non-increasing timestamps, a mesh in metres, an unknown key, mocap lengths that
cannot be mm, ...) is never half-used by another command. The only difference: ``annotate`` may accept the
problems of single frame images (missing, truncated, corrupt), which it drops with their reason.
"""

from __future__ import annotations

from pathlib import Path

from .errors import InputError
from .session import Session


class SessionRuleError(InputError):
    """The session breaks a rule of ``session check``; the message is its first problem line."""


def require_valid_session(root: str | Path | Session, *, allow_frame_drops: bool = False) -> Session:
    """Load the session at ``root`` (or re-check a loaded one) and raise on the first problem that
    ``session check`` reports.

    Args:
        root: session folder, its ``session.toml``, or a loaded Session (checked from its folder).
        allow_frame_drops: let problems of single frame images pass (annotate drops those images).
    Returns:
        the loaded Session.
    Raises:
        SessionRuleError: the first problem line, and how many more there are.
    """
    from .session_check import check_session

    session, problems = check_session(root.root if isinstance(root, Session) else root)
    fatal = [p for p in problems if not (allow_frame_drops and getattr(p, "droppable", False))]
    if fatal:
        more = f" (and {len(fatal) - 1} more problem(s): run multilog session check)" if len(fatal) > 1 else ""
        raise SessionRuleError(f"{fatal[0]}{more}")
    return session
