"""How fast is the tuning objective? Prints evaluations per second for one 1296 x 1024 image with 3 objects.

    .venv/bin/python benchmarks/tuning_speed.py [--repeat 200]

Goal (issue 8): >= 100 evaluations/s for a 1296 x 1024 image with 3 objects. Measured on the synthetic
problem of ``multilog_bpy.tuning.synthetic`` (distorted camera, box + pallet + cube, meshes subdivided for
the distortion), and with the synthetic studio's heavier meshes where that package is present. Also times a
full ``optimize`` run on 6 fit images (30 mm / 0.3 deg / 20 ms perturbation) and its accuracy.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from multilog_bpy.tuning.objective import CameraObjective, TrackedObject, split_holdout
from multilog_bpy.tuning.search import apply_correction, optimize
from multilog_bpy.tuning.silhouette import prepare_mesh
from multilog_bpy.tuning.synthetic import make_problem, reprojection_error_px


def rate(objective, T, off, repeat: int) -> float:
    objective.mean_iou(T, off)  # warm the pose cache
    t0 = time.perf_counter()
    for _k in range(repeat):
        objective.mean_iou(T, off)
    return repeat / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args()
    pb = make_problem(n_images=8, seed=0)
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s, [17.3, -17.3, 17.3, 0.17, 0.17, -0.17, 20.0])
    first = [i for i, o in enumerate(pb.observations) if o.image == pb.observations[0].image]
    one = CameraObjective(pb.camera, pb.observations, pb.objects).subset(first)
    tris = sum(pb.objects[o.object_name].mesh.n_triangles for o in one.observations)
    px = sum(o.area for o in one.observations)
    print(f"one image, {len(one)} objects ({tris} triangles, {px} mask px), 1296x1024 distorted:")
    print(f"  {rate(one, T0, off0, args.repeat):8.1f} evaluations/s (camera moves, same clock offset)")
    t0 = time.perf_counter()
    for k in range(args.repeat // 4):
        one.mean_iou(T0, off0 + 1e-4 * (k + 1))
    print(f"  {args.repeat // 4 / (time.perf_counter() - t0):8.1f} evaluations/s (new clock offset each time: "
          "mocap re-sampled)")
    try:
        from multilog_bpy.synth import meshes as synth_meshes

        heavy = {}
        for name, kind in (("box", "box"), ("pallet", "pallet"), ("cube", "klt")):
            m = synth_meshes.make_model(kind)
            o = pb.objects[name]
            heavy[name] = TrackedObject(name, prepare_mesh(m, pb.camera, min_depth_mm=3000.0), o.track,
                                        o.T_marker_model)
        h = CameraObjective(pb.camera, [pb.observations[i] for i in first], heavy)
        tris = sum(heavy[o.object_name].mesh.n_triangles for o in h.observations)
        print(f"  {rate(h, T0, off0, args.repeat):8.1f} evaluations/s with the synthetic studio's meshes "
              f"({tris} triangles)")
    except Exception as exc:  # the synth package may be absent or different
        print(f"  (synthetic studio meshes not measured: {exc})")

    objective = CameraObjective(pb.camera, pb.observations, pb.objects)
    fit_idx, hold_idx = split_holdout(pb.observations, 0.25)
    fit = objective.subset(fit_idx)
    res = optimize(fit, T0, off0, progress=False)
    print(f"optimize on {len(fit)} fit masks: {res.n_evaluations} evaluations in {res.seconds:.1f} s "
          f"({res.n_evaluations / res.seconds:.0f}/s); fit IoU {res.iou_before:.4f} -> {res.iou_after:.4f}; "
          f"reprojection {reprojection_error_px(pb, T0, off0):.2f} -> "
          f"{reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s):.3f} px; clock error "
          f"{(res.clock_offset_s - pb.clock_offset_s) * 1e3:+.2f} ms")


if __name__ == "__main__":
    np.seterr(all="ignore")
    import sys

    import _results

    sys.exit(_results.run(main))
