"""Seeded structural fuzzing of a small dataset's JSON files for ``validate`` and ``report`` (issue 21's
rule for user files, applied to a dataset someone else may have edited).

A dataset is annotated once (numpy rasteriser, 2 frames of the synthetic scenario); then each case replaces
one node of one JSON file (a value, a list item, an entry) by a value of another JSON type, or deletes it, or
renames a key (a fixed seed and a bounded number of cases: a few seconds, the same cases every run). The oracle:

* ``validate_dataset`` and ``build_report`` return or raise a MultilogError, never anything else (a traceback);
* a change to a file that validate checks field by field (``scene_gt``, ``scene_camera``, ``scene_gt_info``)
  is reported: at least one violation names that file (but for deleting an optional key: :data:`OPTIONAL`).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_dataset_kit import make_scenario

from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
from multilog_bpy.dataset.report import build_report
from multilog_bpy.dataset.validate import validate_dataset
from multilog_bpy.errors import MultilogError

SEED = 21
CASES_PER_FILE = 9
CHECKED = ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")
"""Files whose every field validate checks: any structural change to them must be reported."""
OPTIONAL = ("depth_scale", "image_timestamps_ns")
"""scene_camera keys BOP leaves optional: deleting or renaming one is not a problem (changing its type is)."""
VALUES: list[object] = [None, True, "abc", "", 7, -1, 2.5, [], [1, 2], {}, {"x": 1}, "12"]


def _kind(v: object) -> str:
    return "bool" if isinstance(v, bool) else "number" if isinstance(v, (int, float)) else type(v).__name__


def _nodes(doc: object, path: tuple = ()) -> list[tuple]:
    """Paths (keys and indices) of every node below the root."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else []
    for k, v in items:
        out.append(path + (k,))
        out += _nodes(v, path + (k,))
    return out


def _mutate(doc: object, path: tuple, rng: np.random.Generator) -> tuple[object, str] | None:
    """``doc`` with the node at ``path`` replaced by a value of another type, deleted, or (a dict entry)
    renamed; None when the mutation leaves it as it was."""
    doc = json.loads(json.dumps(doc))
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    last, old = path[-1], parent[path[-1]]
    how = int(rng.integers(3))
    if how == 0:
        choices = [v for v in VALUES if _kind(v) != _kind(old)]
        new = choices[int(rng.integers(len(choices)))]
        parent[last] = new
        what = f"{path} = {new!r}"
    elif how == 1:
        del parent[last]
        what = f"del {path}"
    elif isinstance(parent, dict):
        parent["x" + str(last)] = parent.pop(last)
        what = f"rename {path}"
    else:
        parent[last] = [old]
        what = f"{path} wrapped in a list"
    return doc, what


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    scen = make_scenario(tmp_path_factory.mktemp("scen") / "s1", n_frames=2)
    out = tmp_path_factory.mktemp("ds") / "dataset"
    annotate([SessionInput(scen.session, scen.calibration)], out, scen.backend(), AnnotateOptions(progress=False))
    return out


def _json_files(root: Path) -> list[Path]:
    first = sorted((root / "train").iterdir())[0]
    return sorted(first.glob("*.json")) + sorted(root.glob("*.json")) + [root / "models" / "models_info.json"]


def test_validate_and_report_survive_structural_edits(small_dataset, tmp_path):
    assert validate_dataset(small_dataset)["violations"] == []
    work = tmp_path / "ds"
    shutil.copytree(small_dataset, work)
    files = _json_files(work)
    assert {f.name for f in files} >= set(CHECKED) | {"coco_train.json", "scene_gt_coco.json", "models_info.json"}
    rng = np.random.default_rng(SEED)
    unreported, crashes, n_cases = [], [], 0
    for f in files:
        original = f.read_text()
        doc = json.loads(original)
        nodes = _nodes(doc)
        for i in rng.choice(len(nodes), size=min(CASES_PER_FILE, len(nodes)), replace=False):
            mutated, what = _mutate(doc, nodes[int(i)], rng)
            if mutated == doc:
                continue
            n_cases += 1
            f.write_text(json.dumps(mutated))
            where = f"{f.relative_to(work)}: {what}"
            for name, run in (("validate", lambda: validate_dataset(work)["violations"]),
                              ("report", lambda: build_report(work))):
                try:
                    result = run()
                except MultilogError:
                    continue
                except Exception as exc:  # noqa: BLE001 - the point of the test
                    crashes.append(f"{name}, {where}: {type(exc).__name__}: {exc}")
                    continue
                optional = what.startswith(("del", "rename")) and nodes[int(i)][-1] in OPTIONAL
                if name == "validate" and f.name in CHECKED and not optional and not any(f.name in v for v in result):
                    unreported.append(where)
        f.write_text(original)
    assert n_cases >= 80, n_cases
    assert not crashes, "\n".join(crashes)     # a traceback, not a MultilogError
    assert not unreported, unreported


def _set(path: tuple, value: object):
    def edit(doc):
        for k in path[:-1]:
            doc = doc[k]
        doc[path[-1]] = value
    return edit


SCENE = "train/000001/"
NAMED_EDITS = [     # the reviewer's cases: (file, edit, what the violation says)
    (SCENE + "scene_camera.json", _set(("0", "depth_scale"), "abc"), "image 0: depth_scale must be > 0"),
    (SCENE + "scene_camera.json", _set(("0", "depth_scale"), None), "image 0: depth_scale must be > 0"),
    (SCENE + "scene_camera.json", _set(("0",), [1, 2]), "image 0: entry is list, expected an object"),
    (SCENE + "scene_gt_info.json", lambda doc: [{}], "expected a JSON object, got list"),
    (SCENE + "scene_gt_info.json", _set(("0", 0, "bbox_visib"), 5), "bbox_visib 5 is not a box"),
    (SCENE + "scene_gt_info.json", _set(("0", 0, "px_count_all"), "12"), "px_count_all '12' is not an integer"),
    (SCENE + "scene_gt_info.json", _set(("0", 0, "bbox_obj"), [1, 2]), "bbox_obj [1, 2] is not a box"),
    (SCENE + "scene_gt_coco.json", _set(("images", 0), "x"), "images[0] is str, expected an object"),
    (SCENE + "scene_gt_coco.json", _set(("annotations", 0), "x"), "annotations[0] is str, expected an object"),
    (SCENE + "scene_gt_coco.json", _set(("images", 0, "file_name"), 3), "file_name missing or of the wrong type"),
    ("coco_train.json", _set(("images", 0, "file_name"), 3), "file_name missing or of the wrong type"),
    ("coco_train.json", _set(("annotations",), "x"), "annotations is str, expected a list"),
    (SCENE + "scene_gt.json", _set(("x",), []), "key 'x' is not an image id"),
]


@pytest.mark.parametrize("rel,edit,says", NAMED_EDITS, ids=[f"{i}-{e[0].split('/')[-1]}" for i, e in
                                                            enumerate(NAMED_EDITS)])
def test_named_malformed_fields_are_reported(small_dataset, tmp_path, rel, edit, says):
    work = tmp_path / "ds"
    shutil.copytree(small_dataset, work)
    doc = json.loads((work / rel).read_text())
    doc = edit(doc) or doc
    (work / rel).write_text(json.dumps(doc))
    v = validate_dataset(work)["violations"]
    assert [x for x in v if x.startswith(rel) and says in x], v
    try:
        build_report(work)
    except MultilogError as exc:
        assert Path(rel).name in str(exc), exc
