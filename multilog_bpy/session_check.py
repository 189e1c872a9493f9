"""``multilog session check``: every problem of a session folder, one line each.

Checks: session.toml parses; files exist; images are readable and of one size per camera; timestamps are
monotonic and cover the images on disk; meshes load and are plausibly in mm; names unique; object ids
valid; the mocap export reads and holds every body the session names; hand masks match images and
objects.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from .errors import MultilogError
from .imageio import image_exists, image_problem
from .mesh import read_ply
from .session import IMAGE_SUFFIXES, CameraSpec, ImageRecord, Session, load_session, read_timestamps


class Problem(str):
    """One problem line and its ``kind`` (``session_rules`` decides from it which command may go on):

    * ``"frame"``: one frame image is missing, truncated or corrupt (``annotate`` drops that image);
    * ``"board"``: a camera has no board images, or the board's body is not tracked (only ``calibrate``
      needs them);
    * ``"mask"``: a hand-drawn mask is misnamed, unreadable or of the wrong size (only ``tune`` reads masks,
      and it drops such a mask with its reason);
    * ``"glitch"``: a tracked object's body jumps or flips beyond the session's limits (``mocap.glitches``;
      ``annotate`` drops the instances at those instants with the glitch as the reason);
    * ``""``: anything else, a problem for every command."""

    kind: str = ""

    def __new__(cls, text: str, kind: str = ""):
        obj = super().__new__(cls, text)
        obj.kind = kind
        return obj


MESH_EXTENT_MM = (20.0, 30000.0)
"""Plausible largest bounding-box side of a tracked object in mm; outside it the mesh is likely in m or
wrong."""


GLITCH_LINES_PER_BODY = 5
"""At most this many glitch lines per body; the rest are counted in one more line."""


def check_session(root: str | Path, glitch_overrides: dict | None = None) -> tuple[Session | None, list[str]]:
    """Return (session or None if it cannot even load, problems). Never raises for bad input.

    ``glitch_overrides``: mocap glitch limits replacing the session's (``GlitchLimits.of_session``)."""
    try:
        session = load_session(root)
    except MultilogError as exc:
        return None, [str(exc)]
    problems: list[str] = []
    if not session.cameras:
        problems.append(f"{session.root / 'session.toml'}: no cameras")
    image_sizes: dict[str, tuple[int, int]] = {}
    for cam in session.cameras:
        problems.extend(_check_camera(session, cam, image_sizes))
    object_problems, extents = _check_objects(session)
    problems.extend(object_problems)
    for f in session.mocap.files:
        if not f.is_file():
            problems.append(f"{_rel(session, f)}: mocap file not found")
    if not any("mocap file not found" in p for p in problems):
        problems.extend(_check_mocap(session, extents, glitch_overrides or {}))
    problems.extend(_check_masks(session, image_sizes))
    return session, problems


def _rel(session: Session, p: str | Path) -> str:
    """``p`` relative to the session folder (as it is when outside it)."""
    return Path(p).relative_to(session.root).as_posix() if Path(p).is_relative_to(session.root) else str(p)


def _check_camera(session: Session, cam: CameraSpec, image_sizes: dict[str, tuple[int, int]]) -> list[str]:
    """A camera's folder, intrinsics file, timestamps and images (their sizes go into ``image_sizes``)."""
    cdir = session.camera_dir(cam.name)
    if not cdir.is_dir():
        return [f"{_rel(session, cdir)}: camera folder missing"]
    problems = []
    if cam.intrinsics is not None and not cam.intrinsics.is_file():
        problems.append(f"{_rel(session, cam.intrinsics)}: intrinsics file of camera {cam.name!r} not found")
    ts_path = cdir / "timestamps.csv"
    try:
        records = read_timestamps(ts_path, cam.name, session.root, sort=False)  # file order
    except MultilogError as exc:
        return problems + [str(exc)]
    problems.extend(_check_timestamps(session, cam.name, ts_path, records))
    problems.extend(_check_images(session, cdir, records, image_sizes))
    return problems


