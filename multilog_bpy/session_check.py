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
from .imageio import image_problem
from .mesh import read_ply
from .session import IMAGE_SUFFIXES, Session, load_session, read_timestamps


class Problem(str):
    """One problem line and its ``kind`` (``session_rules`` decides from it which command may go on):

    * ``"frame"``: one frame image is missing, truncated or corrupt (``annotate`` drops that image);
    * ``"board"``: a camera has no board images, or the board's body is not tracked (only ``calibrate``
      needs them);
    * ``"mask"``: a hand-drawn mask is misnamed, unreadable or of the wrong size (only ``tune`` reads masks,
      and it drops such a mask with its reason);
    * ``""``: anything else, a problem for every command."""

    kind: str = ""

    def __new__(cls, text: str, kind: str = ""):
        obj = super().__new__(cls, text)
        obj.kind = kind
        return obj


MESH_EXTENT_MM = (20.0, 30000.0)
"""Plausible largest bounding-box side of a tracked object in mm; outside it the mesh is likely in m or
wrong."""


def check_session(root: str | Path) -> tuple[Session | None, list[str]]:
    """Return (session or None if it cannot even load, problems). Never raises for bad input."""
    try:
        session = load_session(root)
    except MultilogError as exc:
        return None, [str(exc)]
    problems: list[str] = []
    toml = session.root / "session.toml"
    rel = lambda p: Path(p).relative_to(session.root).as_posix() if Path(p).is_relative_to(session.root) \
        else str(p)  # noqa: E731

    # -- cameras and images ---------------------------------------------------------------------------
    if not session.cameras:
        problems.append(f"{toml}: no cameras")
    image_sizes: dict[str, tuple[int, int]] = {}
    for cam in session.cameras:
        cdir = session.camera_dir(cam.name)
        if not cdir.is_dir():
            problems.append(f"{rel(cdir)}: camera folder missing")
            continue
        if cam.intrinsics is not None and not cam.intrinsics.is_file():
            problems.append(f"{rel(cam.intrinsics)}: intrinsics file of camera {cam.name!r} not found")
        ts_path = cdir / "timestamps.csv"
        try:
            records = read_timestamps(ts_path, cam.name, session.root, sort=False)  # file order
        except MultilogError as exc:
            problems.append(str(exc))
            continue
        listed = {r.path for r in records}
        by_kind = defaultdict(list)
        for r in records:
            by_kind[r.kind].append(r)
        if not by_kind.get("board"):
            problems.append(Problem(f"{rel(cdir)}: no board images listed in timestamps.csv (needed to localize it)",
                                    kind="board"))
        counts = Counter(r.path for r in records)
        for path in sorted(p for p, n in counts.items() if n > 1):
            problems.append(f"{rel(ts_path)}: image {Path(path).relative_to(Path('cameras') / cam.name).as_posix()!r} "
                            "listed twice")
        for kind, recs in by_kind.items():  # strictly increasing in file order within a kind
            ts = np.array([r.t_cam_s for r in recs])
            bad = np.flatnonzero(np.diff(ts) <= 0)
            if bad.size:
                i = int(bad[0])
                problems.append(f"{rel(ts_path)}: {kind} timestamps not strictly increasing at "
                                f"{Path(recs[i + 1].path).name} ({ts[i + 1]:.6f} after {ts[i]:.6f})")
        sizes = defaultdict(list)
        for r in records:
            p = session.root / r.path
            if not p.is_file():
                problems.append(Problem(f"{r.path}: image listed in timestamps.csv not found",
                                        kind="frame" if r.kind == "frames" else ""))
                continue
            img, why = image_problem(p)
            if why:
                problems.append(Problem(f"{r.path}: {why}", kind="frame" if r.kind == "frames" else ""))
                continue
            sizes[(img.shape[1], img.shape[0])].append(r.path)
            image_sizes[r.path] = (img.shape[1], img.shape[0])
        if len(sizes) > 1:
            desc = ", ".join(f"{w}x{h} ({len(v)} images, e.g. {Path(v[0]).name})" for (w, h), v in sorted(sizes.items()))
            problems.append(f"{rel(cdir)}: images of more than one size: {desc}")
        for kind in ("board", "intrinsics", "frames"):
            d = cdir / kind
            if d.is_dir():
                for p in sorted(d.iterdir()):
                    if p.suffix.lower() in IMAGE_SUFFIXES and rel(p) not in listed:
                        problems.append(f"{rel(p)}: image has no timestamp in timestamps.csv")

    # -- objects and meshes -----------------------------------------------------------------------------
    ids = defaultdict(set)
    mesh_checked: dict[Path, float | None] = {}     # mesh file -> largest extent (None: unusable), once each
    extents: dict[str, float] = {}
    for obj in session.objects:
        if obj.obj_id < 1:
            problems.append(f"{toml}: object {obj.name!r}: obj_id must be >= 1, got {obj.obj_id}")
        key = obj.mesh.resolve()
        ids[obj.obj_id].add(key)
        if key not in mesh_checked:
            mesh_checked[key] = _check_mesh(obj.mesh, obj.name, rel, problems)
        if mesh_checked[key] is not None:
            extents[obj.name] = mesh_checked[key]
    for oid, meshes in sorted(ids.items()):
        if len(meshes) > 1:
            problems.append(f"{toml}: obj_id {oid} is used with different meshes: "
                            f"{', '.join(sorted(rel(m) for m in meshes))}")
    names = [o.body for o in session.objects] + [session.board.body]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        problems.append(f"{toml}: mocap body used by more than one object/board: {', '.join(dup)}")

    # -- mocap --------------------------------------------------------------------------------------------
    for f in session.mocap.files:
        if not f.is_file():
            problems.append(f"{rel(f)}: mocap file not found")
    if not any("mocap file not found" in p for p in problems):
        problems.extend(_check_mocap(session, extents))

    # -- masks ----------------------------------------------------------------------------------------------
    mdir = session.masks_dir()
    if mdir.is_dir():
        cams = {c.name for c in session.cameras}
        objs = {o.name for o in session.objects}

        def mask_problem(text: str) -> None:
            problems.append(Problem(text, kind="mask"))

        for cdir in sorted(p for p in mdir.iterdir() if p.is_dir()):
            if cdir.name not in cams:
                mask_problem(f"{rel(cdir)}: mask folder for unknown camera {cdir.name!r}")
                continue
            recs = {Path(r.path).stem: r.path for r in _safe_records(session, cdir.name)}
            stems = set(recs)
            for m in sorted(cdir.glob("*.png")):
                if "__" not in m.stem:
                    mask_problem(f"{rel(m)}: mask name must be <image stem>__<object name>.png")
                    continue
                stem, oname = m.stem.rsplit("__", 1)
                if oname not in objs:
                    mask_problem(f"{rel(m)}: mask of unknown object {oname!r}")
                if stem not in stems:
                    mask_problem(f"{rel(m)}: mask of an image {stem!r} that camera {cdir.name!r} does not list")
                    continue
                mask, why = image_problem(m)
                size = image_sizes.get(recs[stem])
                if why:
                    mask_problem(f"{rel(m)}: hand mask unreadable: {why}")
                elif size is not None and (mask.shape[1], mask.shape[0]) != size:
                    mask_problem(f"{rel(m)}: mask is {mask.shape[1]}x{mask.shape[0]}, its image {size[0]}x{size[1]}")
    return session, problems


