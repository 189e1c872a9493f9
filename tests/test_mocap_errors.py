"""Bad mocap files: each gives one clear FormatError naming file, row and column."""

from pathlib import Path

import pytest

from multilog_bpy.cli import main
from multilog_bpy.errors import FormatError
from multilog_bpy.mocap import read_mocap

DATA = Path(__file__).parent / "data" / "mocap"
GOOD = DATA / "motive_quat_m_yup.csv"
# File rows (1-based) of motive_quat_m_yup.csv: 1 metadata, 2 blank, 3 Type, 4 Name, 5 ID,
# 6 Rotation/Position, 7 Frame/Time, 8.. frames 0..7. Columns: 1 Frame, 2 Time, 3-6 Board quaternion
# X Y Z W, 7-9 Board position, 10 Board Mean Marker Error, 11-14 Box quaternion, 15-17 Box position, ...


def _variant(tmp_path, edit, src=GOOD):
    lines = src.read_text().split("\n")
    edit(lines)
    p = tmp_path / f"bad_{src.name}"
    p.write_text("\n".join(lines))
    return p


def _cells(lines, row, col, value):
    cells = lines[row - 1].split(",")
    cells[col - 1] = value
    lines[row - 1] = ",".join(cells)


def _fails(p, row, column, match):
    with pytest.raises(FormatError, match=match) as e:
        read_mocap(p)
    err = e.value
    assert err.path == str(p)
    assert err.row == row
    assert str(err.column).split(" ")[0] == str(column)
    assert str(p) in str(err) and f"row {row}" in str(err)
    return err


def test_good_file_reads(tmp_path):
    assert sorted(read_mocap(_variant(tmp_path, lambda lines: None))) == ["Board", "Box"]


def test_truncated_row(tmp_path):
    def edit(lines):
        lines[9] = ",".join(lines[9].split(",")[:12])  # row 10 cut after 12 cells
    _fails(_variant(tmp_path, edit), 10, 13, "truncated row: 12 cells, the header has 21")


def test_non_numeric_cell(tmp_path):
    err = _fails(_variant(tmp_path, lambda lines: _cells(lines, 9, 5, "0.1x")), 9, 5, "'0.1x' is not a number")
    assert "Board Rotation Z" in str(err)


def test_duplicated_body_name(tmp_path):
    def edit(lines):
        lines[3] = lines[3].replace("Box", "Board")
    _fails(_variant(tmp_path, edit), 4, 11, "duplicated rigid-body name 'Board'")


def test_missing_header_row(tmp_path):
    def edit(lines):
        del lines[2]  # the Type row
    p = _variant(tmp_path, edit)
    with pytest.raises(FormatError, match="missing header row 'Type'") as e:
        read_mocap(p)
    assert e.value.row == 6 and str(p) in str(e.value)  # where the header ends (the Frame row)

    def edit2(lines):
        del lines[6]  # the Frame/Time row
    with pytest.raises(FormatError, match="missing header row 'Frame, Time") as e:
        read_mocap(_variant(tmp_path, edit2))
    assert e.value.row == 7  # where it belongs, after the Rotation/Position row


def test_unknown_rotation_type(tmp_path):
    def edit(lines):
        lines[0] = lines[0].replace("Rotation Type,Quaternion", "Rotation Type,Rodrigues")
    _fails(_variant(tmp_path, edit), 1, 20, "unknown Rotation Type 'Rodrigues'")


def test_zero_norm_quaternion(tmp_path):
    def edit(lines):
        for c in (3, 4, 5, 6):
            _cells(lines, 8, c, "0")
    err = _fails(_variant(tmp_path, edit), 8, 3, "zero-norm quaternion of rigid body 'Board'")
    assert "Board Rotation X" in str(err)


def test_rotation_columns_contradict_rotation_type(tmp_path):
    def edit(lines):
        lines[0] = lines[0].replace("Rotation Type,Quaternion", "Rotation Type,XYZ")
    _fails(_variant(tmp_path, edit), 1, 20, "4 rotation columns but Rotation Type is 'XYZ'")


def test_time_not_increasing(tmp_path):
    _fails(_variant(tmp_path, lambda lines: _cells(lines, 10, 2, "0.005")), 10, 2, "does not increase")


def test_vicon_unsupported_rotation(tmp_path):
    def edit(lines):
        lines[3] = lines[3].replace("RX,RY,RZ,TX", "EX,EY,EZ,TX", 1)
    _fails(_variant(tmp_path, edit, DATA / "vicon_tracker.csv"), 4, 3, "not an accepted rotation")


def test_vicon_non_numeric_and_missing_rate(tmp_path):
    _fails(_variant(tmp_path, lambda lines: _cells(lines, 7, 9, "n/a"), DATA / "vicon_tracker.csv"), 7, 9,
           "'n/a' is not a number")

    def edit(lines):
        lines[1] = "rate"
    with pytest.raises(FormatError, match="missing or invalid frame-rate row"):
        read_mocap(_variant(tmp_path, edit, DATA / "vicon_tracker.csv"))


def test_tum_errors(tmp_path):
    src = DATA / "tum_Board.txt"

    def bad_cell(lines):
        parts = lines[3].split(" ")
        parts[2] = "abc"
        lines[3] = " ".join(parts)
    _fails(_variant(tmp_path, bad_cell, src), 4, 3, "'abc' is not a number")

    def zero(lines):
        parts = lines[2].split(" ")
        parts[4:8] = ["0", "0", "0", "0"]
        lines[2] = " ".join(parts)
    _fails(_variant(tmp_path, zero, src), 3, 5, "zero-norm quaternion")

    def short(lines):
        lines[5] = " ".join(lines[5].split(" ")[:6])
    _fails(_variant(tmp_path, short, src), 6, 7, "truncated row")


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    p = _variant(tmp_path, lambda lines: _cells(lines, 9, 5, "x"))
    assert main(["mocap", "info", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"multilog: error: {p}: row 9, column 5 (Board Rotation Z): 'x' is not a number"
    assert "Traceback" not in "\n".join(err)