def _check_timestamps(session: Session, camera: str, ts_path: Path, records: list[ImageRecord]) -> list[str]:
    """Board images listed, no image twice, times strictly increasing within a kind (in file order)."""
    problems: list[str] = []
    by_kind: dict[str, list[ImageRecord]] = defaultdict(list)
    for r in records:
        by_kind[r.kind].append(r)
    if not by_kind.get("board"):
        problems.append(Problem(f"{_rel(session, ts_path.parent)}: no board images listed in timestamps.csv "
                                "(needed to localize it)", kind="board"))
    counts = Counter(r.path for r in records)
    for path in sorted(p for p, n in counts.items() if n > 1):
        problems.append(f"{_rel(session, ts_path)}: image "
                        f"{Path(path).relative_to(Path('cameras') / camera).as_posix()!r} listed twice")
    for kind, recs in by_kind.items():
        timed = [r for r in recs if np.isfinite(r.t_cam_s)]  # frame-only rows (mocap_frame) carry no clock
        ts = np.array([r.t_cam_s for r in timed])
        bad = np.flatnonzero(np.diff(ts) <= 0)
        if bad.size:
            i = int(bad[0])
            problems.append(f"{_rel(session, ts_path)}: {kind} timestamps not strictly increasing at "
                            f"{Path(timed[i + 1].path).name} ({ts[i + 1]:.6f} after {ts[i]:.6f})")
    return problems


_IMAGE_CHECKS: dict = {}
"""(path, mtime_ns, size in bytes) -> ((width, height) or None, problem or None): an image file is decoded
once per process however often it is checked (every command checks its session first; ``scripts/demo.py``
runs them all in one process, so ``calibrate``, ``tune`` and ``annotate`` do not decode every image again)."""


def _image_check(p: Path) -> tuple[tuple[int, int] | None, str | None]:
    """((width, height), None) when the image at ``p`` decodes intact, else (None, why)."""
    try:
        st = p.stat()
        key = (str(p), st.st_mtime_ns, st.st_size)
    except OSError:  # a frame of a video file (video.mp4#N): not cached
        key = None
    if key is not None and key in _IMAGE_CHECKS:
        return _IMAGE_CHECKS[key]
    img, why = image_problem(p)
    out = (None, why) if why or img is None else ((int(img.shape[1]), int(img.shape[0])), None)
    if key is not None:
        _IMAGE_CHECKS[key] = out
    return out


def _check_images(session: Session, cdir: Path, records: list[ImageRecord],
                  image_sizes: dict[str, tuple[int, int]]) -> list[str]:
    """Listed images exist, decode intact (``imageio.image_problem``) and share one size; every image on disk
    is listed. A frame's problem has kind ``frame`` (annotate drops that image)."""
    problems: list[str] = []
    sizes: dict[tuple[int, int], list[str]] = defaultdict(list)
    for r in records:
        p = session.root / r.path
        kind = "frame" if r.kind == "frames" else ""
        if not image_exists(p):  # issue 16: a frame of a video file (video.mp4#N) exists with its video
            problems.append(Problem(f"{r.path}: image listed in timestamps.csv not found", kind=kind))
            continue
        wh, why = _image_check(p)
        if why or wh is None:
            problems.append(Problem(f"{r.path}: {why}", kind=kind))
            continue
        sizes[wh].append(r.path)
        image_sizes[r.path] = wh
    if len(sizes) > 1:
        desc = ", ".join(f"{w}x{h} ({len(v)} images, e.g. {Path(v[0]).name})"
                         for (w, h), v in sorted(sizes.items()))
        problems.append(f"{_rel(session, cdir)}: images of more than one size: {desc}")
    listed = {r.path for r in records}
    for kind in ("board", "intrinsics", "frames"):
        d = cdir / kind
        if d.is_dir():
            for p in sorted(d.iterdir()):
                if p.suffix.lower() in IMAGE_SUFFIXES and _rel(session, p) not in listed:
                    problems.append(f"{_rel(session, p)}: image has no timestamp in timestamps.csv")
    return problems


