"""Procedural meshes of the paper's five classes (and untracked props), in mm with vertex colours.

Every model is assembled from parts (subdivided cuboids and cylinders, outward-facing triangles, faces no
longer than ``max_edge_mm`` so that straight edges stay straight under lens distortion), then moved so that
its origin is the centre of its bounding box (the "volumetric centre" of the session format). Model frame:
x along the longest horizontal side, y the other horizontal side, z up; the object stands on
``z = min_z``.

Dimensions follow the real things: EUR pallet 1200 x 800 x 144 mm (deck boards, cross boards, 9 blocks,
bottom boards), a taped cardboard box, a small load carrier (KLT) 600 x 400 x 280 mm open at the top with
walls, rim and ribs, a mobile robot (chassis, four wheels, bumper, lidar) and a movable workstation (top,
legs, casters, shelf, drawers, pegboard).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..mesh import Mesh

DEFAULT_MAX_EDGE_MM = 100.0


class _Builder:
    """Accumulates parts: vertices (mm), triangles and per-vertex colours (sRGB uint8)."""

    def __init__(self, max_edge_mm: float = DEFAULT_MAX_EDGE_MM):
        self.max_edge = float(max_edge_mm)
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.n = 0

    def _add(self, verts: np.ndarray, faces: np.ndarray, rgb) -> None:
        self.v.append(verts)
        self.f.append(faces + self.n)
        self.c.append(np.tile(np.asarray(rgb, dtype=np.uint8), (len(verts), 1)))
        self.n += len(verts)

    def quad_grid(self, origin, u, v, rgb) -> None:
        """A planar patch ``origin + a u + b v`` (a, b in 0..1), front side along ``u x v``."""
        origin, u, v = (np.asarray(x, dtype=np.float64) for x in (origin, u, v))
        nu = max(1, int(np.ceil(np.linalg.norm(u) / self.max_edge)))
        nv = max(1, int(np.ceil(np.linalg.norm(v) / self.max_edge)))
        a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
        verts = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
        p00, p10, p11, p01 = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        faces = np.concatenate([np.stack([p00, p10, p11], -1).reshape(-1, 3),
                                np.stack([p00, p11, p01], -1).reshape(-1, 3)])
        self._add(verts, faces, rgb)

    def box(self, lo, hi, rgb) -> None:
        """An axis-aligned cuboid from corner ``lo`` to ``hi`` (mm)."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        if np.any(hi <= lo):
            raise InputError(f"box part with non-positive size: {lo.tolist()} .. {hi.tolist()}")
        dx, dy, dz = hi - lo
        X, Y, Z = np.array([dx, 0, 0]), np.array([0, dy, 0]), np.array([0, 0, dz])
        self.quad_grid(lo, Y, X, rgb)                                   # -z
        self.quad_grid([lo[0], lo[1], hi[2]], X, Y, rgb)                # +z
        self.quad_grid(lo, X, Z, rgb)                                   # -y
        self.quad_grid([lo[0], hi[1], lo[2]], Z, X, rgb)                # +y
        self.quad_grid(lo, Z, Y, rgb)                                   # -x
        self.quad_grid([hi[0], lo[1], lo[2]], Y, Z, rgb)                # +x

    def cylinder(self, center, radius: float, length: float, axis: str, rgb, segments: int = 20) -> None:
        """A closed cylinder around ``axis`` ('x', 'y' or 'z') centred at ``center`` (mm)."""
        k = "xyz".index(axis)
        i, j = [a for a in range(3) if a != k]
        nl = max(1, int(np.ceil(length / self.max_edge)))
        ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring = np.zeros((segments, 3))
        ring[:, i], ring[:, j] = radius * np.cos(ang), radius * np.sin(ang)
        zs = np.linspace(-length / 2, length / 2, nl + 1)
        verts = np.concatenate([ring + np.eye(3)[k] * z for z in zs]) + np.asarray(center, dtype=np.float64)
        faces = []
        for a in range(nl):
            for s in range(segments):
                p0, p1 = a * segments + s, a * segments + (s + 1) % segments
                q0, q1 = p0 + segments, p1 + segments
                faces += [(p0, p1, q1), (p0, q1, q0)]
        faces = np.array(faces)
        # orientation: outward means (ring tangent x axis) points out; fix by checking one face
        self._add(verts, self._outward(verts, faces, np.asarray(center, float), k), rgb)
        for end, sign in ((0, -1.0), (nl, 1.0)):
            c = np.asarray(center, dtype=np.float64) + np.eye(3)[k] * sign * length / 2
            cap = np.concatenate([c[None], verts[end * segments:(end + 1) * segments]])
            cf = np.array([(0, 1 + s, 1 + (s + 1) % segments) for s in range(segments)])
            n = np.cross(cap[cf[0, 1]] - cap[0], cap[cf[0, 2]] - cap[0])
            if np.dot(n, np.eye(3)[k] * sign) < 0:
                cf = cf[:, [0, 2, 1]]
            self._add(cap, cf, rgb)

    @staticmethod
    def _outward(verts, faces, center, k):
        a, b, c = verts[faces[0, 0]], verts[faces[0, 1]], verts[faces[0, 2]]
        n = np.cross(b - a, c - a)
        radial = (a + b + c) / 3 - center
        radial[k] = 0
        return faces if np.dot(n, radial) > 0 else faces[:, [0, 2, 1]]

    def mesh(self, *, centre: bool = True) -> Mesh:
        v = np.concatenate(self.v)
        if centre:
            lo, hi = v.min(0), v.max(0)
            v = v - (lo + hi) / 2
        return Mesh(vertices_mm=v, faces=np.concatenate(self.f), colors=np.concatenate(self.c))


