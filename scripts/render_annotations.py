"""Render a session's annotations (BOP + COCO dataset: masks, amodal masks, depth) with Cycles.

The same code path as ``multilog annotate`` (this script passes its arguments to it):

    python scripts/render_annotations.py SESSION --calibration calibration.json --out DATASET [options]
    blender -b -P scripts/render_annotations.py -- SESSION --calibration calibration.json --out DATASET

``multilog annotate --help`` lists the options. Inside a Blender binary, Blender's Python must find
multilog_bpy and the dependencies Blender does not ship (opencv-python-headless, scipy, tqdm; numpy ships
with Blender): install the add-on (it bundles them as wheels) or set e.g.
``PYTHONPATH=.venv/lib/python3.11/site-packages`` (Blender 5.0 bundles Python 3.11). Render processes
(``--render-workers``): one per core by default with pip bpy (the first form), 1 inside a Blender binary.
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # running from a checkout without installing
    sys.path.insert(0, str(REPO))


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    from multilog_bpy.cli import main as multilog

    return multilog(["annotate", *argv])


if __name__ == "__main__":
    rc = main()
    if "bpy" in sys.modules and not getattr(sys.modules["bpy"].app, "module", True):
        # inside a Blender binary: sys.exit would only stop the script; quit Blender with the status
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)
