"""bop_toolkit (unmodified, ``<repo>/../shared/reference/bop_toolkit``) as an independent checker.

:func:`install_entry` adds a ``dataset_params`` entry for one of our datasets to the toolkit, as a user
would paste it into ``bop_toolkit_lib/dataset_params.py`` (``docs/dataset-format.md`` shows the same lines):
the functions' own source with the entry inserted, executed in the module, so that every path template
comes from the toolkit's code. :func:`run_script` runs one of its ``scripts/*.py`` in this process with its
``p`` settings replaced. :func:`gl_shift` moves the vispy renderer's principal point by +0.5 px (the
half-pixel convention difference, ``docs/dataset-format.md``).
"""

from __future__ import annotations

import contextlib
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOOLKIT = REPO.parent / "shared" / "reference" / "bop_toolkit"
SITE = Path(__file__).resolve().parent / "boptk_site"
NAME = "multilog"       # the dataset's folder name under datasets_path, and its dataset_params key

SPLIT_ENTRY = '''
    elif dataset_name == "multilog":
        q = inout.load_json(join(datasets_path, dataset_name, "dataset_params.json"))
        p["scene_ids"] = q["scene_ids"][split]
        p["im_modalities"] = q["im_modalities"]
        p["im_size"] = q["im_size"]
        p["eval_modality"], p["eval_sensor"] = q["eval_modality"], q["eval_sensor"]
        exts = q["exts"]
        sensor_modalities_have_separate_annotations = q["sensor_modalities_have_separate_annotations"]
        rgb_ext, depth_ext = q["rgb_ext"], q["depth_ext"]
        supported_error_types = q["supported_error_types"]
'''
MODEL_ENTRY = '''    q = (inout.load_json(join(datasets_path, dataset_name, "dataset_params.json"))
         if dataset_name == "multilog" else {})
'''


def toolkit():
    """Import ``bop_toolkit_lib`` from the reference copy (headless EGL for vispy)."""
    if not (TOOLKIT / "bop_toolkit_lib").is_dir():
        raise AssertionError(f"{TOOLKIT} is missing: the conformance tests need ../shared/reference/bop_toolkit")
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    if str(TOOLKIT) not in sys.path:
        sys.path.insert(0, str(TOOLKIT))
    import bop_toolkit_lib.dataset_params as dp

    return dp


def install_entry() -> None:
    """Patch ``get_split_params`` and ``get_model_params`` with the ``multilog`` entry (idempotent)."""
    dp = toolkit()
    if getattr(dp, "_multilog_entry", False):
        return
    src = inspect.getsource(dp.get_split_params)
    anchor = '    else:\n        raise ValueError("Unknown BOP dataset'
    assert src.count(anchor) == 1, "bop_toolkit's get_split_params changed shape"
    src = src.replace(anchor, SPLIT_ENTRY.lstrip("\n") + anchor)
    msrc = inspect.getsource(dp.get_model_params)
    first = '    # Object ID\'s.\n'
    assert msrc.count(first) == 1 and msrc.count('\n    }[dataset_name]') == 2
    msrc = msrc.replace(first, MODEL_ENTRY + first)
    head, _, tail = msrc.partition('\n    }[dataset_name]')     # obj_ids, then symmetric_obj_ids
    msrc = (head + ',\n        "multilog": q.get("obj_ids")\n    }[dataset_name]'
            + tail.replace('\n    }[dataset_name]',
                           ',\n        "multilog": q.get("symmetric_obj_ids")\n    }[dataset_name]', 1))
    exec(compile(src, dp.__file__, "exec"), dp.__dict__)
    exec(compile(msrc, dp.__file__, "exec"), dp.__dict__)
    dp._multilog_entry = True


