"""Untracked movers: workers and a forklift that walk through the hall in front of tracked objects.

The mocap tracks the board and the objects only; a real hall also has people and vehicles that hide parts
of the tracked objects from some cameras. Each mover paces back and forth along a straight segment
(``p(t) = mid + A sin(omega (t - t_cross)) dir``, top speed ``A omega``), placed so that at ``t_cross`` (inside
the recording) it stands between a tracked object and one camera, across that line of sight; it may hide
objects from other cameras too. Movers keep clear of every object, prop and other mover (footprint
circles, checked every 0.1 s over the recording) and of the walls. Meshes: a capsule-like figure (legs,
torso in a coloured shirt or hi-vis vest, arms, head, hard hat) and a forklift (body, counterweight,
overhead guard, mast, forks, wheels), in mm, origin on the floor at the footprint centre, x forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Mesh
from ..transforms import make_T
from .meshes import _Builder
from .motion import _rot_z, footprint_radius_mm

CLEARANCE_MM = 120.0
"""Gap kept between a mover's footprint circle and any other footprint."""
WALL_GAP_MM = 300.0
"""Movers keep this far from the walls (and clear of the props standing there)."""
SHIRTS = ((235, 120, 20), (230, 210, 30), (40, 70, 160), (170, 30, 30), (40, 120, 60), (90, 90, 95))


def person_mesh(rng: np.random.Generator, max_edge_mm: float = 100.0) -> Mesh:
    """A worker 1.60-1.90 m tall (x forward, z up, origin on the floor between the feet)."""
    b = _Builder(max_edge_mm)
    h = float(rng.uniform(1600.0, 1900.0))
    s = h / 1750.0
    shirt = SHIRTS[int(rng.integers(len(SHIRTS)))]
    trousers = ((45, 45, 55), (60, 60, 90), (70, 60, 45))[int(rng.integers(3))]
    skin = ((225, 185, 150), (170, 120, 85), (120, 80, 55))[int(rng.integers(3))]
    leg = 830.0 * s
    for y in (-95.0, 95.0):
        b.cylinder([0.0, y * s, leg / 2], 75.0 * s, leg, "z", trousers, segments=12)
        b.box([-60 * s, y * s - 55 * s, 0], [150 * s, y * s + 55 * s, 70 * s], (30, 30, 30))   # shoe
    b.box([-120 * s, -210 * s, leg], [120 * s, 210 * s, leg + 600 * s], shirt)                 # torso
    for y in (-255.0, 255.0):
        b.cylinder([0.0, y * s, leg + 300 * s], 50.0 * s, 600.0 * s, "z", shirt, segments=10)   # arm
    b.cylinder([0.0, 0.0, leg + 640 * s], 45.0 * s, 80.0 * s, "z", skin, segments=10)           # neck
    b.cylinder([0.0, 0.0, leg + 780 * s], 95.0 * s, 200.0 * s, "z", skin, segments=14)          # head
    b.cylinder([0.0, 0.0, h - 25 * s], 130.0 * s, 50.0 * s, "z", (240, 240, 235), segments=14)   # hard hat
    m = b.mesh(centre=False)
    return m


def forklift_mesh(max_edge_mm: float = 150.0) -> Mesh:
    """A counterbalance forklift 3.0 x 1.1 x 2.2 m with its forks lowered (x forward)."""
    b = _Builder(max_edge_mm)
    yellow, dark, metal = (235, 180, 20), (22, 22, 22), (120, 120, 125)
    b.box([-1200, -550, 250], [700, 550, 1100], yellow)                     # body
    b.box([-1350, -540, 250], [-1200, 540, 1250], dark)                     # counterweight
    b.box([-600, -400, 1100], [100, 400, 1250], dark)                       # seat block
    for x in (-700.0, 550.0):
        for y in (-500.0, 440.0):
            b.box([x, y, 1100], [x + 60, y + 60, 2150], dark)               # overhead guard posts
    b.box([-700, -500, 2150], [610, 500, 2200], dark)                       # overhead guard roof
    for y in (-420.0, 320.0):
        b.box([720, y, 50], [820, y + 100, 2200], metal)                    # mast
    b.box([820, -420, 50], [860, 420, 600], metal)                          # carriage
    for y in (-330.0, 230.0):
        b.box([860, y, 50], [1650, y + 100, 100], metal)                    # forks
    for x in (-900.0, 400.0):
        for y in (-480.0, 480.0):
            b.cylinder([x, y, 250], 250.0, 180.0, "y", dark, segments=16)
    return b.mesh(centre=False)


