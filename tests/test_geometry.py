"""The geometry core (multilog_bpy.geometry): boxes, hulls, distortion and the renderer's region plan, against
hand-derived numbers, OpenCV and brute force (no Blender)."""

import cv2
import numpy as np
import pytest

from multilog_bpy.camera import Camera
from multilog_bpy.geometry.boxes import (
    EMPTY_BBOX,
    box_area,
    boxes_overlap,
    clip_box,
    cluster_boxes,
    mask_bbox,
    mask_iou,
    merge_boxes,
    outside_strips,
    union_box,
)
from multilog_bpy.geometry.distortion import distort_normalised, fold_back_radius
from multilog_bpy.geometry.hull import hull_vertices
from multilog_bpy.geometry.regions import (
    AmodalJob,
    amodal_rects,
    canvas_box,
    group_disjoint,
    hider_window,
    object_footprint,
    plan_regions,
    plan_visible,
)
from multilog_bpy.mesh import box_mesh
from multilog_bpy.transforms import T_from_euler, transform_points

CAM = Camera("c", 200, 150, np.array([[210.0, 0.0, 97.3], [0.0, 190.0, 71.8], [0.0, 0.0, 1.0]]))


def test_box_operations():
    a, b = (0, 0, 10, 10), (10, 0, 20, 10)  # share an edge, no pixel
    assert not boxes_overlap(a, b) and boxes_overlap(a, b, touching=True)
    assert boxes_overlap(a, (9, 9, 12, 12))
    assert union_box(a, b) == (0, 0, 20, 10) and union_box(a, None) == a
    assert clip_box((-5, 3, 30, 8), (0, 0, 20, 10)) == (0, 3, 20, 8)
    assert box_area((2, 3, 5, 7)) == 12 and box_area((5, 0, 5, 9)) == 0
    # a chain that only merges through the union: 1 and 3 are disjoint, both overlap 2
    boxes = {"c": (100, 100, 110, 110), "a": (0, 0, 10, 10), "b": (8, 8, 30, 12), "d": (25, 0, 40, 5)}
    assert cluster_boxes(boxes) == [(["a", "b", "d"], (0, 0, 40, 12)), (["c"], (100, 100, 110, 110))]
    assert merge_boxes([(0, 0, 10, 10), None, (10, 0, 20, 10), (50, 50, 60, 60)]) == [(0, 0, 20, 10),
                                                                                      (50, 50, 60, 60)]
    assert merge_boxes([(0, 0, 10, 10), (10, 0, 20, 10)], touching=False) == [(0, 0, 10, 10), (10, 0, 20, 10)]
    # strips of a box leaving a 100 x 50 image on every side: disjoint, they and the inside tile the box
    box = (-10, -5, 120, 60)
    strips = outside_strips(box, 100, 50)
    assert strips == [(-10, -5, 120, 0), (-10, 50, 120, 60), (-10, 0, 0, 50), (100, 0, 120, 50)]
    assert sum(map(box_area, strips)) + 100 * 50 == box_area(box)
    assert outside_strips((10, 10, 20, 20), 100, 50) == []


def test_mask_box_and_iou():
    m = np.zeros((6, 8), bool)
    m[2:4, 3:7] = True
    assert mask_bbox(m) == (3, 2, 4, 2)
    assert mask_bbox(m, -10, 5) == (-7, 7, 4, 2)
    assert mask_bbox(np.zeros((3, 3), bool)) == EMPTY_BBOX
    n = np.zeros_like(m)
    n[2:4, 5:9] = True  # 4 shared of 8 + 6 - 4
    assert mask_iou(m, n) == pytest.approx(4 / 10)
    assert mask_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0


def test_hull_vertices_and_fallback():
    cube = box_mesh((2.0, 2.0, 2.0)).vertices_mm
    pts = np.concatenate([cube, np.random.default_rng(0).uniform(-0.9, 0.9, (50, 3))])
    h = hull_vertices(pts)
    assert len(h) == 8 and {tuple(p) for p in h} == {tuple(p) for p in cube}
    flat = np.c_[np.random.default_rng(1).normal(size=(20, 2)), np.zeros(20)]
    assert hull_vertices(flat) is flat or np.array_equal(hull_vertices(flat), flat)  # qhull fails: all points
    assert len(hull_vertices(cube, min_points=9)) == 8  # too few for the hull: all points


@pytest.mark.parametrize("dist", [[-0.3, 0.1, 0.002, -0.001, -0.02], [0.1, -0.05, 0.0, 0.003, 0.01, 0.2, -0.1, 0.05],
                                  [0.05, 0.0, 0.0, 0.0]])
def test_distortion_model_equals_opencv(dist):
    dist = np.array(dist)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.8, 0.8, (200, 2))
    xd, yd = distort_normalised(dist, xy[:, 0], xy[:, 1])
    cv, _ = cv2.projectPoints(np.c_[xy, np.ones(len(xy))], np.zeros(3), np.zeros(3), np.eye(3), dist)
    np.testing.assert_allclose(np.c_[xd, yd], cv.reshape(-1, 2), atol=1e-12)


