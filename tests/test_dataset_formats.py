"""Unit tests of the dataset writer's formats: boxes, RLE, bop_toolkit JSON, gt_info, depth, rasteriser."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from test_dataset_kit import box_mesh

from multilog_bpy.camera import Camera
from multilog_bpy.dataset import bop, coco
from multilog_bpy.dataset.gt_info import (
    NO_BOX,
    bbox_from_mask,
    bop_bbox_from_inclusive,
    calc_2d_bbox,
    coco_bbox_from_mask,
    gt_info_entry,
    inclusive_bbox_from_mask,
)
from multilog_bpy.dataset.raster import rasterize
from multilog_bpy.dataset.types import InstanceRender, RenderObject
from multilog_bpy.dataset.validate import image_size
from multilog_bpy.errors import InputError
from multilog_bpy.transforms import T_from_euler


def test_box_conventions_by_hand():
    m = np.zeros((10, 12), bool)
    m[3:5, 2:6] = True                         # x 2..5, y 3..4
    assert calc_2d_bbox(np.array([2, 5]), np.array([3, 4])) == [2, 3, 3, 1]
    assert bbox_from_mask(m) == [2, 3, 3, 1]                    # bop_toolkit calc_2d_bbox: w = max - min
    assert coco_bbox_from_mask(m) == [2, 3, 4, 2]               # pycoco_utils.bbox_from_binary_mask
    assert inclusive_bbox_from_mask(m) == (2, 3, 4, 2)          # the InstanceRender convention
    assert bop_bbox_from_inclusive((2, 3, 4, 2)) == [2, 3, 3, 1]
    assert bbox_from_mask(m, (-12, -10)) == [-10, -7, 3, 1]     # on an enlarged canvas
    assert bbox_from_mask(np.zeros((4, 4), bool)) == NO_BOX
    assert bop_bbox_from_inclusive((-1, -1, -1, -1)) == NO_BOX
    one = np.zeros((5, 5), bool)
    one[2, 3] = True
    assert bbox_from_mask(one) == [3, 2, 0, 0] and coco_bbox_from_mask(one) == [3, 2, 1, 1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rle_matches_pycocotools(seed):
    rng = np.random.default_rng(seed)
    m = np.zeros((37, 53), bool)
    cv2.circle(m.view(np.uint8), (int(rng.integers(0, 53)), int(rng.integers(0, 37))), int(rng.integers(3, 20)),
               1, -1)
    m |= rng.random(m.shape) > 0.97
    if seed == 1:
        m[0, 0] = True                         # first run of zeros has length 0
    rle = coco.rle_encode(m)
    assert rle["size"] == [37, 53]
    assert sum(rle["counts"]) == m.size
    assert coco.rle_area(rle) == int(m.sum())
    assert np.array_equal(coco.rle_decode(rle), m)
    ref = mask_utils.frPyObjects(rle, 37, 53)          # pycocotools reads our uncompressed RLE
    assert np.array_equal(mask_utils.decode(ref).astype(bool), m)
    assert int(mask_utils.area(ref)) == int(m.sum())
    assert mask_utils.toBbox(ref).tolist() == coco_bbox_from_mask(m)
    # And pycocotools' own encoding decodes to the same mask.
    own = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
    assert np.array_equal(mask_utils.decode(own).astype(bool), coco.rle_decode(rle))


def test_rle_edge_cases():
    assert coco.rle_encode(np.zeros((2, 3), bool))["counts"] == [6]
    assert coco.rle_encode(np.ones((2, 3), bool))["counts"] == [0, 6]
    m = np.array([[1, 0], [1, 1]], bool)               # column-major: 1 1 0 1
    assert coco.rle_encode(m)["counts"] == [0, 2, 1, 1]


def test_bop_json_is_save_json_form():
    content = {10: [{"b": 1, "a": [1.5, 2]}], 2: [], "x": 1}
    text = bop.dumps_bop_json(content)
    assert text == '{\n  "2": [],\n  "10": [{"a": [1.5, 2], "b": 1}],\n  "x": 1\n}'
    assert json.loads(text) == {"2": [], "10": [{"a": [1.5, 2], "b": 1}], "x": 1}
    assert bop.dumps_bop_json({}) == "{\n}"


def test_depth_quantisation_and_overflow():
    d = np.array([[0.0, 1000.4, 1000.6], [np.nan, 70000.0, 65535.0]], np.float32)
    q, n_over = bop.depth_to_uint16(d, 1.0)
    assert q.dtype == np.uint16 and q.tolist() == [[0, 1000, 1001], [0, 0, 65535]] and n_over == 1
    q, n_over = bop.depth_to_uint16(d, 0.1)
    assert q[0, 1] == 10004 and n_over == 2         # 700000 and 655350 do not fit


def _inst(mask, visib, px_all, bbox):
    return InstanceRender("o", 1, np.eye(4), mask, visib, px_all, bbox)


def test_gt_info_entry_by_hand():
    m = np.zeros((6, 8), bool)
    m[0:3, 0:4] = True                                 # truncated at the top-left: 12 px in the image
    v = m.copy()
    v[0:3, 3] = False                                  # 9 visible
    depth_valid = np.zeros_like(m)
    depth_valid[0, :] = True
    e = gt_info_entry(_inst(m, v, 20, (-2, -1, 6, 4)), depth_valid)
    assert e == {"bbox_obj": [-2, -1, 5, 3], "bbox_visib": [0, 0, 2, 2], "px_count_all": 20,
                 "px_count_valid": 4, "px_count_visib": 9, "visib_fract": 9 / 20}
    e0 = gt_info_entry(_inst(m, np.zeros_like(m), 20, (-2, -1, 6, 4)), None)
    assert e0["bbox_obj"] == NO_BOX and e0["bbox_visib"] == NO_BOX and e0["visib_fract"] == 0.0
    assert e0["px_count_valid"] == 0


def test_rasterizer_against_projection_and_truncation():
    cam = Camera("c", 160, 120, np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]]))
    mesh = box_mesh((400.0, 300.0, 200.0))
    objs = {"a": RenderObject("a", 1, mesh), "b": RenderObject("b", 2, mesh)}
    Ta = T_from_euler("xyz", [20, 30, 10], [0, 0, 2000.0])
    Tb = T_from_euler("xyz", [0, 0, 45], [-1000, 0, 2600.0])          # half out of the left border
    r = rasterize(cam, objs, {"a": Ta, "b": Tb})
    a, b = r.instances
    # a: fully inside: the pixel area of its box ([x - 0.5, x + w - 0.5]) is the box of the projected
    # vertices within 1 px.
    uv, _ = cam.project_world(Ta, mesh.vertices_mm)
    x, y, w, h = a.bbox_obj
    assert abs(x - 0.5 - uv[:, 0].min()) <= 1 and abs(y - 0.5 - uv[:, 1].min()) <= 1
    assert abs(x + w - 0.5 - uv[:, 0].max()) <= 1 and abs(y + h - 0.5 - uv[:, 1].max()) <= 1
    assert a.px_count_all == a.mask.sum()
    # b: truncated: the amodal count and box reach beyond the image.
    uvb, _ = cam.project_world(Tb, mesh.vertices_mm)
    assert uvb[:, 0].min() < -10
    assert b.bbox_obj[0] < 0 and abs(b.bbox_obj[0] - 0.5 - uvb[:, 0].min()) <= 1
    assert b.px_count_all > b.mask.sum() > 0
    assert not np.any(b.mask_visib & a.mask_visib)
    assert np.array_equal(r.depth_mm > 0, a.mask | b.mask)
    # Depth is planar z: at the visible centre of a, close to its centre's z (a box face around 1.9 m).
    assert 1700 < r.depth_mm[a.mask_visib].min() < r.depth_mm[a.mask_visib].max() < 2300


def test_image_size_headers(tmp_path, shared_data):
    img = np.zeros((33, 47, 3), np.uint8)
    for ext in ("png", "jpg"):
        p = tmp_path / f"x.{ext}"
        cv2.imwrite(str(p), img)
        assert image_size(p) == (47, 33)
    real = shared_data / "opencv-left" / "left01.jpg"       # a real camera JPEG
    im = cv2.imread(str(real))
    assert image_size(real) == (im.shape[1], im.shape[0])


def _hand_bop(root):
    """A BOP folder written by hand (not by annotate): one scene, one image, one instance, no depth."""
    from multilog_bpy.mesh import write_ply

    (root / "models").mkdir(parents=True)
    # a thin plate whose projection at cam_t_m2c = (-15, -6, 100) mm, f = 50 px covers u 3.8..11.2, v 4.8..9.2:
    # the mask below (pixel centres inside: columns 4..11, rows 5..9)
    write_ply(root / "models" / "obj_000001.ply", box_mesh((14.8, 8.8, 0.2)), binary=False)
    (root / "models" / "models_info.json").write_text(json.dumps({"1": {
        "diameter": 17.22, "min_x": -7.4, "min_y": -4.4, "min_z": -0.1, "size_x": 14.8, "size_y": 8.8,
        "size_z": 0.2}}))
    sd = root / "test" / "000007"
    for sub in ("rgb", "mask", "mask_visib"):
        (sd / sub).mkdir(parents=True)
    cv2.imwrite(str(sd / "rgb" / "000003.png"), np.zeros((20, 30, 3), np.uint8))
    m = np.zeros((20, 30), np.uint8)
    m[5:10, 4:12] = 255                                 # 40 px, box [4, 5, 7, 4]
    v = m.copy()
    v[5:10, 10:12] = 0                                  # 30 px visible, box [4, 5, 5, 4]
    cv2.imwrite(str(sd / "mask" / "000003_000000.png"), m)
    cv2.imwrite(str(sd / "mask_visib" / "000003_000000.png"), v)
    (sd / "scene_camera.json").write_text(json.dumps({"3": {"cam_K": [50, 0, 15, 0, 50, 10, 0, 0, 1],
                                                            "depth_scale": 1.0}}))
    (sd / "scene_gt.json").write_text(json.dumps({"3": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                                         "cam_t_m2c": [-15, -6, 100], "obj_id": 1}]}))
    (sd / "scene_gt_info.json").write_text(json.dumps({"3": [{
        "bbox_obj": [4, 5, 7, 4], "bbox_visib": [4, 5, 5, 4], "px_count_all": 40, "px_count_valid": 0,
        "px_count_visib": 30, "visib_fract": 0.75}]}))
    return sd


def test_validate_and_report_a_foreign_bop_folder(tmp_path):
    from multilog_bpy.dataset.report import build_report
    from multilog_bpy.dataset.validate import validate_dataset

    sd = _hand_bop(tmp_path / "bop")
    res = validate_dataset(tmp_path / "bop")
    assert res == {"images": 1, "instances": 1, "violations": []}
    html = build_report(tmp_path / "bop")
    assert html.count("data:image/jpeg;base64,") == 1 and "No stats.json" in html
    # Break it three ways: a grey mask value, visib outside the mask, a wrong px count.
    m = cv2.imread(str(sd / "mask_visib" / "000003_000000.png"), 0)
    m[0, 0] = 128
    cv2.imwrite(str(sd / "mask_visib" / "000003_000000.png"), m)
    info = json.loads((sd / "scene_gt_info.json").read_text())
    info["3"][0]["px_count_all"] = 39
    (sd / "scene_gt_info.json").write_text(json.dumps(info))
    v = validate_dataset(tmp_path / "bop")["violations"]
    assert any("not only 0/255" in x for x in v)
    assert any("outside mask/000003_000000.png" in x for x in v)
    assert any("px_count_all 39 < 40" in x for x in v)
    assert any("visib_fract" in x for x in v)
    # a 16-bit mask (values 0/255): BOP masks are 8-bit
    m16 = cv2.imread(str(sd / "mask" / "000003_000000.png"), 0).astype(np.uint16)
    cv2.imwrite(str(sd / "mask" / "000003_000000.png"), m16)
    v = validate_dataset(tmp_path / "bop")["violations"]
    assert any("mask/000003_000000.png: mask is uint16, expected 8-bit" in x for x in v), v
    with pytest.raises(InputError, match="no BOP scene"):
        validate_dataset(tmp_path / "bop" / "models")


def _rle_by_flat_scan(m: np.ndarray) -> list:
    """The reference: runs over the column-major flattening, written out plainly."""
    flat = m.ravel(order="F")
    counts, value, run = [], False, 0
    for px in flat:
        if bool(px) == value:
            run += 1
        else:
            counts.append(run)
            value, run = bool(px), 1
    counts.append(run)
    return counts


def test_rle_of_crops_equals_the_flat_scan():
    """rle_encode works from the mask's crop: columns that end set and a next column that starts set (a crop
    spanning the whole height) make one run, a set last pixel ends the last run."""
    from multilog_bpy.dataset.types import MaskCrop

    rng = np.random.default_rng(8)
    for k in range(300):
        H, W = (int(v) for v in rng.integers(1, 9, 2))
        m = rng.random((H, W)) < rng.random()
        if k % 3 == 0:
            m[:, :] = (rng.random((1, W)) < 0.5) | m[:1]  # whole columns set: runs across column ends
        want = _rle_by_flat_scan(m)
        assert coco.rle_encode(m)["counts"] == want
        y0, x0 = int(rng.integers(0, H)), int(rng.integers(0, W))
        if not m[:y0].any() and not m[:, :x0].any():  # any crop holding all the set pixels
            assert coco.rle_encode(MaskCrop(x0, y0, m[y0:, x0:], H, W))["counts"] == want
        own = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        assert np.array_equal(mask_utils.decode(mask_utils.frPyObjects(coco.rle_encode(m), H, W)),
                              mask_utils.decode(own))


def test_mask_crop_counts_boxes_and_full_array():
    from multilog_bpy.dataset.types import MaskCrop, as_mask_crop

    m = np.zeros((10, 12), bool)
    m[2:5, 3:7] = True
    m[4, 3] = False
    c = as_mask_crop(m)
    assert (c.x, c.y, c.data.shape, c.shape) == (3, 2, (3, 4), (10, 12))
    assert c.count() == 11 and c.any() and np.array_equal(c.full(), m)
    padded = MaskCrop(1, 1, m[1:8, 1:10], 10, 12)  # empty border rows and columns
    assert np.array_equal(padded.full(), m) and padded.trimmed().data.shape == (3, 4)
    other = np.zeros_like(m)
    other[4, :] = True
    assert c.and_count(as_mask_crop(other)) == int((m & other).sum()) == 3
    assert c.and_count(MaskCrop(0, 8, np.ones((2, 12), bool), 10, 12)) == 0
    with pytest.raises(ValueError, match="does not fit"):
        MaskCrop(10, 0, np.ones((2, 3), bool), 10, 12)
    empty = as_mask_crop(np.zeros((4, 5), bool))
    assert empty.count() == 0 and not empty.any() and empty.full().shape == (4, 5)


def test_gt_info_and_coco_of_crops_equal_those_of_full_masks():
    """The writer passes crops (as the renderer holds them); full-size masks give the same entries."""
    from multilog_bpy.dataset.types import MaskCrop

    rng = np.random.default_rng(6)
    m = np.zeros((60, 80), bool)
    m[10:40, 20:70] = rng.random((30, 50)) < 0.8
    v = m & (rng.random(m.shape) < 0.7)
    valid = np.zeros_like(m)
    valid[25:60, :] = True
    full = InstanceRender("o", 1, np.eye(4), m, v, 2000, (15, 8, 60, 36))
    crops = InstanceRender("o", 1, np.eye(4), MaskCrop(20, 10, m[10:40, 20:70], 60, 80),
                           MaskCrop(0, 0, v[:45], 60, 80), 2000, (15, 8, 60, 36))
    assert np.array_equal(crops.mask, m) and np.array_equal(crops.mask_visib, v)
    e_full = gt_info_entry(full, valid)
    assert gt_info_entry(crops, MaskCrop(0, 25, valid[25:], 60, 80)) == e_full
    assert e_full["px_count_valid"] == int((m & valid).sum()) and e_full["px_count_visib"] == int(v.sum())
    a_full = coco.annotation_info(0, 3, 1, v, m, e_full["visib_fract"])
    assert coco.annotation_info(0, 3, 1, crops.visib_crop, crops.mask_crop, e_full["visib_fract"]) == a_full
    assert a_full["segmentation"]["counts"] == _rle_by_flat_scan(v)


def test_render_types_reject_bad_shapes_and_keep_the_depth_dtype():
    from multilog_bpy.dataset.types import ImageRender
    from multilog_bpy.errors import MultilogError

    with pytest.raises(MultilogError, match="masks of"):
        InstanceRender("o", 1, np.eye(4), np.zeros((4, 5), bool), np.zeros((4, 6), bool), 0, NO_BOX)
    with pytest.raises(MultilogError, match="depth map of shape"):
        ImageRender("c", 5, 4, np.zeros((5, 4), np.float32), ())
    d = np.zeros((4, 5))
    d[1:3, 2] = [1000.05, 999.95]                      # float64 from a custom renderer stays float64
    r = ImageRender("c", 5, 4, d, ())
    r0, band = r.depth_band()
    assert band.dtype == np.float64 and np.array_equal(band[1 - r0:3 - r0, 2], [1000.05, 999.95])
    crops = ImageRender("c", 5, 4, [(2, 1, d[1:3, 2:3])], ())
    assert crops.depth_mm.dtype == np.float64 and np.array_equal(crops.depth_mm, d)


def test_coco_text_equals_the_encoded_documents():
    """The merge's text path (each annotation encoded once, ids spliced in) gives the bytes of
    ``dumps_json(coco_document(...))`` and ``dumps_json(merge_scenes(...))`` (floats, unicode, nested RLE)."""
    from multilog_bpy.dataset import coco
    from multilog_bpy.fileio import dumps_json

    cats = coco.categories({1: "pallet", 7: "Kiste \u00e4"}, "ds")
    scenes, docs = [], []
    for sid in (1, 4):
        images = [coco.image_info(im, f"rgb/{im:06d}.png", 64, 48) for im in (3, 0, 5)]
        anns = []
        for k, im in enumerate((0, 0, 3, 5)):
            anns.append({"id": 0, "image_id": im, "category_id": 1 if k % 2 else 7, "iscrowd": 0,
                         "area": 10 + k, "bbox": [1, 2, 3 + k, 4], "ignore": k == 2, "bop_gt_id": k,
                         "segmentation": {"counts": [5, 3 + k, 1000 - k], "size": [48, 64]},
                         "width": 64, "height": 48, "score": 0.1 * k})
        for k, a in enumerate(anns):
            a["id"] = k + 1
        doc = coco.coco_document(f"ds_train_{sid:06d}", cats, images, anns)
        texts = [f"{p[0]}{a['id']}{p[1]}{a['image_id']}{p[2]}" for a in anns for p in [coco.annotation_parts(a)]]
        assert coco.document_text(f"ds_train_{sid:06d}", cats, images, texts) == dumps_json(doc, indent=None)
        docs.append((sid, f"train/{sid:06d}", doc))
        scenes.append((sid, f"train/{sid:06d}", images, [(a["image_id"], coco.annotation_parts(a)) for a in anns]))
    want = dumps_json(coco.merge_scenes(docs, "ds_train", cats), indent=None)
    assert coco.merged_text(scenes, "ds_train", cats) == want
    assert '"id":8,"ignore":false,"image_id":6' in want            # ids renumbered across the scenes
