"""A persistent cache of board detections: an image is searched for the board once, not once per command.

Board detection is the slow part of ``calibrate`` (about 1 s of CPU per 1296 x 1024 image with a board, 5 s
without one), and the same photos are searched again by every calibration of a session (``--method joint``,
then ``--method paper``, then a rerun with other options), by ``session init`` and by ``multilog intrinsics``.
Each result is stored once, in a folder of its own, by a key made of everything that decides it:

- the image's content (SHA-256 of the file's bytes: a changed image is a new key; a copied session hits);
- the pattern (inner corners ``cols x rows``) and the camera's raw Bayer pattern, if any;
- the detector (``auto``, ``classic``, ``sb``) and its settings and version (:func:`detector_fingerprint`:
  ``board.DETECTOR_VERSION``, OpenCV's version, the flags and refinement settings), so that a change to
  the detector invalidates every entry.

The folder (:func:`default_folder`): ``$MULTILOG_CACHE_DIR`` when set, else
``$XDG_CACHE_HOME/multilog/board-detections`` (``~/.cache/multilog/board-detections``): outside the session
(which may be read-only) and the outputs. It holds only what can be recomputed: delete it at any time.
``--no-cache`` (calibrate, intrinsics, session init) neither reads nor writes it.

An entry is one small JSON file (``<key[:2]>/<key>.json``: the key's fields, the image size, the corners or
null, and a checksum of those), written atomically. One that does not parse, whose fields differ from the key
asked for, whose checksum does not match, or whose corners are not ``cols * rows`` finite points is not
trusted: the image is detected again and the entry rewritten. A folder that cannot be written is used
read-only, with one warning.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

FORMAT = "multilog-board-detection/1"
ENV = "MULTILOG_CACHE_DIR"


def default_folder() -> Path:
    """``$MULTILOG_CACHE_DIR``, else ``$XDG_CACHE_HOME/multilog/board-detections`` (``~/.cache/...``)."""
    if os.environ.get(ENV):
        return Path(os.environ[ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "multilog" / "board-detections"


def detector_fingerprint() -> str:
    """What besides the image and the pattern decides a detection: the detector's version, OpenCV's
    version, its flags and refinement settings (a change to any of them is a new key)."""
    import cv2

    from . import board as b

    return (f"v{b.DETECTOR_VERSION} cv2 {cv2.__version__} classic {b.CLASSIC_FLAGS} sb {b.SB_FLAGS} "
            f"up {b.UPSAMPLED_FLAGS} subpix {b.SUBPIX_CRITERIA} windows {b.SUBPIX_HALF_WINDOW},"
            f"{b.COARSE_HALF_WINDOW}")


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of the file's bytes (hex)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


class DetectionCache:
    """Board detections by image content, pattern and detector (module docstring); ``folder=None``: none kept
    between processes. Within one process every result is also kept in memory by (path, mtime, size), so a
    second calibration in the same process reads no file. ``stats``: hits, detections, entries not trusted."""

    def __init__(self, folder: str | Path | None):
        self.folder = None if folder is None else Path(folder)
        self._memo: dict = {}
        self._writable = True
        self.stats = {"hits": 0, "detected": 0, "untrusted": 0}

    def detect(self, path: str | Path, cols: int, rows: int, *, detector: str = "auto", bayer: str | None = None
               ) -> tuple[tuple[int, int], np.ndarray | None]:
        """``((width, height), corners)`` of the board in the image at ``path``: corners ``(cols*rows, 2)
        float64`` px as :func:`.board.detect_corners` returns them, or None where it finds no board. Raises
        ImageError (naming the file) for an unreadable image, as :func:`.board.read_gray` does."""
        from . import board as _board

        path = Path(path)
        try:
            st = path.stat()
        except OSError:   # not a file: a missing one (read_gray raises ImageError naming it) or a video frame
            st = None
        memo_key = None if st is None else (str(path), st.st_mtime_ns, st.st_size, cols, rows, detector, bayer)
        if memo_key in self._memo:
            self.stats["hits"] += 1
            return self._memo[memo_key]
        fields = None
        if self.folder is not None and st is not None:
            fields = {"sha256": file_sha256(path), "cols": int(cols), "rows": int(rows), "detector": detector,
                      "bayer": bayer or "", "settings": detector_fingerprint()}
            got = self._read(fields)
            if got is not None:
                self.stats["hits"] += 1
                self._memo[memo_key] = got
                return got
        img = _board.read_gray(path, bayer)
        res = ((int(img.shape[1]), int(img.shape[0])), _board.detect_corners(img, cols, rows, detector=detector))
        self.stats["detected"] += 1
        if fields is not None:
            self._write(fields, res)
        if memo_key is not None:
            self._memo[memo_key] = res
        return res

    def summary(self) -> str:
        """One line: where the detections came from."""
        s = self.stats
        where = f"cache {self.folder}" if self.folder is not None else "no cache (--no-cache)"
        return (f"board detections: {s['hits']} from the cache, {s['detected']} detected"
                + (f" ({s['untrusted']} cache entries not trusted)" if s["untrusted"] else "") + f"; {where}")

    def entry_path(self, fields: dict) -> Path:
        """The entry file of a key's fields."""
        assert self.folder is not None
        key = hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()
        return self.folder / key[:2] / f"{key}.json"

    def _read(self, fields: dict):
        p = self.entry_path(fields)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            return self._untrusted(p, f"unreadable ({exc})")
        if not isinstance(d, dict) or d.get("format") != FORMAT or d.get("key") != fields:
            return self._untrusted(p, "its key differs from the image's")
        size, corners = d.get("size"), d.get("corners")
        if d.get("check") != _check(size, corners):
            return self._untrusted(p, "its checksum does not match its contents")
        if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int and v > 0 for v in size)):
            return self._untrusted(p, "no valid image size")
        if corners is None:
            return (size[0], size[1]), None
        try:
            c = np.asarray(corners, dtype=np.float64)
        except (TypeError, ValueError):
            return self._untrusted(p, "corners are not numbers")
        if c.shape != (fields["cols"] * fields["rows"], 2) or not np.all(np.isfinite(c)):
            return self._untrusted(p, f"corners of shape {c.shape}, not ({fields['cols'] * fields['rows']}, 2) "
                                      "finite")
        return (size[0], size[1]), c

    def _untrusted(self, path: Path, why: str):
        log.warning("board detection cache: entry %s %s: detecting again", path, why)
        self.stats["untrusted"] += 1
        return None

    def _write(self, fields: dict, res) -> None:
        from ..fileio import atomic_write_text, dumps_json

        if not self._writable:
            return
        (w, h), c = res
        corners = None if c is None else c.tolist()
        entry = {"format": FORMAT, "key": fields, "size": [w, h], "corners": corners,
                 "check": _check([w, h], corners)}
        try:
            atomic_write_text(self.entry_path(fields), dumps_json(entry, indent=None))
        except OSError as exc:
            self._writable = False
            log.warning("board detection cache %s cannot be written (%s): detections are not kept", self.folder,
                        exc)