# -- the five classes -------------------------------------------------------------------------------------

WOOD = (196, 160, 108)
WOOD_DARK = (170, 135, 88)


def pallet(max_edge_mm: float = DEFAULT_MAX_EDGE_MM) -> Mesh:
    """EUR pallet 1200 x 800 x 144 mm: 3 bottom boards, 9 blocks, 3 cross boards, 5 deck boards."""
    b = _Builder(max_edge_mm)
    rows = [(-400.0, -300.0), (-72.5, 72.5), (300.0, 400.0)]        # y extents of block rows / bottom boards
    cols = [(-600.0, -455.0), (-72.5, 72.5), (455.0, 600.0)]        # x extents of block columns
    for y0, y1 in rows:
        b.box([-600, y0, 0], [600, y1, 22], WOOD)
    for x0, x1 in cols:
        for y0, y1 in rows:
            b.box([x0, y0, 22], [x1, y1, 100], WOOD_DARK)
        b.box([x0, -400, 100], [x1, 400, 122], WOOD)
    for y0, y1 in [(-400.0, -255.0), (-213.75, -113.75), (-72.5, 72.5), (113.75, 213.75), (255.0, 400.0)]:
        b.box([-600, y0, 122], [600, y1, 144], WOOD)
    return b.mesh()


def cardboard_box(max_edge_mm: float = DEFAULT_MAX_EDGE_MM) -> Mesh:
    """A 600 x 400 x 400 mm cardboard box with packing tape over the top and down the ends, and a label."""
    b = _Builder(max_edge_mm)
    card, tape, label = (185, 140, 90), (140, 110, 70), (235, 235, 230)
    b.box([-300, -200, 0], [300, 200, 400], card)
    b.box([-301, -30, 300], [301, 30, 401], tape)
    b.box([-120, 200, 180], [60, 201.5, 300], label)
    return b.mesh()


def small_load_carrier(max_edge_mm: float = DEFAULT_MAX_EDGE_MM) -> Mesh:
    """A KLT 600 x 400 x 280 mm: bottom, four 12 mm walls, an outward rim and vertical ribs; open top."""
    b = _Builder(max_edge_mm)
    blue, dark = (40, 95, 175), (30, 70, 135)
    t = 12.0
    b.box([-295, -195, 0], [295, 195, 14], dark)
    b.box([-300, -200, 0], [300, -200 + t, 262], blue)
    b.box([-300, 200 - t, 0], [300, 200, 262], blue)
    b.box([-300, -200 + t, 0], [-300 + t, 200 - t, 262], blue)
    b.box([300 - t, -200 + t, 0], [300, 200 - t, 262], blue)
    # rim: an outward lip on all four sides
    b.box([-306, -206, 262], [306, -194, 280], blue)
    b.box([-306, 194, 262], [306, 206, 280], blue)
    b.box([-306, -194, 262], [-294, 194, 280], blue)
    b.box([294, -194, 262], [306, 194, 280], blue)
    for x in (-200.0, -100.0, 0.0, 100.0, 200.0):
        b.box([x - 8, -205, 20], [x + 8, -200, 262], dark)
        b.box([x - 8, 200, 20], [x + 8, 205, 262], dark)
    # handle recesses on the short sides (dark patches)
    for sx in (-1.0, 1.0):
        x0 = 300.5 if sx > 0 else -301.5
        b.box([x0, -70, 190], [x0 + 1.0, 70, 235], (15, 25, 45))
    return b.mesh()


