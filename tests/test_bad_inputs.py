"""The bad-input catalogue: what we refuse, what we drop (issue 21).

Every case copies the tiny studio (``tiny_session``, generated once per test run) or a dataset annotated from
it (once per module), breaks one thing, runs one command and expects one of two outcomes:

* ``error``: exit status 2, the expected text in one line that names the file, no traceback;
* ``drop``: exit status 0, the affected image or instance in ``report.json`` with the expected reason, and
  counted in the final ``dropped N images`` line;
* ``ok``: exit status 0 and the command's output file (``names``, beside the copy) written: the command does not
  read the broken file (``session_rules.COMMAND_TOLERATES``).

Add a case by appending a :class:`Case` to ``CASES``; then regenerate ``docs/bad-inputs.md`` (its table is
made from ``CASES``, and ``test_doc_is_current`` fails until it is)::

    python tests/test_bad_inputs.py --write-doc
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from multilog_bpy.calibration import read_calibration, write_calibration
from multilog_bpy.cli import main as cli_main
from multilog_bpy.errors import InputError
from multilog_bpy.mesh import Mesh, read_ply, write_ply

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "bad-inputs.md"
FRAME = "cameras/cam01/frames/frame_000000.jpg"
BOARD = "cameras/cam01/board/board_0000.png"


# -- how to break a session ---------------------------------------------------------------------------------
def _sub(path: Path, old: str, new: str, count: int = 1) -> None:
    text = path.read_text()
    assert old in text, (path, old)
    path.write_text(text.replace(old, new, count))


def metres_under_mm_header(s: Path) -> None:
    _sub(s / "mocap/take.csv", "Length Units,Meters", "Length Units,Millimeters")


def metres_under_cm_header(s: Path) -> None:
    _sub(s / "mocap/take.csv", "Length Units,Meters", "Length Units,Centimeters")


def truncate_jpeg_frame(s: Path) -> None:
    p = s / FRAME
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def corrupt_png_board(s: Path) -> None:
    p = s / BOARD
    data = bytearray(p.read_bytes())
    i = data.find(b"IDAT") + 40
    data[i] ^= 0x5A
    p.write_bytes(bytes(data))


def misspelt_key(s: Path) -> None:
    _sub(s / "session.toml", "T_marker_model =", "T_marker_modl =")


def swapped_frame_times(s: Path) -> None:
    p = s / "cameras/cam01/timestamps.csv"
    t = dict(line.split(",", 1) for line in p.read_text().splitlines()[1:])
    a, b = "frames/frame_000001.jpg", "frames/frame_000002.jpg"
    _sub(p, f"{a},{t[a]}", f"{a},{t[b]}")
    _sub(p, f"{b},{t[b]}", f"{b},{t[a]}")


def ply_without_vertices(s: Path) -> None:
    (s / "models/obj_000002.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                                              "property float y\nproperty float z\nelement face 0\n"
                                              "property list uchar int vertex_indices\nend_header\n")


def ply_with_nan_vertex(s: Path) -> None:
    m = read_ply(s / "models/obj_000002.ply")
    v = m.vertices_mm.copy()
    v[3, 1] = np.nan
    write_ply(s / "models/obj_000002.ply", Mesh(v, m.faces))


def ply_in_metres(s: Path) -> None:
    m = read_ply(s / "models/obj_000003.ply")
    write_ply(s / "models/obj_000003.ply", Mesh(m.vertices_mm / 1000.0, m.faces))


def unreadable_mask(s: Path) -> None:
    p = s / "masks/cam01/frame_000000__box_1.png"
    p.write_bytes(p.read_bytes()[:60])


def calibration_without_cam03(s: Path) -> None:
    cal = read_calibration(s / "truth/calibration.json")
    cams = {k: v for k, v in cal.cameras.items() if k != "cam03"}
    write_calibration(s / "truth/calibration.json", dataclasses.replace(cal, cameras=cams))


def foreign_out_folder(s: Path) -> None:
    out = s.parent / "out"
    (out / "models").mkdir(parents=True)
    (out / "stats.md").write_text("my notes\n")
    (out / "models/obj_000001.ply").write_text("my model\n")


def out_is_a_file(s: Path) -> None:
    (s.parent / "out").write_text("a file\n")


def out_below_a_file(s: Path) -> None:
    (s.parent / "blocker").write_text("a file\n")


# -- how to break a dataset ---------------------------------------------------------------------------------
def _edit_json(path: Path, fn) -> None:
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def pose_moved_50mm(d: Path) -> None:
    def move(gt):
        gt["0"][0]["cam_t_m2c"][0] += 50.0
    _edit_json(d / "train/000001/scene_gt.json", move)


def pose_moved_50mm_along_the_view(d: Path) -> None:
    def move(gt):
        gt["0"][0]["cam_t_m2c"][2] += 50.0
    _edit_json(d / "train/000001/scene_gt.json", move)


def scene_gt_deleted(d: Path) -> None:
    (d / "train/000002/scene_gt.json").unlink()


def merged_coco_bbox_edited(d: Path) -> None:
    def edit(doc):
        doc["annotations"][0]["bbox"][2] += 4
    _edit_json(d / "coco_train.json", edit)


def scene_gt_a_list(d: Path) -> None:
    p = d / "train/000001/scene_gt.json"
    p.write_text(json.dumps(list(json.loads(p.read_text()).values())))


def merged_coco_a_list(d: Path) -> None:
    p = d / "coco_train.json"
    p.write_text(json.dumps([json.loads(p.read_text())]))


def merged_coco_annotation_dropped(d: Path) -> None:
    def drop(doc):
        del doc["annotations"][2]
    _edit_json(d / "coco_train.json", drop)


def orphan_temporary(d: Path) -> None:
    (d / "train/000001/mask/.000000_000000.k2j3h4g5.tmp.png").write_bytes(b"")


# -- the commands -----------------------------------------------------------------------------------------
def check(s: Path) -> list[str]:
    return ["session", "check", str(s)]


def annotate(s: Path, out: str = "ds") -> list[str]:
    return ["-q", "annotate", str(s), "--calibration", str(s / "truth/calibration.json"), "--out",
            str(s.parent / out), "--renderer", "numpy", "--no-progress"]


def calibrate(s: Path, out: str = "cal.json") -> list[str]:
    return ["-q", "calibrate", str(s), "--out", str(s.parent / out)]


def validate(d: Path) -> list[str]:
    return ["validate", str(d)]


def report(d: Path) -> list[str]:
    return ["report", str(d), "--out", str(d.parent / "blocker" / "report.html")]


@dataclass(frozen=True)
class Case:
    """One bad input.

    Attributes:
        id: the pytest id.
        what: the bad input, in words (the doc's first column).
        breaks: 'session' (a copy of the tiny studio) or 'dataset' (a copy of the dataset annotated from it).
        breaker: changes the copy in place.
        command: argv for ``multilog`` from the copy's path.
        expect: 'error', 'drop' or 'ok'.
        line: text the error line / the drop reason must hold (a regular expression).
        names: what the line must name (a path fragment), for errors; for 'ok', the output file.
    """

    id: str
    what: str
    breaks: str
    breaker: Callable[[Path], None]
    command: Callable[[Path], list[str]]
    expect: str
    line: str
    names: str = ""


CASES = [
    Case("motive-metres-under-mm-header", "Motive file says `Length Units,Millimeters`, values are metres",
         "session", metres_under_mm_header, check, "error", r"the lengths look like metres, not mm", "take.csv"),
    Case("motive-metres-under-mm-header-annotate", "the same, in `annotate`", "session", metres_under_mm_header,
         annotate, "error", r"the lengths look like metres, not mm", "take.csv"),
    Case("motive-metres-under-cm-header-calibrate", "Motive file says `Centimeters`, values are metres (the take's "
         "extent is plausible for cm: caught by the board's motion seen by the cameras)", "session",
         metres_under_cm_header, calibrate, "error", r"the mocap lengths fit x100 .*is the file's length unit",
         "take.csv"),
    Case("truncated-jpeg-check", "a JPEG frame cut to half its size", "session", truncate_jpeg_frame, check,
         "error", r"truncated JPEG \(no end-of-image marker", "frame_000000.jpg"),
    Case("truncated-jpeg-annotate", "the same, in `annotate`", "session", truncate_jpeg_frame, annotate, "drop",
         r"image file unreadable: truncated JPEG", FRAME),
    Case("truncated-jpeg-calibrate", "the same, in `calibrate` (it reads the board images, not the frames)",
         "session", truncate_jpeg_frame, lambda s: calibrate(s) + ["--heldout-folds", "0"], "ok", r"", "cal.json"),
    # (without the held-out folds: they solve again from the same board views, the frames are not read either)
    Case("corrupt-png-board", "a board PNG with one byte flipped", "session", corrupt_png_board, check, "error",
         r"corrupt PNG \(CRC mismatch in chunk 'IDAT'", "board_0000.png"),
    Case("corrupt-png-board-calibrate", "the same, in `calibrate`", "session", corrupt_png_board, calibrate,
         "error", r"corrupt PNG \(CRC mismatch", "board_0000.png"),
    Case("misspelt-key", "`T_marker_modl` for `T_marker_model` in session.toml", "session", misspelt_key, check,
         "error", r"unknown key 'T_marker_modl' in \[\[objects\]\] objects\[0\]; did you mean 'T_marker_model'\?",
         "session.toml"),
    Case("misspelt-key-annotate", "the same, in `annotate`", "session", misspelt_key, annotate, "error",
         r"unknown key 'T_marker_modl'", "session.toml"),
    Case("swapped-timestamps-annotate", "two frame timestamps swapped, in `annotate`", "session",
         swapped_frame_times, annotate, "error", r"frames timestamps not strictly increasing at frame_000002\.jpg",
         "timestamps.csv"),
    Case("swapped-timestamps-calibrate", "the same, in `calibrate`", "session", swapped_frame_times, calibrate,
         "error", r"frames timestamps not strictly increasing", "timestamps.csv"),
    Case("ply-no-vertices", "a PLY with a header and 0 vertices (shared by two objects)", "session",
         ply_without_vertices, check, "error", r"the mesh has no vertices", "obj_000002.ply"),
    Case("ply-no-vertices-annotate", "the same, in `annotate`", "session", ply_without_vertices, annotate,
         "error", r"the mesh has no vertices", "obj_000002.ply"),
    Case("ply-nan-vertex", "a PLY with a NaN vertex", "session", ply_with_nan_vertex, check, "error",
         r"vertex 3 is not finite", "obj_000002.ply"),
    Case("ply-nan-vertex-annotate", "the same, in `annotate`", "session", ply_with_nan_vertex, annotate, "error",
         r"vertex 3 is not finite", "obj_000002.ply"),
    Case("ply-in-metres-annotate", "a PLY in metres, in `annotate`", "session", ply_in_metres, annotate, "error",
         r"largest extent .* is implausible for mm .*is the mesh in metres\?", "obj_000003.ply"),
    Case("unreadable-mask", "a hand mask cut after 60 bytes", "session", unreadable_mask, check, "error",
         r"hand mask unreadable: truncated PNG", "frame_000000__box_1.png"),
    Case("calibration-missing-camera", "a calibration without one of the session's cameras", "session",
         calibration_without_cam03, annotate, "drop", r"camera not in the calibration", "cam03"),
    Case("annotate-foreign-folder", "`annotate --out` into a non-empty folder that is not a dataset", "session",
         foreign_out_folder, lambda s: annotate(s, "out"), "error",
         r"folder is not empty and is not a multilog dataset", "out"),
    Case("annotate-out-is-a-file", "`annotate --out` naming a file", "session", out_is_a_file,
         lambda s: annotate(s, "out"), "error", r"dataset folder is a file; expected a folder", "out"),
    Case("annotate-out-below-a-file", "`annotate --out` below a file", "session", out_below_a_file,
         lambda s: annotate(s, "blocker/ds"), "error", r"cannot create the dataset folder: .* is a file", "blocker"),
    Case("annotate-split-empty", "`annotate --split \"\"` (with `--overwrite` it once deleted the whole folder)",
         "session", foreign_out_folder, lambda s: annotate(s, "out") + ["--split", "", "--overwrite"], "error",
         r"option split='' must be a non-empty folder name", "split"),
    Case("annotate-split-outside", "`annotate --split ../x`", "session", lambda s: None,
         lambda s: annotate(s) + ["--split", "../x"], "error", r"option split='\.\./x' must be one folder name",
         "split"),
    Case("annotate-split-hidden", "`annotate --split .multilog`", "session", lambda s: None,
         lambda s: annotate(s) + ["--split", ".multilog"], "error", r"option split='\.multilog' must not start "
         r"with '\.'", "split"),
    Case("calibrate-out-below-a-file", "`calibrate --out` below a file (refused before the solve)", "session",
         out_below_a_file, lambda s: calibrate(s, "blocker/cal.json"), "error",
         r"cannot create the calibration file: .* is a file", "blocker"),
    Case("validate-pose-moved", "`validate`: a pose in scene_gt.json moved by 50 mm", "dataset", pose_moved_50mm,
         validate, "error", r"image 0, gt 0: the pose does not match the mask or depth \(\w+ edge", "scene_gt.json"),
    Case("validate-pose-moved-along-the-view", "`validate`: a pose moved by 50 mm along the view (masks ~unchanged)",
         "dataset", pose_moved_50mm_along_the_view, validate, "error",
         r"image 0, gt 0: the pose does not match the mask or depth \(\d+ % of its visible pixels' depth lie more "
         r"than 10 mm outside the model", "scene_gt.json"),
    Case("validate-scene-gt-deleted", "`validate`: a deleted scene_gt.json", "dataset", scene_gt_deleted, validate,
         "error", r"scene_gt\.json: missing, but the scene's other files are there", "000002"),
    Case("validate-merged-coco-bbox", "`validate`: a bbox edited in coco_train.json", "dataset",
         merged_coco_bbox_edited, validate, "error", r"annotation 1: bbox differ from", "coco_train.json"),
    Case("validate-scene-gt-list", "`validate`: scene_gt.json holding a JSON list", "dataset", scene_gt_a_list,
         validate, "error", r"scene_gt\.json: expected a JSON object, got list", "train/000001"),
    Case("validate-merged-coco-list", "`validate`: coco_train.json holding a JSON list", "dataset",
         merged_coco_a_list, validate, "error", r"expected a JSON object, got list", "coco_train.json"),
    Case("validate-merged-coco-annotation-dropped", "`validate`: an annotation deleted from coco_train.json",
         "dataset", merged_coco_annotation_dropped, validate, "error", r"no annotation of .* gt \d+ \(it is in",
         "coco_train.json"),
    Case("validate-orphan-tmp", "`validate`: an orphan temporary file", "dataset", orphan_temporary, validate,
         "error", r"orphan temporary file of an interrupted write", ".tmp.png"),
    Case("report-out-below-a-file", "`report --out` below a file", "dataset", lambda d: out_below_a_file(d),
         report, "error", r"cannot create the report file: .* is a file", "blocker"),
]


# -- fixtures and the runner --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dataset(tiny_session, tmp_path_factory) -> Path:
    """The tiny studio annotated with the numpy rasteriser at its true calibration (read-only: copy it)."""
    out = tmp_path_factory.mktemp("bad_inputs_ds") / "ds"
    assert cli_main(annotate(tiny_session, str(out))) == 0
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def run_case(case: Case, tiny_session: Path, dataset: Path, tmp_path: Path, capsys) -> tuple[int, str, str]:
    target = _copy(tiny_session if case.breaks == "session" else dataset, tmp_path / "copy")
    case.breaker(target)
    capsys.readouterr()
    rc = cli_main(case.command(target))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tiny_session, dataset, tmp_path, capsys):
    rc, out, err = run_case(case, tiny_session, dataset, tmp_path, capsys)
    assert "Traceback" not in out + err
    if case.expect == "error":
        assert rc == 2, (rc, out, err)
        final = [ln for ln in err.splitlines() if ln.startswith("multilog: error: ")]
        if final:                       # a command that stops: one error line (logs above it are not it)
            assert len(final) == 1 and re.search(case.line, final[0]), (case.line, err)
            lines = final
        else:                           # session check, validate: one line per problem on stdout
            lines = [ln for ln in out.splitlines() if re.search(case.line, ln)]
            assert len(lines) == 1, (case.line, out, err)        # one line, never repeated
        assert case.names in lines[0], (case.names, lines[0])
        return
    if case.expect == "ok":
        assert rc == 0, (rc, out, err)
        assert (tmp_path / case.names).is_file(), list(tmp_path.iterdir())
        return
    assert case.expect == "drop"
    assert rc == 0, (rc, out, err)
    rep = json.loads((tmp_path / "ds" / "report.json").read_text())
    drops = [d for d in rep["drops"] if re.search(case.line, d["reason"])]
    assert drops and all(case.names in (d["image"] + d["camera"]) for d in drops), rep["drops"]
    n_images = sum(1 for d in rep["drops"] if d["object"] is None)
    assert n_images == rep["summary"]["images_dropped"] >= len([d for d in drops if d["object"] is None])
    assert f"dropped {n_images} images" in out, out


# -- behaviours around the catalogue (one each) ------------------------------------------------------------
def test_foreign_folder_is_left_as_it_was(tiny_session, tmp_path, capsys):
    s = _copy(tiny_session, tmp_path / "copy")
    foreign_out_folder(s)
    assert cli_main(annotate(s, "out")) == 2
    assert (s.parent / "out" / "stats.md").read_text() == "my notes\n"
    assert sorted(p.name for p in (s.parent / "out").rglob("*")) == ["models", "obj_000001.ply", "stats.md"]
    (s.parent / "out" / ".draft.tmp.txt").write_text("mine\n")    # named like our temporaries, but not ours
    assert cli_main(annotate(s, "out") + ["--overwrite"]) == 0      # the user asked for it
    assert (s.parent / "out" / ".draft.tmp.txt").read_text() == "mine\n"


def test_shared_mesh_error_once_and_session_check_lists_it(tiny_session, tmp_path, capsys):
    s = _copy(tiny_session, tmp_path / "copy")
    ply_without_vertices(s)          # obj_000002.ply is the mesh of box_1 and box_2
    capsys.readouterr()
    assert cli_main(check(s)) == 2
    out = capsys.readouterr().out
    assert out.count("obj_000002.ply") == 1 and "1 problem(s) found" in out, out


def test_failed_annotate_leaves_nothing_a_corrected_rerun_refuses(tiny_session, tmp_path):
    from multilog_bpy.dataset.annotate import (
        AnnotateOptions,
        annotate as annotate_fn,
        annotation_objects,
        session_inputs,
    )
    from multilog_bpy.dataset.raster import RasterBackend
    from multilog_bpy.errors import MultilogError

    s = _copy(tiny_session, tmp_path / "copy")
    calibration_without_cam03(s)      # the first try: a calibration short of a camera, and a renderer that fails
    inputs = session_inputs([s], [s / "truth/calibration.json"])
    render = RasterBackend(annotation_objects(inputs))
    calls = []

    class CrashesOnTheThird:
        name, accepts_distorted = render.name, render.accepts_distorted

        def render_many(self, jobs):
            for key, image in render.render_many(jobs):
                calls.append(1)
                if len(calls) == 3:
                    raise MultilogError("renderer crashed")
                yield key, image

        def close(self):
            return None

    crashes_on_the_third = CrashesOnTheThird()

    out = tmp_path / "ds"
    with pytest.raises(MultilogError, match="renderer crashed"):
        annotate_fn(inputs, out, crashes_on_the_third, AnnotateOptions(progress=False, workers=1))
    assert list((out / ".multilog" / "records").rglob("*.json"))        # it got as far as some images
    shutil.copy(tiny_session / "truth/calibration.json", s / "truth/calibration.json")     # corrected
    inputs = session_inputs([s], [s / "truth/calibration.json"])
    res = annotate_fn(inputs, out, render, AnnotateOptions(progress=False))      # no overwrite needed
    assert res.images_written == 10 and res.images_dropped == 0
    with pytest.raises(InputError, match="made with other options or inputs"):  # a finished one is kept
        annotate_fn(inputs, out, render, AnnotateOptions(progress=False, min_px_visib=5))


def test_orphan_temporaries_removed_on_resume(tiny_session, dataset, tmp_path, capsys):
    s = _copy(tiny_session, tmp_path / "copy")
    d = _copy(dataset, tmp_path / "ds")
    orphan_temporary(d)
    (d / ".multilog" / ".run.x1y2z3w4.tmp.json").write_bytes(b"{")
    assert cli_main(validate(d)) == 2
    assert cli_main(annotate(s, "ds")) == 0
    assert not [p for p in d.rglob(".*") if ".tmp" in p.name]
    capsys.readouterr()
    assert cli_main(validate(d)) == 0, capsys.readouterr().out


def test_the_tolerance_of_the_pose_check_is_not_loose(dataset, tmp_path):
    """A 50 mm move across the view (masks) or along it (depth) is caught on most instances of a scene; the
    dataset as written has no violation (at the true poses every visible depth pixel lies within 10 mm of the
    model's hull: measured 0 % outside on all 90 instances of the tiny studio)."""
    from multilog_bpy.dataset.validate import validate_dataset

    assert validate_dataset(dataset)["violations"] == []
    d = _copy(dataset, tmp_path / "ds")
    gt_path = d / "train/000003/scene_gt.json"
    gt = json.loads(gt_path.read_text())
    n = sum(len(v) for v in gt.values())
    for insts in gt.values():
        for g in insts:
            g["cam_t_m2c"][1] += 50.0          # 50 mm down in the camera frame
    gt_path.write_text(json.dumps(gt))
    v = [x for x in validate_dataset(d)["violations"] if "the pose does not match" in x]
    assert len(v) >= n // 2, (len(v), n)
    for insts in gt.values():
        for g in insts:
            g["cam_t_m2c"][1] -= 50.0          # back, and 50 mm farther away along the view
            g["cam_t_m2c"][2] += 50.0
    gt_path.write_text(json.dumps(gt))
    v = [x for x in validate_dataset(d)["violations"] if "visible pixels' depth" in x]
    assert len(v) >= n // 2, (len(v), n)


def test_toolkit_pixel_convention_validates_and_still_catches_a_moved_pose(tiny_session, tmp_path, capsys):
    """A ``--pixel-convention toolkit`` dataset (masks and depth rendered with cx, cy - 0.5) is clean at its
    true poses; the 50 mm moves of the catalogue are still caught (masks across the view, depth along it)."""
    from multilog_bpy.dataset.validate import validate_dataset

    d = tmp_path / "ds"
    assert cli_main(annotate(tiny_session, str(d)) + ["--pixel-convention", "toolkit"]) == 0
    assert json.loads((d / "dataset_params.json").read_text())["pixel_convention"] == "toolkit"
    assert validate_dataset(d)["violations"] == []
    for breaker, what in ((pose_moved_50mm, "edge"), (pose_moved_50mm_along_the_view, "visible pixels' depth")):
        e = _copy(d, tmp_path / breaker.__name__)
        breaker(e)
        v = validate_dataset(e)["violations"]
        assert [x for x in v if "image 0, gt 0: the pose does not match" in x and what in x], v


@pytest.mark.parametrize("split", ["", ".", "..", "../x", "a/b", ".multilog", "models"])
def test_split_option_is_one_plain_folder_name(split):
    from multilog_bpy.dataset.annotate import AnnotateOptions

    with pytest.raises(InputError, match=r"option split="):
        AnnotateOptions(split=split)
    AnnotateOptions(split="val_2")            # a plain name is fine


def test_overwrite_discards_only_inside_and_never_trusts_the_old_split(tmp_path):
    """``claim_folder`` with --overwrite: a run.json naming split '' or '../x' (edited by hand) deletes neither
    the dataset folder nor a folder beside it; the old run's finished-run files go, so a stopped overwrite
    does not look finished; the user's own files stay."""
    from multilog_bpy.dataset import outdir
    from multilog_bpy.dataset.annotate import AnnotateOptions
    from multilog_bpy.dataset.annotate.resume import DISCARDED_FILES, claim_folder, rmtree_inside

    for old_split in ("", "../beside", "train"):
        root = tmp_path / f"case{len(list(tmp_path.iterdir()))}"
        out = root / "ds"
        (root / "beside").mkdir(parents=True)
        (root / "beside" / "keep.txt").write_text("mine\n")
        (out / ".multilog" / "records" / "000001").mkdir(parents=True)
        (out / ".multilog" / "run.json").write_text(json.dumps({"options": {"split": old_split}}))
        (out / "train" / "000001").mkdir(parents=True)
        (out / "notes.txt").write_text("mine\n")
        for name in DISCARDED_FILES + ("coco_train.json", "coco_val.json"):
            (out / name).write_text("{}")
        assert outdir.is_finished_dataset(out)
        claim_folder(out, {"format": "new"}, AnnotateOptions(split="train"), overwrite=True)
        assert (root / "beside" / "keep.txt").read_text() == "mine\n"
        assert (out / "notes.txt").read_text() == "mine\n"
        assert not (out / "train").exists() and not (out / ".multilog" / "records").exists()
        assert not outdir.is_finished_dataset(out)
        assert not [n for n in DISCARDED_FILES if (out / n).exists()] and not list(out.glob("coco_*.json"))
        assert json.loads((out / ".multilog" / "run.json").read_text()) == {"format": "new"}
    for bad in (out, out / "..", out.parent / "beside", out / "train" / ".." / ".."):
        with pytest.raises(InputError, match="refusing to delete"):
            rmtree_inside(out, bad)
    (out / "link").symlink_to(root / "beside")
    with pytest.raises(InputError, match="refusing to delete"):
        rmtree_inside(out, out / "link")
    assert (root / "beside" / "keep.txt").is_file()


def test_synth_out_below_a_file_is_refused_before_rendering(tmp_path, capsys):
    (tmp_path / "blocker").write_text("a file\n")
    capsys.readouterr()
    rc = cli_main(["synth", str(REPO / "scenes" / "demo_warehouse.toml"), "--out", str(tmp_path / "blocker" / "s"),
                   "--size", "tiny"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert re.search(r"cannot create the session folder: .*blocker is a file", err), err


# -- the doc -----------------------------------------------------------------------------------------------
def render_doc() -> str:
    """``docs/bad-inputs.md``, made from ``CASES``."""
    lines = ["# What we refuse, what we drop", "",
             "Generated from `tests/test_bad_inputs.py` (`python tests/test_bad_inputs.py --write-doc`); every row",
             "is a test on a copy of the tiny studio (or of a dataset annotated from it) changed in one place.",
             "**error**: exit status 2 and one line naming the file and the problem (no traceback). **drop**: the",
             "image or instance is left out, its reason in `report.json`, and counted in the final",
             "`dropped N images` line. **ok**: the command does not read that file and succeeds.", "",
             "| bad input | command | outcome | the line says (pattern) |", "| --- | --- | --- | --- |"]
    for c in CASES:
        argv = c.command(Path("SESSION" if c.breaks == "session" else "DATASET"))
        cmd = next(a for a in argv if not a.startswith("-"))
        cmd = "session check" if cmd == "session" else cmd
        pattern = c.line.replace("\\", "").replace("|", "\\|")
        lines.append(f"| {c.what} | `{cmd}` | {c.expect} | `{pattern}` |")
    return "\n".join(lines) + "\n"


def test_doc_is_current():
    assert DOC.is_file() and DOC.read_text() == render_doc(), \
        "docs/bad-inputs.md is out of date: run python tests/test_bad_inputs.py --write-doc"


if __name__ == "__main__":
    if sys.argv[1:] == ["--write-doc"]:
        DOC.write_text(render_doc())
        print(f"wrote {DOC}")
    else:
        print(__doc__)
