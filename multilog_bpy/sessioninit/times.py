"""Image times for ``session init``, from the best source available (docs/session-init.md):

1. a timestamps file next to the images (``timestamps.csv``, ``times.csv``, ``timestamps.txt``, ...): CSV
   whose header names an image column (``image``, ``file``, ``filename``, ``name``, ``frame``) and a time
   column (``t_cam_s``, ``time``, ``timestamp``, ``t``, ``stamp``, ``time_s``, ``sec``...; ``*_ns``/``*_ms``
   scaled), or one time per line for the images sorted by name;
2. time stamps in the file names (:data:`NAME_PATTERNS`);
3. a video's frame presentation times;
4. EXIF ``DateTimeOriginal`` + ``SubSecTimeOriginal`` (JPEG/TIFF);
5. a frame rate given by the user (``t = index / rate``, images sorted by name).

Times are seconds on the camera's clock; only differences matter (the clocks step finds the offset).
"""

from __future__ import annotations

import csv
import datetime as dt
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

TIMESTAMP_FILES = ("timestamps.csv", "times.csv", "timestamps.txt", "times.txt", "frame_times.csv")
IMAGE_COLUMNS = ("image", "file", "filename", "file_name", "name", "frame", "path")
TIME_COLUMNS = {"t_cam_s": 1.0, "time": 1.0, "time_s": 1.0, "timestamp": 1.0, "t": 1.0, "stamp": 1.0,
                "sec": 1.0, "seconds": 1.0, "t_s": 1.0, "timestamp_s": 1.0, "time_ms": 1e-3, "t_ms": 1e-3,
                "timestamp_ms": 1e-3, "time_ns": 1e-9, "t_ns": 1e-9, "timestamp_ns": 1e-9, "time_us": 1e-6,
                "timestamp_us": 1e-6}

NAME_PATTERNS = (
    ("epoch nanoseconds", re.compile(r"(?<!\d)(1\d{18})(?!\d)"), lambda m: int(m[1]) * 1e-9),
    ("epoch microseconds", re.compile(r"(?<!\d)(1\d{15})(?!\d)"), lambda m: int(m[1]) * 1e-6),
    ("epoch milliseconds", re.compile(r"(?<!\d)(1\d{12})(?!\d)"), lambda m: int(m[1]) * 1e-3),
    ("epoch seconds", re.compile(r"(?<![\d.])(1\d{9}(?:[._]\d{1,9})?)(?![\d])"),
     lambda m: float(m[1].replace("_", "."))),
    ("ISO date-time", re.compile(r"(\d{4})-?(\d{2})-?(\d{2})[T_ -](\d{2})[-:._]?(\d{2})[-:._]?(\d{2})"
                                 r"(?:[.,_-](\d{1,9}))?"), lambda m: _iso_seconds(m)),
)
"""File-name time stamps, tried in this order (the first that matches every image of the folder wins):
epoch ns (19 digits), us (16), ms (13), s (10 digits, optional fraction after ``.`` or ``_``), and ISO
date-times ``2023-11-28T10-27-58.765``, ``20231128_102758_765``, ``2023-11-28 10:27:58,765`` (as UTC)."""


def _iso_seconds(m: re.Match) -> float:
    y, mo, d, h, mi, s = (int(m[k]) for k in range(1, 7))
    frac = float("0." + m[7]) if m[7] else 0.0
    return dt.datetime(y, mo, d, h, mi, s, tzinfo=dt.timezone.utc).timestamp() + frac


@dataclass(frozen=True)
class Times:
    """Times (s) of ``names`` (file names in the folder, or ``video#N`` refs) and the source used."""

    names: tuple[str, ...]
    t_s: tuple[float, ...]
    source: str
    mocap_frames: tuple[int | None, ...] = ()
    """Issue 13: per image the mocap frame a hardware-triggered camera names (a ``mocap_frame`` column; its
    ``t_s`` may then be NaN), None where not given; empty when the source has no such column."""


def folder_times(folder: Path, images: list[Path], fps: float | None) -> Times:
    """The times of ``images`` (all in ``folder``), from the best source (module doc). InputError naming the
    folder when none gives them."""
    for fn in (_from_file, _from_names, _from_exif):
        got = fn(folder, images)
        if got is not None:
            return got
    if fps:
        ordered = sorted(images, key=lambda p: p.name)
        return Times(tuple(p.name for p in ordered), tuple(i / fps for i in range(len(ordered))),
                     f"the frame rate given ({fps:g} Hz), images in name order")
    raise InputError("no image times: no timestamps file, no time stamps in the file names, no EXIF "
                     "DateTimeOriginal; give the frame rate (--fps NAME=RATE)", folder)