def _check_objects(session: Session) -> tuple[list[str], dict[str, float]]:
    """Object ids, meshes (readable, with faces, plausibly mm, centred; each file checked once, whichever
    objects share it) and mocap body names. Also returns each object's largest mesh extent in mm."""
    toml = session.root / "session.toml"
    problems: list[str] = []
    ids: dict[int, set[Path]] = defaultdict(set)
    mesh_extent: dict[Path, float | None] = {}  # mesh file -> largest extent (None: unusable)
    extents: dict[str, float] = {}
    for obj in session.objects:
        if obj.obj_id < 1:
            problems.append(f"{toml}: object {obj.name!r}: obj_id must be >= 1, got {obj.obj_id}")
        key = obj.mesh.resolve()
        ids[obj.obj_id].add(key)
        if key not in mesh_extent:
            mesh_extent[key] = _check_mesh(session, obj.name, obj.mesh, problems)
        extent = mesh_extent[key]
        if extent is not None:
            extents[obj.name] = extent
    for oid, meshes in sorted(ids.items()):
        if len(meshes) > 1:
            problems.append(f"{toml}: obj_id {oid} is used with different meshes: "
                            f"{', '.join(sorted(_rel(session, m) for m in meshes))}")
    names = [o.body for o in session.objects] + [session.board.body]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        problems.append(f"{toml}: mocap body used by more than one object/board: {', '.join(dup)}")
    return problems, extents


def _check_mesh(session: Session, name: str, path: Path, problems: list[str]) -> float | None:
    """A mesh reads, has faces, a plausible size in mm and its origin near its bounding-box centre. Appends
    its problems; returns its largest extent in mm, None when it is unusable."""
    try:
        mesh = read_ply(path)
    except MultilogError as exc:
        problems.append(str(exc))
        return None
    if len(mesh.faces) == 0:
        problems.append(f"{_rel(session, path)}: mesh of {name!r} has no faces")
        return None
    lo, hi = mesh.bounds_mm
    extent = float((hi - lo).max())
    if not MESH_EXTENT_MM[0] <= extent <= MESH_EXTENT_MM[1]:
        problems.append(f"{_rel(session, path)}: largest extent {extent:g} is implausible for mm "
                        f"(expected {MESH_EXTENT_MM[0]:g}..{MESH_EXTENT_MM[1]:g}); is the mesh in metres?")
        return None
    centre = (lo + hi) / 2
    if np.linalg.norm(centre) > 0.25 * extent:
        problems.append(f"{_rel(session, path)}: bounding-box centre {np.round(centre, 1).tolist()} mm is far "
                        "from the origin (models must have their origin at the volumetric centre)")
    return extent


def _check_masks(session: Session, image_sizes: dict[str, tuple[int, int]]) -> list[str]:
    """Hand masks: a known camera, ``<image stem>__<object name>.png`` of a listed image and a known object,
    readable and of its image's size. Every problem has kind ``mask`` (tune drops such a mask)."""
    mdir = session.masks_dir()
    if not mdir.is_dir():
        return []
    problems: list[str] = []
    cams = {c.name for c in session.cameras}
    objs = {o.name for o in session.objects}
    for cdir in sorted(p for p in mdir.iterdir() if p.is_dir()):
        if cdir.name not in cams:
            problems.append(Problem(f"{_rel(session, cdir)}: mask folder for unknown camera {cdir.name!r}",
                                    kind="mask"))
            continue
        recs = {Path(r.path).stem: r.path for r in _safe_records(session, cdir.name)}
        for m in sorted(cdir.glob("*.png")):
            problems.extend(Problem(text, kind="mask") for text in _mask_problems(session, m, recs, objs,
                                                                                 image_sizes))
    return problems


