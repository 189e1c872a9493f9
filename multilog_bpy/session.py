"""The session: one recording's folder (``session.toml`` + images + mocap export), loaded and checked.

See ``docs/session-format.md`` for the contract. Lengths are mm, times s. Paths in ``session.toml`` are
relative to the session folder. ``truth/`` is never read here.
"""

from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, MultilogError
from .transforms import T_from_list

SESSION_FORMAT = "multilog-session/1"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MOCAP_FORMATS = ("auto", "motive", "vicon", "tum")
UP_AXES = ("auto", "y", "z")
LENGTH_UNITS = ("auto", "mm", "cm", "m")
BAYER_NAMES = ("RGGB", "BGGR", "GRBG", "GBRG")  # imageio.BAYER_PATTERNS (issue 16)
DEFAULT_MAX_SPEED_MM_S = 5000.0
"""What a tracked body can do (``mocap.glitches``; issue 14): faster than 5 m/s between two samples is a jump."""
DEFAULT_MAX_ANGULAR_RATE_DEG_S = 720.0
"""Two turns a second: a marker swap's flip (180 deg in one sample) is far beyond it."""
DEFAULT_MAX_ACCEL_MM_S2 = 200000.0
"""20 g there and back; second differences of 120 Hz samples with 0.3 mm noise stay below ~60 000."""
DEFAULT_MAX_GLITCH_S = 2.0
"""The longest excursion (a run between two jumps) taken for a glitch rather than for the body's motion."""


@dataclass(frozen=True)
class MocapSource:
    """The mocap export(s) of a session.

    Attributes:
        files: paths (absolute) of the export files; TUM needs one file per body (named by ``bodies``).
        format: one of MOCAP_FORMATS ('auto' = detect from content).
        up_axis: 'y', 'z' or 'auto' (take it from the file; Motive says Y-up by default).
        units: 'mm', 'cm', 'm' or 'auto' (take it from the file; an error where the file does not say).
        max_gap_s: longest gap between two valid samples that may be interpolated across.
        tum_bodies: for TUM files, the body name of each file (defaults to the file stem).
        marker_bodies: body name -> the names of >= 3 markers it is fitted from (fitted by
            ``multilog_bpy.mocap.markers``; issue 16: exports without rigid-body columns).
        max_speed_mm_s, max_angular_rate_deg_s, max_accel_mm_s2, max_glitch_s: what a tracked object's
            body can do; beyond it a step is a mocap glitch (``multilog_bpy.mocap.glitches``; issue 14).
        pose_error_side: the frame of the tracked poses' per-capture error in the joint calibration
            (issue 20): 'marker' (the tracked body's: a mocap rigid body), 'mocap' (the tracking system's: a
            robot flange playing the mocap frame) or 'auto' (chosen by held-out error, POSE_ERROR_SIDES).
    """

    files: tuple[Path, ...]
    format: str = "auto"
    up_axis: str = "auto"
    units: str = "auto"
    max_gap_s: float = 0.05
    tum_bodies: tuple[str, ...] = ()
    marker_bodies: tuple[tuple[str, tuple[str, ...]], ...] = ()
    max_speed_mm_s: float = DEFAULT_MAX_SPEED_MM_S
    max_angular_rate_deg_s: float = DEFAULT_MAX_ANGULAR_RATE_DEG_S
    max_accel_mm_s2: float = DEFAULT_MAX_ACCEL_MM_S2
    max_glitch_s: float = DEFAULT_MAX_GLITCH_S
    pose_error_side: str = "auto"


POSE_ERROR_SIDES = ("auto", "marker", "mocap")
"""``[mocap] pose_error_side`` values (``calibrate --pose-side``; ``multilog_bpy.calib.joint.POSE_SIDES``)."""


