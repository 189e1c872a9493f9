"""COCO annotations with bop_toolkit's ``calc_gt_coco.py`` semantics, RLE written by our own code.

Per BOP scene, ``scene_gt_coco.json`` holds one COCO image per BOP image (``id`` = ``im_id``,
``file_name`` relative to the scene folder, e.g. ``rgb/000003.jpg``) and one annotation per instance with
a visible pixel: ``segmentation`` = uncompressed RLE (column-major runs, starting with the count of
zeros, as ``pycoco_utils.binary_mask_to_rle``) of the visible mask, ``area`` = visible pixel count,
``bbox`` = box of the amodal mask clipped to the image (``bbox_from_binary_mask``, w = x_max - x_min + 1),
``ignore`` = ``visib_fract < 0.1``, ``category_id`` = BOP ``obj_id``, ``iscrowd`` = 0. Annotation ids
count from 1 within a scene. Nothing time-dependent is written (no ``date_created``), so output is
deterministic. pycocotools is only a test dependency.

The dataset-level file merges all scenes with fresh sequential image and annotation ids (from 1), image
paths relative to the dataset folder, and ``scene_id`` / ``im_id`` kept on every image.
"""

from __future__ import annotations

import numpy as np

from .gt_info import coco_bbox_from_mask
from .types import as_mask_crop

IGNORE_VISIB_FRACT = 0.1
"""Instances less visible than this get ``ignore: true`` (bop_toolkit ``calc_gt_coco.py``)."""


def rle_encode(mask) -> dict:
    """Uncompressed COCO RLE of ``mask`` ((H, W) bool or :class:`MaskCrop`):
    ``{"counts": [int, ...], "size": [H, W]}``.

    Runs alternate zeros/ones over the column-major (Fortran) flattening, the first run counting zeros
    (0 when the first pixel is set), exactly as pycocotools and ``pycoco_utils.binary_mask_to_rle``.
    Computed from the mask's crop: only its columns are looked at.
    """
    c = as_mask_crop(mask)
    H, W = c.shape
    if H * W == 0:
        return {"counts": [], "size": [H, W]}
    d = c.data
    # each crop column padded with False above and below (the image is False there); the transitions of
    # the padded columns, at flat column-major positions (x + j) * H + y + i, are all the image's transitions
    h, w = d.shape
    col = np.zeros((w, h + 2), bool)
    col[:, 1:-1] = d.T
    j, i = np.nonzero(col[:, 1:] != col[:, :-1])
    change = (c.x + j) * H + c.y + i
    if c.y == 0 and h == H:  # a column ending set and the next one starting set: no transition between them
        same = np.flatnonzero(change[1:] == change[:-1])
        change = np.delete(change, np.concatenate([same, same + 1]))
    change = change[change < H * W]  # a set last pixel ends the last run, not a new one
    edges = np.concatenate(([0], change, [H * W]))
    counts = np.diff(edges).astype(int).tolist()  # a mask whose first pixel is set starts with a 0 count
    return {"counts": counts, "size": [int(H), int(W)]}


def rle_decode(rle: dict) -> np.ndarray:
    """Inverse of :func:`rle_encode` (uncompressed RLE only): ``(H, W) bool``."""
    h, w = (int(v) for v in rle["size"])
    counts = np.asarray(rle["counts"], dtype=np.int64)
    if counts.sum() != h * w:
        raise ValueError(f"RLE counts sum to {int(counts.sum())}, expected {h * w}")
    values = (np.arange(counts.size) % 2).astype(bool)
    flat = np.repeat(values, counts)
    return flat.reshape((w, h)).T


def rle_area(rle: dict) -> int:
    """Number of set pixels of an uncompressed RLE (sum of the odd runs)."""
    return int(sum(rle["counts"][1::2]))


def image_info(image_id: int, file_name: str, width: int, height: int, **extra) -> dict:
    """A COCO ``images`` entry (``pycoco_utils.create_image_info`` without the wall-clock date)."""
    d = {"id": int(image_id), "file_name": file_name, "width": int(width), "height": int(height)}
    d.update(extra)
    return d


def annotation_info(ann_id: int, image_id: int, obj_id: int, mask_visib, mask,
                    visib_fract: float) -> dict | None:
    """A COCO ``annotations`` entry (``pycoco_utils.create_annotation_info`` with RLE, amodal bbox).

    Args:
        mask_visib: visible mask, (H, W) bool or :class:`MaskCrop` (the segmentation and the area).
        mask: amodal mask clipped to the image, likewise (the bbox).
        visib_fract: BOP visible fraction (``ignore`` when below :data:`IGNORE_VISIB_FRACT`).
    Returns:
        the dict, or None when the visible mask is empty (bop_toolkit skips those).
    """
    visib, amodal = as_mask_crop(mask_visib), as_mask_crop(mask)
    area = visib.count()
    if area < 1 or not amodal.any():
        return None
    h, w = visib.shape
    return {"id": int(ann_id), "image_id": int(image_id), "category_id": int(obj_id), "iscrowd": 0,
            "area": area, "bbox": coco_bbox_from_mask(amodal), "segmentation": rle_encode(visib),
            "width": int(w), "height": int(h), "ignore": bool(visib_fract < IGNORE_VISIB_FRACT)}