def _from_file(folder: Path, images: list[Path]) -> Times | None:
    path = next((folder / n for n in TIMESTAMP_FILES if (folder / n).is_file()), None)
    if path is None:
        return None
    rows = [r for r in csv.reader(path.read_text(encoding="utf-8").splitlines()) if r and "".join(r).strip()]
    names = sorted(p.name for p in images)
    head = [c.strip().lower() for c in rows[0]] if rows else []
    icol = next((head.index(c) for c in IMAGE_COLUMNS if c in head), None)
    tcol = next((head.index(c) for c in TIME_COLUMNS if c in head), None)
    fcol = head.index("mocap_frame") if "mocap_frame" in head else None  # hardware-triggered (issue 13)
    try:
        if icol is not None and (tcol is not None or fcol is not None):
            table = {Path(r[icol].strip()).name: _stamp(r, tcol, fcol, TIME_COLUMNS.get(head[tcol or 0], 1.0),
                                                        path) for r in rows[1:]}
            missing = [n for n in names if n not in table]
            if missing:
                raise InputError(f"{len(missing)} image(s) not listed, first {missing[0]!r}", path)
            cols = ", ".join(repr(rows[0][c].strip()) for c in (icol, tcol, fcol) if c is not None)
            return Times(tuple(names), tuple(table[n][0] for n in names), f"{path.name} (columns {cols})",
                         tuple(table[n][1] for n in names) if fcol is not None else ())
        if all(len(r) == 1 for r in rows):
            vals = [float(r[0]) for r in rows[1:]] if head and not _is_number(head[0]) else [float(r[0]) for r in rows]
            if len(vals) != len(names):
                raise InputError(f"{len(vals)} times for {len(names)} images", path)
            return Times(tuple(names), tuple(vals), f"{path.name} (one time per line, images in name order)")
    except ValueError as exc:
        raise InputError(f"not a number: {exc}", path) from None
    raise InputError("a timestamps file needs a header naming an image column "
                     f"({', '.join(IMAGE_COLUMNS)}) and a time column (t_cam_s, time, timestamp, ...), or "
                     "one time per line", path)


def _stamp(row: list[str], tcol: int | None, fcol: int | None, scale: float, path: Path):
    """``(t_s, mocap_frame)`` of one timestamps row: the time may be empty (NaN) where the row gives a
    mocap frame (an integer >= 0); a row with neither is an InputError."""
    cell = lambda c: row[c].strip() if c is not None and c < len(row) else ""  # noqa: E731
    frame = None
    if cell(fcol):
        frame = int(cell(fcol))
        if frame < 0:
            raise InputError(f"mocap_frame {frame} is negative", path)
    if not cell(tcol):
        if frame is None:
            raise InputError(f"row {','.join(row)!r}: neither a time nor a mocap_frame", path)
        return float("nan"), frame
    return float(cell(tcol)) * scale, frame


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _from_names(folder: Path, images: list[Path]) -> Times | None:
    for what, pattern, convert in NAME_PATTERNS:
        matches = [pattern.search(p.stem) for p in images]
        if images and all(matches):
            t = [convert(m) for m in matches]
            order = sorted(range(len(images)), key=lambda i: t[i])
            return Times(tuple(images[i].name for i in order), tuple(t[i] for i in order),
                         f"time stamps in the file names ({what})")
    return None


def _from_exif(folder: Path, images: list[Path]) -> Times | None:
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - pillow is a dependency
        return None
    t = []
    for p in images:
        if p.suffix.lower() not in (".jpg", ".jpeg", ".tif", ".tiff"):
            return None
        try:
            with Image.open(p) as im:
                exif = im.getexif().get_ifd(0x8769)  # the Exif sub-IFD
        except OSError:
            return None
        stamp, sub = exif.get(0x9003), exif.get(0x9291)  # DateTimeOriginal, SubSecTimeOriginal
        if not stamp:
            return None
        try:
            base = dt.datetime.strptime(str(stamp).strip("\x00 "), "%Y:%m:%d %H:%M:%S")
        except ValueError:
            return None
        frac = float("0." + str(sub).strip("\x00 ")) if sub and str(sub).strip("\x00 ").isdigit() else 0.0
        t.append(base.replace(tzinfo=dt.timezone.utc).timestamp() + frac)
    if not t:
        return None
    order = sorted(range(len(images)), key=lambda i: t[i])
    return Times(tuple(images[i].name for i in order), tuple(t[i] for i in order),
                 "EXIF DateTimeOriginal + SubSecTimeOriginal")


def video_frame_times(video: Path) -> Times:
    """Every frame of a video as ``name#N`` with its presentation time."""
    from ..videoio import video_times

    t = video_times(video)
    return Times(tuple(f"{video.name}#{i:06d}" for i in range(t.size)), tuple(float(x) for x in t),
                 "the video's frame presentation times")
