"""The studio definition (``scenes/*.toml``, format ``multilog-studio/1``) as frozen dataclasses.

A studio says what the synthetic recording looks like: the room, the camera rig (as ranges that a seed
turns into concrete cameras), the tracked board, the objects and how they move, the mocap export and the
sizes (``tiny``, ``demo``, ``full``) that decide how much is generated. Lengths are mm, times s, angles
degrees, colours linear RGB in 0..1. Every missing or mistyped key raises InputError naming the file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

STUDIO_FORMAT = "multilog-studio/1"
MODEL_KINDS = ("pallet", "box", "klt", "robot", "workstation")
MOTIONS = ("static", "random", "scripted")
SIZES = ("tiny", "demo", "full")


@dataclass(frozen=True)
class RoomSpec:
    """The hall: floor ``size_mm = (x, y)`` centred on the mocap origin, walls ``wall_height_mm`` high."""

    size_mm: tuple[float, float] = (12000.0, 10000.0)
    wall_height_mm: float = 5000.0
    floor_rgb: tuple[float, float, float] = (0.35, 0.35, 0.33)
    wall_rgb: tuple[float, float, float] = (0.70, 0.70, 0.66)
    props: int = 4
    """Number of untracked stationary props (shelves, racks) placed along the walls."""


@dataclass(frozen=True)
class LightSpec:
    """A sun (direction the light travels, world frame) and a uniform ambient world light."""

    sun_direction: tuple[float, float, float] = (0.35, 0.25, -1.0)
    sun_strength: float = 2.5
    ambient: float = 0.45


@dataclass(frozen=True)
class CameraRigSpec:
    """Ranges from which the seed draws each camera (``[lo, hi]`` pairs are uniform ranges).

    Cameras are mounted around the room at ``mount_height_mm`` looking inward and down at the floor.
    ``clock_offset_max_s`` bounds the per-camera clock offset, ``trigger_phase_max_s`` the per-camera
    trigger phase (cameras are not hardware-synchronised), ``jitter_s`` is the per-frame trigger jitter
    (standard deviation).
    """

    names: tuple[str, ...] = tuple(f"cam{i:02d}" for i in range(1, 9))
    width: int = 1296
    height: int = 1024
    mount_height_mm: tuple[float, float] = (3500.0, 4500.0)
    fx_px: tuple[float, float] = (650.0, 800.0)
    fy_over_fx: tuple[float, float] = (0.985, 1.015)
    principal_offset_px: float = 8.0
    k1: tuple[float, float] = (-0.27, -0.23)
    k2: tuple[float, float] = (0.07, 0.09)
    p_max: float = 0.0008
    k3: float = 0.0
    fps: float = 5.0
    clock_offset_max_s: float = 0.030
    trigger_phase_max_s: float = 0.005
    jitter_s: float = 0.002
    blur_px: float = 0.55
    noise_dn: float = 2.0
    vignetting: float = 0.25


@dataclass(frozen=True)
class BoardStudioSpec:
    """The printed A0 board: sheet ``width_mm x height_mm`` (x along the width), ``cols x rows`` inner
    corners of ``square_mm``, pattern centred on the sheet. The marker frame sits at the sheet's top-left
    corner (x along the width, y down the height, z into the board). The session's nominal
    ``T_marker_corner0`` differs from the truth by ``nominal_error_mm`` and ``nominal_error_deg``."""

    body: str = "board"
    width_mm: float = 841.0
    height_mm: float = 1189.0
    cols: int = 5
    rows: int = 8
    square_mm: float = 120.0
    nominal_error_mm: float = 10.0
    nominal_error_deg: float = 1.0
    hold_s: float = 1.0
    move_s: float = 1.5


@dataclass(frozen=True)
class MocapSpec:
    """The mocap export: Motive CSV at ``rate_hz``, ``up_axis`` 'y' (Motive's default) or 'z', ``units``.
    Noise is white per sample (``noise_mm`` per axis, ``noise_deg`` per axis); ``dropouts_per_min`` lost-
    tracking spans per body and minute, each ``dropout_s`` long."""

    file: str = "mocap/take.csv"
    rate_hz: float = 120.0
    up_axis: str = "y"
    units: str = "m"
    noise_mm: float = 0.3
    noise_deg: float = 0.05
    dropouts_per_min: float = 1.5
    dropout_s: tuple[float, float] = (0.03, 0.3)
    capture_bias_mm: float = 0.0
    """Per board capture (each hold) a constant pose error (:mod:`.mocap_errors`): translation N(0, this) per
    axis, plus the part a rotation error about the marker cluster's centre gives the marker origin. This and
    the other capture errors below apply where the size says ``mocap_capture_errors``."""
    capture_bias_deg: float = 0.0
    """... and rotation N(0, this) per axis (the markers re-seen slightly differently when the board stops)."""
    outlier_captures: int = 0
    """Board captures whose error is drawn with ``outlier_mm`` / ``outlier_deg`` instead (a marker swap)."""
    outlier_mm: float = 4.0
    outlier_deg: float = 0.4
    latency_s: float = 0.0
    """The mocap reports every body's pose this late (its samples show the pose of ``t - latency_s``)."""


@dataclass(frozen=True)
class ObjectStudioSpec:
    """One tracked instance: name, class, BOP obj_id, procedural model kind (see MODEL_KINDS), motion
    ('static', 'random' smooth loop, 'scripted' back-and-forth line) and top speed (mm/s)."""

    name: str
    object_class: str
    obj_id: int
    model: str
    motion: str = "static"
    max_speed_mm_s: float = 1000.0


@dataclass(frozen=True)
class MoverSpec:
    """Untracked movers of the recording (:mod:`.movers`): ``people`` workers (capsule figures) pacing back
    and forth at up to a speed drawn from ``person_speed_mm_s`` and ``vehicles`` forklifts at up to
    ``vehicle_speed_mm_s``, each placed so that it crosses the line of sight between a tracked object and
    a camera during the recording (the mocap does not see them; they hide parts of tracked objects)."""

    people: int = 0
    vehicles: int = 0
    person_speed_mm_s: tuple[float, float] = (1000.0, 1500.0)
    vehicle_speed_mm_s: float = 2500.0


@dataclass(frozen=True)
class SizeSpec:
    """How much one ``--size`` generates.

    Attributes:
        cameras: names of the cameras used (subset of the rig), empty = all.
        scale: image scale (0.5 = half resolution; K scaled accordingly).
        board_captures: mocap-tracked board captures (localisation).
        board_distance_mm: range of board distances from the camera it is shown to.
        intrinsics_views: close-up board images per camera (intrinsics/, before the take).
        intrinsics_distance_mm, intrinsics_tilt_deg: the close-ups' board distance from the camera and tilt
            (angle between the board normal and the line of sight), each drawn uniformly from its range.
        snaps: recording snaps (all cameras at ``fps``).
        masked_frames: frames per camera with hand-drawn masks.
        samples: Cycles samples per pixel.
        board_walk, mocap_capture_errors, clock_*, hardware_triggered, board_wobble_deg, take_s: see the
            fields.
    """

    cameras: tuple[str, ...] = ()
    scale: float = 1.0
    board_captures: int = 20
    board_distance_mm: tuple[float, float] = (3000.0, 8000.0)
    intrinsics_views: int = 10
    intrinsics_distance_mm: tuple[float, float] = (1700.0, 3200.0)
    intrinsics_tilt_deg: tuple[float, float] = (0.0, 45.0)
    intrinsics_tracked: bool = False
    """Issue 20: the close-ups are taken while the mocap records (a person holds the tracked board near each
    camera in turn before the walk): they are board captures with a tracked pose (``board/``, the mocap's
    errors as any capture's) that join the joint solve, instead of untracked ``intrinsics/`` images."""
    snaps: int = 20
    masked_frames: int = 3
    samples: int = 8
    board_walk: bool = False
    """Board captures carried through the hall along a walk by a person who stops, turns the board roughly
    towards the cameras in turn and holds it (:mod:`.board_path`), so that far, small and oblique views are
    common; False: planned per camera (``studio._board_poses``)."""
    mocap_capture_errors: bool = False
    """Apply the mocap's per-capture bias, outlier captures and latency (``MocapSpec.capture_bias_*``,
    ``outlier_*``, ``latency_s``; :mod:`.mocap_errors`)."""
    clock_origin_s: float = 0.0
    """Issue 13: the camera clocks count from this origin (e.g. epoch seconds): a camera reads about
    ``clock_origin_s + t_mocap_s``; it is their ``clock_ref_s``."""
    clock_spread_s: float = 0.0
    """Issue 13: per-camera clock offsets drawn over +-this (s) on top of the rig's small ones."""
    clock_drift_ppm: float = 0.0
    """Issue 13: per-camera clock drifts drawn over +-this (ppm)."""
    hardware_triggered: tuple[str, ...] = ()
    """Issue 13: cameras triggered by the mocap's sync output: every image on a mocap frame, stamped with
    ``mocap_frame`` (no clock, no trigger phase, no jitter)."""
    board_wobble_deg: float = 0.0
    """Issue 13: the hand-held board is never still: a wobble of up to this (deg per axis, 0.2-0.5 Hz) on
    top of its holds and moves, seen by the cameras and the mocap alike (makes the clock observable)."""
    take_s: float = 0.0
    """Issue 13: the take lasts at least this (s): the board captures are spread over it (the board carried
    and moved between them), the recording at its end; long enough for clock drift to matter. Adds mocap
    samples, no images."""
    people: int = -1
    """Issue 15: this size's count of untracked workers instead of ``[movers] people`` (-1: that count). The
    movers are drawn in order (vehicles, then people) from their own seeded stream, so fewer people keep the
    first ones where they were and change nothing else but the photos they were in."""


@dataclass(frozen=True)
class StudioSpec:
    """A whole studio definition (see the module docstring); ``path`` is the TOML it came from."""

    name: str
    room: RoomSpec
    light: LightSpec
    cameras: CameraRigSpec
    board: BoardStudioSpec
    mocap: MocapSpec
    objects: tuple[ObjectStudioSpec, ...]
    sizes: dict = field(default_factory=dict)
    path: Path | None = None
    movers: MoverSpec = MoverSpec()

    def size(self, name: str) -> SizeSpec:
        if name not in self.sizes:
            raise InputError(f"studio has no size {name!r} (sizes: {', '.join(sorted(self.sizes))})", self.path)
        return self.sizes[name]


# -- parsing --------------------------------------------------------------------------------------------------

def _typed(value, default, path: Path, where: str):
    """Coerce ``value`` to the type of ``default`` (tuples element-wise), or raise InputError."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true/false, got {value!r}", path)
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {value!r}", path)
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {value!r}", path)
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {value!r}", path)
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise InputError(f"{where}: expected a list, got {value!r}", path)
        if default and len(value) != len(default) and not isinstance(default[0], str):
            raise InputError(f"{where}: expected {len(default)} values, got {len(value)}", path)
        proto = default[0] if default else ""
        return tuple(_typed(v, proto, path, f"{where}[{i}]") for i, v in enumerate(value))
    raise AssertionError(default)


def _table(cls, data: dict, path: Path, where: str, **required):
    """Build dataclass ``cls`` from TOML table ``data`` using the dataclass defaults as types."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a table", path)
    defaults = {f.name: f.default for f in cls.__dataclass_fields__.values()}
    unknown = sorted(set(data) - set(defaults) - set(required))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}", path)
    values = dict(required)
    for key, default in defaults.items():
        if key in values:
            continue
        if key in data:
            values[key] = _typed(data[key], default, path, f"{where}.{key}")
    return cls(**values)


