"""What the synthetic studio asks a renderer to draw, as plain data (no bpy).

The renderer (``multilog_bpy.blender.synth_render``) builds the scene once from a :class:`RenderScene`
and renders one image per :class:`SynthJob`; it knows nothing of sessions or truth files. The room
geometry (floor, walls, lane markings) and the untracked props are built here as meshes too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..mesh import Mesh
from ..transforms import make_T
from .meshes import PROP_BUILDERS, _Builder
from .motion import _rot_z
from .spec import LightSpec, RoomSpec

MATERIAL_KINDS = ("wood", "cardboard", "plastic", "painted", "metal", "concrete", "wall")


@dataclass(frozen=True, eq=False)
class RenderItem:
    """One mesh of the scene.

    Attributes:
        name: unique name (tracked objects use their session instance name).
        mesh: the mesh (model frame, mm, vertex colours as base colour).
        material: surface kind, one of MATERIAL_KINDS (procedural texture and roughness).
        pass_index: Object Index pass id (0 = background/untracked, tracked objects 1..n).
        T_world_obj: (4, 4) static pose (mm); None when every job gives it.
    """

    name: str
    mesh: Mesh
    material: str
    pass_index: int = 0
    T_world_obj: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class RenderScene:
    """The studio as the renderer sees it: lighting and items (room, props, tracked objects)."""

    light: LightSpec
    items: tuple[RenderItem, ...]


@dataclass(frozen=True, eq=False)
class SynthJob:
    """One image to render.

    Attributes:
        key: unique id (used for temporary files and progress).
        camera: the true camera (K, distortion, size); the renderer reproduces its lens exactly.
        T_world_cam: (4, 4) OpenCV camera pose in the world (mm).
        T_world_obj: item name -> (4, 4) pose (mm) for the items that move.
        hidden: names of items left out of this image.
        region: (x0, y0, x1, y1) px, render only columns x0..x1-1 and rows y0..y1-1 (None = all).
    """

    key: str
    camera: Camera
    T_world_cam: np.ndarray
    T_world_obj: dict = field(default_factory=dict)
    hidden: tuple = ()
    region: tuple | None = None


def room_items(room: RoomSpec, rng: np.random.Generator) -> list[RenderItem]:
    """Floor (with painted lanes), four walls (with a darker base band) and ``room.props`` untracked props
    standing against the walls."""
    hx, hy = room.size_mm[0] / 2, room.size_mm[1] / 2
    to8 = lambda rgb: tuple(int(round(255 * (c ** (1 / 2.2)))) for c in rgb)  # noqa: E731  (linear -> ~sRGB)
    floor = _Builder(1500.0)
    floor.box([-hx - 500, -hy - 500, -50], [hx + 500, hy + 500, 0], to8(room.floor_rgb))
    lanes = _Builder(1500.0)
    yellow = (210, 170, 30)
    for sx in (-1.0, 1.0):
        lanes.box([sx * (hx - 1500) - 50, -hy + 1500, 0], [sx * (hx - 1500) + 50, hy - 1500, 2], yellow)
    for sy in (-1.0, 1.0):
        lanes.box([-hx + 1500, sy * (hy - 1500) - 50, 0], [hx - 1500, sy * (hy - 1500) + 50, 2], yellow)
    walls = _Builder(2000.0)
    band = _Builder(2000.0)
    wc, bc = to8(room.wall_rgb), to8(tuple(0.35 * c for c in room.wall_rgb))
    h = room.wall_height_mm
    walls.box([-hx - 200, -hy - 200, 0], [hx + 200, -hy, h], wc)
    walls.box([-hx - 200, hy, 0], [hx + 200, hy + 200, h], wc)
    walls.box([-hx - 200, -hy, 0], [-hx, hy, h], wc)
    walls.box([hx, -hy, 0], [hx + 200, hy, h], wc)
    band.box([-hx, -hy, 0], [hx, -hy + 5, 1000], bc)
    band.box([-hx, hy - 5, 0], [hx, hy, 1000], bc)
    band.box([-hx, -hy, 0], [-hx + 5, hy, 1000], bc)
    band.box([hx - 5, -hy, 0], [hx, hy, 1000], bc)
    items = [RenderItem("floor", floor.mesh(centre=False), "concrete", 0, np.eye(4)),
             RenderItem("lanes", lanes.mesh(centre=False), "painted", 0, np.eye(4)),
             RenderItem("walls", walls.mesh(centre=False), "wall", 0, np.eye(4)),
             RenderItem("wall_band", band.mesh(centre=False), "painted", 0, np.eye(4))]
    kinds = list(PROP_BUILDERS)
    # props stand with their back to a wall, between camera mounts (wall quarter points)
    slots = [(-hx / 2, -hy, 0.0), (hx / 2, -hy, 0.0), (hx / 2, hy, np.pi), (-hx / 2, hy, np.pi),
             (-hx, -hy / 2, -np.pi / 2), (hx, hy / 2, np.pi / 2), (hx, -hy / 2, np.pi / 2), (-hx, hy / 2, -np.pi / 2)]
    for i in range(min(room.props, len(slots))):
        kind = kinds[i % len(kinds)]
        mesh = PROP_BUILDERS[kind]()
        x, y, yaw = slots[i]
        depth = (mesh.bounds_mm[1][1] - mesh.bounds_mm[0][1]) / 2 + 150
        inward = -np.sign([x, y]) * (np.abs([x, y]) >= [hx, hy])          # unit normal of the wall, inwards
        pos = np.array([x, y]) + inward * depth + rng.uniform(-300, 300, 2) * (inward == 0)
        T = make_T(_rot_z(yaw)[0], [pos[0], pos[1], 0.0])
        items.append(RenderItem(f"prop_{i}_{kind}", mesh, "painted" if kind == "shelf" else "metal", 0, T))
    return items
