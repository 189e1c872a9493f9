"""Triangle meshes in millimetres: PLY read/write (ASCII and binary) and BOP model info.

A mesh's vertices are in the model frame (mm, origin at the volumetric centre for our objects).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import FormatError, InputError
from .fileio import atomic_path, read_bytes

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes:
        vertices_mm: (N, 3) float64, model frame, mm.
        faces: (M, 3) int64 vertex indices (polygons are fan-triangulated on read).
        colors: (N, 3) uint8 RGB per vertex, or None.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = field(default=None)

    def __post_init__(self):
        v = np.asarray(self.vertices_mm, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise InputError(f"mesh faces index vertices outside 0..{len(v) - 1}")
        object.__setattr__(self, "vertices_mm", v)
        object.__setattr__(self, "faces", f)
        if self.colors is not None:
            object.__setattr__(self, "colors", np.asarray(self.colors, dtype=np.uint8).reshape(-1, 3))

    @property
    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(min (3,), max (3,)) of the vertices in mm."""
        return self.vertices_mm.min(0), self.vertices_mm.max(0)

    def diameter_mm(self) -> float:
        """Largest distance between two vertices (BOP's ``diameter``), computed on the convex hull."""
        from .geometry.hull import hull_vertices

        v = hull_vertices(self.vertices_mm, min_points=4)
        best = 0.0
        for i in range(0, len(v), 512):
            d = np.linalg.norm(v[i:i + 512, None, :] - v[None, :, :], axis=-1)
            best = max(best, float(d.max()))
        return best

    def models_info(self) -> dict:
        """BOP ``models_info.json`` entry: diameter, min_x/y/z, size_x/y/z (mm)."""
        lo, hi = self.bounds_mm
        size = hi - lo
        return {"diameter": self.diameter_mm(), "min_x": float(lo[0]), "min_y": float(lo[1]),
                "min_z": float(lo[2]), "size_x": float(size[0]), "size_y": float(size[1]),
                "size_z": float(size[2])}


# A PLY element: (name, count, properties); a property is (name, numpy type) or (name, ("list", count
# type, item type)).
_PlyProp = tuple[str, "str | tuple[str, str, str]"]
_PlyElement = tuple[str, int, list[_PlyProp]]
_PlyValues = dict[str, dict[str, "np.ndarray | list"]]


def read_ply(path: str | Path) -> Mesh:
    """Read a PLY file (ascii, binary_little_endian or binary_big_endian).

    Reads vertex x, y, z (and red, green, blue when present) and faces (``vertex_indices`` or
    ``vertex_index``); polygons are fan-triangulated. Raises FormatError naming the file on bad input.
    """
    path = Path(path)
    data = read_bytes(path, "mesh file")
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FormatError("not a PLY file (missing 'ply' magic or 'end_header')", path)
    nl = data.find(b"\n", end)
    try:
        fmt, elements = _ply_header(data[:end].decode("ascii", "replace").splitlines(), path)
    except (ValueError, IndexError) as exc:
        raise FormatError(f"malformed PLY header ({exc})", path) from None
    body = data[nl + 1:]
    try:
        if fmt == "ascii":
            values = _ply_ascii_body(body, elements)
        else:
            values = _ply_binary_body(body, elements, "<" if fmt == "binary_little_endian" else ">")
    except (ValueError, IndexError) as exc:
        raise FormatError(f"truncated or malformed PLY body ({exc})", path) from None
    if "vertex" not in values or not all(k in values["vertex"] for k in "xyz"):
        raise FormatError("no vertex element with x, y, z", path)
    vx = values["vertex"]
    vertices = np.stack([np.asarray(vx[k], dtype=np.float64) for k in "xyz"], -1)
    if len(vertices) == 0:
        raise FormatError("the mesh has no vertices", path)
    bad = np.flatnonzero(~np.isfinite(vertices).all(1))
    if bad.size:
        raise FormatError(f"vertex {int(bad[0])} is not finite ({vertices[bad[0]].tolist()}); "
                          f"{bad.size} such vertices", path)
    colors = None
    if all(k in vx for k in ("red", "green", "blue")):
        colors = np.stack([np.asarray(vx[k]) for k in ("red", "green", "blue")], -1).astype(np.uint8)
    faces = _ply_triangles(values.get("face", {}))
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise FormatError("faces index vertices that do not exist", path)
    return Mesh(vertices, faces, colors)