def categories(obj_classes: dict[int, str], supercategory: str) -> list[dict]:
    """COCO categories, one per BOP ``obj_id`` (sorted), named by the object class."""
    return [{"id": int(i), "name": str(obj_classes[i]), "supercategory": supercategory}
            for i in sorted(obj_classes)]


def coco_document(description: str, cats: list[dict], images: list[dict], annotations: list[dict]) -> dict:
    """A complete COCO document (deterministic: no dates)."""
    return {"info": {"description": description, "url": "https://github.com/thodan/bop_toolkit",
                     "version": "0.1.0", "contributor": "multilog_bpy"},
            "licenses": [], "categories": cats, "images": images, "annotations": annotations}


def merge_scenes(scene_docs: list[tuple[int, str, dict]], description: str, cats: list[dict]) -> dict:
    """Merge per-scene documents into one dataset-level COCO document.

    Args:
        scene_docs: ``(scene_id, scene_dir_rel, doc)`` in scene order; ``scene_dir_rel`` is the scene
            folder relative to where the merged file is written (``train/000001``).
    Returns:
        a document whose image ids and annotation ids are 1, 2, ... and whose ``file_name`` are
        relative to the merged file's folder; images keep ``scene_id`` and ``im_id``.
    """
    images: list[dict] = []
    anns: list[dict] = []
    for scene_id, rel, doc in scene_docs:
        id_map = {}
        for im in sorted(doc["images"], key=lambda d: d["id"]):
            new_id = len(images) + 1
            id_map[im["id"]] = new_id
            images.append(image_info(new_id, f"{rel}/{im['file_name']}", im["width"], im["height"],
                                     scene_id=int(scene_id), im_id=int(im["id"])))
        for a in sorted(doc["annotations"], key=lambda d: d["id"]):
            b = dict(a)
            b["id"] = len(anns) + 1
            b["image_id"] = id_map[a["image_id"]]
            anns.append(b)
    return coco_document(description, cats, images, anns)


# -- the same documents as text, each annotation encoded once (the scene file and the merged file) --------
_SENTINEL_ID, _SENTINEL_IMAGE = -7_770_001, -7_770_002
"""Stand-ins for ``id`` and ``image_id`` while an annotation is encoded (no COCO value is negative)."""


def annotation_parts(ann: dict) -> tuple[str, str, str]:
    """``(a, b, c)`` with ``a + str(id) + b + str(image_id) + c`` the compact sorted JSON of ``ann`` with
    that ``id`` and ``image_id`` (``fileio.dumps_json(..., indent=None)`` less its newline)."""
    import json

    d = dict(ann)
    d["id"], d["image_id"] = _SENTINEL_ID, _SENTINEL_IMAGE
    text = json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=False)
    a, sep1, rest = text.partition(f'"id":{_SENTINEL_ID}')
    b, sep2, c = rest.partition(f'"image_id":{_SENTINEL_IMAGE}')
    if not sep1 or not sep2 or str(_SENTINEL_ID) in a + b + c or str(_SENTINEL_IMAGE) in a + b + c:
        raise ValueError("a COCO annotation holds the encoder's stand-in values")
    return a + '"id":', b + '"image_id":', c


def document_text(description: str, cats: list[dict], images: list[dict], ann_texts: list[str]) -> str:
    """``fileio.dumps_json(coco_document(...), indent=None)`` with the annotations given as their text."""
    from ..fileio import dumps_json

    rest = dumps_json(coco_document(description, cats, images, []), indent=None)
    head = '{"annotations":[],'
    assert rest.startswith(head)
    return '{"annotations":[' + ",".join(ann_texts) + "]," + rest[len(head):]


def merged_text(scenes: list[tuple[int, str, list[dict], list[tuple[int, tuple[str, str, str]]]]],
                description: str, cats: list[dict]) -> str:
    """The text of :func:`merge_scenes`'s document from per scene ``(scene_id, scene_dir_rel, images,
    [(image_id, annotation_parts), ...])`` (annotations in id order), each annotation not encoded again."""
    images: list[dict] = []
    texts: list[str] = []
    for scene_id, rel, scene_images, anns in scenes:
        id_map = {}
        for im in sorted(scene_images, key=lambda d: d["id"]):
            id_map[im["id"]] = len(images) + 1
            images.append(image_info(len(images) + 1, f"{rel}/{im['file_name']}", im["width"], im["height"],
                                     scene_id=int(scene_id), im_id=int(im["id"])))
        for image_id, (a, b, c) in anns:
            texts.append(f"{a}{len(texts) + 1}{b}{id_map[image_id]}{c}")
    return document_text(description, cats, images, texts)
