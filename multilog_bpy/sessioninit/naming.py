"""Bodies matched to meshes by name, and mesh units, for ``session init``.

Names are compared normalised: lower case, separators (space, ``_``, ``-``, ``.``, ``:``) removed, and a
trailing instance number dropped (``Pallet_2``, ``pallet-02``, ``Pallet 3`` -> ``pallet``): numbered
instances of one model share its mesh and ``obj_id``. A Vicon ``Subject:Segment`` name is tried whole and
by its subject.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

_SEP = re.compile(r"[\s_\-.:]+")
_TRAILING_NUMBER = re.compile(r"(?<=[a-z])\d+$")

METRE_EXTENT_LIMIT = 20.0
"""A mesh whose largest extent is below this (in file units) is taken to be in metres: no object of a
mocap studio is under 20 mm across, and none is 20 m (docs/session-init.md)."""


def normalise(name: str) -> str:
    """Lower case, separators removed."""
    return _SEP.sub("", name.strip().lower())


def model_key(name: str) -> str:
    """The model a name refers to: normalised, trailing instance number removed."""
    return _TRAILING_NUMBER.sub("", normalise(name)) or normalise(name)


@dataclass(frozen=True)
class Match:
    body: str
    mesh: Path
    obj_id: int


def match_bodies(bodies: list[str], meshes: list[Path], skip: set[str]) -> tuple[list[Match], list[str], list[Path]]:
    """``(matches, bodies without a mesh, meshes without a body)``; obj_id by mesh, 1.. in mesh-name order."""
    by_key: dict[str, Path] = {}
    for m in sorted(meshes):
        by_key.setdefault(model_key(m.stem), m)
        by_key.setdefault(normalise(m.stem), m)
    ids = {m: i for i, m in enumerate(sorted(meshes), 1)}
    matches, unmatched = [], []
    for b in bodies:
        if b in skip:
            continue
        cands = [b] + ([b.split(":", 1)[0]] if ":" in b else [])
        mesh = next((by_key[k] for c in cands for k in (normalise(c), model_key(c)) if k in by_key), None)
        if mesh is None:
            unmatched.append(b)
        else:
            matches.append(Match(b, mesh, ids[mesh]))
    used = {m.mesh for m in matches}
    return matches, unmatched, [m for m in sorted(meshes) if m not in used]


def mesh_scale_to_mm(extent: float) -> float:
    """1000 for a mesh in metres (largest extent below :data:`METRE_EXTENT_LIMIT`), else 1."""
    return 1000.0 if extent < METRE_EXTENT_LIMIT else 1.0
