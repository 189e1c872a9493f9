"""Rigid transforms and rotation conversions against hand-derived numbers and scipy."""

import numpy as np
import pytest

from multilog_bpy import transforms as tf
from multilog_bpy.errors import GeometryError


def test_rotation_about_z_maps_x_to_y():
    T = tf.T_from_euler("xyz", [0, 0, 90], [10, 20, 30])
    # p_a = R p_b + t with R = Rz(90): (1, 0, 0) -> (0, 1, 0)
    np.testing.assert_allclose(tf.transform_points(T, [[1, 0, 0]]), [[10, 21, 30]], atol=1e-12)


def test_compose_and_invert():
    rng = np.random.default_rng(1)
    T_ab = tf.T_from_rotvec(rng.normal(size=3), rng.normal(size=3) * 100)
    T_bc = tf.T_from_rotvec(rng.normal(size=3), rng.normal(size=3) * 100)
    T_ac = tf.compose(T_ab, T_bc)
    p_c = rng.normal(size=(5, 3))
    np.testing.assert_allclose(tf.transform_points(T_ac, p_c),
                               tf.transform_points(T_ab, tf.transform_points(T_bc, p_c)))
    np.testing.assert_allclose(tf.invert_T(T_ac) @ T_ac, np.eye(4), atol=1e-12)
    stack = np.stack([T_ab, T_bc])
    np.testing.assert_allclose(tf.invert_T(stack)[1], np.linalg.inv(T_bc), atol=1e-12)


def test_quaternion_orders_round_trip():
    # 90 deg about x: quat_xyzw = (sin45, 0, 0, cos45)
    s = np.sqrt(0.5)
    T = tf.T_from_quat_xyzw([s, 0, 0, s], [1, 2, 3])
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(tf.T_from_quat_wxyz([s, s, 0, 0]), tf.T_from_quat_xyzw([s, 0, 0, s]), atol=1e-12)
    np.testing.assert_allclose(tf.quat_xyzw_from_T(T), [s, 0, 0, s], atol=1e-12)
    np.testing.assert_allclose(tf.quat_wxyz_from_T(T), [s, s, 0, 0], atol=1e-12)
    # sign convention: w >= 0 even if the input had w < 0
    np.testing.assert_allclose(tf.quat_xyzw_from_T(tf.T_from_quat_xyzw([-s, 0, 0, -s])), [s, 0, 0, s], atol=1e-12)


def test_euler_sequences_are_explicit():
    # intrinsic XYZ with (a, b, c) equals extrinsic zyx with (c, b, a)
    a = [10.0, -20.0, 35.0]
    np.testing.assert_allclose(tf.T_from_euler("XYZ", a), tf.T_from_euler("zyx", a[::-1]), atol=1e-12)
    np.testing.assert_allclose(tf.euler_from_T(tf.T_from_euler("XYZ", a), "XYZ"), a, atol=1e-9)
    with pytest.raises(GeometryError, match="axis sequence"):
        tf.T_from_euler("XYX".lower() + "Q", a)
    with pytest.raises(GeometryError, match="axis sequence"):
        tf.T_from_euler("xYz", a)


def test_rotvec_and_angle():
    T = tf.T_from_rotvec([0, 0, np.radians(30)])
    assert tf.rotation_angle_deg(T) == pytest.approx(30.0)
    np.testing.assert_allclose(tf.rotvec_from_T(T), [0, 0, np.radians(30)], atol=1e-12)
    tiny = tf.T_from_rotvec([1e-9, 0, 0])
    assert tf.rotation_angle_deg(tiny) == pytest.approx(np.degrees(1e-9), rel=1e-6)
    dt, dr = tf.pose_error(tf.T_from_euler("xyz", [0, 0, 1], [3, 4, 0]), np.eye(4))
    assert dt == pytest.approx(5.0) and dr == pytest.approx(1.0)


@pytest.mark.parametrize("bad, match", [
    (np.diag([1.0, 1.0, -1.0, 1.0]), "det"),
    (np.diag([2.0, 1.0, 1.0, 1.0]), "orthonormal"),
    (np.full((4, 4), np.nan), "non-finite"),
    (np.eye(3), "4x4"),
])
def test_validate_rejects(bad, match):
    with pytest.raises(GeometryError, match=match):
        tf.validate_T(bad)


def test_validate_bottom_row_and_zero_quaternion():
    T = np.eye(4)
    T[3, 0] = 1
    with pytest.raises(GeometryError, match="bottom row"):
        tf.validate_T(T)
    with pytest.raises(GeometryError, match="zero-norm"):
        tf.T_from_quat_xyzw([0, 0, 0, 0])


def test_blender_camera_frame_change():
    T_w_c = tf.T_from_euler("xyz", [10, 20, 30], [1, 2, 3])
    T_w_b = tf.opencv_to_blender_cam(T_w_c)
    # Blender camera looks down its -z; OpenCV's forward +z must be Blender's -z
    np.testing.assert_allclose(T_w_b[:3, 2], -T_w_c[:3, 2])
    np.testing.assert_allclose(T_w_b[:3, 1], -T_w_c[:3, 1])
    np.testing.assert_allclose(tf.blender_to_opencv_cam(T_w_b), T_w_c)
    assert tf.T_from_list(tf.T_to_list(T_w_c)).tolist() == T_w_c.tolist()


def test_look_at_hand_derived():
    # Eye 1000 mm behind the origin along -y, level with it: z = +y, x = z x up = y x z = +x, y = z x x = -z.
    T = tf.look_at([0.0, -1000.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T, [[1, 0, 0, 0], [0, 0, 1, -1000], [0, -1, 0, 0], [0, 0, 0, 1]], atol=1e-15)
    # Looking down at 45 deg from (0, -3, 3) m: z = (0, 1, -1)/sqrt2, x = (1, 0, 0), y = z x x = (0, -1, -1)/sqrt2.
    s = np.sqrt(0.5)
    T = tf.look_at([0.0, -3000.0, 3000.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, -s, s], [0, -s, -s]], atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0, -3000, 3000])
    # The target lies on the optical axis, in front: camera coordinates (0, 0, distance).
    np.testing.assert_allclose(tf.transform_points(tf.invert_T(T), [[0, 0, 0]]), [[0, 0, 3000 * np.sqrt(2)]],
                               atol=1e-9)
    # A Y-up world: eye on +z looking at the origin, up = +y: z = -z_w, x = z x up = (-z_w) x y_w = +x_w.
    T = tf.look_at([0.0, 0.0, 500.0], [0.0, 0.0, 0.0], up=(0, 1, 0))
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-15)


def test_look_at_roll_and_degenerate_up():
    T0 = tf.look_at([0.0, -1000.0, 0.0], [0.0, 0.0, 0.0])
    T = tf.look_at([0.0, -1000.0, 0.0], [0.0, 0.0, 0.0], roll_deg=90.0)
    # Rolling +90 deg about the optical axis: the new x is the old y, the new y the old -x; z unchanged.
    np.testing.assert_allclose(T[:3, 0], T0[:3, 1], atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], -T0[:3, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2:], T0[:3, 2:], atol=1e-12)
    # Straight down (up parallel to the view): x falls back to world x, y = z x x = (0, 0, -1) x (1, 0, 0) = -y_w.
    T = tf.look_at([0.0, 0.0, 3000.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-15)
    tf.validate_T(tf.look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], up=(1, 0, 0)))
    with pytest.raises(GeometryError):
        tf.look_at([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