def _check(size, corners) -> str:
    """A checksum of an entry's contents (a damaged or edited entry that still parses is not trusted)."""
    return hashlib.sha256(json.dumps([size, corners]).encode()).hexdigest()[:16]


_DEFAULT: dict = {}


def default_cache() -> DetectionCache:
    """The process's cache in :func:`default_folder` (one object per folder: its memory is shared)."""
    folder = default_folder()
    if folder not in _DEFAULT:
        _DEFAULT[folder] = DetectionCache(folder)
    return _DEFAULT[folder]


def add_cache_arguments(p) -> None:
    """``--no-cache`` and ``--cache-dir DIR`` on a subcommand's parser."""
    p.add_argument("--no-cache", action="store_true",
                   help="detect the board in every image again, without reading or writing the detection cache")
    p.add_argument("--cache-dir", metavar="DIR",
                   help=f"board detection cache folder (default ${ENV}, else ~/.cache/multilog/board-detections)")


def cache_from_arguments(args) -> DetectionCache:
    """The cache a subcommand's ``--no-cache`` / ``--cache-dir`` ask for."""
    if getattr(args, "no_cache", False):
        return DetectionCache(None)
    if getattr(args, "cache_dir", None):
        return DetectionCache(args.cache_dir)
    return default_cache()
