"""The seam between the renderer and the dataset writer: plain arrays, no bpy.

The renderer (``multilog_bpy.blender``) produces one :class:`ImageRender` per output image; the
dataset writer (``multilog_bpy.dataset``) turns it, the source photo and its provenance into BOP and
COCO files. Frames and units follow docs/conventions.md: millimetres, OpenCV camera frame.

The renderer's input is plain data too: :class:`RenderObject` (what can appear) and :class:`RenderJob`
(one image), shared by every renderer (Cycles, the worker pool, the numpy rasteriser). An
:class:`ImageRender` crosses process boundaries as itself (pickled: its crops only, never the full-size
arrays made on demand).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator, Protocol, runtime_checkable

import numpy as np

from ..camera import Camera
from ..errors import MultilogError
from ..geometry.boxes import mask_extent
from ..mesh import Mesh


@dataclass(frozen=True, eq=False)
class RenderObject:
    """One object instance a renderer knows.

    Attributes:
        name: instance name (unique within a renderer).
        obj_id: BOP object id (>= 1).
        mesh: the model (mm, model frame).
    """

    name: str
    obj_id: int
    mesh: Mesh


@dataclass(frozen=True, eq=False)
class RenderJob:
    """One image to render.

    Attributes:
        key: the caller's tag for the image (picklable), returned with its result.
        camera: the output image's camera (pinhole = undistorted image, with distortion = raw image).
        T_cam_obj: object name -> (4, 4) float64 mm, model frame to the OpenCV camera frame.
        t_mocap_s: the image's instant on the mocap clock (information only).
    """

    key: object
    camera: Camera
    T_cam_obj: dict = field(default_factory=dict)
    t_mocap_s: float = float("nan")


class MaskCrop:
    """A ``(height, width)`` bool mask that is False outside the box of ``data`` placed at ``(x, y)``.

    The renderer's masks cover a few percent of the image; holding them as crops lets the dataset writer
    count, box, run-length encode and PNG-encode them without ever making (or scanning) a full-size array.
    ``data`` may have all-False rows or columns at its border. :meth:`full` makes the full-size array.
    """

    __slots__ = ("x", "y", "data", "height", "width")

    def __init__(self, x: int, y: int, data: np.ndarray, height: int, width: int):
        data = np.asarray(data)
        if data.dtype != np.bool_:
            data = data != 0
        x, y, height, width = int(x), int(y), int(height), int(width)
        h, w = data.shape if data.ndim == 2 else (-1, -1)
        if h < 0 or (data.size and (x < 0 or y < 0 or x + w > width or y + h > height)):
            raise ValueError(f"MaskCrop: a {data.shape} crop at ({x}, {y}) does not fit a {width}x{height} image")
        self.x, self.y, self.data, self.height, self.width = x, y, data, height, width

    @classmethod
    def from_array(cls, mask: np.ndarray) -> "MaskCrop":
        """The crop of a full-size ``(H, W)`` mask (non-zero = inside) to its non-zero box."""
        m = np.asarray(mask)
        if m.ndim != 2:
            raise ValueError(f"MaskCrop.from_array wants an (H, W) mask, got shape {m.shape}")
        x, y, sub = crop_nonzero(m)
        return cls(x, y, sub, m.shape[0], m.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    def full(self) -> np.ndarray:
        """The full-size ``(height, width)`` bool array."""
        return paste_crops([(self.x, self.y, self.data)], self.height, self.width, bool)

    def count(self) -> int:
        return int(np.count_nonzero(self.data))

    def any(self) -> bool:
        return bool(self.data.any())

    def trimmed(self) -> "MaskCrop":
        """The same mask with ``data`` cut to its true pixels' box (an empty crop when none)."""
        x, y, sub = crop_nonzero(self.data)
        if sub.shape == self.data.shape:
            return self
        return MaskCrop(self.x + x, self.y + y, sub, self.height, self.width) if sub.size else \
            MaskCrop(0, 0, sub, self.height, self.width)

    def and_count(self, other: "MaskCrop") -> int:
        """Number of pixels true in both masks (of the same size)."""
        x0, y0 = max(self.x, other.x), max(self.y, other.y)
        x1 = min(self.x + self.data.shape[1], other.x + other.data.shape[1])
        y1 = min(self.y + self.data.shape[0], other.y + other.data.shape[0])
        if x1 <= x0 or y1 <= y0:
            return 0
        a = self.data[y0 - self.y:y1 - self.y, x0 - self.x:x1 - self.x]
        b = other.data[y0 - other.y:y1 - other.y, x0 - other.x:x1 - other.x]
        return int(np.count_nonzero(a & b))


