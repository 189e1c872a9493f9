"""``render_jobs``: N = 2 worker processes give exactly the results of N = 1, in job order."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy is a hard dependency")

from test_render import CAM, blob_mesh, box_mesh  # noqa: E402

from multilog_bpy.transforms import T_from_euler  # noqa: E402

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
    for (_, a), (_, b) in zip(one, two, strict=True):
        assert (a.camera, a.width, a.height) == (b.camera, b.width, b.height)
        assert np.array_equal(a.depth_mm, b.depth_mm)
        assert len(a.instances) == len(b.instances)
        for x, y in zip(a.instances, b.instances, strict=True):
            assert (x.obj_name, x.obj_id, x.px_count_all, x.bbox_obj) == (y.obj_name, y.obj_id, y.px_count_all,
                                                                          y.bbox_obj)
            assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
            assert np.array_equal(x.T_cam_obj, y.T_cam_obj)
            n_pixels += int(x.mask_visib.sum())
    assert n_pixels > 5000  # the images are not empty
    assert len(one[4][1].instances) == 1


def test_worker_cpu_sets_partition_this_process_cpus(monkeypatch):
    import os

    from multilog_bpy.blender import workers

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 6, 7}, raising=False)
    sets = workers.worker_cpu_sets(3)
    assert sets == [{0, 1, 2}, {3, 4}, {6, 7}]  # disjoint, contiguous runs, all CPUs used
    # more workers than CPUs: one CPU each, dealt round robin (each TBB pool still sees one CPU)
    assert workers.worker_cpu_sets(9) == [{0}, {1}, {2}, {3}, {4}, {6}, {7}, {0}, {1}]
    monkeypatch.delattr(os, "sched_getaffinity")
    assert workers.worker_cpu_sets(2) == [None, None]


def test_packed_form_round_trips():
    from multilog_bpy.dataset.types import ImageRender, InstanceRender, pack_image_render, unpack_image_render

    rng = np.random.default_rng(2)
    mask = np.zeros((40, 60), bool)
    mask[5:20, 10:30] = rng.random((15, 20)) < 0.7
    visib = mask & (rng.random((40, 60)) < 0.8)
    depth = np.where(mask, rng.uniform(500, 900, (40, 60)), 0).astype(np.float32)
    r = ImageRender("c", 60, 40, depth, (InstanceRender("a", 3, np.eye(4), mask, visib, 999, (-5, 4, 40, 17)),
                                          InstanceRender("b", 4, np.eye(4), np.zeros((40, 60), bool),
                                                         np.zeros((40, 60), bool), 0, (-1, -1, -1, -1))))
    p = pack_image_render(r)
    assert p[3][0][2].shape == (15, 20)  # cropped to the non-zero box
    back = unpack_image_render(p)
    assert (back.camera, back.width, back.height) == ("c", 60, 40)
    assert np.array_equal(back.depth_mm, depth) and back.depth_mm.dtype == np.float32
    for x, y in zip(r.instances, back.instances, strict=True):
        assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
        assert (x.obj_name, x.obj_id, x.px_count_all, tuple(x.bbox_obj)) == \
            (y.obj_name, y.obj_id, y.px_count_all, tuple(y.bbox_obj))
    # overlapping depth regions are pasted in order (the renderer's regions hold equal values there)
    q = ("c", 60, 40, [(0, 0, np.full((4, 4), 1.0, np.float32)), (2, 2, np.full((4, 4), 2.0, np.float32))], [])
    d = unpack_image_render(q).depth_mm
    assert d[1, 1] == 1.0 and d[3, 3] == 2.0 and d[5, 5] == 2.0 and d[6, 6] == 0.0
    # unpacked, the render holds the crops (the writer encodes them); the depth's row band equals its rows
    assert back.instances[0].mask_crop.data.shape == (15, 20) and back.instances[1].mask_crop.data.size == 0
    r0, band = unpack_image_render(q).depth_band()
    assert r0 == 0 and band.shape == (6, 60) and np.array_equal(band, d[:6]) and not d[6:].any()
    r0, band = back.depth_band()
    assert np.array_equal(band, depth[r0:r0 + len(band)]) and not depth[:r0].any()
    assert not depth[r0 + len(band):].any()


def test_renderer_packed_form_holds_crops_equal_to_the_naive_render():
    """The workers' compact form: crops only (no full-size array), and unpacked it equals the naive
    full-frame renders (an independent path: one full frame with all objects, one per object alone)."""
    from multilog_bpy.blender.render import Renderer, RenderObject
    from multilog_bpy.dataset.types import unpack_image_render

    objs = [RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25))]
    job = _jobs()[1]  # pinhole, both objects, overlapping boxes
    with Renderer(objs, threads=1) as r:
        packed = r.render_packed(job.camera, job.T_cam_obj)
        naive = r.render_naive(job.camera, job.T_cam_obj)
    crops = list(packed[3]) + [c for inst in packed[4] for c in inst[3:5]]
    assert crops and all(sub.size < CAM.width * CAM.height / 2 for _, _, sub in crops)
    back = unpack_image_render(packed)
    np.testing.assert_allclose(back.depth_mm, naive.depth_mm, atol=0.01)
    for x, y in zip(back.instances, naive.instances, strict=True):
        assert x.obj_name == y.obj_name
        assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
        assert x.mask_visib.sum() > 100


def _shm_render_dirs():
    import glob
    import tempfile

    return set(glob.glob("/dev/shm/multilog_render_*")) | set(glob.glob(f"{tempfile.gettempdir()}/multilog_render_*"))


@pytest.mark.slow
def test_worker_errors_reach_the_caller_and_early_stop_cleans_up():
    from multilog_bpy.blender.render import RenderObject
    from multilog_bpy.blender.workers import RenderJob, render_jobs
    from multilog_bpy.errors import MultilogError

    objs = [RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25))]
    before = _shm_render_dirs()
    jobs = _jobs()
    bad = jobs[:3] + [RenderJob(key="bad", camera=CAM, T_cam_obj={"nope": np.eye(4)})] + jobs[3:]
    got = []
    with pytest.raises(MultilogError, match="unknown object 'nope'"):
        for key, _ in render_jobs(objs, bad, workers=2, threads=1, progress=False):
            got.append(key)
    assert got == [("img", 0), ("img", 1), ("img", 2)]  # in order up to the failing image
    # a consumer that stops early: the workers are stopped, their pass folders removed
    gen = render_jobs(objs, jobs, workers=2, threads=1, progress=False)
    assert next(gen)[0] == ("img", 0)
    gen.close()
    assert _shm_render_dirs() == before


def test_default_render_workers_is_one_per_cpu(monkeypatch):
    import os

    from multilog_bpy.blender import workers

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    assert workers.default_render_workers() == 3  # this is pip bpy, not a Blender binary
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)), raising=False)
    assert workers.default_render_workers() == workers.MAX_DEFAULT_WORKERS
    monkeypatch.setattr(workers, "_inside_blender_binary", lambda: True)
    assert workers.default_render_workers() == 1
