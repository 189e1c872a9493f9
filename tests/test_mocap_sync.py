"""Camera clocks, snaps, and the `multilog mocap` CLI contract."""

import json
from pathlib import Path

import numpy as np
import pytest

from multilog_bpy.cli import main
from multilog_bpy.mocap.sync import Snap, default_tolerance_s, group_snaps, image_t_mocap_s

DATA = Path(__file__).parent / "data" / "mocap"


def test_image_t_mocap_s():
    np.testing.assert_allclose(image_t_mocap_s([10.0, 10.5], -9.75), [0.25, 0.75])
    assert image_t_mocap_s(np.array([1.0]), 0.0).dtype == np.float64


def test_group_snaps_by_hand():
    # 10 Hz cameras; B misses the 0.2 s capture and is given out of order; C runs 2 ms late and misses 0.0/0.3.
    times = {"A": np.array([0.0, 0.1, 0.2, 0.3]),
             "B": np.array([0.304, 0.004, 0.104]),
             "C": np.array([0.098, 0.201])}
    assert default_tolerance_s(times) == pytest.approx(0.05)
    snaps = group_snaps(times)
    assert [s.members for s in snaps] == [{"A": 0, "B": 1}, {"A": 1, "B": 2, "C": 0}, {"A": 2, "C": 1},
                                          {"A": 3, "B": 0}]
    assert [s.index for s in snaps] == [0, 1, 2, 3]
    np.testing.assert_allclose([s.t_mocap_s for s in snaps], [0.002, (0.1 + 0.104 + 0.098) / 3, 0.2005, 0.302])
    assert all(isinstance(s, Snap) for s in snaps)


def test_every_image_in_exactly_one_snap():
    rng = np.random.default_rng(1)
    times = {f"cam{k}": np.sort(rng.uniform(0, 10, 40)) for k in range(4)}
    snaps = group_snaps(times, tolerance_s=0.02)
    seen = sorted((cam, i) for s in snaps for cam, i in s.members.items())
    assert seen == sorted((cam, i) for cam, t in times.items() for i in range(t.size))
    for s in snaps:  # members within tolerance of each other
        ts = [times[c][i] for c, i in s.members.items()]
        assert max(ts) - min(ts) <= 0.02 + 1e-12


def test_same_camera_twice_within_tolerance_splits_and_lonely_image_is_its_own_snap():
    snaps = group_snaps({"A": np.array([0.0, 0.01]), "B": np.array([5.0])}, tolerance_s=0.05)
    assert [s.members for s in snaps] == [{"A": 0}, {"A": 1}, {"B": 0}]
    assert group_snaps({"A": np.array([1.0])})[0].members == {"A": 0}  # no period known: tolerance 0
    assert group_snaps({}) == []


def test_cli_info_json_contract(capsys):
    assert main(["mocap", "info", str(DATA / "vicon_tracker.csv"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == {"bodies": {
        "Board": {"frames": 8, "valid": 8, "rate_hz": 100.0, "duration_s": 0.07, "longest_gap_s": 0.01},
        "Box": {"frames": 8, "valid": 7, "rate_hz": 100.0, "duration_s": 0.07, "longest_gap_s": 0.02}}}


def test_cli_sample_json_contract(capsys):
    args = ["mocap", "sample", str(DATA / "motive_euler_default_nounits.csv"), "--units", "cm",
            "--body", "Box", "--times", "0.03,0.035,-1", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    T = out["T_mocap_marker"]
    assert sorted(out) == ["T_mocap_body", "T_mocap_marker", "reasons"]
    assert out["T_mocap_body"] == T            # the key of earlier versions, kept (deprecated) for readers of it
    assert len(T) == 3 and T[2] is None and out["reasons"][2] == "before start"
    # Box at 0.03 s (lost frame) interpolated from 0.02 and 0.04: position linear in t, truth is linear
    np.testing.assert_allclose(np.array(T[0])[:3, 3], [-300 - 50 * 0.03, 500 + 10 * 0.03, 150 + 200 * 0.03],
                               atol=1e-6)
    assert main(args[:-3] + ["--times", "0.03", "--max-gap-s", "0.01", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["T_mocap_marker"] == [None] and out["reasons"] == ["gap of 0.020 s > 0.010 s (lost tracking)"]
    assert main(["mocap", "sample", str(DATA / "vicon_tracker.csv"), "--body", "Nope", "--times", "0"]) == 2
    assert "no rigid body 'Nope'" in capsys.readouterr().err


def test_deprecated_T_mocap_body_alias_is_read_only_in_calib():
    """``PoseSample.T_mocap_body`` is the old name of ``T_mocap_marker``, kept for ``calib/`` until it is renamed
    there; nothing else in the package reads it (plausibility.py did)."""
    import re

    pkg = Path(__file__).resolve().parents[1] / "multilog_bpy"
    users = sorted(str(p.relative_to(pkg)) for p in pkg.rglob("*.py")
                   if re.search(r"\.T_mocap_body\b", p.read_text()) and p.relative_to(pkg).parts[0] != "calib")
    assert users == [], users