def test_fold_back_radius():
    # r (1 + k1 r^2) turns where 1 + 3 k1 r^2 = 0
    k1 = -0.2
    assert fold_back_radius(np.array([k1, 0, 0, 0]), 5.0) == pytest.approx(np.sqrt(-1 / (3 * k1)), abs=5.0 / 20000)
    assert fold_back_radius(np.array([0.1, 0.01, 0, 0]), 5.0) == float("inf")
    assert fold_back_radius(np.zeros(0), 5.0) == float("inf")


def test_object_footprint_bounds_the_projection():
    mesh = box_mesh((60.0, 40.0, 50.0))
    T = T_from_euler("xyz", [0.3, -0.2, 0.5], [10.0, -5.0, 400.0])
    canvas = canvas_box(CAM.width, CAM.height, 3.0)
    assert canvas == (-200, -150, 400, 300)  # [-W, 2W) x [-H, 2H)
    fp = object_footprint(CAM, hull_vertices(mesh.vertices_mm), T, canvas, margin_px=2, near_mm=10.0)
    uv, _ = CAM.project(transform_points(T, mesh.vertices_mm))
    lo, hi = uv.min(0), uv.max(0)
    assert fp.box == (int(np.floor(lo[0])) - 2, int(np.floor(lo[1])) - 2, int(np.ceil(hi[0])) + 3,
                      int(np.ceil(hi[1])) + 3)
    z = transform_points(T, mesh.vertices_mm)[:, 2]
    assert fp.z_range == (z.min(), z.max())
    assert all(cv2.pointPolygonTest(fp.polygon.reshape(-1, 1, 2), tuple(map(float, p)), True) >= -1e-3 for p in uv)
    behind = object_footprint(CAM, mesh.vertices_mm, T_from_euler("xyz", [0, 0, 0], [0, 0, -400.0]), canvas, 2, 10.0)
    assert behind.box is None
    straddle = object_footprint(CAM, mesh.vertices_mm, T_from_euler("xyz", [0, 0, 0], [0, 0, 5.0]), canvas, 2, 10.0)
    assert straddle.box == canvas and straddle.polygon is None
    # a distorted camera: its box holds the distorted projection of every vertex
    raw = CAM.with_(dist=np.array([-0.25, 0.08, 0.001, 0.002, 0.0]))
    fr = object_footprint(raw, mesh.vertices_mm, T, canvas, 2, 10.0)
    uvr, _ = raw.project(transform_points(T, mesh.vertices_mm))
    assert fr.polygon is None
    assert np.all(uvr >= np.array(fr.box[:2])) and np.all(uvr < np.array(fr.box[2:]))


def test_visible_plan_union_or_separate():
    # overlapping boxes: one union region of 324 px unless 100 + 100 px + the cost of a second call is less
    boxes = {"a": (0, 0, 10, 10), "b": (8, 8, 18, 18)}
    assert [(r.box, r.owners) for r in plan_visible(boxes, render_cost_px=200)] == [((0, 0, 18, 18), ("a", "b"))]
    assert [(r.box, r.owners) for r in plan_visible(boxes, render_cost_px=100)] == \
        [((0, 0, 10, 10), ("a",)), ((8, 8, 18, 18), ("b",))]
    far = {"a": (0, 0, 10, 200), "b": (0, 190, 200, 200)}   # union 200 x 200 = 40000 > 2000 + 2000 + cost
    assert [(r.box, r.owners) for r in plan_visible(far, render_cost_px=100)] == \
        [((0, 0, 10, 200), ("a",)), ((0, 190, 200, 200), ("b",))]
    assert [r.owners for r in plan_visible(far, render_cost_px=40000)] == [("a", "b")]


def test_amodal_plan_hiders_strips_and_groups():
    front = T_from_euler("xyz", [0, 0, 0], [0.0, 0.0, 300.0])
    back = T_from_euler("xyz", [0, 0, 0], [20.0, 0.0, 600.0])
    off = T_from_euler("xyz", [0, 0, 0], [-160.0, 0.0, 400.0])   # leaves the image on the left
    m = box_mesh((40.0, 40.0, 40.0))
    hulls = {"front": m.vertices_mm, "back": m.vertices_mm, "off": m.vertices_mm}
    plan = plan_regions(CAM, hulls, {"front": front, "back": back, "off": off}, ["front", "back", "off"],
                        canvas_factor=3.0, margin_px=2, near_mm=10.0, render_cost_px=8000)
    assert set(plan.boxes) == {"front", "back", "off"} and plan.boxes["off"][0] < 0 <= plan.in_image["off"][0]
    window, hiders = hider_window(plan, "back", 2)
    assert hiders == ("front",) and window is not None
    assert clip_box(window, plan.in_image["back"]) == window  # inside back's box
    assert hider_window(plan, "front", 2) == (None, ())        # back lies entirely behind front
    assert amodal_rects(plan, "front", None) == ()
    strips = amodal_rects(plan, "off", None)
    assert strips and all(r[2] <= 0 for r in strips)
    jobs = [AmodalJob("back", plan.boxes["back"], plan.in_image["back"], (window,)),
            AmodalJob("off", plan.boxes["off"], plan.in_image["off"], strips),
            AmodalJob("x", plan.boxes["back"], None, ((0, 0, 1, 1),))]
    assert [[j.name for j in g] for g in group_disjoint(jobs, pinhole=True)] == [["back", "off"], ["x"]]
    assert [[j.name for j in g] for g in group_disjoint(jobs, pinhole=False)] == [["back"], ["off"], ["x"]]