def _check_range(pair, where: str, path: Path, positive: bool = False):
    if pair[0] > pair[1] or (positive and pair[0] <= 0):
        raise InputError(f"{where}: expected [lo, hi] with lo <= hi{' and lo > 0' if positive else ''}, "
                         f"got {list(pair)}", path)


def load_studio(path: str | Path) -> StudioSpec:
    """Read a studio TOML. Raises InputError naming the file and the key on any problem."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise InputError("studio file not found", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"invalid TOML: {exc}", path) from None
    fmt = data.get("format", STUDIO_FORMAT)
    if fmt != STUDIO_FORMAT:
        raise InputError(f"unsupported format {fmt!r}, expected {STUDIO_FORMAT!r}", path)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise InputError("name: expected a non-empty string", path)
    known = {"format", "name", "room", "light", "cameras", "board", "mocap", "objects", "sizes", "movers"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise InputError(f"unknown top-level key(s) {', '.join(unknown)}", path)
    room = _table(RoomSpec, data.get("room", {}), path, "room")
    light = _table(LightSpec, data.get("light", {}), path, "light")
    cams = _table(CameraRigSpec, data.get("cameras", {}), path, "cameras")
    board = _table(BoardStudioSpec, data.get("board", {}), path, "board")
    mocap = _table(MocapSpec, data.get("mocap", {}), path, "mocap")
    movers = _table(MoverSpec, data.get("movers", {}), path, "movers")
    if movers.people < 0 or movers.vehicles < 0 or movers.vehicle_speed_mm_s <= 0:
        raise InputError("movers: people and vehicles must be >= 0 and vehicle_speed_mm_s > 0", path)
    _check_range(movers.person_speed_mm_s, "movers.person_speed_mm_s", path, positive=True)
    _check_cameras(cams, path)
    _check_board(board, path)
    _check_mocap(mocap, path)
    objs = _objects(data.get("objects", []), path)
    sizes = _sizes(data.get("sizes", {}), cams, path)
    return StudioSpec(name=name, room=room, light=light, cameras=cams, board=board, mocap=mocap,
                      objects=tuple(objs), sizes=sizes, path=path, movers=movers)


def _check_cameras(cams: CameraRigSpec, path: Path) -> None:
    for key in ("mount_height_mm", "fx_px", "fy_over_fx"):
        _check_range(getattr(cams, key), f"cameras.{key}", path, positive=True)
    for key in ("k1", "k2"):
        _check_range(getattr(cams, key), f"cameras.{key}", path)
    if not cams.names or len(set(cams.names)) != len(cams.names):
        raise InputError("cameras.names: expected unique names", path)
    if cams.fps <= 0 or cams.width < 16 or cams.height < 16:
        raise InputError("cameras: fps must be > 0 and the image at least 16 x 16 px", path)


def _check_board(board: BoardStudioSpec, path: Path) -> None:
    if board.cols < 2 or board.rows < 2 or board.square_mm <= 0:
        raise InputError("board: need cols, rows >= 2 and square_mm > 0", path)
    if (board.cols + 1) * board.square_mm > board.width_mm or (board.rows + 1) * board.square_mm > board.height_mm:
        raise InputError(f"board: {board.cols + 1} x {board.rows + 1} squares of {board.square_mm} mm do not fit "
                         f"the {board.width_mm} x {board.height_mm} mm sheet", path)


def _check_mocap(mocap: MocapSpec, path: Path) -> None:
    if mocap.up_axis not in ("y", "z") or mocap.units not in ("m", "cm", "mm"):
        raise InputError("mocap: up_axis must be 'y' or 'z' and units 'm', 'cm' or 'mm'", path)
    if mocap.rate_hz <= 0:
        raise InputError("mocap.rate_hz must be > 0", path)
    _check_range(mocap.dropout_s, "mocap.dropout_s", path, positive=True)
    if min(mocap.capture_bias_mm, mocap.capture_bias_deg, mocap.outlier_mm, mocap.outlier_deg, mocap.latency_s,
           mocap.outlier_captures) < 0:
        raise InputError("mocap: capture_bias_*, outlier_*, latency_s must be >= 0", path)


def _objects(raw_objs: object, path: Path) -> list[ObjectStudioSpec]:
    """The ``[[objects]]`` tables: names unique, one model kind per obj_id."""
    if not isinstance(raw_objs, list) or not raw_objs:
        raise InputError("objects: expected a non-empty array of tables [[objects]]", path)
    objs = [_object(o, f"objects[{i}]", path) for i, o in enumerate(raw_objs)]
    names = [o.name for o in objs]
    if len(set(names)) != len(names):
        raise InputError("objects: duplicate names", path)
    for oid in {o.obj_id for o in objs}:
        kinds = {o.model for o in objs if o.obj_id == oid}
        if len(kinds) > 1:
            raise InputError(f"objects: obj_id {oid} is used with different models ({', '.join(sorted(kinds))})",
                             path)
    return objs


def _object(o: object, where: str, path: Path) -> ObjectStudioSpec:
    """One ``[[objects]]`` table (at ``where``)."""
    if not isinstance(o, dict):
        raise InputError(f"{where}: expected a table", path)
    for key in ("name", "class", "obj_id", "model"):
        if key not in o:
            raise InputError(f"{where}: missing key {key!r}", path)
    o = dict(o)
    o["object_class"] = o.pop("class")
    spec = _table(ObjectStudioSpec, {k: v for k, v in o.items() if k not in ("name", "object_class", "obj_id",
                                                                              "model")},
                  path, where, name=_typed(o["name"], "", path, f"{where}.name"),
                  object_class=_typed(o["object_class"], "", path, f"{where}.class"),
                  obj_id=_typed(o["obj_id"], 0, path, f"{where}.obj_id"),
                  model=_typed(o["model"], "", path, f"{where}.model"))
    if spec.model not in MODEL_KINDS:
        raise InputError(f"{where}.model: {spec.model!r} is not one of {', '.join(MODEL_KINDS)}", path)
    if spec.motion not in MOTIONS:
        raise InputError(f"{where}.motion: {spec.motion!r} is not one of {', '.join(MOTIONS)}", path)
    if spec.obj_id < 1:
        raise InputError(f"{where}.obj_id: must be >= 1", path)
    return spec


def _sizes(raw_sizes: object, cams: CameraRigSpec, path: Path) -> dict[str, SizeSpec]:
    """The ``[sizes.NAME]`` tables, with a default for every size of :data:`SIZES` not given."""
    if not isinstance(raw_sizes, dict):
        raise InputError("sizes: expected a table of tables", path)
    sizes = {}
    for sname, s in raw_sizes.items():
        size = _table(SizeSpec, s, path, f"sizes.{sname}")
        unknown_cams = sorted(set(size.cameras) - set(cams.names))
        if unknown_cams:
            raise InputError(f"sizes.{sname}.cameras: unknown camera(s) {', '.join(unknown_cams)}", path)
        if not 0.05 <= size.scale <= 1.0:
            raise InputError(f"sizes.{sname}.scale: expected 0.05 .. 1", path)
        if size.board_captures < 1 or size.snaps < 1 or size.samples < 1:
            raise InputError(f"sizes.{sname}: board_captures, snaps and samples must be >= 1", path)
        _check_range(size.board_distance_mm, f"sizes.{sname}.board_distance_mm", path, positive=True)
        if size.people < -1:
            raise InputError(f"sizes.{sname}.people: expected >= 0 (or -1: the [movers] count)", path)
        _check_range(size.intrinsics_distance_mm, f"sizes.{sname}.intrinsics_distance_mm", path, positive=True)
        _check_range(size.intrinsics_tilt_deg, f"sizes.{sname}.intrinsics_tilt_deg", path)
        if size.intrinsics_tilt_deg[0] < 0 or size.intrinsics_tilt_deg[1] > 75:
            raise InputError(f"sizes.{sname}.intrinsics_tilt_deg: expected degrees within 0 .. 75, got "
                             f"{list(size.intrinsics_tilt_deg)}", path)
        sizes[sname] = size
    for sname in SIZES:
        sizes.setdefault(sname, SizeSpec())
    return sizes
