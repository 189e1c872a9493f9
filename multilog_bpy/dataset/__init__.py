"""The dataset writer: rendered annotations + photos + provenance -> BOP and COCO (docs/dataset-format.md).

Modules (import what you need; nothing here imports bpy):

* :mod:`.types`: ``InstanceRender``, ``ImageRender`` (the renderer's output, the seam with ``blender/``);
* :mod:`.annotate`: ``annotate(inputs, out_dir, backend, options)``, ``AnnotateOptions``, ``SessionInput``;
* :mod:`.bop`: layout, bop_toolkit-style JSON, image encoding, models and camera files;
* :mod:`.gt_info`: boxes (``calc_2d_bbox``), pixel counts, ``visib_fract``;
* :mod:`.coco`: RLE, COCO documents (bop_toolkit ``calc_gt_coco`` semantics);
* :mod:`.filtering`: drop reasons and ``report.json``; :mod:`.stats`: ``stats.json`` / ``stats.md``;
* :mod:`.validate`: ``validate_dataset``; :mod:`.report`: the HTML report; :mod:`.compare`: IoU between
  two datasets; :mod:`.raster`: a CPU rasteriser ``RasterBackend`` (no Blender).
"""
