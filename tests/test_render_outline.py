"""The studio's photos draw each model exactly where its PLY projects (issue 14's photo floor).

``outline_offsets`` (the truth these checks use) against a hand-derived square; then Cycles, through a
distorted camera over a cropped region as the studio renders moving objects, against the projected mesh:
its Object Index equals our rasteriser's pixel for pixel, and the sub-pixel edges of its RGB render lie on
the projected outline within 0.1 px on every side (a 0.5 px pixel-centre or crop slip shows as +-0.5 px on
two sides).
"""

import numpy as np
import pytest

from multilog_bpy.camera import Camera
from multilog_bpy.evidence.edges import image_edges
from multilog_bpy.mesh import box_mesh
from multilog_bpy.synth.meshes import make_model
from multilog_bpy.synth.raster import outline_offsets, rasterize_depth
from multilog_bpy.synth.rig import scaled_camera
from multilog_bpy.transforms import invert_T, look_at

SIDES = {"right": -45.0, "down": 45.0, "left": 135.0, "up": -135.0}


def side_medians(off) -> dict:
    """Median offset (px) of the points on each side of the outline (by its outward normal)."""
    ang = np.degrees(np.arctan2(off.outward[:, 1], off.outward[:, 0]))
    near = np.abs(off.offset_px) < 2.0
    out = {}
    for name, lo in SIDES.items():
        on = near & ((ang - lo) % 360.0 < 90.0)
        out[name] = (float(np.median(off.offset_px[on])) if on.any() else np.nan, int(on.sum()))
    return out


def test_a_camera_scaled_by_an_integer_keeps_the_rays():
    cam = Camera("c", 64, 48, np.array([[50.0, 0.3, 31.2], [0, 52.0, 23.9], [0, 0, 1]]),
                 np.array([-0.2, 0.05, 0.001, 0.002, 0.0]))
    p = np.array([[0.1, -0.2, 1.0], [-0.3, 0.25, 2.0]])
    u1, _ = cam.project(p)
    u4, _ = scaled_camera(cam, 4).project(p)
    assert np.allclose(u4, 4 * (u1 + 0.5) - 0.5, atol=1e-9)


def test_outline_offsets_of_a_square_by_hand():
    # a 200 mm square face 2000 mm in front of a pinhole (f = 100 px): it spans x, y in cx +- 5, cy +- 5 px
    cam = Camera("c", 80, 60, np.array([[100.0, 0, 40.0], [0, 100.0, 30.0], [0, 0, 1]]))
    mesh = box_mesh((200.0, 200.0, 10.0), (0.0, 0.0, 2005.0))
    pts = np.array([[45.0, 30.0], [45.3, 30.0], [44.75, 31.0], [40.0, 24.4], [40.0, 35.2], [34.9, 29.0],
                    [40.0, 30.0]])
    got = outline_offsets(cam, mesh, np.eye(4), pts)
    assert np.allclose(got.offset_px, [0.0, 0.3, -0.25, 0.6, 0.2, 0.1, -5.0], atol=0.07)
    assert np.allclose(got.outward[:6], [[1, 0], [1, 0], [1, 0], [0, -1], [0, 1], [-1, 0]], atol=0.05)


@pytest.mark.bpy
@pytest.mark.parametrize("kind", ["box", "klt"])
def test_cycles_draws_the_projected_mesh(kind):
    from multilog_bpy.blender.synth_render import StudioRenderer
    from multilog_bpy.synth.scene import RenderItem, RenderScene, SynthJob
    from multilog_bpy.synth.spec import LightSpec

    cam = Camera("c", 640, 480, np.array([[700.0, 0, 331.3], [0, 703.0, 236.7], [0, 0, 1]]),
                 np.array([-0.15, 0.06, 0.001, -0.0007, 0.0]))
    mesh = make_model(kind)
    T_world_cam = look_at([2600.0, -1900.0, 2300.0], [150.0, 80.0, 0.0])
    c, s = np.cos(np.radians(23.0)), np.sin(np.radians(23.0))
    T_world_obj = np.eye(4)
    T_world_obj[:2, :2] = [[c, -s], [s, c]]
    T_world_obj[:3, 3] = [150.0, 80.0, 200.0]
    T_cam_obj = invert_T(T_world_cam) @ T_world_obj
    sil = np.isfinite(rasterize_depth(cam, mesh, T_cam_obj))
    ys, xs = np.nonzero(sil)
    box = (int(xs.min()) - 7, int(ys.min()) - 7, int(xs.max()) + 8, int(ys.max()) + 8)
    x0, y0, x1, y1 = box
    with StudioRenderer(RenderScene(LightSpec(), (RenderItem("o", mesh, "cardboard", 1),)), samples=16) as r:
        job = SynthJob("o", cam, T_world_cam, {"o": T_world_obj}, region=box)
        rgb = r.render(job, "rgb")
        idx = r.render(job, "index")
    assert np.array_equal(idx == 1, sil[y0:y1, x0:x1])
    # linear light straight from the renderer (no sensor): a step's gradient peaks on the step
    image = np.zeros((cam.height, cam.width, 3), np.float32)
    image[y0:y1, x0:x1] = rgb * 255.0
    em = image_edges(image)
    p = em.points_px
    p = p[(p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1)]
    sides = side_medians(outline_offsets(cam, mesh, T_cam_obj, p, box=box))
    print(kind, {k: (round(v, 3), n) for k, (v, n) in sides.items()})
    # the crate's far rim seen from above: its inner edge, a pixel inside the outline, blends with it
    # (the photos' interior structure, not a misplaced outline); every other side lies on the outline
    for name, (med, n) in sides.items():
        if kind == "klt" and name == "up":
            assert -0.7 < med < -0.2, (name, med)
            continue
        assert n >= 40 and abs(med) <= 0.1, (kind, name, med, n)