def _mask_problems(session: Session, m: Path, recs: dict[str, str], objs: set[str],
                   image_sizes: dict[str, tuple[int, int]]) -> list[str]:
    """The problems of one hand mask ``m`` (``recs``: image stem -> listed path of its camera)."""
    if "__" not in m.stem:
        return [f"{_rel(session, m)}: mask name must be <image stem>__<object name>.png"]
    stem, oname = m.stem.rsplit("__", 1)
    problems = []
    if oname not in objs:
        problems.append(f"{_rel(session, m)}: mask of unknown object {oname!r}")
    if stem not in recs:
        return problems + [f"{_rel(session, m)}: mask of an image {stem!r} that camera {m.parent.name!r} "
                           "does not list"]
    mask, why = image_problem(m)
    size = image_sizes.get(recs[stem])
    if why or mask is None:
        problems.append(f"{_rel(session, m)}: hand mask unreadable: {why}")
    elif size is not None and (mask.shape[1], mask.shape[0]) != size:
        problems.append(f"{_rel(session, m)}: mask is {mask.shape[1]}x{mask.shape[0]}, its image "
                        f"{size[0]}x{size[1]}")
    return problems


def _safe_records(session: Session, camera: str):
    try:
        return session.images(camera)
    except MultilogError:
        return []


def _check_mocap(session: Session, mesh_extents_mm: dict, glitch_overrides: dict) -> list[str]:
    """Read the mocap export(s), check that every named body is present, that its lengths can be mm and
    that the objects' bodies do not jump or flip beyond the glitch limits."""
    try:
        from .mocap import load_session_trajectories
    except ImportError:  # the mocap room is not built yet
        return []
    try:
        trajectories = load_session_trajectories(session)
    except MultilogError as exc:
        return [str(exc)]
    problems: list[str] = []
    needed = [("board", session.board.body)] + [(f"object {o.name!r}", o.body) for o in session.objects]
    for what, body in needed:
        kind = "board" if what == "board" else ""
        if body not in trajectories:
            problems.append(Problem(f"{session.mocap.files[0]}: mocap body {body!r} of the {what} not in the "
                                    f"export (bodies: {', '.join(sorted(trajectories))})", kind))
        elif not np.any(trajectories[body].valid):
            problems.append(Problem(f"{session.mocap.files[0]}: mocap body {body!r} of the {what} is never "
                                    "tracked", kind))
    from .plausibility import units_problem

    units = units_problem(session, trajectories, mesh_extents_mm)
    if units:
        problems.append(units)
    else:                       # lengths that are not mm would make every limit wrong
        problems.extend(_check_glitches(session, trajectories, glitch_overrides))
    return problems


def _check_glitches(session: Session, trajectories: dict, overrides: dict) -> list[str]:
    """One line per mocap glitch of an object's body (at most GLITCH_LINES_PER_BODY per body), kind
    ``glitch``."""
    from .mocap.glitches import GlitchLimits, session_glitches

    problems: list[str] = []
    for body, glitches in session_glitches(session, trajectories, GlitchLimits.of_session(session, **overrides)
                                           ).items():
        src = trajectories[body].source or session.mocap.files[0]
        for g in glitches[:GLITCH_LINES_PER_BODY]:
            problems.append(Problem(f"{src}: {g.reason}, t_mocap {g.t_start_s:.3f}..{g.t_end_s:.3f} s "
                                    "(annotate drops its instances)", kind="glitch"))
        if len(glitches) > GLITCH_LINES_PER_BODY:
            problems.append(Problem(f"{src}: {len(glitches) - GLITCH_LINES_PER_BODY} more mocap glitches of body "
                                    f"{body!r} (limits too tight? mocap.max_* in session.toml)", kind="glitch"))
    return problems