@dataclass(frozen=True, eq=False)
class MoverPath:
    """A mover pacing back and forth: ``p(t) = mid + A sin(omega (t - t_cross)) dir`` (mm, world floor).

    Attributes:
        mid_mm: (2,) centre of the segment (where it crosses the chosen line of sight at ``t_cross_s``).
        dir_xy: (2,) unit direction of the segment.
        amplitude_mm: half length A; omega: rad/s (top speed ``A omega``).
        t_cross_s: instant (mocap clock) at the centre.
        turns: True for people (they face where they walk), False for the forklift (it reverses).
    """

    mid_mm: np.ndarray
    dir_xy: np.ndarray
    amplitude_mm: float
    omega: float
    t_cross_s: float
    turns: bool = True

    def xy(self, t_mocap_s) -> np.ndarray:
        """Positions (N, 2) mm at ``t_mocap_s (N,)``."""
        t = np.atleast_1d(np.asarray(t_mocap_s, dtype=np.float64))
        a = self.amplitude_mm * np.sin(self.omega * (t - self.t_cross_s))
        return self.mid_mm + a[:, None] * self.dir_xy

    def T_at(self, t_mocap_s) -> np.ndarray:
        """``T_world_mover (N, 4, 4)`` (origin on the floor, x forward)."""
        t = np.atleast_1d(np.asarray(t_mocap_s, dtype=np.float64))
        yaw = np.full(t.size, np.arctan2(self.dir_xy[1], self.dir_xy[0]))
        if self.turns:
            yaw = yaw + np.pi * (np.cos(self.omega * (t - self.t_cross_s)) < 0)
        p = self.xy(t)
        return make_T(_rot_z(yaw), np.concatenate([p, np.zeros((t.size, 1))], axis=1))


@dataclass(frozen=True, eq=False)
class Mover:
    """An untracked mover: name (``person_1``, ``forklift_1``), kind, mesh, path, and what it was placed to
    hide (the tracked object and the camera whose line of sight it crosses at ``path.t_cross_s``; empty when
    it found no room there and walks elsewhere)."""

    name: str
    kind: str
    mesh: Mesh
    path: MoverPath
    target: str
    camera: str

    @property
    def material(self) -> str:
        return "painted" if self.kind == "forklift" else "plastic"


def footprint_circles(kind: str, mesh: Mesh) -> list[tuple[float, float]]:
    """The mover's footprint as circles ``(x_mm, radius_mm)`` along its forward axis (a forklift is long)."""
    if kind != "forklift":
        return [(0.0, footprint_radius_mm(mesh))]
    lo, hi = mesh.bounds_mm
    w = 0.5 * float(hi[1] - lo[1])          # circles of 1.1 w, the end ones 0.45 w inside: corners covered
    ends = (float(lo[0]) + 0.45 * w, float(hi[0]) - 0.45 * w)
    n = max(2, int(np.ceil((ends[1] - ends[0]) / (0.9 * w))) + 1)
    return [(float(x), 1.1 * w) for x in np.linspace(ends[0], ends[1], n)]