def mobile_robot(max_edge_mm: float = DEFAULT_MAX_EDGE_MM) -> Mesh:
    """A mobile robot 760 x 720 x 480 mm: chassis, top plate, four wheels, front bumper, lidar, e-stop."""
    b = _Builder(max_edge_mm)
    body, top, black, yellow, red = (70, 72, 78), (160, 162, 168), (25, 25, 25), (225, 180, 30), (200, 40, 30)
    b.box([-380, -280, 70], [380, 280, 380], body)
    b.box([-380, -300, 380], [380, 300, 400], top)
    for x in (-250.0, 250.0):
        for y in (-320.0, 320.0):
            b.cylinder([x, y, 125], 125.0, 80.0, "y", black)
    b.box([380, -260, 90], [405, 260, 200], yellow)
    b.box([-405, -260, 90], [-380, 260, 200], yellow)
    b.cylinder([300, 0, 440], 50.0, 80.0, "z", black)
    b.cylinder([-300, 220, 410], 22.0, 20.0, "z", red)
    return b.mesh()


def workstation(max_edge_mm: float = DEFAULT_MAX_EDGE_MM) -> Mesh:
    """A movable workstation 1200 x 700 x 1500 mm: top, legs on casters, shelf, drawer cabinet, pegboard."""
    b = _Builder(max_edge_mm)
    frame, wood, drawer, peg, black = (90, 100, 120), (175, 135, 85), (40, 80, 150), (195, 195, 188), (25, 25, 25)
    b.box([-600, -350, 860], [600, 350, 900], wood)
    for x in (-575.0, 575.0):
        for y in (-325.0, 325.0):
            b.box([x - 25, y - 25, 80], [x + 25, y + 25, 860], frame)
            b.cylinder([x, y, 40], 40.0, 30.0, "y", black)
    b.box([-550, -300, 200], [550, 300, 220], frame)
    b.box([150, -320, 520], [550, 300, 860], drawer)
    for z in (560.0, 660.0, 760.0):
        b.box([250, -322, z], [450, -320, z + 20], (200, 200, 205))
    b.box([-600, 330, 900], [600, 350, 1500], peg)
    b.box([-600, 325, 1480], [600, 350, 1500], frame)
    return b.mesh()


def shelf_rack(max_edge_mm: float = 250.0) -> Mesh:
    """An untracked pallet-rack shelf 1800 x 500 x 2000 mm (orange uprights, grey shelves)."""
    b = _Builder(max_edge_mm)
    orange, grey = (215, 110, 30), (140, 140, 140)
    for x in (-900.0, 820.0):
        for y in (-250.0, 170.0):
            b.box([x, y, 0], [x + 80, y + 80, 2000], orange)
    for z in (100.0, 700.0, 1300.0, 1900.0):
        b.box([-900, -250, z], [900, 250, z + 30], grey)
    b.box([-700, -200, 730], [-100, 200, 1010], (185, 140, 90))
    b.box([200, -200, 130], [800, 200, 400], (40, 95, 175))
    return b.mesh(centre=False)


def roller_cart(max_edge_mm: float = 250.0) -> Mesh:
    """An untracked commissioning cart 1000 x 600 x 1000 mm."""
    b = _Builder(max_edge_mm)
    metal, dark = (150, 155, 160), (40, 40, 40)
    b.box([-500, -300, 120], [500, 300, 150], metal)
    b.box([-500, -300, 600], [500, 300, 630], metal)
    for x in (-490.0, 470.0):
        for y in (-290.0, 270.0):
            b.box([x, y, 120], [x + 20, y + 20, 1000], metal)
            b.cylinder([x + 10, y + 10, 60], 60.0, 30.0, "y", dark)
    return b.mesh(centre=False)


MODEL_BUILDERS = {"pallet": pallet, "box": cardboard_box, "klt": small_load_carrier, "robot": mobile_robot,
                  "workstation": workstation}
PROP_BUILDERS = {"shelf": shelf_rack, "cart": roller_cart}

MATERIALS = {"pallet": "wood", "box": "cardboard", "klt": "plastic", "robot": "painted", "workstation": "painted",
             "shelf": "painted", "cart": "metal"}
"""Surface kind per model, for the renderer's procedural textures."""


def make_model(kind: str, max_edge_mm: float = DEFAULT_MAX_EDGE_MM) -> Mesh:
    """The procedural model of ``kind`` (one of ``MODEL_BUILDERS``)."""
    try:
        return MODEL_BUILDERS[kind](max_edge_mm)
    except KeyError:
        raise InputError(f"unknown model kind {kind!r} (known: {', '.join(MODEL_BUILDERS)})") from None
