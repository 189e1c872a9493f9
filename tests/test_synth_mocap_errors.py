"""The studio's realistic mocap errors (synth/mocap_errors.py) and the board walk (synth/board_path.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multilog_bpy.errors import InputError
from multilog_bpy.synth.board_path import board_pose_towards
from multilog_bpy.synth.mocap_errors import apply_hold_errors, capture_errors
from multilog_bpy.synth.spec import load_studio
from multilog_bpy.transforms import make_T, pose_error, rotation_angle_deg


def test_capture_error_turns_about_the_marker_cluster_centre():
    c = np.array([420.0, 595.0, 0.0])
    E = capture_errors(200, np.random.default_rng(0), bias_mm=0.0, bias_deg=0.05, cluster_centre_mm=c)
    # no translation noise: the cluster centre stays put (E maps c to c) ...
    np.testing.assert_allclose(np.einsum("kij,j->ki", E[:, :3, :3], c) + E[:, :3, 3], np.tile(c, (200, 1)),
                               atol=1e-9)
    # ... so the origin's error is the rotation's, w x (0 - c): perpendicular to the axis, ~ |w| |c| in size
    ang = np.radians(rotation_angle_deg(E[:, :3, :3]))
    axis = Rotation.from_matrix(E[:, :3, :3]).as_rotvec() / ang[:, None]
    t = E[:, :3, 3]
    np.testing.assert_allclose(np.einsum("ki,ki->k", t, axis), 0.0, atol=1e-9)
    np.testing.assert_allclose(t, np.cross(Rotation.from_matrix(E[:, :3, :3]).as_rotvec(), -c), atol=3e-3)  # 2nd order
    # per-axis sigma 0.05 deg: the 3D angle's RMS is sqrt(3) x that
    assert abs(np.sqrt(np.mean(np.degrees(ang) ** 2)) / (0.05 * np.sqrt(3)) - 1) < 0.15


def test_outlier_captures_are_the_large_ones():
    E = capture_errors(30, np.random.default_rng(1), bias_mm=0.3, bias_deg=0.05, outliers=2, outlier_mm=4.0,
                       outlier_deg=0.4)
    dt = np.linalg.norm(E[:, :3, 3], axis=1)
    big = np.argsort(-dt)[:2]
    assert dt[big].min() > 3 * np.sort(dt)[-3]  # two captures far above the rest


def test_hold_errors_only_while_held():
    t = np.arange(0.0, 6.0, 0.1)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    E = np.stack([make_T(np.eye(3), [1.0, 0, 0]), make_T(np.eye(3), [0, 2.0, 0])])
    out = apply_hold_errors(t, T, np.array([1.0, 4.0]), 1.0, E)
    held1, held2 = np.abs(t - 1.0) <= 0.5, np.abs(t - 4.0) <= 0.5
    np.testing.assert_allclose(out[held1, 0, 3], 1.0)
    np.testing.assert_allclose(out[held2, 1, 3], 2.0)
    np.testing.assert_allclose(out[~(held1 | held2)], T[~(held1 | held2)])


def test_board_pose_towards_faces_the_target_within_the_oblique_limit():
    rng = np.random.default_rng(2)
    centre, target = np.array([0.0, 0.0, 1500.0]), np.array([5000.0, -3000.0, 4000.0])
    for _ in range(50):
        T = board_pose_towards(centre, target, (841.0, 1189.0), rng, oblique_deg=40.0)
        assert np.linalg.norm(T[:3, :3] @ [420.5, 594.5, 0] + T[:3, 3] - centre) < 1e-6  # sheet centred
        to_target = (target - centre) / np.linalg.norm(target - centre)
        # z into the board: its front (-z) faces the target within 40 deg
        assert np.degrees(np.arccos(np.clip(-T[:3, 2] @ to_target, -1, 1))) <= 40.0 + 1e-6
    assert pose_error(T, T)[0] == 0


def test_negative_mocap_error_option_is_one_clear_error(tmp_path):
    src = (tmp_path / "s.toml")
    text = Path("scenes/demo_warehouse.toml").read_text().replace("capture_bias_mm = 0.3", "capture_bias_mm = -1.0")
    src.write_text(text)
    with pytest.raises(InputError, match="capture_bias"):
        load_studio(src)
