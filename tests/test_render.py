"""The headless renderer against analytic ground truth: convex meshes whose silhouettes are the convex hull of
their projected vertices (cv2.projectPoints), planes with known planar depth, occlusion, truncation,
distortion, region rendering versus full-frame rendering, and workers N = 2 versus N = 1."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

pytest.importorskip("bpy", reason="bpy is a hard dependency")
import cv2  # noqa: E402

from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.mesh import (
    Mesh,  # noqa: E402
    box_mesh as mesh_box,  # noqa: E402
)
from multilog_bpy.transforms import T_from_euler  # noqa: E402

pytestmark = pytest.mark.bpy

# off-centre principal point and fx != fy, so that shift and pixel aspect are exercised
CAM = Camera("cam0", 200, 150, np.array([[210.0, 0.0, 97.3], [0.0, 190.0, 71.8], [0.0, 0.0, 1.0]]))


def box_mesh(sx, sy, sz) -> Mesh:
    """A box of half sizes ``sx, sy, sz`` mm."""
    return mesh_box((2 * sx, 2 * sy, 2 * sz))


def blob_mesh(seed=0, radius=80.0, n=200) -> Mesh:
    """A random convex polyhedron (many silhouette edges at all angles)."""
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * radius * np.array([1.0, 0.8, 0.6])
    return Mesh(v, ConvexHull(v).simplices)


def plane_mesh(half_mm) -> Mesh:
    h = half_mm
    return Mesh(np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float), np.array([[0, 1, 2], [0, 2, 3]]))


def project_cv(camera: Camera, mesh: Mesh, T_cam_obj) -> np.ndarray:
    """Vertices projected with cv2.projectPoints (distortion included), (N, 2)."""
    rvec, _ = cv2.Rodrigues(T_cam_obj[:3, :3])
    uv, _ = cv2.projectPoints(mesh.vertices_mm, rvec, T_cam_obj[:3, 3], camera.K,
                              camera.dist if camera.dist.size else np.zeros(5))
    return uv.reshape(-1, 2)


def polygon_truth(points_px: np.ndarray, xs: np.ndarray, ys: np.ndarray):
    """Pixel centres (xs, ys grids) inside the convex hull of ``points_px``, and their signed distance to
    its boundary (positive inside)."""
    hull = points_px[ConvexHull(points_px).vertices]  # counter-clockwise
    a, b = hull, np.roll(hull, -1, axis=0)
    e = b - a
    n = np.stack([-e[:, 1], e[:, 0]], -1) / np.linalg.norm(e, axis=1, keepdims=True)  # inward for ccw
    d = ((np.stack([xs, ys], -1)[..., None, :] - a) * n).sum(-1)  # (..., edges)
    dist = d.min(-1)
    return dist > 0, dist


def grid(camera: Camera):
    return np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))


def assert_box_within_1px(bbox, uv):
    """A pixel box (x, y, w, h) spans the continuous box [x - 0.5, x + w - 0.5] x [y - 0.5, y + h - 0.5]
    (pixel centres at integers); it must be within 1 px of the extent of the projected vertices."""
    x, y, w, h = bbox
    lo, hi = uv.min(0), uv.max(0)
    got = np.array([x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5])
    want = np.array([lo[0], lo[1], hi[0], hi[1]])
    assert np.all(np.abs(got - want) <= 1.0), (got, want)


def _bbox(mask):
    ys, xs = np.nonzero(mask)
    return (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))


@pytest.fixture(scope="module")
def renderer():
    from multilog_bpy.blender.render import Renderer
    from multilog_bpy.dataset.types import RenderObject

    objs = [RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25)),
            RenderObject("plane", 3, plane_mesh(1200.0))]
    with Renderer(objs, threads=1) as r:
        yield r


POSE_BLOB = T_from_euler("xyz", [20, 30, 10], [-10, 5, 700])
POSE_BOX = T_from_euler("xyz", [-15, 40, 25], [60, 20, 500])


def test_silhouette_matches_projected_vertices(renderer):
    out = renderer.render(CAM, {"blob": POSE_BLOB})
    assert (out.camera, out.width, out.height) == ("cam0", 200, 150)
    (inst,) = out.instances
    assert inst.obj_name == "blob" and inst.obj_id == 1
    np.testing.assert_array_equal(inst.T_cam_obj, POSE_BLOB)
    uv = project_cv(CAM, renderer.objects[0].mesh, POSE_BLOB)
    xs, ys = grid(CAM)
    inside, dist = polygon_truth(uv, xs, ys)
    sure = np.abs(dist) > 0.02  # the pixel is sampled within 0.005 px of its centre
    assert inst.mask_visib[sure].tolist() == inside[sure].tolist()
    assert np.array_equal(inst.mask, inst.mask_visib)  # alone: amodal = visible
    assert inst.px_count_all == int(inst.mask.sum()) > 1000
    assert_box_within_1px(inst.bbox_obj, uv)
    # depth on the mask only, within the object's z range
    z = (renderer.objects[0].mesh.vertices_mm @ POSE_BLOB[:3, :3].T + POSE_BLOB[:3, 3])[:, 2]
    d = out.depth_mm
    assert out.depth_mm.dtype == np.float32 and d.shape == (150, 200)
    assert np.all(d[~inst.mask_visib] == 0)
    assert z.min() - 1e-3 <= d[inst.mask_visib].min() and d[inst.mask_visib].max() <= z.max() + 1e-3


def test_depth_is_planar_for_a_tilted_plane(renderer):
    # a plane tilted by 35 deg about y through (0, 0, 900): depth z at pixel (u, v) solves n . X = c
    T = T_from_euler("xyz", [0, 35, 0], [0, 0, 900])
    out = renderer.render(CAM, {"plane": T})
    (inst,) = out.instances
    n, c = T[:3, 2], T[:3, 2] @ T[:3, 3]
    xs, ys = grid(CAM)
    rays = np.stack([(xs - CAM.cx) / CAM.fx, (ys - CAM.cy) / CAM.fy, np.ones_like(xs)], -1)
    z_true = c / (rays @ n)
    m = inst.mask_visib
    assert m.sum() == 150 * 200  # covers the whole image
    np.testing.assert_allclose(out.depth_mm[m], z_true[m], rtol=2e-6, atol=0.02)
    # facing the camera: constant planar depth (a distance-along-ray pass would not be constant)
    out = renderer.render(CAM, {"plane": T_from_euler("xyz", [0, 0, 0], [0, 0, 700])})
    assert np.all(np.abs(out.depth_mm - 700.0) < 1e-3)


def test_occlusion_visible_versus_amodal(renderer):
    # the box (z = 500) sits in front of the blob (z = 700) and hides part of it
    poses = {"blob": POSE_BLOB, "box": T_from_euler("xyz", [-15, 40, 25], [10, 20, 500])}
    out = renderer.render(CAM, poses)
    blob, box = out.instances
    assert (blob.obj_name, box.obj_name) == ("blob", "box")
    xs, ys = grid(CAM)
    in_blob, d_blob = polygon_truth(project_cv(CAM, renderer.objects[0].mesh, poses["blob"]), xs, ys)
    in_box, d_box = polygon_truth(project_cv(CAM, renderer.objects[1].mesh, poses["box"]), xs, ys)
    sure = (np.abs(d_blob) > 0.02) & (np.abs(d_box) > 0.02)
    assert (in_blob & in_box).sum() > 300  # they really overlap
    assert blob.mask[sure].tolist() == in_blob[sure].tolist()  # amodal: the full silhouette
    assert blob.mask_visib[sure].tolist() == (in_blob & ~in_box)[sure].tolist()
    assert box.mask_visib[sure].tolist() == in_box[sure].tolist()
    assert np.array_equal(box.mask, box.mask_visib)
    assert not np.any(blob.mask_visib & ~blob.mask)
    assert blob.px_count_all == int(blob.mask.sum()) > int(blob.mask_visib.sum())


CONFIGS = {
    "apart": {"blob": POSE_BLOB, "box": POSE_BOX},
    "occluding": {"blob": POSE_BLOB, "box": T_from_euler("xyz", [-15, 40, 25], [10, 20, 500])},
    # diagonal neighbours, boxes overlapping at a corner: the union box is mostly empty
    "diagonal": {"blob": T_from_euler("xyz", [20, 30, 10], [-150, -100, 900]),
                 "box": T_from_euler("xyz", [0, 0, 10], [-31, -6, 700]),
                 "plane": T_from_euler("xyz", [0, 0, 0], [0, 0, 40000])},
}


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_regions_equal_the_naive_full_frame_renders(renderer, config):
    poses = CONFIGS[config]
    n0, r0 = renderer.n_pixels, renderer.n_renders
    # no fixed cost per render call: a union box larger than its members' boxes is split box by box
    renderer.render_cost_px = 0
    try:
        fast = renderer.render(CAM, poses)
    finally:
        from multilog_bpy.blender.render import RENDER_COST_PX

        renderer.render_cost_px = RENDER_COST_PX
    fast_px, fast_renders = renderer.n_pixels - n0, renderer.n_renders - r0
    naive = renderer.render_naive(CAM, poses)
    assert fast_px < (1 + len(poses)) * CAM.width * CAM.height / 2  # regions really are smaller
    for a, b in zip(fast.instances, naive.instances, strict=True):
        assert a.obj_name == b.obj_name
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.mask_visib, b.mask_visib)
        assert a.px_count_all == b.px_count_all and a.bbox_obj == b.bbox_obj
        assert a.mask_visib.sum() > 0
    np.testing.assert_allclose(fast.depth_mm, naive.depth_mm, atol=0.01)
    assert np.array_equal(fast.depth_mm > 0, naive.depth_mm > 0)
    if config == "occluding":
        assert fast.instances[0].mask.sum() > fast.instances[0].mask_visib.sum()
    if config == "diagonal":  # blob and box rendered box by box (+ the blob's hidden corner alone)
        assert fast_renders >= 3


def test_border_regions_equal_virtual_camera_regions(renderer):
    """Inside the enlarged canvas a region is rendered with ``use_border`` on a camera framing the canvas;
    beyond it, with a virtual camera of its own. Both give the same pixels (and depth to 0.01 mm)."""
    poses = CONFIGS["occluding"]
    for n, T in poses.items():
        from multilog_bpy.blender.mesh import set_object_pose

        set_object_pose(renderer._bobjs[n], T)
    renderer._show(list(poses))
    boxes = [(0, 0, CAM.width, CAM.height), (37, 21, 151, 118), (-50, -20, 60, 40), (90, 60, 93, 62)]
    saved = renderer.canvas_factor
    try:
        border = [renderer._render_pinhole_region(CAM, b) for b in boxes]
        from multilog_bpy.geometry.regions import canvas_box

        # border renders frame the whole canvas
        assert renderer._frame_key[3] == canvas_box(CAM.width, CAM.height, renderer.canvas_factor)
        renderer.canvas_factor = 0.0  # an empty canvas: every box gets a camera of its own
        virtual = [renderer._render_pinhole_region(CAM, b) for b in boxes]
        assert renderer._frame_key[3] == (90, 60, 98, 68)  # the region (widened to 8 px) itself
    finally:
        renderer.canvas_factor = saved
    hits = 0
    for (bi, bd), (vi, vd), b in zip(border, virtual, boxes, strict=True):
        assert bi.shape == vi.shape == (b[3] - b[1], b[2] - b[0])
        assert np.array_equal(bi, vi)
        np.testing.assert_allclose(bd, vd, atol=0.01)  # float32 ray arithmetic: ~5e-6 relative
        hits += int((bi > 0).sum())
    assert hits > 2000
    full_index = border[0][0]
    assert np.array_equal(border[1][0], full_index[21:118, 37:151])  # a region is a crop of the frame


def test_disjoint_objects_are_re_rendered_together(renderer):
    """Amodal re-renders: objects whose boxes do not overlap share one visibility state (one Cycles scene
    update), with results equal to the naive full-frame renders."""
    # the box in front hides the left part of the plane (behind, right) and the right part of the blob
    poses = {"blob": T_from_euler("xyz", [20, 30, 10], [-80, 5, 700]),
             "box": T_from_euler("xyz", [-15, 40, 25], [0, 10, 500]),
             "plane": T_from_euler("xyz", [0, 0, 0], [1600, 0, 14000])}
    shown = []
    orig = renderer._show

    def spy(names):
        shown.append(sorted(names))
        orig(names)

    renderer._show = spy
    try:
        fast = renderer.render(CAM, poses)
    finally:
        renderer._show = orig
    naive = renderer.render_naive(CAM, poses)
    for a, b in zip(fast.instances, naive.instances, strict=True):
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.mask_visib, b.mask_visib), a.obj_name
        assert a.px_count_all == b.px_count_all
    blob, box, plane = fast.instances
    assert blob.mask.sum() > blob.mask_visib.sum() > 0 and plane.mask.sum() > plane.mask_visib.sum() > 0
    assert shown == [["blob", "box", "plane"], ["blob", "plane"]]


def test_truncated_object_counts_on_the_enlarged_canvas(renderer):
    # the blob straddles the left border; a wider camera (same rays, shifted principal point) sees it whole
    T = T_from_euler("xyz", [20, 30, 10], [-300, 0, 700])
    out = renderer.render(CAM, {"blob": T})
    (inst,) = out.instances
    wide = Camera("wide", 400, 150, CAM.K + np.array([[0, 0, 200.0], [0, 0, 0], [0, 0, 0]]))
    (whole,) = renderer.render(wide, {"blob": T}).instances
    assert whole.mask[:, 0].sum() == 0 and whole.bbox_obj[0] > 0  # not truncated there
    assert 0 < inst.mask.sum() < inst.px_count_all == whole.px_count_all
    x, y, w, h = whole.bbox_obj
    assert inst.bbox_obj == (x - 200, y, w, h) and inst.bbox_obj[0] < 0
    assert np.array_equal(inst.mask, whole.mask[:, 200:])
    assert_box_within_1px(inst.bbox_obj, project_cv(CAM, renderer.objects[0].mesh, T))


def test_objects_behind_or_outside_give_empty_annotations(renderer):
    behind = T_from_euler("xyz", [0, 0, 0], [0, 0, -500])
    far_off = T_from_euler("xyz", [0, 0, 0], [5000, 0, 700])
    out = renderer.render(CAM, {"blob": behind, "box": far_off})
    for inst in out.instances:
        assert inst.mask.sum() == 0 and inst.mask_visib.sum() == 0
        assert inst.px_count_all == 0 and inst.bbox_obj == (-1, -1, -1, -1)
    assert np.all(out.depth_mm == 0)


def test_raw_mode_warps_onto_the_distorted_image(renderer):
    raw = CAM.with_(name="raw", dist=np.array([-0.28, 0.09, 0.001, -0.0015, 0.0]))
    T = T_from_euler("xyz", [20, 30, 10], [-90, -40, 600])  # towards a corner: strong distortion
    (inst,) = renderer.render(raw, {"blob": T}).instances
    assert_box_within_1px(inst.bbox_obj, project_cv(raw, renderer.objects[0].mesh, T))
    assert_box_within_1px(_bbox(inst.mask_visib), project_cv(raw, renderer.objects[0].mesh, T))
    # every raw pixel: covered iff its undistorted position lies in the pinhole silhouette (up to the
    # nearest-neighbour lookup, half a pinhole pixel)
    pin_uv = project_cv(CAM, renderer.objects[0].mesh, T)
    mx, my = raw.distort_maps(CAM)
    inside, dist = polygon_truth(pin_uv, mx.astype(float), my.astype(float))
    sure = np.abs(dist) > 0.75
    assert inst.mask_visib[sure].tolist() == inside[sure].tolist()
    # and it differs from the pinhole render, i.e. the warp happened
    (pin,) = renderer.render(CAM, {"blob": T}).instances
    assert (pin.mask_visib != inst.mask_visib).sum() > 50


def test_blender_zip_exr_reads_like_uncompressed(renderer):
    settings = renderer.scene.render.image_settings
    poses = {"blob": POSE_BLOB, "box": POSE_BOX}
    a = renderer.render(CAM, poses)
    settings.exr_codec = "ZIP"
    try:
        b = renderer.render(CAM, poses)
    finally:
        settings.exr_codec = "NONE"
    assert np.array_equal(a.depth_mm, b.depth_mm)
    for x, y in zip(a.instances, b.instances, strict=True):
        assert np.array_equal(x.mask, y.mask)


def test_unknown_object_is_an_input_error(renderer):
    from multilog_bpy.errors import InputError

    with pytest.raises(InputError, match="unknown object 'nope'"):
        renderer.render(CAM, {"nope": np.eye(4)})


def test_renderer_without_reset_keeps_the_users_file(renderer):
    """reset=False (the add-on's case): a separate scene, same results, everything removed on close."""
    import bpy

    from multilog_bpy.blender.render import Renderer
    from multilog_bpy.dataset.types import RenderObject

    poses = CONFIGS["occluding"]
    want = renderer.render(CAM, poses)
    user = bpy.data.objects.new("users_empty", None)
    bpy.context.scene.collection.objects.link(user)
    user_scene = bpy.context.scene
    n_objects, n_meshes, n_scenes = len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.scenes)
    r = Renderer([RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25))],
                 threads=1, reset=False)
    try:
        got = r.render(CAM, poses)
        assert bpy.context.scene == user_scene and "users_empty" in bpy.data.objects
    finally:
        r.close()
    assert (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.scenes)) == (n_objects, n_meshes, n_scenes)
    for a, b in zip(want.instances, got.instances, strict=True):
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.mask_visib, b.mask_visib)
    np.testing.assert_allclose(want.depth_mm, got.depth_mm, atol=1e-3)