def as_mask_crop(mask) -> MaskCrop:
    """``mask`` as a :class:`MaskCrop` (a full-size (H, W) array is cropped to its non-zero box)."""
    return mask if isinstance(mask, MaskCrop) else MaskCrop.from_array(mask)


class InstanceRender:
    """One object instance as rendered into one image.

    Attributes:
        obj_name: session object (instance) name.
        obj_id: BOP obj_id (>= 1).
        T_cam_obj: (4, 4) float64, mm; model frame -> OpenCV camera frame of the output image.
        mask: (H, W) bool, amodal (full) silhouette clipped to the image.
        mask_visib: (H, W) bool, visible part (subset of ``mask``).
        mask_crop, visib_crop: the same two masks as :class:`MaskCrop` (how they are held: ``mask`` and
            ``mask_visib`` are made from them on first use; the dataset writer uses the crops).
        px_count_all: amodal pixel count on an enlarged canvas (truncation-free).
        bbox_obj: (x, y, w, h) int, amodal box on the enlarged canvas, in image pixel coordinates
            (x, y may be negative, x + w may exceed the width). Inclusive extents, as COCO and
            ``pycoco_utils.bbox_from_binary_mask``: ``w = x_max - x_min + 1`` (one pixel has w = 1);
            (-1, -1, -1, -1) when the object has no pixel. The writer converts it to bop_toolkit's
            ``calc_2d_bbox`` (``w = x_max - x_min``) for ``scene_gt_info.json``
            (:func:`multilog_bpy.dataset.gt_info.bop_bbox_from_inclusive`).

    ``mask`` and ``mask_visib`` are given as full-size arrays or as :class:`MaskCrop`.
    """

    def __init__(self, obj_name: str, obj_id: int, T_cam_obj: np.ndarray, mask, mask_visib, px_count_all: int,
                 bbox_obj: tuple):
        self.obj_name = obj_name
        self.obj_id = obj_id
        self.T_cam_obj = T_cam_obj
        self.mask_crop = as_mask_crop(mask)
        self.visib_crop = as_mask_crop(mask_visib)
        if self.visib_crop.shape != self.mask_crop.shape:
            raise MultilogError(f"renderer returned masks of {self.mask_crop.shape} and {self.visib_crop.shape} "
                                f"(mask, mask_visib) for {obj_name}")
        self.px_count_all = px_count_all
        self.bbox_obj = bbox_obj
        self._full: dict = {}

    @property
    def mask(self) -> np.ndarray:
        if "mask" not in self._full:
            self._full["mask"] = self.mask_crop.full()
        return self._full["mask"]

    @property
    def mask_visib(self) -> np.ndarray:
        if "visib" not in self._full:
            self._full["visib"] = self.visib_crop.full()
        return self._full["visib"]

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_full"] = {}  # the full-size arrays are remade on demand: only the crops travel
        return state

    def __repr__(self) -> str:
        return (f"InstanceRender({self.obj_name!r}, obj_id={self.obj_id}, px_visib={self.visib_crop.count()}, "
                f"px_count_all={self.px_count_all}, bbox_obj={tuple(self.bbox_obj)})")