def run_script(name: str, settings: dict, argv: list[str] | None = None, shift: float = 0.0,
               cwd: Path | None = None, datasets_path: Path | None = None) -> str:
    """Run ``scripts/<name>`` in a fresh Python (one GL context per process: vispy does not survive a
    second renderer in one process) with the ``multilog`` entry installed, entries of its ``p = {...}``
    replaced (``"key": value`` lines; ``"p_update"``: a dict merged into ``p`` before its argument
    parser), ``argv`` and the renderer shifted by ``shift`` px. The scripts it starts itself
    (``eval_bop19_pose.py`` runs ``python eval_calc_errors.py``) get the entry from ``boptk_site/
    sitecustomize.py``; ``datasets_path`` is their ``BOP_PATH``. Returns the output; a failure raises
    with the output's tail."""
    env = dict(os.environ, EGL_PLATFORM="surfaceless", PYOPENGL_PLATFORM="egl", BOP_NUM_WORKERS="1",
               PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]),
               PYTHONPATH=os.pathsep.join([str(SITE), str(Path(__file__).parent), str(TOOLKIT), str(REPO),
                                           os.environ.get("PYTHONPATH", "")]))
    if datasets_path is not None:
        env["BOP_PATH"] = str(datasets_path)
    cmd = [sys.executable, str(Path(__file__)), name, json.dumps(settings), str(shift)] + list(argv or [])
    proc = subprocess.run(cmd, env=env, cwd=str(cwd or REPO), capture_output=True, text=True, timeout=600)
    out = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise AssertionError(f"bop_toolkit {name} failed ({proc.returncode}):\n{out[-3000:]}")
    return out


def _main(name: str, settings_json: str, shift: str, *argv: str) -> None:
    """In the child: install the entry, patch the script's ``p`` and run it as ``__main__``."""
    install_entry()
    path = TOOLKIT / "scripts" / name
    src = path.read_text()
    settings = json.loads(settings_json)
    update = settings.pop("p_update", None)
    if update is not None:
        anchor = "parser = argparse.ArgumentParser()"
        assert src.count(anchor) >= 1, f"{name} has no argument parser"
        src = src.replace(anchor, f"p.update({update!r})\n{anchor}", 1)
    for key, value in settings.items():
        lines = [ln for ln in src.splitlines() if ln.strip().startswith(f'"{key}":')]
        assert lines, f"{name} has no p[{key!r}]"
        indent = lines[0][:len(lines[0]) - len(lines[0].lstrip())]
        src = src.replace(lines[0], f'{indent}"{key}": {value!r},', 1)
    sys.argv = [str(path)] + list(argv)
    sys.path.insert(0, str(path.parent))          # vis_poses.py imports vis_poses_cli from beside it
    _coco_accepts_dicts()
    with gl_shift(float(shift)):
        exec(compile(src, str(path), "exec"), {"__name__": "__main__", "__file__": str(path)})


def _coco_accepts_dicts() -> None:
    """``pycocotools.coco.COCO(dict)``: the toolkit's ``eval_bop22_coco.py`` passes the ground truth as a
    dict, which its pinned fork (MartinSmeyer/cocoapi, not on the package index) accepts and pycocotools
    from the index does not (it opens a path). The fork's behaviour, for that one call."""
    from pycocotools import coco

    orig = coco.COCO.__init__
    if getattr(orig, "_multilog", False):
        return

    def init(self, annotation_file=None):
        if not isinstance(annotation_file, dict):
            return orig(self, annotation_file)
        orig(self, None)
        self.dataset = annotation_file
        self.createIndex()

    init._multilog = True
    coco.COCO.__init__ = init


@contextlib.contextmanager
def gl_shift(dx: float):
    """Add ``dx`` px to cx and cy in every vispy ``render_object`` call (0.0: the toolkit as it is)."""
    toolkit()
    from bop_toolkit_lib.rendering import renderer_vispy

    cls = renderer_vispy.RendererVispy
    orig = cls.render_object

    def shifted(self, obj_id, R, t, fx, fy, cx, cy, *args, **kwargs):
        return orig(self, obj_id, R, t, fx, fy, cx + dx, cy + dx, *args, **kwargs)

    cls.render_object = shifted
    try:
        yield
    finally:
        cls.render_object = orig


if __name__ == "__main__":
    _main(*sys.argv[1:])
