"""``render_jobs``: N = 2 worker processes give exactly the results of N = 1, in job order."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy is a hard dependency")

from test_render import CAM, blob_mesh, box_mesh  # noqa: E402

from multilog_bpy.transforms import T_from_euler  # noqa: E402

pytestmark = pytest.mark.bpy


def _jobs():
    from multilog_bpy.dataset.types import RenderJob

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
    from multilog_bpy.blender.workers import render_jobs
    from multilog_bpy.dataset.types import RenderObject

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


def test_image_render_crosses_processes_as_its_crops():
    """What workers send: the ImageRender itself, pickled; a crop-held render travels without the full-size
    arrays made on demand, and ``compact()`` cuts a full-size render to its crops."""
    import pickle

    from multilog_bpy.dataset.types import ImageRender, InstanceRender

    rng = np.random.default_rng(2)
    mask = np.zeros((400, 600), bool)
    mask[5:20, 10:30] = rng.random((15, 20)) < 0.7
    visib = mask & (rng.random((400, 600)) < 0.8)
    depth = np.where(mask, rng.uniform(500, 900, (400, 600)), 0).astype(np.float32)
    r = ImageRender("c", 600, 400, depth, (InstanceRender("a", 3, np.eye(4), mask, visib, 999, (-5, 4, 40, 17)),
                                            InstanceRender("b", 4, np.eye(4), np.zeros((400, 600), bool),
                                                           np.zeros((400, 600), bool), 0, (-1, -1, -1, -1))))
    c = r.compact()
    assert c.depth_crops[0][2].shape == (15, 20)  # cut to the non-zero box
    assert c.instances[0].mask_crop.data.shape == (15, 20) and c.instances[1].mask_crop.data.size == 0
    for x in (r, c):
        x.instances[0].mask, x.instances[0].mask_visib  # noqa: B018  (make the full-size caches)
    x.depth_mm  # noqa: B018
    blob = pickle.dumps(c)
    assert len(blob) < 600 * 400 / 10  # neither the (400, 600) masks nor the depth map travel
    back = pickle.loads(blob)
    assert (back.camera, back.width, back.height) == ("c", 600, 400)
    assert np.array_equal(back.depth_mm, depth) and back.depth_mm.dtype == np.float32
    for x, y in zip(r.instances, back.instances, strict=True):
        assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
        assert (x.obj_name, x.obj_id, x.px_count_all, tuple(x.bbox_obj)) == \
            (y.obj_name, y.obj_id, y.px_count_all, tuple(y.bbox_obj))
    # a render given full-size depth keeps it (one array, not two) across the boundary
    full = pickle.loads(pickle.dumps(r))
    assert np.array_equal(full.depth_mm, depth) and full.depth_band()[1].shape == (400, 600)
    # overlapping depth regions are pasted in order (the renderer's regions hold equal values there)
    q = ImageRender("c", 60, 40, [(0, 0, np.full((4, 4), 1.0, np.float32)),
                                  (2, 2, np.full((4, 4), 2.0, np.float32))], [])
    d = pickle.loads(pickle.dumps(q)).depth_mm
    assert d[1, 1] == 1.0 and d[3, 3] == 2.0 and d[5, 5] == 2.0 and d[6, 6] == 0.0
    r0, band = q.depth_band()
    assert r0 == 0 and band.shape == (6, 60) and np.array_equal(band, d[:6]) and not d[6:].any()
    r0, band = back.depth_band()
    assert np.array_equal(band, depth[r0:r0 + len(band)]) and not depth[:r0].any()
    assert not depth[r0 + len(band):].any()


def test_renderer_packed_form_holds_crops_equal_to_the_naive_render():
    """What the workers send: crops only (no full-size array), equal to the naive full-frame renders (an
    independent path: one full frame with all objects, one per object alone)."""
    from multilog_bpy.blender.render import Renderer
    from multilog_bpy.dataset.types import RenderObject

    objs = [RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25))]
    job = _jobs()[1]  # pinhole, both objects, overlapping boxes
    with Renderer(objs, threads=1) as r:
        packed = r.render_packed(job.camera, job.T_cam_obj)
        naive = r.render_naive(job.camera, job.T_cam_obj)
    crops = [sub for _, _, sub in packed.depth_crops] + \
        [c.data for inst in packed.instances for c in (inst.mask_crop, inst.visib_crop)]
    assert crops and all(sub.size < CAM.width * CAM.height / 2 for sub in crops)
    np.testing.assert_allclose(packed.depth_mm, naive.depth_mm, atol=0.01)
    for x, y in zip(packed.instances, naive.instances, strict=True):
        assert x.obj_name == y.obj_name
        assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
        assert x.mask_visib.sum() > 100


def test_worker_errors_reach_the_caller_and_early_stop_cleans_up(monkeypatch):
    import tempfile

    from multilog_bpy.blender import workers
    from multilog_bpy.blender.workers import render_jobs
    from multilog_bpy.dataset.types import RenderJob, RenderObject
    from multilog_bpy.errors import MultilogError

    made = []  # the pass folders this process's render_jobs makes (/dev/shm is shared with other processes)
    real_mkdtemp = tempfile.mkdtemp

    def mkdtemp(*args, **kwargs):
        made.append(real_mkdtemp(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(workers.tempfile, "mkdtemp", mkdtemp)
    objs = [RenderObject("blob", 1, blob_mesh()), RenderObject("box", 2, box_mesh(30, 20, 25))]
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
    assert len(made) == 4 and not any(os.path.exists(d) for d in made)


def test_choosing_the_render_workers_does_not_load_blender():
    """``multilog annotate`` picks its render workers before its QA, which forks only where Blender is not
    loaded: telling pip bpy from the ``blender`` binary must not import bpy (in a fresh process)."""
    import subprocess
    import sys
    from pathlib import Path

    script = ("import sys\nfrom multilog_bpy.blender import workers\nn = workers.default_render_workers()\n"
              "from multilog_bpy.dataset.annotate.qa_pass import _bpy_loaded\n"
              "print(n, 'bpy' in sys.modules, _bpy_loaded())\n")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    n, imported, loaded = out.stdout.split()
    assert int(n) >= 1 and imported == "False" and loaded == "False"


def test_default_render_workers_is_one_per_cpu(monkeypatch):
    import os

    from multilog_bpy.blender import workers

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    assert workers.default_render_workers() == 3  # this is pip bpy, not a Blender binary
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)), raising=False)
    assert workers.default_render_workers() == workers.MAX_DEFAULT_WORKERS
    monkeypatch.setattr(workers, "_inside_blender_binary", lambda: True)
    assert workers.default_render_workers() == 1
