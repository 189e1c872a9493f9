"""Blender reproduces OpenCV's pinhole projection from our camera numbers.

1. ``world_to_camera_view`` on a camera set up from the numbers lands within 0.01 px of the OpenCV pinhole
   projection (landscape, portrait, fx != fy, principal point far off centre).
2. Cycles renders a tiny emissive sphere at a known 3D point; its pixel centroid is within 0.3 px of the
   projection.
"""

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
import mathutils  # noqa: E402
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402

from multilog_bpy.blender.camera import create_camera, use_camera  # noqa: E402
from multilog_bpy.blender.mesh import create_mesh_object, set_object_pose  # noqa: E402
from multilog_bpy.blender.units import MM_PER_M, T_mm_from_matrix  # noqa: E402
from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.mesh import Mesh  # noqa: E402
from multilog_bpy.transforms import T_from_euler, opencv_to_blender_cam, translation_T  # noqa: E402

pytestmark = pytest.mark.bpy

CASES = [
    (1296, 1024, 700.0, 690.0, 660.3, 498.2),  # landscape, fx > fy
    (480, 640, 500.0, 530.0, 100.0, 600.0),    # portrait, fx < fy, principal point far off centre
    (640, 480, 800.0, 700.0, 600.0, 20.0),     # landscape, pp near a corner
    (300, 900, 400.0, 380.0, 150.0, 449.5),    # tall portrait, fx > fy
]
T_WORLD_CAM = T_from_euler("xyz", [100, 20, -30], [1000, -2000, 3000])


def _blender_px(scene, cam_obj, points_world_mm, W, H):
    out = []
    for p in points_world_mm:
        v = world_to_camera_view(scene, cam_obj, mathutils.Vector(p / MM_PER_M))
        out.append([v.x * W - 0.5, (1.0 - v.y) * H - 0.5])  # Blender's normalised frame -> OpenCV pixels
    return np.array(out)


@pytest.mark.parametrize("W,H,fx,fy,cx,cy", CASES)
def test_world_to_camera_view_matches_opencv(blender_scene, W, H, fx, fy, cx, cy):
    cam = Camera("c", W, H, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    obj = create_camera("c", cam, T_WORLD_CAM)
    use_camera(blender_scene, obj, cam)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(T_mm_from_matrix(obj.matrix_world), opencv_to_blender_cam(T_WORLD_CAM), atol=1e-3)
    rng = np.random.default_rng(0)
    p_cam = np.stack([rng.uniform(-2000, 2000, 60), rng.uniform(-2000, 2000, 60), rng.uniform(3000, 9000, 60)], -1)
    uv_cv = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), cam.K, None)[0].reshape(-1, 2)
    p_world = p_cam @ T_WORLD_CAM[:3, :3].T + T_WORLD_CAM[:3, 3]
    uv_bl = _blender_px(blender_scene, obj, p_world, W, H)
    err = np.abs(uv_bl - uv_cv).max()
    assert err < 0.01, f"max deviation {err:.4f} px"


def _uv_sphere(radius_mm: float, n_lat=24, n_lon=48) -> Mesh:
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    v = [[0, 0, radius_mm]]
    for t in th:
        for p in ph:
            v.append([radius_mm * np.sin(t) * np.cos(p), radius_mm * np.sin(t) * np.sin(p), radius_mm * np.cos(t)])
    v.append([0, 0, -radius_mm])
    f = []
    for j in range(n_lon):
        f.append([0, 1 + j, 1 + (j + 1) % n_lon])
    for i in range(n_lat - 2):
        a, b = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            jn = (j + 1) % n_lon
            f += [[a + j, b + j, b + jn], [a + j, b + jn, a + jn]]
    last = len(v) - 1
    base = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        f.append([base + j, last, base + (j + 1) % n_lon])
    return Mesh(np.array(v), np.array(f))


@pytest.mark.parametrize("W,H,fx,fy,cx,cy", [(320, 256, 300.0, 280.0, 200.7, 90.3),
                                               (240, 320, 260.0, 290.0, 60.2, 250.6)])
def test_cycles_sphere_centroid(blender_scene, tmp_path, W, H, fx, fy, cx, cy):
    scene = blender_scene
    cam = Camera("c", W, H, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    use_camera(scene, create_camera("c", cam, T_WORLD_CAM), cam)
    p_cam = np.array([150.0, -80.0, 2500.0]) if W > H else np.array([-120.0, 90.0, 2200.0])
    sphere = create_mesh_object("sphere", _uv_sphere(20.0))
    for poly in sphere.data.polygons:
        poly.use_smooth = True
    set_object_pose(sphere, T_WORLD_CAM @ translation_T(p_cam))
    mat = bpy.data.materials.new("emit")
    nt = mat.node_tree
    nt.nodes.clear()
    emit = nt.nodes.new("ShaderNodeEmission")
    nt.links.new(emit.outputs[0], nt.nodes.new("ShaderNodeOutputMaterial").inputs[0])
    sphere.data.materials.append(mat)
    scene.world = bpy.data.worlds.new("black")
    scene.world.color = (0.0, 0.0, 0.0)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 64
    scene.cycles.use_denoising = False
    scene.view_settings.view_transform = "Standard"
    scene.render.film_transparent = True  # background alpha 0 whatever the world shader does
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.image_settings.color_depth = "16"
    scene.render.filepath = str(tmp_path / "sphere.png")
    bpy.ops.render.render(write_still=True)
    img = cv2.imread(str(tmp_path / "sphere.png"), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape[:2] == (H, W)
    alpha = img[..., 3].astype(np.float64)
    assert alpha.sum() > 0, "sphere not rendered"
    v, u = np.mgrid[0:H, 0:W]
    centroid = np.array([(alpha * u).sum(), (alpha * v).sum()]) / alpha.sum()
    uv_true = cam.project(p_cam[None])[0][0]
    assert np.abs(centroid - uv_true).max() < 0.3, (centroid, uv_true)