class ImageRender:
    """Everything rendered for one output image.

    Attributes:
        camera: camera name.
        width, height: image size in px.
        depth_mm: (H, W) float32 planar depth (z) in mm, 0 where background; None = no depth.
        depth_crops: the same as crops ``[(x, y, float32 (h, w) mm), ...]`` pasted in order onto a zero image
            (how it is held when the renderer gave crops; ``depth_mm`` is then made on first use).
        instances: tuple[InstanceRender, ...].

    ``depth_mm`` is given as a full-size array, as such a list of crops, or None.
    """

    def __init__(self, camera: str, width: int, height: int, depth_mm, instances):
        self.camera = camera
        self.width = int(width)
        self.height = int(height)
        self.instances = tuple(instances)
        self._depth_full: np.ndarray | None = None
        self.depth_crops: list[tuple[int, int, np.ndarray]] | None
        if depth_mm is None:
            self.depth_crops = None
        elif isinstance(depth_mm, (list, tuple)):
            self.depth_crops = [(int(x), int(y), np.asarray(sub)) for x, y, sub in depth_mm]
        else:
            d = np.asarray(depth_mm)  # kept as given (float32 from our renderers)
            if d.shape != (self.height, self.width):
                raise MultilogError(f"renderer returned a depth map of shape {d.shape} for camera {camera}, "
                                    f"expected {(self.height, self.width)}")
            self._depth_full = d
            self.depth_crops = [(0, 0, d)]

    @property
    def depth_mm(self) -> np.ndarray | None:
        if self.depth_crops is None:
            return None
        if self._depth_full is None:
            self._depth_full = paste_crops(self.depth_crops, self.height, self.width, self._depth_dtype())
        return self._depth_full

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        given_full = self.depth_crops is not None and len(self.depth_crops) == 1 and \
            self.depth_crops[0][2] is self._depth_full
        if not given_full:
            state["_depth_full"] = None  # made from the crops on demand: only the crops travel
        return state

    def compact(self) -> "ImageRender":
        """The same render holding crops only: masks trimmed to their true pixels, a full-size depth map
        cut to its non-zero box (what a worker sends for a render made of full-size arrays)."""
        if self.depth_crops is None:
            depth = None
        elif len(self.depth_crops) == 1 and self.depth_crops[0][2] is self._depth_full:
            depth = [crop_nonzero(self._depth_full)]
        else:
            depth = list(self.depth_crops)
        return ImageRender(self.camera, self.width, self.height, depth,
                           [InstanceRender(i.obj_name, i.obj_id, i.T_cam_obj, i.mask_crop.trimmed(),
                                           i.visib_crop.trimmed(), i.px_count_all, tuple(i.bbox_obj))
                            for i in self.instances])

    def _depth_dtype(self):
        return np.result_type(np.float32, *(sub.dtype for _, _, sub in self.depth_crops or ()))

    def depth_band(self) -> tuple[int, np.ndarray] | None:
        """``(r0, band)``: the depth's rows ``[r0, r0 + len(band))`` as an (n, W) array (float32 for our
        renderers), every other row being zero (made from the crops without a full-size array); None without
        depth."""
        if self.depth_crops is None:
            return None
        crops = [c for c in self.depth_crops if c[2].size]
        if not crops:
            return 0, np.zeros((0, self.width), self._depth_dtype())
        if self._depth_full is not None:
            return 0, self._depth_full
        r0 = min(y for _, y, _ in crops)
        r1 = max(y + sub.shape[0] for _, y, sub in crops)
        return r0, paste_crops([(x, y - r0, sub) for x, y, sub in crops], r1 - r0, self.width,
                               self._depth_dtype())


def crop_nonzero(a: np.ndarray) -> tuple:
    """``(x, y, sub)``: the bounding box of the non-zero entries of ``a`` (an empty crop when none)."""
    e = mask_extent(a)
    if e is None:
        return 0, 0, a[:0, :0].copy()
    x0, y0, x1, y1 = e
    return x0, y0, np.ascontiguousarray(a[y0:y1 + 1, x0:x1 + 1])


def paste_crops(crops, height: int, width: int, dtype) -> np.ndarray:
    """A zero (height, width) array with the crops ``(x, y, sub)`` pasted in order."""
    out = np.zeros((height, width), dtype)
    for x, y, sub in crops:
        out[y:y + sub.shape[0], x:x + sub.shape[1]] = sub
    return out


@runtime_checkable
class RenderBackend(Protocol):
    """What :func:`multilog_bpy.dataset.annotate.annotate` renders with: the Cycles renderer
    (``blender.annotate_hook.CyclesBackend``), the Cycles worker pool (``blender.workers.WorkerPoolBackend``)
    and the numpy rasteriser (``dataset.raster.RasterBackend``).

    Attributes:
        name: enters the dataset's fingerprint (a folder is not resumed with another renderer).
        accepts_distorted: renders cameras with distortion (raw images) exactly itself; else ``annotate``
            gives it a pinhole covering the raw image and warps the result.
    """

    name: str
    accepts_distorted: bool

    def render_many(self, jobs: Iterable[RenderJob]) -> Iterator[tuple[object, ImageRender]]:
        """``(job.key, ImageRender)`` for every job, in job order, lazily (called from one thread)."""
        ...

    def close(self) -> None:
        """Release what the backend holds (processes, a bpy scene); idempotent."""
        ...
