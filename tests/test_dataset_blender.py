"""The dataset writer with the Blender renderer (the seam ImageRender): same annotations as the numpy
rasteriser, valid BOP, in both image models."""

from __future__ import annotations

import pytest

pytest.importorskip("bpy")

from test_dataset_kit import make_scenario  # noqa: E402

from multilog_bpy.blender.annotate_hook import blender_backend  # noqa: E402
from multilog_bpy.dataset.annotate import (  # noqa: E402
    AnnotateOptions,
    SessionInput,
    annotate,
    annotation_objects,  # noqa: E402
)
from multilog_bpy.dataset.compare import compare_datasets  # noqa: E402
from multilog_bpy.dataset.types import RenderBackend  # noqa: E402
from multilog_bpy.dataset.validate import validate_dataset  # noqa: E402

pytestmark = pytest.mark.bpy


@pytest.mark.parametrize("image_model, min_mean_iou", [("undistorted", 0.999), ("raw", 0.98)])
def test_blender_renderer_matches_rasteriser(tmp_path, image_model, min_mean_iou):
    sc = make_scenario(tmp_path / "s", n_frames=2)
    inp = [SessionInput(sc.session, sc.calibration)]
    backend = blender_backend(annotation_objects(inp))
    try:
        rb = annotate(inp, tmp_path / "bl", backend, AnnotateOptions(progress=False, image_model=image_model))
    finally:
        backend.close()
    rn = annotate(inp, tmp_path / "np", sc.backend(), AnnotateOptions(progress=False, image_model=image_model))
    assert validate_dataset(tmp_path / "bl")["violations"] == []
    assert (rb.images_written, rb.instances, rb.instances_dropped) == (rn.images_written, rn.instances,
                                                                       rn.instances_dropped)
    for sub in ("mask_visib", "mask"):
        cmp = compare_datasets(tmp_path / "bl", tmp_path / "np", sub=sub)
        assert cmp["instances"] == rn.instances and cmp["only_a"] == cmp["only_b"] == 0
        assert cmp["mean_iou"] >= min_mean_iou and cmp["min_iou"] >= 0.95
        assert cmp["max_translation_mm"] == 0.0 and cmp["max_rotation_deg"] == 0.0


def test_blender_render_workers_give_the_same_dataset(tmp_path):
    """Two Blender worker processes (WorkerPoolBackend) make the same files as one in-process renderer."""
    import hashlib

    sc = make_scenario(tmp_path / "s", n_frames=1)
    inp = [SessionInput(sc.session, sc.calibration)]
    outs = []
    for w in (1, 2):
        backend = blender_backend(annotation_objects(inp), render_workers=w)
        assert isinstance(backend, RenderBackend) and backend.name == "blender-cycles" and backend.accepts_distorted
        try:
            annotate(inp, tmp_path / f"w{w}", backend, AnnotateOptions(progress=False))
        finally:
            backend.close()
        outs.append({p.relative_to(tmp_path / f"w{w}").as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                     for p in (tmp_path / f"w{w}").rglob("*") if p.is_file()
                     and not p.relative_to(tmp_path / f"w{w}").as_posix().startswith((".multilog", "stats"))})
    assert outs[0] == outs[1] and len(outs[0]) > 20