@dataclass(frozen=True, eq=False)
class BoardSpec:
    """The mocap-tracked checkerboard.

    Attributes:
        body: mocap rigid-body name of the board's marker frame.
        cols, rows: inner corners along the board's x (columns) and y (rows).
        square_mm: square edge length (mm).
        T_marker_corner0: (4, 4) nominal transform from the first inner corner's frame (x along the
            columns, y along the rows, z into the board) to the board's mocap marker frame (mm).
    """

    body: str
    cols: int
    rows: int
    square_mm: float
    T_marker_corner0: np.ndarray

    def corners_corner0_mm(self) -> np.ndarray:
        """Inner corners in the corner0 frame, (cols*rows, 3) float64 mm, in OpenCV's detection order
        (row by row, x fastest)."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return np.stack([i.ravel() * self.square_mm, j.ravel() * self.square_mm, np.zeros(i.size)], -1)


@dataclass(frozen=True)
class CameraSpec:
    """One camera of the session.

    Attributes:
        name: camera name (folder ``cameras/<name>/``).
        intrinsics: optional path of an intrinsics JSON (``multilog intrinsics --json`` output).
        clock_offset_s: initial clock offset (the clock model, ``mocap.sync.image_t_mocap_s``).
        clock_drift_ppm: initial clock drift (ppm), 0 by default.
        clock_ref_s: the camera-clock instant the offset refers to, 0 by default.
        clock_offset_tolerance_s: how far the given ``clock_offset_s`` may be off (s, >= 0; 0 by default: taken
            as exact). ``session init`` writes it for its rough offsets, so that calibrate does not report its
            estimate's disagreement with them as news.
        clock_given: session.toml gives ``clock_offset_s`` (``calibrate`` keeps these values, with a line
            saying so, when the board cannot establish the clock; with no clock given it leaves the camera out).
        bayer: raw Bayer pattern of its frames (``imageio.BAYER_PATTERNS``: RGGB, BGGR, GRBG, GBRG), None for
            colour or mono frames (issue 16).
    """

    name: str
    intrinsics: Path | None = None
    clock_offset_s: float = 0.0
    clock_drift_ppm: float = 0.0
    clock_ref_s: float = 0.0
    bayer: str | None = None
    clock_given: bool = False
    clock_offset_tolerance_s: float = 0.0


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """One tracked object instance.

    Attributes:
        name: instance name (unique).
        obj_id: BOP object id (int >= 1); instances of one model share it.
        object_class: class name (pallet, box, ...).
        mesh: path of the PLY mesh (mm, origin at the volumetric centre).
        body: mocap rigid-body name.
        T_marker_model: (4, 4) model frame to the body's marker frame (mm), identity by default.
    """

    name: str
    obj_id: int
    object_class: str
    mesh: Path
    body: str
    T_marker_model: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True)
class ImageRecord:
    """One image of one camera: path relative to the session, kind ('board', 'intrinsics' or 'frames'),
    its camera-clock timestamp ``t_cam_s`` (NaN when only ``mocap_frame`` is given) and, for a
    hardware-triggered image, ``mocap_frame``: the 0-based frame of the mocap export it was exposed at."""

    camera: str
    path: str
    kind: str
    t_cam_s: float
    mocap_frame: int | None = None

    @property
    def t_cam_or_none(self) -> float | None:
        """``t_cam_s``, or None for a frame-only (hardware-triggered) record: what JSON files carry."""
        return None if not np.isfinite(self.t_cam_s) else float(self.t_cam_s)


@dataclass(frozen=True)
class Session:
    """A loaded session (paths absolute)."""

    root: Path
    name: str
    mocap: MocapSource
    board: BoardSpec
    cameras: tuple[CameraSpec, ...]
    objects: tuple[ObjectSpec, ...]

    def camera_dir(self, camera: str) -> Path:
        return self.root / "cameras" / camera

    def camera(self, name: str) -> CameraSpec:
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"no camera named {name!r} (cameras: {', '.join(c.name for c in self.cameras)})",
                         self.root / "session.toml")

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise InputError(f"no object named {name!r}", self.root / "session.toml")

    def images(self, camera: str, kind: str | None = None) -> list[ImageRecord]:
        """Images of ``camera`` from its timestamps.csv (sorted by time), optionally of one kind."""
        recs = read_timestamps(self.camera_dir(camera) / "timestamps.csv", camera, self.root)
        return [r for r in recs if kind is None or r.kind == kind]

    def masks_dir(self) -> Path:
        return self.root / "masks"


def _err(path: Path, msg: str) -> InputError:
    return InputError(msg, path)


def _get(table: dict, key: str, typ, path: Path, where: str, default=...):
    if key not in table:
        if default is ...:
            raise _err(path, f"{where}: missing key {key!r}")
        return default
    value = table[key]
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, typ) or isinstance(value, bool) and typ is not bool:
        raise _err(path, f"{where}.{key}: expected {typ.__name__}, got {value!r}")
    return value


SESSION_KEYS = {
    "session": ("format", "name", "mocap", "board", "cameras", "objects"),
    "mocap": ("files", "file", "format", "up_axis", "units", "max_gap_s", "bodies",
              "marker_bodies",  # issue 16
              "max_speed_mm_s", "max_angular_rate_deg_s", "max_accel_mm_s2", "max_glitch_s",  # issue 14
              "pose_error_side"),  # issue 20
    "board": ("body", "cols", "rows", "square_mm", "T_marker_corner0"),
    "cameras": ("name", "intrinsics", "clock_offset_s", "clock_drift_ppm", "clock_ref_s",  # clock: issue 13
                "clock_offset_tolerance_s",
                "bayer"),  # bayer: issue 16
    "objects": ("name", "obj_id", "class", "mesh", "body", "T_marker_model"),
}
"""The keys ``session.toml`` knows, per table (``cameras`` and ``objects``: per entry). Any other key is an
error: a misspelt ``T_marker_modl`` would otherwise leave the identity in place silently."""


def _check_keys(table: dict, kind: str, path: Path, where: str) -> None:
    """InputError naming the first key of ``table`` that ``SESSION_KEYS[kind]`` does not know, the table
    and the nearest known key."""
    import difflib

    known = SESSION_KEYS[kind]
    for key in table:
        if key not in known:
            near = difflib.get_close_matches(key, known, n=1, cutoff=0.5)
            hint = f"; did you mean {near[0]!r}?" if near else f" (known: {', '.join(known)})"
            raise _err(path, f"unknown key {key!r} in {where}{hint}")


def _transform(table: dict, key: str, path: Path, where: str) -> np.ndarray:
    if key not in table:
        return np.eye(4)
    try:
        return T_from_list(table[key], what=f"{where}.{key}")
    except MultilogError as exc:
        raise _err(path, str(exc)) from None


def _marker_bodies(m: dict, path: Path) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``mocap.marker_bodies = { body = ["marker", ...], ... }`` (issue 16), checked for shape."""
    table = _get(m, "marker_bodies", dict, path, "mocap", {})
    out = []
    for body, names in table.items():
        if not isinstance(names, list) or len(names) < 3 or not all(isinstance(x, str) for x in names):
            raise _err(path, f"mocap.marker_bodies.{body}: expected a list of >= 3 marker names")
        out.append((body, tuple(names)))
    return tuple(out)


