"""Session format: loading, checking (every problem one line), and the CLI's exit codes."""

import shutil

import cv2
import numpy as np
import pytest
from sessionkit import box_mesh, write_minimal_session

from multilog_bpy.cli import main
from multilog_bpy.errors import InputError
from multilog_bpy.mesh import write_ply
from multilog_bpy.session import load_session
from multilog_bpy.session_check import check_session


@pytest.fixture
def session_dir(tmp_path):
    return write_minimal_session(tmp_path / "s")


def test_load_minimal_session(session_dir):
    s = load_session(session_dir)
    assert s.name == "minimal" and [c.name for c in s.cameras] == ["cam0"]
    assert s.cameras[0].clock_offset_s == 0.01 and s.cameras[0].clock_offset_tolerance_s == 0.0
    toml = session_dir / "session.toml"
    toml.write_text(toml.read_text().replace("clock_offset_s = 0.01", "clock_offset_s = 0.01\n"
                                                                      "clock_offset_tolerance_s = 0.25"))
    assert load_session(session_dir).cameras[0].clock_offset_tolerance_s == 0.25
    assert s.mocap.pose_error_side == "auto"  # the default: chosen by calibrate's held-out test
    assert s.board.cols == 9 and s.board.rows == 6 and s.board.T_marker_corner0[0, 3] == 100
    corners = s.board.corners_corner0_mm()
    assert corners.shape == (54, 3) and corners[1].tolist() == [100, 0, 0] and corners[9].tolist() == [0, 100, 0]
    o = s.objects[0]
    assert (o.name, o.obj_id, o.object_class, o.body) == ("klt_1", 3, "small_load_carrier", "KLT1")
    np.testing.assert_array_equal(o.T_marker_model, np.eye(4))
    board = s.images("cam0", "board")
    assert [r.path for r in board] == [f"cameras/cam0/board/{i:06d}.png" for i in range(3)]
    assert board[1].t_cam_s == pytest.approx(0.06)
    assert len(s.images("cam0", "frames")) == 2


def test_check_passes_and_cli_exit_0(session_dir, capsys):
    _, problems = check_session(session_dir)
    assert problems == []
    assert main(["session", "check", str(session_dir)]) == 0
    assert "OK" in capsys.readouterr().out


def test_check_lists_every_problem(session_dir, capsys):
    cam = session_dir / "cameras" / "cam0"
    (cam / "board" / "000001.png").unlink()                                          # missing image
    cv2.imwrite(str(cam / "frames" / "000001.png"), np.zeros((10, 20, 3), np.uint8))   # other size
    cv2.imwrite(str(cam / "frames" / "extra.png"), np.zeros((48, 64, 3), np.uint8))    # no timestamp
    ts = (cam / "timestamps.csv").read_text().replace("board/000002.png,0.070000", "board/000002.png,0.040000")
    (cam / "timestamps.csv").write_text(ts)                                           # not monotonic
    write_ply(session_dir / "meshes" / "klt.ply", box_mesh((0.6, 0.4, 0.28)))         # metres
    (session_dir / "masks" / "cam0").mkdir(parents=True)
    cv2.imwrite(str(session_dir / "masks" / "cam0" / "000000__nobody.png"), np.zeros((48, 64), np.uint8))
    _, problems = check_session(session_dir)
    text = "\n".join(problems)
    assert "board/000001.png: image listed in timestamps.csv not found" in text
    assert "images of more than one size" in text and "20x10" in text
    assert "frames/extra.png: image has no timestamp" in text
    assert "board timestamps not strictly increasing" in text
    assert "implausible for mm" in text
    assert "mask of unknown object 'nobody'" in text
    assert len(problems) == 6, text
    assert main(["session", "check", str(session_dir)]) == 2
    out = capsys.readouterr().out
    assert "6 problem(s) found" in out and "Traceback" not in out


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('name = "minimal"', ""), "missing key 'name'"),
    (lambda t: t.replace("cols = 9", 'cols = "nine"'), "board.cols: expected int"),
    (lambda t: t.replace("[0, 0, 1, 0], [0, 0, 0, 1]]", "[0, 0, -1, 0], [0, 0, 0, 1]]"), "det"),
    (lambda t: t.replace('format = "motive"', 'format = "c3d"'), "mocap.format"),
    (lambda t: t.replace('format = "motive"', 'format = "motive"\npose_error_side = "flange"'),
     "mocap.pose_error_side: 'flange' is not one of auto, marker, mocap"),
    (lambda t: t + '\n[[cameras]]\nname = "cam0"\n', "duplicate camera name(s): cam0"),
    (lambda t: t.replace("[mocap]", "[mocap"), "invalid TOML"),
    (lambda t: t.replace("clock_offset_s = 0.01", "clock_offset_s = 0.01\nclock_offset_tolerance_s = -0.5"),
     "clock_offset_tolerance_s: need a finite value >= 0 s, got -0.5"),
    (lambda t: t.replace("clock_offset_s = 0.01", "clock_offset_tolerance_s = 0.5"),
     ": clock_offset_tolerance_s without the clock_offset_s it is the tolerance of"),
])
def test_bad_session_toml_is_one_clear_error(session_dir, edit, message, capsys):
    toml = session_dir / "session.toml"
    toml.write_text(edit(toml.read_text()))
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")) as info:
        load_session(session_dir)
    assert "session.toml" in str(info.value)
    assert main(["session", "check", str(session_dir)]) == 2
    out = capsys.readouterr()
    assert "session.toml" in out.out and "Traceback" not in out.out + out.err


def test_missing_session_folder(tmp_path, capsys):
    assert main(["session", "check", str(tmp_path / "nope")]) == 2
    assert "session file not found" in capsys.readouterr().out


def test_copy_of_session_is_relocatable(session_dir, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(session_dir, moved)
    s = load_session(moved / "session.toml")
    assert s.root == moved.resolve() and s.objects[0].mesh == moved.resolve() / "meshes" / "klt.ply"


def test_check_finds_duplicate_timestamp_rows(session_dir):
    ts = session_dir / "cameras" / "cam0" / "timestamps.csv"
    ts.write_text(ts.read_text() + "frames/000001.png,0.500000\n")
    _, problems = check_session(session_dir)
    assert any("image 'frames/000001.png' listed twice" in p for p in problems), problems
