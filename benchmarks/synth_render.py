"""How fast does ``multilog synth`` run here? Prints seconds per phase and per image.

    .venv/bin/python benchmarks/synth_render.py                    # tiny (what the tests generate)
    .venv/bin/python benchmarks/synth_render.py --size demo --cameras 1   # one demo camera, extrapolated to 8

Numbers depend on the machine's load: run it on an idle machine to compare with the issue's goals
(tiny < 60 s, demo < 10 min on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from multilog_bpy.synth import generate, load_studio  # noqa: E402


class TimedRenderer:
    """Wraps the Cycles renderer and accumulates its time."""

    def __init__(self, scene, samples):
        from multilog_bpy.blender.synth_render import StudioRenderer

        t = time.perf_counter()
        self.inner = StudioRenderer(scene, samples=samples)
        self.build_s = time.perf_counter() - t
        self.render_s, self.calls, self.px = 0.0, 0, 0

    def render(self, job, mode):
        t = time.perf_counter()
        out = self.inner.render(job, mode)
        self.render_s += time.perf_counter() - t
        self.calls += 1
        self.px += out.shape[0] * out.shape[1]
        return out

    def close(self):
        self.inner.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--studio", default=str(ROOT / "scenes/demo_warehouse.toml"))
    ap.add_argument("--size", default="tiny")
    ap.add_argument("--cameras", type=int, default=0, help="use only the first N cameras of the size")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    spec = load_studio(args.studio)
    size = spec.size(args.size)
    all_names = list(size.cameras) or list(spec.cameras.names)
    if args.cameras:
        spec.sizes[args.size] = dataclasses.replace(size, cameras=tuple(all_names[:args.cameras]))
    holder = {}

    def factory(scene, samples):
        holder["r"] = TimedRenderer(scene, samples)
        return holder["r"]

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        res = generate(spec, Path(tmp) / "s", size=args.size, seed=args.seed, renderer_factory=factory, progress=False)
        total = time.perf_counter() - t
    r = holder["r"]
    n = sum(res.n_images.values())
    used = len(res.cameras)
    print(f"size {args.size}, {used} camera(s), {n} images ({res.n_images}), {res.n_masks} masks")
    print(f"total {total:.1f} s = scene build {r.build_s:.1f} s + Cycles {r.render_s:.1f} s ({r.calls} renders, "
          f"{r.px / 1e6:.2f} Mpx) + the rest {total - r.build_s - r.render_s:.1f} s")
    print(f"per image {total / max(n, 1):.2f} s; Cycles {r.px / max(r.render_s, 1e-9) / 1e3:.0f} kpx/s")
    if args.cameras and used < len(all_names):
        print(f"extrapolated to {len(all_names)} cameras: {total / used * len(all_names) / 60:.1f} min")


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
