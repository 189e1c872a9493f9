"""Detect a mocap export's format from its content (never from its name)."""

from __future__ import annotations

from pathlib import Path

from ..errors import FormatError
from .motive import is_motive
from .tum import is_tum
from .vicon import is_vicon

FORMATS = ("motive", "vicon", "tum")


def detect_format(text: str, path: str | Path) -> str:
    """'motive', 'vicon' or 'tum' from the first lines of ``text``; FormatError naming ``path`` if none."""
    head = text[:65536].split("\n", 40)[:40]
    if head and is_motive(head[0]):
        return "motive"
    if is_vicon(head):
        return "vicon"
    if is_tum(head):
        return "tum"
    raise FormatError("unknown mocap format: not a Motive CSV ('Format Version' row), a Vicon CSV "
                      "('Frame,Sub Frame' header) or a TUM trajectory ('timestamp tx ty tz qx qy qz qw')",
                      path, row=1)