def _check_mesh(path: Path, name: str, rel, problems: list) -> float | None:
    """Check one mesh file (once, whichever objects share it); its largest extent in mm, None if unusable."""
    try:
        mesh = read_ply(path)
    except MultilogError as exc:
        problems.append(str(exc))
        return None
    if len(mesh.faces) == 0:
        problems.append(f"{rel(path)}: mesh of {name!r} has no faces")
        return None
    lo, hi = mesh.bounds_mm
    extent = float((hi - lo).max())
    if not MESH_EXTENT_MM[0] <= extent <= MESH_EXTENT_MM[1]:
        problems.append(f"{rel(path)}: largest extent {extent:g} is implausible for mm "
                        f"(expected {MESH_EXTENT_MM[0]:g}..{MESH_EXTENT_MM[1]:g}); is the mesh in metres?")
        return None
    centre = (lo + hi) / 2
    if np.linalg.norm(centre) > 0.25 * extent:
        problems.append(f"{rel(path)}: bounding-box centre {np.round(centre, 1).tolist()} mm is far from "
                        "the origin (models must have their origin at the volumetric centre)")
    return extent


def _safe_records(session: Session, camera: str):
    try:
        return session.images(camera)
    except MultilogError:
        return []


def _check_mocap(session: Session, mesh_extents_mm: dict) -> list[str]:
    """Read the mocap export(s), check that every named body is present and that its lengths can be mm."""
    try:
        from .mocap import load_session_trajectories
    except ImportError:  # the mocap room is not built yet
        return []
    try:
        trajectories = load_session_trajectories(session)
    except MultilogError as exc:
        return [str(exc)]
    problems = []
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
    return problems