def _bayer(c: dict, path: Path, where: str) -> str | None:
    """A camera's ``bayer`` pattern (issue 16), upper case, checked against BAYER_NAMES."""
    bayer = _get(c, "bayer", str, path, where, None)
    if bayer is not None and bayer.upper() not in BAYER_NAMES:
        raise _err(path, f"{where}.bayer: {bayer!r} is not one of {', '.join(BAYER_NAMES)}")
    return bayer and bayer.upper()


def _tolerance(c: dict, path: Path, where: str) -> float:
    """A camera's ``clock_offset_tolerance_s``: finite, >= 0, and only beside a ``clock_offset_s``."""
    tol = _get(c, "clock_offset_tolerance_s", float, path, where, 0.0)
    if not (np.isfinite(tol) and tol >= 0.0):
        raise _err(path, f"{where}.clock_offset_tolerance_s: need a finite value >= 0 s, got {tol}")
    if "clock_offset_tolerance_s" in c and "clock_offset_s" not in c:
        raise _err(path, f"{where}: clock_offset_tolerance_s without the clock_offset_s it is the tolerance of")
    return tol


def _read_toml(toml_path: Path) -> dict:
    """The parsed session file; InputError naming it when it is missing, unreadable or not TOML."""
    try:
        with open(toml_path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise _err(toml_path, "session file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise _err(toml_path, f"invalid TOML: {exc}") from None
    except OSError as exc:
        raise _err(toml_path, f"cannot read the session file: {exc.strerror or exc}") from None


def _mocap_source(m: dict, toml_path: Path, root: Path) -> MocapSource:
    """The ``[mocap]`` table of ``toml_path`` (paths relative to the session folder ``root``)."""
    _check_keys(m, "mocap", toml_path, "[mocap]")
    files = m.get("files", m.get("file"))
    if isinstance(files, str):
        files = [files]
    if not isinstance(files, list) or not files or not all(isinstance(x, str) for x in files):
        raise _err(toml_path, "mocap.files: expected a list of file paths")
    mfmt = _get(m, "format", str, toml_path, "mocap", "auto")
    up = _get(m, "up_axis", str, toml_path, "mocap", "auto").lower()
    units = _get(m, "units", str, toml_path, "mocap", "auto")
    side = _get(m, "pose_error_side", str, toml_path, "mocap", "auto")
    for key, val, allowed in (("format", mfmt, MOCAP_FORMATS), ("up_axis", up, UP_AXES),
                              ("units", units, LENGTH_UNITS), ("pose_error_side", side, POSE_ERROR_SIDES)):
        if val not in allowed:
            raise _err(toml_path, f"mocap.{key}: {val!r} is not one of {', '.join(allowed)}")
    tum_bodies = tuple(_get(m, "bodies", list, toml_path, "mocap", []))
    limits = {}
    for key, default in (("max_speed_mm_s", DEFAULT_MAX_SPEED_MM_S),
                         ("max_angular_rate_deg_s", DEFAULT_MAX_ANGULAR_RATE_DEG_S),
                         ("max_accel_mm_s2", DEFAULT_MAX_ACCEL_MM_S2), ("max_glitch_s", DEFAULT_MAX_GLITCH_S)):
        limits[key] = _get(m, key, float, toml_path, "mocap", default)
        if not limits[key] > 0:                    # inf (TOML ``inf``) switches the test off
            raise _err(toml_path, f"mocap.{key}: must be > 0, got {limits[key]!r}")
    return MocapSource(files=tuple(root / x for x in files), format=mfmt, up_axis=up, units=units,
                       max_gap_s=_get(m, "max_gap_s", float, toml_path, "mocap", 0.05),
                       tum_bodies=tum_bodies, marker_bodies=_marker_bodies(m, toml_path), pose_error_side=side,
                       **limits)


def load_session(root: str | Path) -> Session:
    """Load ``root/session.toml`` (or a path to the toml itself). Raises InputError naming the file."""
    root = Path(root)
    toml_path = root if root.suffix == ".toml" else root / "session.toml"
    root = toml_path.parent.resolve()
    data = _read_toml(toml_path)
    _check_keys(data, "session", toml_path, "the top-level table")
    fmt = data.get("format", SESSION_FORMAT)
    if fmt != SESSION_FORMAT:
        raise _err(toml_path, f"unsupported format {fmt!r}, expected {SESSION_FORMAT!r}")
    name = _get(data, "name", str, toml_path, "session")

    mocap = _mocap_source(_get(data, "mocap", dict, toml_path, "session"), toml_path, root)

    b = _get(data, "board", dict, toml_path, "session")
    _check_keys(b, "board", toml_path, "[board]")
    board = BoardSpec(body=_get(b, "body", str, toml_path, "board"),
                      cols=_get(b, "cols", int, toml_path, "board"),
                      rows=_get(b, "rows", int, toml_path, "board"),
                      square_mm=_get(b, "square_mm", float, toml_path, "board"),
                      T_marker_corner0=_transform(b, "T_marker_corner0", toml_path, "board"))
    if board.cols < 2 or board.rows < 2 or board.square_mm <= 0:
        raise _err(toml_path, f"board: need cols, rows >= 2 and square_mm > 0, got {board.cols}x{board.rows}, "
                              f"{board.square_mm} mm")

    cams = []
    for i, c in enumerate(_get(data, "cameras", list, toml_path, "session")):
        where = f"cameras[{i}]"
        if not isinstance(c, dict):
            raise _err(toml_path, f"{where}: expected a table")
        _check_keys(c, "cameras", toml_path, f"[[cameras]] {where}")
        intr = _get(c, "intrinsics", str, toml_path, where, None)
        cams.append(CameraSpec(name=_get(c, "name", str, toml_path, where),
                               intrinsics=None if intr is None else root / intr,
                               clock_offset_s=_get(c, "clock_offset_s", float, toml_path, where, 0.0),
                               clock_drift_ppm=_get(c, "clock_drift_ppm", float, toml_path, where, 0.0),
                               clock_ref_s=_get(c, "clock_ref_s", float, toml_path, where, 0.0),
                               bayer=_bayer(c, toml_path, where), clock_given="clock_offset_s" in c,
                               clock_offset_tolerance_s=_tolerance(c, toml_path, where)))
    objs = []
    for i, o in enumerate(_get(data, "objects", list, toml_path, "session", [])):
        where = f"objects[{i}]"
        if not isinstance(o, dict):
            raise _err(toml_path, f"{where}: expected a table")
        _check_keys(o, "objects", toml_path, f"[[objects]] {where}")
        oname = _get(o, "name", str, toml_path, where)
        objs.append(ObjectSpec(name=oname, obj_id=_get(o, "obj_id", int, toml_path, where),
                               object_class=_get(o, "class", str, toml_path, where),
                               mesh=root / _get(o, "mesh", str, toml_path, where),
                               body=_get(o, "body", str, toml_path, where, oname),
                               T_marker_model=_transform(o, "T_marker_model", toml_path, where)))
    for label, names in (("camera", [c.name for c in cams]), ("object", [o.name for o in objs])):
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise _err(toml_path, f"duplicate {label} name(s): {', '.join(dup)}")
    return Session(root=root, name=name, mocap=mocap, board=board, cameras=tuple(cams), objects=tuple(objs))


def read_timestamps(path: Path, camera: str, session_root: Path, *, sort: bool = True) -> list[ImageRecord]:
    """Read ``cameras/<camera>/timestamps.csv``: header ``image,t_cam_s`` or ``image,t_cam_s,mocap_frame``;
    image paths relative to the camera folder, the first path component naming the kind (board/,
    intrinsics/, frames/). With the third column, a row may give ``mocap_frame`` (integer >= 0, the 0-based
    frame of the mocap export, for hardware-triggered images) and leave ``t_cam_s`` empty.

    Returns records sorted by (kind, t_cam_s) (frame-only records by frame, after the timed ones), or in file
    order with ``sort=False`` (for checking the file). Raises InputError/FormatError naming file and row.
    """
    from .errors import FormatError

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("timestamps file not found", path) from None
    rows = list(csv.reader(text.splitlines()))
    head = [c.strip() for c in rows[0]] if rows else []
    if head not in (["image", "t_cam_s"], ["image", "t_cam_s", "mocap_frame"]):
        raise FormatError("header must be 'image,t_cam_s' or 'image,t_cam_s,mocap_frame'", path, row=1)
    with_frame = len(head) == 3
    out = []
    for i, row in enumerate(rows[1:], 2):
        if not row or not "".join(row).strip():
            continue
        if len(row) < 2:
            raise FormatError("expected 2 cells", path, row=i)
        rel = row[0].strip()
        frame = None
        cell = row[2].strip() if with_frame and len(row) > 2 else ""
        if cell:
            try:
                frame = int(cell)
            except ValueError:
                raise FormatError(f"mocap_frame {cell!r} is not an integer", path, row=i, column=3) from None
            if frame < 0:
                raise FormatError(f"mocap_frame {frame} is negative", path, row=i, column=3)
        if frame is not None and not row[1].strip():
            t = float("nan")
        else:
            try:
                t = float(row[1])
            except ValueError:
                raise FormatError(f"t_cam_s {row[1]!r} is not a number", path, row=i, column=2) from None
            if not np.isfinite(t):
                raise FormatError("t_cam_s is not finite", path, row=i, column=2)
        kind = rel.split("/", 1)[0]
        if kind not in ("board", "intrinsics", "frames"):
            raise FormatError(f"image path {rel!r} must start with board/, intrinsics/ or frames/", path,
                              row=i, column=1)
        session_rel = (path.parent / rel).relative_to(session_root).as_posix()
        out.append(ImageRecord(camera=camera, path=session_rel, kind=kind, t_cam_s=t, mocap_frame=frame))
    return sorted(out, key=_record_order) if sort else out


def _record_order(r: ImageRecord) -> tuple:
    timed = bool(np.isfinite(r.t_cam_s))
    return (r.kind, not timed, r.t_cam_s if timed else float(r.mocap_frame or 0), r.path)


def mask_path(session: Session, camera: str, image_stem: str, object_name: str) -> Path:
    """Where the hand-drawn mask of ``object_name`` in image ``image_stem`` of ``camera`` lives."""
    return session.masks_dir() / camera / f"{image_stem}__{object_name}.png"
