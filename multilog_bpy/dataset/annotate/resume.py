"""Resuming: the dataset's fingerprint (``.multilog/run.json``) and the per-image records that mark an
image done (``.multilog/records/<scene>/<im>.json``, written after its files)."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np

from ...errors import InputError
from ...fileio import dumps_json, read_json, write_json
from ...mesh import Mesh
from .. import bop, outdir
from .options import DATASET_FORMAT, RECORD_VERSION, AnnotateOptions, SessionInput, split_problem

log = logging.getLogger(__name__)


def _sha(obj) -> str:
    return hashlib.sha256(dumps_json(obj).encode()).hexdigest()[:16]


def _file_sha(path: Path) -> str | None:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError:
        return None
    return h.hexdigest()[:16]


def session_fingerprint(inp: SessionInput) -> dict:
    """What a dataset depends on in a session: its calibration, objects, frame list and mocap files
    (in-memory trajectories: their samples)."""
    s = inp.session
    frames = [[c.name, r.path, r.t_cam_or_none, r.mocap_frame] for c in s.cameras for r in s.images(c.name, "frames")]
    if inp.trajectories is not None:
        mocap = {b: hashlib.sha256(np.nan_to_num(t.T_mocap_marker).tobytes() + t.t_mocap_s.tobytes()
                                   + t.valid.tobytes()).hexdigest()[:16] for b, t in sorted(inp.trajectories.items())}
    else:
        mocap = [_file_sha(f) for f in s.mocap.files]
    return {"name": s.name, "calibration": _sha(inp.calibration.to_dict()), "frames": _sha(frames),
            "mocap": mocap, "max_gap_s": s.mocap.max_gap_s,
            "objects": [[o.name, o.obj_id, o.body, o.T_marker_model.tolist()] for o in s.objects]}


def dataset_fingerprint(inputs: Sequence[SessionInput], options: AnnotateOptions, renderer_name: str,
                        meshes: dict[int, Mesh]) -> dict:
    """Everything the dataset's bytes depend on (but timings)."""
    return {"format": DATASET_FORMAT, "record_version": RECORD_VERSION,
            "options": options.fingerprint_dict(), "renderer": renderer_name,
            "models": {str(k): hashlib.sha256(np.ascontiguousarray(m.vertices_mm).tobytes()
                                              + np.ascontiguousarray(m.faces).tobytes()).hexdigest()[:16]
                       for k, m in sorted(meshes.items())},
            "sessions": [session_fingerprint(i) for i in inputs]}


DISCARDED_FILES = ("dataset_info.json", bop.DATASET_PARAMS_FILE, bop.TARGETS_BOP19_FILE, bop.MULTIVIEW_TARGETS_FILE)
"""Top-level files of a finished run that ``--overwrite`` deletes with its records (with ``coco_*.json``):
an overwrite stopped before it finishes must not look finished (``outdir.is_finished_dataset``)."""


def claim_folder(out_dir: Path, fingerprint: dict, options: AnnotateOptions, overwrite: bool) -> None:
    """Write ``.multilog/run.json``; a folder made with another fingerprint is refused (InputError) unless
    ``overwrite``, which discards its records, split folder(s) and finished-run files first."""
    state_dir = out_dir / ".multilog"
    run_path = state_dir / "run.json"
    if run_path.exists():
        old = read_json(run_path)
        if old != json.loads(dumps_json(fingerprint)):
            if not overwrite and outdir.is_finished_dataset(out_dir):  # an unfinished run restarts
                raise InputError("this dataset folder was made with other options or inputs; choose another "
                                 "output folder or overwrite it", out_dir)
            old_opts = old.get("options") if isinstance(old, dict) else None
            old_split = old_opts.get("split") if isinstance(old_opts, dict) else None
            if old_split is not None and split_problem(old_split):   # a hand-edited run.json: never trusted
                log.warning("%s: run.json names split %r, not a folder name; its folder is left alone",
                            out_dir, old_split)
                old_split = None
            log.warning("%s: made with other options or inputs; discarding its records and %s/", out_dir,
                        old_split or options.split)
            rmtree_inside(out_dir, state_dir / "records")
            for split in sorted({old_split, options.split} - {None}):
                rmtree_inside(out_dir, out_dir / str(split))
            for f in [out_dir / n for n in DISCARDED_FILES] + sorted(out_dir.glob("coco_*.json")):
                if f.is_file():
                    f.unlink()
    bop.write_text_if_changed(run_path, dumps_json(fingerprint))


def rmtree_inside(out_dir: Path, path: Path) -> None:
    """Delete the folder ``path`` (missing: nothing to do) only when it lies strictly inside ``out_dir``
    (resolved: no '..', no symbolic link leading out); anything else is a bug, refused with InputError."""
    root, target = Path(out_dir).resolve(), Path(path).resolve()
    if target == root or root not in target.parents or Path(path).is_symlink():
        raise InputError(f"refusing to delete {path}: not a folder inside the dataset folder", out_dir)
    shutil.rmtree(target, ignore_errors=True)


def record_path(out_dir: Path, scene_id: int, im_id: int, sensor: str | None = None) -> Path:
    return out_dir / ".multilog" / "records" / f"{scene_id:06d}" / f"{bop.suffixed(f'{im_id:06d}.json', sensor)}"


def record_complete(rec_path: Path, out_dir: Path, split: str) -> bool:
    """Whether the image of ``rec_path`` is done: its record (of this version) and all its files exist."""
    if not rec_path.is_file():
        return False
    try:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if rec.get("version") != RECORD_VERSION:
        return False
    sdir = bop.scene_dir(out_dir, split, rec["scene_id"])
    return all((sdir / f).is_file() for f in rec.get("files", []))


def write_record(path: Path, rec: dict) -> None:
    write_json(path, rec, indent=None)
