"""``render_jobs``: N = 2 worker processes give exactly the results of N = 1, in job order."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy is a hard dependency")

from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.transforms import T_from_euler  # noqa: E402

from test_render import CAM, blob_mesh, box_mesh  # noqa: E402

pytestmark = pytest.mark.bpy


def _jobs():
    from multilog_bpy.blender.workers import RenderJob

    raw = CAM.with_(name="raw", dist=np.array([-0.2, 0.05, 0.0, 0.0, 0.0]))
    jobs = []
    for i in range(7):
        cam = raw if i % 3 == 2 else CAM
        poses = {"blob": T_from_euler("xyz", [10 * i, 20, 5], [-60 + 25 * i, 10, 700]),
                 "box": T_from_euler("xyz", [0, 15 * i, 30], [40 - 10 * i, -15, 520])}
        if i == 4:
            del poses["box"]
        jobs.append(RenderJob(key=("img", i), camera=cam, T_cam_obj=poses))
    return jobs


def test_two_workers_identical_to_one():
    from multilog_bpy.blender.render import RenderObject
    from multilog_bpy.blender.workers import render_jobs

    objs = [RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25))]
    one = list(render_jobs(objs, _jobs(), workers=1, threads=1, progress=False))
    two = list(render_jobs(objs, _jobs(), workers=2, threads=1, progress=False))
    assert [k for k, _ in one] == [("img", i) for i in range(7)] == [k for k, _ in two]
    n_pixels = 0
    for (_, a), (_, b) in zip(one, two):
        assert (a.camera, a.width, a.height) == (b.camera, b.width, b.height)
        assert np.array_equal(a.depth_mm, b.depth_mm)
        assert len(a.instances) == len(b.instances)
        for x, y in zip(a.instances, b.instances):
            assert (x.obj_name, x.obj_id, x.px_count_all, x.bbox_obj) == (y.obj_name, y.obj_id, y.px_count_all,
                                                                          y.bbox_obj)
            assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
            assert np.array_equal(x.T_cam_obj, y.T_cam_obj)
            n_pixels += int(x.mask_visib.sum())
    assert n_pixels > 5000  # the images are not empty
    assert len(one[4][1].instances) == 1