def _circle_tracks(path: "MoverPath", circles: list, t: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Centre tracks ((N, 2) mm over ``t``) and radii of a mover's footprint circles."""
    T = path.T_at(t)
    return [(T[:, :2, 3] + x * T[:, :2, 0], r) for x, r in circles]


def _centre_radius(mesh: Mesh, T_world: np.ndarray) -> tuple[np.ndarray, float]:
    """Footprint circle (centre xy mm, radius mm) of a mesh at ``T_world``."""
    lo, hi = mesh.bounds_mm
    c = T_world[:2, :2] @ ((lo[:2] + hi[:2]) / 2) + T_world[:2, 3]
    return c, footprint_radius_mm(mesh)


def plan_movers(spec, objects: list, props: list, cams: list, half_room: tuple, t_check: np.ndarray,
                t_window: tuple[float, float], rng: np.random.Generator, *, tries: int = 300
                ) -> tuple[list[Mover], list[str]]:
    """Draw ``spec.people`` workers and ``spec.vehicles`` forklifts (``spec``: :class:`.spec.MoverSpec`).

    Mover ``k`` is placed to cross the line of sight from tracked object ``k`` (the standing ones first, in
    a seeded order) to camera ``k`` (of ``cams``, in turn) at an instant in ``t_window``; the segment runs
    across it (within 30 deg of square); where ``tries`` such draws find no room, it is placed anywhere clear
    (``target`` and ``camera`` empty). ``objects``: :class:`.studio.SynthObject` (paths over ``t_check``),
    ``props``: render items. Returns the movers and notes for those that found no room.
    """
    obstacles = [(o.path.xy_yaw(t_check)[0], footprint_radius_mm(o.mesh)) for o in objects]
    for p in props:
        c, r = _centre_radius(p.mesh, p.T_world_obj)
        obstacles.append((np.tile(c, (t_check.size, 1)), r))
    order = [o for o in objects if not o.moving] + [o for o in objects if o.moving]
    order = [order[i] for i in rng.permutation(len(order))] if order else []
    kinds = ["forklift"] * spec.vehicles + ["person"] * spec.people
    movers: list[Mover] = []
    dropped: list[str] = []
    counts = {"person": 0, "forklift": 0}
    for k, kind in enumerate(kinds):
        counts[kind] += 1
        name = f"{kind}_{counts[kind]}"
        mesh = forklift_mesh() if kind == "forklift" else person_mesh(rng)
        circles = footprint_circles(kind, mesh)
        r = max(x + rc for x, rc in circles)      # how far in front of its origin the mover reaches
        placed = None
        for attempt in range(2 * tries):
            t_cross = float(rng.uniform(*t_window))
            if attempt < tries and order:          # across a camera's view of an object ...
                obj = order[(k + attempt // 20) % len(order)]
                cam = cams[(k + attempt // 10) % len(cams)]
                oxy = obj.path.xy_yaw(np.array([t_cross]))[0][0]
                u = cam.T_mocap_cam[:2, 3] - oxy
                u = u / max(np.linalg.norm(u), 1e-9)
                d = footprint_radius_mm(obj.mesh) + r + float(rng.uniform(150.0, 1400.0 if kind == "person"
                                                                           else 2500.0))
                mid = oxy + d * u
                ang = np.arctan2(u[1], u[0]) + rng.choice([-1.0, 1.0]) * np.pi / 2 + np.radians(rng.uniform(-30, 30))
                target, cam_name = obj.name, cam.name
            else:                                   # ... or, where that finds no room, anywhere clear
                mid = rng.uniform(-1.0, 1.0, 2) * (np.asarray(half_room) - WALL_GAP_MM - circles[0][1])
                ang, target, cam_name = rng.uniform(-np.pi, np.pi), "", ""
            dir_xy = np.array([np.cos(ang), np.sin(ang)])
            if kind == "forklift":
                amp, speed = float(rng.uniform(800.0, 1800.0)), spec.vehicle_speed_mm_s * rng.uniform(0.8, 1.0)
            else:
                amp, speed = float(rng.uniform(2000.0, 3000.0)), float(rng.uniform(*spec.person_speed_mm_s))
            path = MoverPath(mid, dir_xy, amp, speed / amp, t_cross, turns=kind != "forklift")
            tracks = _circle_tracks(path, circles, t_check)
            if any(np.any(np.abs(xy[:, 0]) > half_room[0] - WALL_GAP_MM - rc) or
                   np.any(np.abs(xy[:, 1]) > half_room[1] - WALL_GAP_MM - rc) for xy, rc in tracks):
                continue
            if all(np.min(np.linalg.norm(xy - oxy_t, axis=1)) >= rc + ro + CLEARANCE_MM
                   for oxy_t, ro in obstacles for xy, rc in tracks):
                placed = Mover(name, kind, mesh, path, target, cam_name)
                break
        if placed is None:
            dropped.append(f"mover {name}: no clear path in the hall")
            continue
        movers.append(placed)
        obstacles += _circle_tracks(placed.path, circles, t_check)
    return movers, dropped