def _ply_header(header: list[str], path: Path) -> tuple[str, list[_PlyElement]]:
    """The body format and the elements of a PLY header (its lines before ``end_header``)."""
    fmt = None
    elements: list[_PlyElement] = []
    for line_no, line in enumerate(header, 1):
        tok = line.split()
        if not tok or tok[0] in ("ply", "comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else None
        elif tok[0] == "element":
            if int(tok[2]) < 0:
                raise FormatError(f"negative element count in {line!r}", path, row=line_no)
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise FormatError("property before any element", path, row=line_no)
            if tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise FormatError(f"unknown list type in {line!r}", path, row=line_no)
                elements[-1][2].append((tok[4], ("list", _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            else:
                if tok[1] not in _PLY_TYPES:
                    raise FormatError(f"unknown property type {tok[1]!r}", path, row=line_no)
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
    if fmt is None or fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(f"unsupported PLY format {fmt!r}", path)
    return fmt, elements


def _ply_ascii_body(body: bytes, elements: list[_PlyElement]) -> _PlyValues:
    """The columns of each element of an ASCII PLY body."""
    values: _PlyValues = {}
    tokens = body.split()
    pos = 0
    for name, count, props in elements:
        if all(not isinstance(t, tuple) for _, t in props):
            n = len(props)
            arr = np.array(tokens[pos:pos + n * count], dtype=np.float64).reshape(count, n)
            pos += n * count
            values[name] = {p: arr[:, i] for i, (p, _) in enumerate(props)}
        else:
            cols: dict[str, list] = {p: [] for p, _ in props}
            for _ in range(count):
                for p, t in props:
                    if isinstance(t, tuple):
                        k = int(tokens[pos])
                        cols[p].append([int(x) for x in tokens[pos + 1:pos + 1 + k]])
                        pos += 1 + k
                    else:
                        cols[p].append(float(tokens[pos]))
                        pos += 1
            values[name] = {p: c for p, c in cols.items()}
    return values


def _ply_binary_body(body: bytes, elements: list[_PlyElement], order: str) -> _PlyValues:
    """The columns of each element of a binary PLY body (``order``: ``<`` little, ``>`` big endian)."""
    values: _PlyValues = {}
    pos = 0
    for name, count, props in elements:
        if all(not isinstance(t, tuple) for _, t in props):
            dt = np.dtype([(p, order + t) for p, t in props if isinstance(t, str)])
            arr = np.frombuffer(body, dtype=dt, count=count, offset=pos)
            pos += dt.itemsize * count
            values[name] = {p: arr[p] for p, _ in props}
        else:
            values[name], pos = _read_binary_lists(body, pos, count, props, order)
    return values


def _ply_triangles(face: dict[str, np.ndarray | list]) -> np.ndarray:
    """(M, 3) int64 triangles of a PLY face element (polygons fan-triangulated; none without faces)."""
    idx = face.get("vertex_indices", face.get("vertex_index"))
    tris: np.ndarray | list = []
    if isinstance(idx, np.ndarray):
        tris = idx
    elif idx is not None:
        tris = [(poly[0], poly[k], poly[k + 1]) for poly in idx for k in range(1, len(poly) - 1)]
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _read_binary_lists(body: bytes, pos: int, count: int, props: list[_PlyProp],
                       order: str) -> tuple[dict[str, np.ndarray | list], int]:
    """The columns of one binary element that has list properties, and the body position after it."""
    # Fast path: one list property of constant length 3 (triangles), possibly with scalar props.
    cols: dict[str, list] = {p: [] for p, _ in props}
    p0, t0 = props[0] if props else ("", "")
    if len(props) == 1 and isinstance(t0, tuple):
        _, ct, it = t0
        cdt, idt = np.dtype(order + ct), np.dtype(order + it)
        if count:
            k = int(np.frombuffer(body, cdt, 1, pos)[0])
            rec = np.dtype([("n", cdt), ("i", idt, (k,))])
            arr = np.frombuffer(body, rec, count, pos)
            if np.all(arr["n"] == k):
                return {p0: arr["i"].astype(np.int64)}, pos + rec.itemsize * count
    for _ in range(count):
        for p, t in props:
            if isinstance(t, tuple):
                cdt, idt = np.dtype(order + t[1]), np.dtype(order + t[2])
                k = int(np.frombuffer(body, cdt, 1, pos)[0])
                pos += cdt.itemsize
                cols[p].append(np.frombuffer(body, idt, k, pos).tolist())
                pos += idt.itemsize * k
            else:
                dt = np.dtype(order + t)
                cols[p].append(np.frombuffer(body, dt, 1, pos)[0])
                pos += dt.itemsize
    return {p: c for p, c in cols.items()}, pos


def write_ply(path: str | Path, mesh: Mesh, *, binary: bool = True) -> None:
    """Write ``mesh`` as PLY (binary little endian by default), atomically, deterministic bytes."""
    v = mesh.vertices_mm
    colors = mesh.colors
    head = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", "comment units mm",
            f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    if colors is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    header = ("\n".join(head) + "\n").encode("ascii")
    if binary:
        fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
        if colors is not None:
            fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        varr = np.zeros(len(v), dtype=fields)
        varr["x"], varr["y"], varr["z"] = v[:, 0], v[:, 1], v[:, 2]
        if colors is not None:
            varr["red"], varr["green"], varr["blue"] = colors.T
        farr = np.zeros(len(mesh.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        farr["n"] = 3
        farr["i"] = mesh.faces
        payload = header + varr.tobytes() + farr.tobytes()
    else:
        lines = []
        for i, p in enumerate(v):
            s = f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}"
            if colors is not None:
                s += " " + " ".join(str(int(c)) for c in colors[i])
            lines.append(s)
        lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
        payload = header + ("\n".join(lines) + "\n").encode("ascii")
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload)


def box_mesh(size_mm, centre_mm=(0.0, 0.0, 0.0)) -> Mesh:
    """An axis-aligned box (12 triangles, outward winding) of ``size_mm (3,)`` around ``centre_mm``."""
    s = np.asarray(size_mm, dtype=np.float64) / 2
    c = np.asarray(centre_mm, dtype=np.float64)
    v = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=np.float64) * s + c
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return Mesh(v, f)
