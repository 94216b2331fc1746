"""The static parking-lot world, deterministic from a seed.

World frame: local ENU metres about ``cfg.sim.origin`` (x east, y north, z up), the parking area
centred on the origin. North to south: the supermarket (facade with pillars, entrance recess, canopy,
signs), its raised sidewalk, the front road, then 2-3 modules of two slot rows around an aisle, separated
by kerbed islands with light poles and trees, a perimeter road, fences; cross aisles run north-south;
an entrance road leaves the lot to a street with houses. A second building stands beside the lot.

The ground is a height field with a gentle slope, metre-scale undulations, drain gutters along the
aisles and centimetre roughness; its classes (road, parking, lane-marking, terrain) come from a raster.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from slam_movable import labels as sk
from slam_movable.sim.mesh import Mesh, box, concat, cylinder, ellipsoid, grid

if TYPE_CHECKING:
    from slam_movable.config import Config

# ground raster codes -> (SemanticKITTI class, base reflectivity)
G_TERRAIN, G_ROAD, G_PARKING, G_MARKING, G_PAVED = 0, 1, 2, 3, 4
GROUND_SEM = np.array([sk.TERRAIN, sk.ROAD, sk.PARKING, sk.LANE_MARKING, sk.SIDEWALK], np.uint16)
GROUND_REFL = np.array([0.30, 0.14, 0.16, 0.75, 0.26], np.float32)

CONCRETE, BRICK, METAL, GLASS, BARK, LEAVES, PLASTIC = 0.45, 0.35, 0.6, 0.07, 0.25, 0.4, 0.5


def rng_for(seed: int, *tags: int) -> np.random.Generator:
    """Independent random stream for one part of the simulation (same seed + tags -> same numbers)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *[int(t) for t in tags]])


@dataclass
class Slot:
    x: float
    y: float
    yaw: float  # heading of a car parked nose-in (towards the aisle's far side)
    row: int


@dataclass
class Tree:
    x: float
    y: float
    trunk_h: float
    trunk_r: float
    crown_r: float
    crown_h: float


@dataclass
class World:
    """Layout, graph and meshes of one seed's world (day-independent parts)."""

    seed: int
    bounds: tuple[float, float, float, float]  # parking area x0, x1, y0, y1
    ground_extent: tuple[float, float, float, float]
    slots: list[Slot]
    lanes_y: list[float]  # east-west lane centres: front road, aisles, perimeter road
    cross_x: list[float]  # north-south cross aisle centres
    entrance_x: float
    street_y: float
    nodes: np.ndarray  # (N, 2) drive-graph nodes
    edges: list[tuple[int, int]]
    outside_nodes: list[int]  # nodes outside the parking area (entrance road, street)
    static: Mesh  # everything static that does not change by day (not the ground)
    ground: Mesh
    trees: list[Tree]
    bushes: list[tuple[float, float, float, float]]  # x, y, radius, height
    day_spots: dict[str, np.ndarray]  # candidate positions (x, y, yaw) for changeable things
    walk_paths: list[np.ndarray]  # polylines pedestrians walk along
    footprints: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (class name, (k,2)) for plots
    sidewalk: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # raised sidewalk x0, x1, y0, y1
    kerb: float = 0.0
    strips: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # kerbed segments x0 x1 y0 y1 top
    _slope: np.ndarray = field(default_factory=lambda: np.zeros(2))
    _waves: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    _drain_y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    _drain_depth: float = 0.0
    _raster: np.ndarray = field(default_factory=lambda: np.zeros((1, 1), np.uint8))
    _raster_origin: tuple[float, float] = (0.0, 0.0)
    _raster_cell: float = 0.1

    # ------------------------------------------------------------------ ground
    def height(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Smooth ground height (m) at world (x, y): slope + undulations + drains (no roughness)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        h = self._slope[0] * x + self._slope[1] * y
        for kx, ky, amp, ph in self._waves:
            h = h + amp * np.sin(kx * x + ky * y + ph)
        if len(self._drain_y):
            d = np.min(np.abs(y[..., None] - self._drain_y), axis=-1)
            h = h - self._drain_depth * np.exp(-((d / 0.5) ** 2))
        return h

    def attitude_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The ground as a vehicle's suspension feels it: slope and long undulations only (no drains,
        no short waves); gives the roll and pitch of the ego vehicle."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        h = self._slope[0] * x + self._slope[1] * y
        for kx, ky, amp, ph in self._waves:
            if np.hypot(kx, ky) < 2 * np.pi / 15.0:
                h = h + amp * np.sin(kx * x + ky * y + ph)
        return h

    def walk_z(self, x: float, y: float) -> float:
        """Height of the surface people stand on at (x, y): the top of a kerbed strip (sidewalk, island)
        or the ground."""
        s = self.strips
        if len(s):
            inside = (s[:, 0] <= x) & (x <= s[:, 1]) & (s[:, 2] <= y) & (y <= s[:, 3])
            if inside.any():
                return float(s[inside, 4].max())
        return float(self.height(x, y))

    def ground_code(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Raster code (G_*) of the ground at world (x, y); terrain outside the raster."""
        ox, oy = self._raster_origin
        i = np.floor((np.asarray(y) - oy) / self._raster_cell).astype(np.int64)
        j = np.floor((np.asarray(x) - ox) / self._raster_cell).astype(np.int64)
        ok = (i >= 0) & (i < self._raster.shape[0]) & (j >= 0) & (j < self._raster.shape[1])
        out = np.full(np.shape(x), G_TERRAIN, np.uint8)
        out[ok] = self._raster[i[ok], j[ok]]
        return out

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        x0, x1, y0, y1 = self.bounds
        xy = np.asarray(xy)
        return (
            (xy[..., 0] >= x0 - margin)
            & (xy[..., 0] <= x1 + margin)
            & (xy[..., 1] >= y0 - margin)
            & (xy[..., 1] <= y1 + margin)
        )


# ---------------------------------------------------------------------------------------------
# building blocks
# ---------------------------------------------------------------------------------------------


class _Builder:
    def __init__(self, world_h) -> None:
        self.parts: list[Mesh] = []
        self.footprints: list[tuple[str, np.ndarray]] = []
        self.strips: list[tuple[float, float, float, float, float]] = []
        self.h = world_h

    def add(self, mesh: Mesh, kind: str | None = None) -> None:
        self.parts.append(mesh)
        if kind is not None:
            lo, hi = mesh.bounds()
            self.footprints.append(
                (kind, np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]))
            )

    def grounded_box(
        self,
        x0: float,
        x1: float,
        y0: float,
        y1: float,
        height: float,
        sem: int,
        refl: float,
        kind: str | None = None,
        sink: float = 0.3,
    ) -> float:
        """Box on the ground from x0..x1, y0..y1 rising ``height`` above the ground's highest point;
        returns its top (z)."""
        xs = np.array([x0, x1, x0, x1, (x0 + x1) / 2])
        ys = np.array([y0, y0, y1, y1, (y0 + y1) / 2])
        hz = self.h(xs, ys)
        lo, top = hz.min() - sink, hz.max() + height
        self.add(
            box(((x0 + x1) / 2, (y0 + y1) / 2, (lo + top) / 2), (x1 - x0, y1 - y0, top - lo), sem, refl), kind
        )
        return float(top)

    def kerbed_strip(
        self,
        x0: float,
        x1: float,
        y0: float,
        y1: float,
        kerb: float,
        sem: int,
        refl: float,
        seg: float = 4.0,
        kind: str = "island",
    ) -> None:
        """A raised strip (island, sidewalk) cut into segments so that its top follows the ground."""
        long_x = (x1 - x0) >= (y1 - y0)
        a0, a1 = (x0, x1) if long_x else (y0, y1)
        n = max(1, int(np.ceil((a1 - a0) / seg)))
        edges = np.linspace(a0, a1, n + 1)
        for s0, s1 in itertools.pairwise(edges):
            if long_x:
                top = self.grounded_box(s0, s1, y0, y1, kerb, sem, refl, None, sink=0.2)
                self.strips.append((s0, s1, y0, y1, top))
            else:
                top = self.grounded_box(x0, x1, s0, s1, kerb, sem, refl, None, sink=0.2)
                self.strips.append((x0, x1, s0, s1, top))
        self.footprints.append((kind, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])))

    def pole(self, x: float, y: float, height: float, arm_yaw: float) -> None:
        z = float(self.h(x, y))
        self.add(cylinder((x, y, z + height / 2 - 0.2), 0.11, height + 0.4, sk.POLE, METAL, sides=8), "pole")
        self.add(box((x, y, z + 0.3), (0.4, 0.4, 0.6), sk.POLE, CONCRETE))  # foundation
        c, s = np.cos(arm_yaw), np.sin(arm_yaw)
        self.add(
            box((x + 0.7 * c, y + 0.7 * s, z + height - 0.1), (1.4, 0.1, 0.08), sk.POLE, METAL, yaw=arm_yaw)
        )
        self.add(
            box((x + 1.3 * c, y + 1.3 * s, z + height - 0.22), (0.6, 0.3, 0.14), sk.POLE, METAL, yaw=arm_yaw)
        )

    def sign(self, x: float, y: float, yaw: float, height: float = 2.4) -> None:
        z = float(self.h(x, y))
        self.add(cylinder((x, y, z + height / 2 - 0.2), 0.04, height + 0.4, sk.POLE, METAL, sides=6), "sign")
        self.add(box((x, y, z + height + 0.05), (0.05, 0.65, 0.65), sk.TRAFFIC_SIGN, 0.9, yaw=yaw))

    def bollard(self, x: float, y: float) -> None:
        z = float(self.h(x, y))
        self.add(cylinder((x, y, z + 0.4), 0.09, 1.1, sk.POLE, 0.55, sides=8), "bollard")

    def fence(
        self,
        p0: ArrayLike,
        p1: ArrayLike,
        spacing: float,
        height: float,
        rng: np.random.Generator,
        wall: bool = False,
    ) -> None:
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        d = p1 - p0
        length = float(np.hypot(*d))
        yaw = float(np.arctan2(d[1], d[0]))
        n = max(1, round(length / spacing))
        if wall:  # low concrete wall in segments following the ground
            for k in range(n):
                a, b = p0 + d * k / n, p0 + d * (k + 1) / n
                m = (a + b) / 2
                z = float(self.h(m[0], m[1]))
                self.add(
                    box(
                        (m[0], m[1], z + height / 2 - 0.1),
                        (length / n + 0.02, 0.25, height + 0.2),
                        sk.FENCE,
                        CONCRETE,
                        yaw=yaw,
                    )
                )
            self.footprints.append(("fence", np.array([p0, p1])))
            return
        for k in range(n + 1):
            q = p0 + d * k / n
            z = float(self.h(q[0], q[1]))
            self.add(
                box((q[0], q[1], z + height / 2 - 0.1), (0.08, 0.08, height + 0.2), sk.FENCE, METAL, yaw=yaw)
            )
        for k in range(n):
            a, b = p0 + d * k / n, p0 + d * (k + 1) / n
            m = (a + b) / 2
            z = float(self.h(m[0], m[1]))
            for zz in (0.15, height - 0.05):
                self.add(box((m[0], m[1], z + zz), (length / n, 0.05, 0.06), sk.FENCE, METAL, yaw=yaw))
            # mesh panel: a thin slab, half of the panels (lidar sees through chain-link at an angle)
            if rng.random() < 0.5:
                self.add(
                    box(
                        (m[0], m[1], z + height / 2 + 0.05),
                        (length / n - 0.1, 0.02, height - 0.3),
                        sk.FENCE,
                        0.3,
                        yaw=yaw,
                    )
                )
        self.footprints.append(("fence", np.array([p0, p1])))

    def shelter(self, x: float, y: float, yaw: float, length: float) -> None:
        """Shopping-cart shelter: posts, roof, back wall."""
        z = float(self.h(x, y))
        c, s = np.cos(yaw), np.sin(yaw)
        for u in (-length / 2, length / 2):
            for v in (-1.1, 1.1):
                px, py = x + u * c - v * s, y + u * s + v * c
                self.add(box((px, py, z + 1.1), (0.1, 0.1, 2.4), sk.OTHER_STRUCTURE, METAL))
        self.add(box((x, y, z + 2.3), (length + 0.3, 2.6, 0.08), sk.OTHER_STRUCTURE, 0.5, yaw=yaw), "shelter")
        self.add(
            box((x + 1.1 * s, y - 1.1 * c, z + 1.2), (length, 0.04, 1.6), sk.OTHER_STRUCTURE, 0.35, yaw=yaw)
        )

    def building(
        self,
        x0: float,
        x1: float,
        y0: float,
        y1: float,
        height: float,
        facade: str,
        rng: np.random.Generator,
        entrance: float | None,
    ) -> None:
        """Block with facade relief on side ``facade`` ("south" or "west"): pillars, a recessed glass
        entrance with canopy, window bands, signs; a parapet on the roof."""
        self.grounded_box(x0, x1, y0, y1, height, sk.BUILDING, BRICK, "building", sink=0.5)
        self.grounded_box(x0 - 0.15, x1 + 0.15, y0 - 0.15, y1 + 0.15, 0.0, sk.BUILDING, CONCRETE, sink=0.0)
        zt = float(self.h(np.array([x0, x1]), np.array([y0, y1])).max()) + height
        self.add(
            box(
                ((x0 + x1) / 2, (y0 + y1) / 2, zt + 0.5),
                (x1 - x0 + 0.3, y1 - y0 + 0.3, 1.0),
                sk.BUILDING,
                CONCRETE,
            )
        )  # parapet (a slab slightly larger than the block)
        if facade == "south":
            along0, along1, fixed, out = x0, x1, y0, -1.0
        else:
            along0, along1, fixed, out = y0, y1, x0, -1.0

        def at(u: float, v: float) -> tuple[float, float]:  # u along the facade, v outward distance
            return (u, fixed + out * v) if facade == "south" else (fixed + out * v, u)

        spacing = rng.uniform(5.0, 7.5)
        n = int((along1 - along0) / spacing)
        for k in range(1, n):
            u = along0 + k * (along1 - along0) / n
            if entrance is not None and abs(u - entrance) < 5.0:
                continue
            cx, cy = at(u, 0.25)
            sz = (0.6, 0.5, height) if facade == "south" else (0.5, 0.6, height)
            zb = float(self.h(cx, cy))
            self.add(
                box((cx, cy, zb + height / 2 - 0.2), (sz[0], sz[1], height + 0.4), sk.BUILDING, CONCRETE)
            )
        # window band between pillars (glass, slightly proud) and a cornice
        mid = (along0 + along1) / 2
        for v, zc, hh, refl, dz in ((0.06, 1.6, 2.0, GLASS, 0.0), (0.35, height - 0.6, 0.5, CONCRETE, 0.0)):
            cx, cy = at(mid, v)
            length = along1 - along0 - 1.0
            sz = (length, 0.12, hh) if facade == "south" else (0.12, length, hh)
            zb = float(self.h(cx, cy))
            self.add(box((cx, cy, zb + zc + dz), sz, sk.BUILDING, refl))
        if entrance is not None:
            w = rng.uniform(7.0, 10.0)
            # glass vestibule proud of the facade, canopy above on two columns, sign above the canopy
            cx, cy = at(entrance, 1.5)
            zb = float(self.h(cx, cy))
            sz = (w, 3.0, 3.0) if facade == "south" else (3.0, w, 3.0)
            self.add(box((cx, cy, zb + 1.5), sz, sk.BUILDING, GLASS), "entrance")
            cx, cy = at(entrance, 2.1)
            sz = (w + 4.0, 4.2, 0.35) if facade == "south" else (4.2, w + 4.0, 0.35)
            self.add(box((cx, cy, zb + 4.0), sz, sk.BUILDING, 0.55))
            for side in (-1, 1):
                px, py = at(entrance + side * (w / 2 + 1.5), 3.6)
                self.add(cylinder((px, py, zb + 2.0), 0.2, 4.2, sk.BUILDING, CONCRETE, sides=8))
            cx, cy = at(entrance, 0.4)
            sz = (w + 2.0, 0.5, 1.4) if facade == "south" else (0.5, w + 2.0, 1.4)
            self.add(box((cx, cy, zb + min(height - 1.0, 5.6)), sz, sk.BUILDING, 0.85))  # shop sign
            for k in range(int(rng.integers(1, 3))):  # advert boards on the facade
                u = entrance + (-1) ** k * rng.uniform(9.0, 16.0)
                if along0 + 2 < u < along1 - 2:
                    cx, cy = at(u, 0.55)
                    sz = (2.4, 0.15, 1.6) if facade == "south" else (0.15, 2.4, 1.6)
                    self.add(box((cx, cy, zb + 2.8), sz, sk.BUILDING, 0.7))


# ---------------------------------------------------------------------------------------------
# the world, in named steps
# ---------------------------------------------------------------------------------------------
# Every step draws from the one random stream of build_world, in the order build_world calls them:
# reordering steps (or the draws inside one) changes the world of every seed.


@dataclass
class _Layout:
    """Where the lot's parts lie (world frame, m): the parking area's bounds, the strips from the
    supermarket's facade southwards, the cross aisles, the entrance road and the street outside."""

    x0: float
    x1: float
    y0: float
    y1: float
    facade_y: float
    front_y: float  # the front road's centre
    islands_y: list[tuple[float, float]]  # kerbed islands between the slot rows, south, north
    rows: list[tuple[float, int, int]]  # (south edge of the slot row, direction to its aisle, row)
    aisles: list[float]  # aisle centres
    perim_y: float  # the perimeter road's centre
    south_y: float  # the lot's southern edge
    cross: list[float]  # cross aisle centres, west to east
    entrance_x: float
    street_y: float
    blocks: list[tuple[float, float]]  # x extents of the slot blocks between the cross aisles


@dataclass
class _Shop:
    """The supermarket's extent along the facade, its entrance and the side of the second building."""

    x0: float
    x1: float
    entrance: float  # x of the entrance
    east: bool  # the second building stands east of the lot


def _ground_relief(wc, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The ground's slope (2,) and its undulations (5, 4): wave vector, amplitude, phase per row."""
    g = rng.uniform(-1, 1, 2)
    slope = g / max(1e-9, np.hypot(*g)) * rng.uniform(0.3, 1.0) * wc.slope_max
    waves = []
    for wl in (7.0, 11.0, 19.0, 31.0, 47.0):
        th = rng.uniform(0, np.pi)
        k = 2 * np.pi / (wl * rng.uniform(0.85, 1.15))
        waves.append(
            [
                k * np.cos(th),
                k * np.sin(th),
                wc.relief_m * rng.uniform(0.3, 1.0) * (wl / 30) ** 0.5,
                rng.uniform(0, 2 * np.pi),
            ]
        )
    return slope, np.asarray(waves)


def _layout(wc, rng: np.random.Generator, bounds: tuple[float, float, float, float]) -> _Layout:
    """North to south: facade, sidewalk, front road, then modules of two slot rows around an aisle with
    kerbed islands between them, a kerb strip and the perimeter road; cross aisles run north-south, one
    of them leads out to the street."""
    x0, x1, y0, y1 = bounds
    facade_y = y1 - rng.uniform(6.0, 10.0)
    n_mod = int(rng.integers(wc.modules[0], wc.modules[1] + 1))
    sw, lane, isl, slot_d, aisle = wc.sidewalk_m, wc.lane_m, wc.island_m, wc.slot_m[1], wc.aisle_m
    y = facade_y - sw
    front_y = y - lane / 2
    y -= lane
    islands_y: list[tuple[float, float]] = [(y - isl, y)]
    y -= isl
    rows: list[tuple[float, int, int]] = []
    aisles: list[float] = []
    for m in range(n_mod):
        rows.append((y - slot_d, -1, 2 * m))  # row A: y-slot_d .. y, aisle below
        y -= slot_d
        aisles.append(y - aisle / 2)
        y -= aisle
        rows.append((y - slot_d, +1, 2 * m + 1))  # row B: y-slot_d .. y, aisle above
        y -= slot_d
        if m < n_mod - 1:
            islands_y.append((y - isl, y))
            y -= isl
    islands_y.append((y - 1.5, y))  # kerb strip south of the last row
    y -= 1.5
    perim_y = y - lane / 2
    y -= lane
    south_y = y
    cross = [x0 + lane / 2 + 1.0, x1 - lane / 2 - 1.0]
    cross.insert(1, rng.uniform(-wc.middle_aisle_m, wc.middle_aisle_m))
    entrance_x = cross[-1] if rng.random() < 0.6 else cross[0]
    street_y = south_y - rng.uniform(38.0, 50.0)
    blocks = [(a + lane / 2 + 0.5, b - lane / 2 - 0.5) for a, b in itertools.pairwise(cross)]
    return _Layout(x0, x1, y0, y1, facade_y, front_y, islands_y, rows, aisles, perim_y, south_y, cross,
                   entrance_x, street_y, blocks)


def _paint_ground(world: World, lay: _Layout, wc) -> None:
    """The ground classes' raster (parking, roads, the street and its pavements, slot lines, dashed
    centre lines) and the slots of every row, into ``world``."""
    x0, x1 = lay.x0, lay.x1
    lane, aisle, (slot_w, slot_d) = wc.lane_m, wc.aisle_m, wc.slot_m
    cell = wc.label_cell_m
    rx0, ry0 = x0 - 20.0, lay.street_y - 12.0
    nx, ny = int((x1 + 45.0 - rx0) / cell), int((lay.y1 + 5.0 - ry0) / cell)
    raster = np.full((ny, nx), G_TERRAIN, np.uint8)

    def paint(a0: float, a1: float, b0: float, b1: float, code: int) -> None:
        j0, j1 = int(np.clip((a0 - rx0) / cell, 0, nx)), int(np.clip((a1 - rx0) / cell, 0, nx))
        i0, i1 = int(np.clip((b0 - ry0) / cell, 0, ny)), int(np.clip((b1 - ry0) / cell, 0, ny))
        raster[i0:i1, j0:j1] = code

    paint(x0, x1, lay.south_y, lay.facade_y, G_PARKING)
    paint(x0, x1, lay.front_y - lane / 2, lay.front_y + lane / 2, G_ROAD)
    paint(x0, x1, lay.perim_y - lane / 2, lay.perim_y + lane / 2, G_ROAD)
    for ay in lay.aisles:
        paint(x0, x1, ay - aisle / 2, ay + aisle / 2, G_ROAD)
    for cx in lay.cross:
        paint(cx - lane / 2, cx + lane / 2, lay.perim_y, lay.front_y, G_ROAD)
    paint(lay.entrance_x - lane / 2, lay.entrance_x + lane / 2, lay.street_y, lay.perim_y, G_ROAD)
    paint(rx0, x1 + 45.0, lay.street_y - 4.0, lay.street_y + 4.0, G_ROAD)
    paint(rx0, x1 + 45.0, lay.street_y + 4.0, lay.street_y + 6.0, G_PAVED)
    paint(rx0, x1 + 45.0, lay.street_y - 6.0, lay.street_y - 4.0, G_PAVED)
    # slots (blocks between the cross aisles)
    for ya, direction, row in lay.rows:
        for bx0, bx1 in lay.blocks:
            n = int((bx1 - bx0) // slot_w)
            off = bx0 + ((bx1 - bx0) - n * slot_w) / 2
            for k in range(n):
                sx = off + (k + 0.5) * slot_w
                sy = ya + slot_d / 2
                world.slots.append(Slot(sx, sy, -np.pi / 2 if direction < 0 else np.pi / 2, row))
            for k in range(n + 1):  # slot lines
                lx = off + k * slot_w
                paint(lx - 0.06, lx + 0.06, ya + 0.3, ya + slot_d, G_MARKING)
            edge = ya if direction < 0 else ya + slot_d
            paint(off, off + n * slot_w, edge - 0.06, edge + 0.06, G_MARKING)
    for ay in [*lay.aisles, lay.front_y, lay.perim_y]:  # dashed centre lines
        for lx in np.arange(x0 + 2.0, x1 - 2.0, 6.0):
            paint(lx, lx + 3.0, ay - 0.06, ay + 0.06, G_MARKING)
    world._raster, world._raster_origin, world._raster_cell = raster, (rx0, ry0), cell


def _ground_mesh(world: World, lay: _Layout, wc, rng: np.random.Generator) -> None:
    """The ground's height-field mesh with centimetre roughness, from ``world.ground_extent`` (widened
    towards the street and the shop's back), into ``world``."""
    ext = world.ground_extent
    gc = wc.ground_cell_m
    gx = np.arange(ext[0], ext[1] + gc / 2, gc)
    gy = np.arange(ext[2], min(ext[3], lay.facade_y + 60.0) + gc / 2, gc)
    gy = np.arange(min(ext[2], lay.street_y - 80.0), gy[-1] + gc / 2, gc)
    GX, GY = np.meshgrid(gx, gy)
    GZ = world.height(GX, GY) + rng.normal(0.0, wc.roughness_m, GX.shape)
    world.ground = grid(gx, gy, GZ, sk.ROAD, 0.15)
    world.ground_extent = (float(gx[0]), float(gx[-1]), float(gy[0]), float(gy[-1]))


def _shop(b: _Builder, lay: _Layout, wc, rng: np.random.Generator) -> _Shop:
    """The supermarket with its sidewalk, the second building beside the lot facing it (pillars, a
    canopy) and maybe a kiosk on the other side."""
    x0, x1, facade_y = lay.x0, lay.x1, lay.facade_y
    bx0 = x0 + rng.uniform(2.0, 18.0)
    bx1 = x1 - rng.uniform(2.0, 22.0)
    bh = rng.uniform(*wc.building_height_m)
    ent = rng.uniform(bx0 + 0.3 * (bx1 - bx0), bx0 + 0.7 * (bx1 - bx0))
    b.building(bx0, bx1, facade_y, facade_y + rng.uniform(35.0, 50.0), bh, "south", rng, ent)
    b.kerbed_strip(
        x0 - 2.0, x1 + 2.0, facade_y - wc.sidewalk_m, facade_y, wc.kerb_m, sk.SIDEWALK, 0.28, seg=5.0,
        kind="sidewalk",
    )
    # second building beside the lot (east or west), facing the lot; a kiosk on the other side maybe
    east = lay.entrance_x > 0 if rng.random() < 0.5 else lay.entrance_x <= 0
    w2 = rng.uniform(12.0, 20.0)
    y2a, y2b = rng.uniform(lay.south_y + 5.0, lay.aisles[-1]), rng.uniform(lay.front_y, facade_y)
    h2 = rng.uniform(4.5, 7.0)
    if east:
        b.grounded_box(x1 + 4.0, x1 + 4.0 + w2, y2a, y2b, h2, sk.BUILDING, BRICK, "building", sink=0.5)
        fx = x1 + 4.0
    else:
        b.grounded_box(x0 - 4.0 - w2, x0 - 4.0, y2a, y2b, h2, sk.BUILDING, BRICK, "building", sink=0.5)
        fx = x0 - 4.0
    for yy in np.arange(y2a + 3.0, y2b - 2.0, rng.uniform(4.0, 6.0)):  # pillars / downpipes on its facade
        zb = float(b.h(fx, yy))
        b.add(
            box(
                (fx - 0.2 if east else fx + 0.2, yy, zb + h2 / 2), (0.4, 0.5, h2 + 0.4), sk.BUILDING, CONCRETE
            )
        )
    zb = float(b.h(fx, (y2a + y2b) / 2))
    b.add(
        box(
            (fx - 1.2 if east else fx + 1.2, (y2a + y2b) / 2, zb + 3.0),
            (2.4, rng.uniform(4, 8), 0.3),
            sk.BUILDING,
            0.5,
        )
    )  # its canopy
    if rng.random() < 0.7:  # kiosk / recycling container block on the opposite side
        kx = x0 - 6.0 if east else x1 + 6.0
        ky = rng.uniform(lay.south_y + 8.0, lay.front_y - 5.0)
        b.grounded_box(
            kx - 2.5, kx + 2.5, ky - 4.0, ky + 4.0, rng.uniform(2.5, 3.5), sk.BUILDING, 0.4, "building"
        )
    return _Shop(bx0, bx1, ent, east)


def _islands(b: _Builder, lay: _Layout, wc, rng: np.random.Generator, pole_h: float) -> list[Tree]:
    """The kerbed islands of every block, with light poles, trees and a few cart shelters; returns the
    islands' trees."""
    trees: list[Tree] = []
    shelters_left = int(rng.integers(2, 4))
    for iy0, iy1 in lay.islands_y:
        grassy = rng.random() < 0.6
        for bx0_, bx1_ in lay.blocks:
            b.kerbed_strip(
                bx0_,
                bx1_,
                iy0,
                iy1,
                wc.kerb_m,
                sk.TERRAIN if grassy else sk.SIDEWALK,
                0.3 if grassy else 0.27,
                seg=5.0,
            )
            ymid = (iy0 + iy1) / 2
            if iy1 - iy0 < 2.0:
                continue
            n_p = max(1, int((bx1_ - bx0_) / wc.pole_spacing_m))
            pxs = np.linspace(bx0_, bx1_, n_p + 2)[1:-1] + rng.uniform(-1.0, 1.0, n_p)
            for px in pxs:
                b.pole(float(px), ymid, pole_h, float(rng.choice([0.0, np.pi])) + np.pi / 2)
            tx = bx0_ + rng.uniform(2.0, 5.0)
            while tx < bx1_ - 2.0:
                if np.min(np.abs(pxs - tx)) > 2.5 and rng.random() < 0.8:
                    trees.append(
                        Tree(
                            tx,
                            ymid + rng.uniform(-0.2, 0.2),
                            rng.uniform(3.6, 4.4),
                            rng.uniform(0.12, 0.22),
                            rng.uniform(1.4, 2.6),
                            rng.uniform(2.0, 3.6),
                        )
                    )
                tx += wc.tree_spacing_m * rng.uniform(0.7, 1.3)
            if shelters_left and rng.random() < 0.5 and bx1_ - bx0_ > 20:
                sx = rng.uniform(bx0_ + 6.0, bx1_ - 6.0)
                if min(abs(t.x - sx) for t in trees[-6:] or [Tree(1e9, 0, 0, 0, 0, 0)]) < 3.5:
                    trees = [t for t in trees if not (abs(t.x - sx) < 3.5 and abs(t.y - ymid) < 2.0)]
                b.shelter(sx, ymid, 0.0, rng.uniform(4.0, 7.0))
                shelters_left -= 1
    return trees


def _border(b: _Builder, lay: _Layout, shop: _Shop, wc, rng: np.random.Generator,
            trees: list[Tree]) -> list[tuple[float, float, float, float]]:
    """Fences along the south (open at the entrance road) and one side (maybe a low wall), trees
    along the south (appended to ``trees``); returns the bushes along the sidewalk and that side."""
    x0, x1, lane = lay.x0, lay.x1, wc.lane_m
    gap = (lay.entrance_x - lane / 2 - 1.0, lay.entrance_x + lane / 2 + 1.0)
    fh = rng.uniform(1.2, 1.9)
    fy = lay.south_y - 1.0
    b.fence((x0 - 1.0, fy), (gap[0], fy), wc.fence_post_m, fh, rng)
    b.fence((gap[1], fy), (x1 + 1.0, fy), wc.fence_post_m, fh, rng)
    side_x = x0 - 1.0 if shop.east else x1 + 1.0
    b.fence(
        (side_x, fy),
        (side_x, lay.front_y - lane / 2),
        wc.fence_post_m,
        rng.uniform(0.7, 1.0),
        rng,
        wall=rng.random() < 0.6,
    )
    for tx in np.arange(x0 + 3.0, x1 - 3.0, wc.tree_spacing_m * rng.uniform(0.9, 1.4)):
        if gap[0] - 3 < tx < gap[1] + 3:
            continue
        trees.append(
            Tree(
                float(tx),
                fy - rng.uniform(2.5, 4.0),
                rng.uniform(2.0, 3.5),
                rng.uniform(0.15, 0.3),
                rng.uniform(2.0, 3.2),
                rng.uniform(2.5, 4.5),
            )
        )
    bushes: list[tuple[float, float, float, float]] = []
    for bxx in np.arange(shop.x0 + 2.0, shop.x1 - 2.0, rng.uniform(3.0, 5.0)):
        if abs(bxx - shop.entrance) > 9.0 and rng.random() < 0.6:
            bushes.append((float(bxx), lay.facade_y - 3.6, rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.0)))
    for tyy in np.arange(lay.south_y + 3.0, lay.front_y - 3.0, rng.uniform(3.0, 6.0)):
        bushes.append(
            (side_x + (-2.0 if side_x < 0 else 2.0), float(tyy), rng.uniform(0.8, 1.5), rng.uniform(0.8, 1.6))
        )
    return bushes


def _sidewalk_furniture(b: _Builder, lay: _Layout, shop: _Shop, wc) -> list[tuple[float, float, float]]:
    """The bicycle rack east of the shop (returns its places, x, y, yaw: the bikes come per day), the
    bollards in front of the entrance and the signs at the entrance road and the cross aisles."""
    facade_y, lane = lay.facade_y, wc.lane_m
    bike_spots = []
    for k in range(int(min(lay.x1 + 1.5 - (shop.x1 + 0.5), 6.0) // 0.8)):
        px = shop.x1 + 0.5 + k * 0.8
        zb = b.h(px, facade_y - 1.5)
        b.add(box((px, facade_y - 1.5, zb + 0.45), (0.05, 0.05, 0.7), sk.OTHER_STRUCTURE, METAL))
        if k > 0:
            bike_spots.append((px - 0.4, facade_y - 1.5, -np.pi / 2))
    for bxx in np.arange(shop.entrance - 8.0, shop.entrance + 8.01, 1.6):
        b.bollard(float(bxx), facade_y - wc.sidewalk_m + 0.3)
    b.sign(lay.entrance_x + lane / 2 + 0.8, lay.south_y - 3.0, 0.0)
    b.sign(lay.entrance_x - lane / 2 - 0.8, lay.street_y + 7.0, 0.0)
    for cx in lay.cross:
        b.sign(cx + lane / 2 + 0.6, lay.front_y - lane / 2 - 0.6, np.pi / 2)
    return bike_spots


def _street(b: _Builder, lay: _Layout, wc, rng: np.random.Generator, trees: list[Tree],
            pole_h: float) -> None:
    """Outside the lot: houses south of the street, trees along it (appended to ``trees``), light
    poles."""
    x0, x1, street_y, entrance_x = lay.x0, lay.x1, lay.street_y, lay.entrance_x
    for _ in range(wc.outside_houses):
        hx = rng.uniform(x0 - 10.0, x1 + 35.0)
        hw, hd = rng.uniform(8.0, 16.0), rng.uniform(8.0, 12.0)
        hy = street_y - 8.0 - rng.uniform(2.0, 10.0)
        if abs(hx - entrance_x) < hw / 2 + 6 or any(abs(hx - t.x) < 1 for t in trees):
            continue
        b.grounded_box(
            hx - hw / 2, hx + hw / 2, hy - hd, hy, rng.uniform(5.0, 9.0), sk.BUILDING, BRICK, "building"
        )
    for tx in np.arange(x0 - 15.0, x1 + 40.0, wc.tree_spacing_m * 1.4):
        if abs(tx - entrance_x) > 8:
            trees.append(
                Tree(
                    float(tx),
                    street_y + 6.5,
                    rng.uniform(2.0, 3.0),
                    rng.uniform(0.15, 0.25),
                    rng.uniform(1.8, 2.8),
                    rng.uniform(2.5, 4.0),
                )
            )
    for px in np.arange(x0 - 10.0, x1 + 40.0, 30.0):
        b.pole(float(px), street_y - 5.0, pole_h, np.pi / 2)


def _clutter(b: _Builder, lay: _Layout, cc, kerb: float, rng: np.random.Generator, trees: list[Tree]) -> None:
    """Street clutter (``cfg.sim.street``, training worlds only): along the islands between slot rows
    and the kerb strip behind the last row, hedges, low walls and fences in segments, right behind the
    parked cars as on a real street; and small static objects on the islands (utility cabinets, posts,
    planters). Static, so labelled as vegetation, fence or structure."""
    for iy0, iy1 in lay.islands_y:
        ymid = (iy0 + iy1) / 2
        for bx0_, bx1_ in lay.blocks:
            if rng.random() < cc.barrier_probability:
                _barrier(b, cc, rng, bx0_, bx1_, iy0, iy1)
        if iy1 - iy0 < 2.0:
            continue
        for bx0_, bx1_ in lay.blocks:
            for _ in range(int(rng.integers(cc.objects_per_block[0], cc.objects_per_block[1] + 1))):
                ox = rng.uniform(bx0_ + 1.5, bx1_ - 1.5)
                if any(abs(t.x - ox) < 0.8 and abs(t.y - ymid) < 1.5 for t in trees):
                    continue
                oy = rng.uniform(iy0 + 0.4, iy1 - 0.4)
                _island_object(b, cc, rng, ox, oy, float(b.h(ox, oy)) + kerb)


def _barrier(b: _Builder, cc, rng: np.random.Generator, bx0_: float, bx1_: float, iy0: float,
             iy1: float) -> None:
    """A hedge, low wall or fence in segments along the island ``iy0..iy1`` of the block ``bx0_..bx1_``."""
    lo, hi = cc.barrier_height_m
    kind = "hedge" if rng.random() < cc.hedge_share else ("wall" if rng.random() < 0.6 else "fence")
    height = rng.uniform(lo, hi) if kind != "wall" else rng.uniform(lo, min(hi, 1.6))
    thick = min(rng.uniform(*cc.hedge_thickness_m), iy1 - iy0 - 0.2)
    y = (iy0 + iy1) / 2 + rng.uniform(-0.25, 0.25) * max(0.0, iy1 - iy0 - thick)
    x = bx0_ + 1.5 + rng.uniform(0.0, 2.0)
    while x < bx1_ - 2.0:
        x_end = min(x + rng.uniform(*cc.segment_m), bx1_ - 1.5)
        if kind != "hedge":
            b.fence((x, y), (x_end, y), 2.5, height, rng, wall=kind == "wall")
        else:
            zs = b.h(np.array([x, x_end, (x + x_end) / 2]), np.full(3, y))
            z0, top = float(zs.min()) - 0.1, float(zs.max()) + height
            b.add(box(((x + x_end) / 2, y, (z0 + top) / 2), (x_end - x, thick, top - z0), sk.VEGETATION,
                      LEAVES), "hedge")
            for bx in np.arange(x + 0.4, x_end - 0.3, rng.uniform(0.6, 1.2)):  # an uneven top
                r = rng.uniform(0.2, 0.4)
                b.add(ellipsoid((float(bx), y, top - 0.05), (r, thick / 2, r * 0.6), sk.VEGETATION, LEAVES,
                                rng=rng, bumpiness=0.2, rings=4, segments=6))
        x = x_end + rng.uniform(*cc.gap_m)


def _island_object(b: _Builder, cc, rng: np.random.Generator, ox: float, oy: float, z: float) -> None:
    """A small static object standing at (``ox``, ``oy``) on the island top ``z``: a loose shrub (with
    ``cc.shrub_share``), else a bench (``cc.bench_share``), a row of empty bicycle stands
    (``cc.stand_share``), a small tree with a low sparse crown (``cc.small_tree_share``), a utility
    cabinet, a post (parking meter, bollard, sign post) or a planter."""
    if rng.random() < cc.shrub_share:
        _shrub(b, cc, rng, ox, oy, z)
        return
    furniture = rng.random()
    if furniture < cc.bench_share:
        _bench(b, rng, ox, oy, z)
        return
    if furniture < cc.bench_share + cc.stand_share:
        _bicycle_stands(b, rng, ox, oy, z)
        return
    if furniture < cc.bench_share + cc.stand_share + cc.small_tree_share:
        _small_tree(b, rng, ox, oy, z)
        return
    what = rng.random()
    if what < 0.45:
        sx, sy = rng.uniform(*cc.cabinet_width_m), rng.uniform(0.3, 0.7)
        hz = rng.uniform(*cc.cabinet_height_m)
        b.add(box((ox, oy, z + hz / 2), (sx, sy, hz), sk.OTHER_STRUCTURE, rng.uniform(0.25, 0.6),
                  yaw=float(rng.choice([0.0, np.pi / 2]))), "cabinet")
    elif what < 0.8:
        hz = rng.uniform(*cc.post_height_m)
        b.add(box((ox, oy, z + hz / 2), (0.12, 0.12, hz), sk.POLE, METAL), "post")
        if rng.random() < 0.4:  # a sign or a board, 0.4-1.2 m wide and 0.3-0.8 m tall, on its top
            w, h = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.8)
            b.add(box((ox, oy, z + hz + h / 2), (0.06, w, h), sk.TRAFFIC_SIGN, 0.9,
                      yaw=float(rng.uniform(0, np.pi))))
    else:
        sx, sy = rng.uniform(0.6, 1.5), rng.uniform(0.6, 1.2)
        hz = rng.uniform(0.4, 0.9)
        b.add(box((ox, oy, z + hz / 2), (sx, sy, hz), sk.OTHER_STRUCTURE, CONCRETE), "planter")
        if rng.random() < 0.6:
            b.add(ellipsoid((ox, oy, z + hz + 0.3), (sx / 2, sy / 2, 0.4), sk.VEGETATION, LEAVES, rng=rng,
                            bumpiness=0.25, rings=4, segments=6))


def _along(ox: float, oy: float, yaw: float, u: float, v: float) -> tuple[float, float]:
    """The point ``u`` metres along and ``v`` across the direction ``yaw`` from (``ox``, ``oy``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return ox + u * c - v * s, oy + u * s + v * c


def _bench(b: _Builder, rng: np.random.Generator, ox: float, oy: float, z: float) -> None:
    """A street bench at (``ox``, ``oy``) on ``z``: a seat 1.2-2.2 m long at knee height on two leg
    frames, with a backrest 0.3-0.45 m tall in 60 % of them: an object a pedestrian's size and height
    seen from one side, static (structure)."""
    yaw = float(rng.uniform(0.0, np.pi))
    length, seat_z = rng.uniform(1.2, 2.2), rng.uniform(0.4, 0.48)
    refl = rng.uniform(0.2, 0.55)  # painted wood or metal
    b.add(box((ox, oy, z + seat_z), (length, 0.42, 0.05), sk.OTHER_STRUCTURE, refl, yaw=yaw), "bench")
    for u in (-length / 2 + 0.12, length / 2 - 0.12):
        lx, ly = _along(ox, oy, yaw, u, 0.0)
        b.add(box((lx, ly, z + seat_z / 2), (0.06, 0.4, seat_z), sk.OTHER_STRUCTURE, METAL, yaw=yaw))
    if rng.random() < 0.6:
        back = rng.uniform(0.3, 0.45)
        bx, by = _along(ox, oy, yaw, 0.0, -0.2)
        b.add(box((bx, by, z + seat_z + 0.05 + back / 2), (length, 0.05, back), sk.OTHER_STRUCTURE, refl,
                  yaw=yaw))


def _bicycle_stands(b: _Builder, rng: np.random.Generator, ox: float, oy: float, z: float) -> None:
    """A row of 2-6 empty bicycle stands (inverted U hoops of tube, 0.75-0.9 m tall, 0.5-0.7 m wide,
    0.6-1.0 m apart) at (``ox``, ``oy``) on ``z``: thin upright metal that a parked bicycle's frame
    resembles, static (structure)."""
    yaw = float(rng.uniform(0.0, np.pi))
    n, gap = int(rng.integers(2, 7)), rng.uniform(0.6, 1.0)
    height, width = rng.uniform(0.75, 0.9), rng.uniform(0.5, 0.7)
    for k in range(n):
        u = (k - (n - 1) / 2) * gap
        for v in (-width / 2, width / 2):
            px, py = _along(ox, oy, yaw, u, v)
            b.add(box((px, py, z + height / 2), (0.05, 0.05, height), sk.OTHER_STRUCTURE, METAL, yaw=yaw),
                  "stand")
        px, py = _along(ox, oy, yaw, u, 0.0)
        b.add(box((px, py, z + height), (0.05, width, 0.05), sk.OTHER_STRUCTURE, METAL, yaw=yaw))


def _small_tree(b: _Builder, rng: np.random.Generator, ox: float, oy: float, z: float) -> None:
    """A small tree at (``ox``, ``oy``) on ``z``: a trunk, and a sparse crown from 0.8-1.6 m up to
    2.2-3.5 m of 8-16 small leaf blobs with gaps between them: foliage at a person's height that does
    not reach the ground (vegetation, trunk)."""
    base, top = rng.uniform(0.8, 1.6), rng.uniform(2.2, 3.5)
    radius = rng.uniform(0.6, 1.5)
    b.add(box((ox, oy, z + base / 2 + 0.3), (0.12, 0.12, base + 0.6), sk.TRUNK, BARK), "small_tree")
    for _ in range(int(rng.integers(8, 17))):
        r = rng.uniform(0.15, 0.35)
        a, d = rng.uniform(0.0, 2 * np.pi), radius * np.sqrt(rng.uniform(0.0, 1.0))
        cz = z + rng.uniform(base + r, max(top - r, base + r + 1e-3))
        _leaf_blob(b, rng, (ox + d * np.cos(a), oy + d * np.sin(a), cz), (r, r * rng.uniform(0.7, 1.0), r),
                   "small_tree")


def _leaf_blob(b: _Builder, rng: np.random.Generator, centre: tuple[float, float, float],
               radii: tuple[float, float, float], kind: str) -> None:
    """One bumpy leaf blob of a shrub or a small tree (vegetation, leaves' reflectivity x 0.6-1.2)."""
    b.add(ellipsoid(centre, radii, sk.VEGETATION, LEAVES * rng.uniform(0.6, 1.2), rng=rng, bumpiness=0.3,
                    rings=4, segments=6), kind)


def _shrub(b: _Builder, cc, rng: np.random.Generator, ox: float, oy: float, z: float) -> None:
    """A loose shrub at (``ox``, ``oy``) on ``z``: a clump of 4-9 bumpy leaf blobs with gaps between
    them (beams pass through a real shrub), ``cc.shrub_size_m`` wide, 0.6-1.2 times as high, some
    blobs off the ground."""
    w = rng.uniform(*cc.shrub_size_m)
    h = w * rng.uniform(0.6, 1.2)
    for _ in range(int(rng.integers(4, 10))):
        r = w * rng.uniform(0.15, 0.3)
        cx, cy = ox + rng.uniform(-0.5, 0.5) * (w - r), oy + rng.uniform(-0.5, 0.5) * (w - r)
        cz = z + rng.uniform(r * 0.6, max(h - r * 0.6, r * 0.6 + 1e-3))
        _leaf_blob(b, rng, (cx, cy, cz), (r, r * rng.uniform(0.7, 1.0), r * rng.uniform(0.6, 1.0)), "shrub")
    if rng.random() < 0.5:  # a woody stem
        b.add(box((ox, oy, z + h * 0.3), (0.05, 0.05, h * 0.6), sk.TRUNK, BARK), "shrub")


def _tree_trunks(b: _Builder, trees: list[Tree]) -> None:
    """The trunks, static for every day; the crowns (foliage) are built per day (:func:`day_mesh`)."""
    for t in trees:
        z = float(b.h(t.x, t.y))
        b.add(
            cylinder(
                (t.x, t.y, z + t.trunk_h / 2 - 0.1),
                t.trunk_r,
                t.trunk_h + 0.2 + t.crown_h * 0.3,
                sk.TRUNK,
                BARK,
                sides=7,
            ),
            "tree",
        )


def _day_spots(lay: _Layout, shop: _Shop, rng: np.random.Generator,
               bike_spots: list[tuple[float, float, float]]) -> dict[str, np.ndarray]:
    """Candidate spots (x, y, yaw) for the changeable things of each day: the sidewalk, from the facade
    out: pillars (0-0.5 m), walkers (1.2 m), people standing (2.0 m), changeable things (2.2-2.7 m),
    bushes and bollards (3.6 m); the island ends take things and people too; bicycles at the rack."""
    things, people = [], []
    for k, sx in enumerate(np.arange(shop.x0 + 1.0, shop.x1 - 1.0, 1.3)):
        if (k % 2 == 0) and abs(sx - shop.entrance) > 6.0:
            things.append((sx, lay.facade_y - rng.uniform(2.2, 2.7), rng.uniform(0, 2 * np.pi)))
        elif k % 2 == 1:
            people.append((sx, lay.facade_y - 2.0, rng.uniform(0, 2 * np.pi)))
    for iy0, iy1 in lay.islands_y:
        for bx0_, bx1_ in lay.blocks:
            things.append((bx0_ + 0.8, (iy0 + iy1) / 2, rng.uniform(0, 2 * np.pi)))
            people.append((bx1_ - 0.8, (iy0 + iy1) / 2, rng.uniform(0, 2 * np.pi)))
    return {
        "things": np.asarray(things),
        "people": np.asarray(people),
        "bicycles": np.asarray(bike_spots).reshape(-1, 3),
    }


def _drive_graph(lanes_y: list[float], lay: _Layout) -> tuple[np.ndarray, list[tuple[int, int]], list[int]]:
    """The drive graph: nodes (N, 2) at every lane x cross aisle crossing, the entrance road's gate on
    the street and two nodes each way along the street; its edges; the nodes outside the lot."""
    cross = lay.cross
    nodes: list[tuple[float, float]] = []
    idx: dict[tuple[int, int], int] = {}
    for li, ly in enumerate(lanes_y):
        for ci, cx in enumerate(cross):
            idx[(li, ci)] = len(nodes)
            nodes.append((cx, ly))
    edges = []
    for li in range(len(lanes_y)):
        for ci in range(len(cross) - 1):
            edges.append((idx[(li, ci)], idx[(li, ci + 1)]))
    for ci in range(len(cross)):
        for li in range(len(lanes_y) - 1):
            edges.append((idx[(li, ci)], idx[(li + 1, ci)]))
    ent_ci = cross.index(lay.entrance_x)
    n_gate = len(nodes)
    nodes.append((lay.entrance_x, lay.street_y))
    edges.append((idx[(len(lanes_y) - 1, ent_ci)], n_gate))
    outside = [n_gate]
    for dx in (-1, 1):
        prev = n_gate
        for k in (1, 2):
            nodes.append((lay.entrance_x + dx * 30.0 * k, lay.street_y))
            edges.append((prev, len(nodes) - 1))
            outside.append(len(nodes) - 1)
            prev = len(nodes) - 1
    return np.asarray(nodes, np.float64), edges, outside


def _walk_paths(lay: _Layout, shop: _Shop, wc) -> list[np.ndarray]:
    """Pedestrian paths: from the aisles' edges to the sidewalk along the cross aisles' edges, and
    along the shop on both sides of the entrance (not into it)."""
    lane, facade_y = wc.lane_m, lay.facade_y
    paths = []
    for ay in lay.aisles:
        for cx in lay.cross:
            paths.append(
                np.array([[cx + lane / 2 - 0.5, ay], [cx + lane / 2 - 0.5, facade_y - wc.sidewalk_m - 0.7]])
            )
    for a, b_ in ((shop.x0 + 1.0, shop.entrance - 7.0), (shop.entrance + 7.0, shop.x1 - 1.0)):
        if b_ - a > 5.0:
            paths.append(np.array([[a, facade_y - 1.2], [b_, facade_y - 1.2]]))
    return paths


def _row_walks(lay: _Layout, wc) -> list[np.ndarray]:
    """Street realism only: paths along both edges of every aisle, 0.6 m off the slot rows, block by
    block (where a pedestrian walks to a parked car)."""
    paths = []
    for ay in lay.aisles:
        for bx0_, bx1_ in lay.blocks:
            for side in (-1.0, 1.0):
                y = ay + side * (wc.aisle_m / 2 - 0.6)
                paths.append(np.array([[bx0_ + 0.5, y], [bx1_ - 0.5, y]]))
    return paths


def build_world(seed: int, cfg: Config) -> World:
    """The static world of ``seed`` (``cfg`` is the full Config; uses ``cfg.sim.world``).

    Built in named steps that draw from one random stream in a fixed order (ground relief, layout,
    ground mesh, shop, islands, border, street, day spots), so that a seed always gives the same world.
    """
    wc = cfg.sim.world
    rng = rng_for(seed, 1)
    W, H = wc.size_m
    x0, x1, y0, y1 = -W / 2, W / 2, -H / 2, H / 2
    margin = wc.ground_margin_m
    slope, waves = _ground_relief(wc, rng)
    lay = _layout(wc, rng, (x0, x1, y0, y1))
    world = World(
        seed=seed,
        bounds=(x0, x1, y0, y1),
        ground_extent=(x0 - margin, x1 + margin, y0 - margin, y1 + margin),
        slots=[],
        lanes_y=[lay.front_y, *lay.aisles, lay.perim_y],
        cross_x=lay.cross,
        entrance_x=lay.entrance_x,
        street_y=lay.street_y,
        nodes=np.zeros((0, 2)),
        edges=[],
        outside_nodes=[],
        static=Mesh.empty(),
        ground=Mesh.empty(),
        trees=[],
        bushes=[],
        day_spots={},
        walk_paths=[],
        sidewalk=(x0 - 2.0, x1 + 2.0, lay.facade_y - wc.sidewalk_m, lay.facade_y),
        kerb=wc.kerb_m,
        _slope=slope,
        _waves=waves,
        _drain_y=np.array([*lay.aisles, lay.front_y, lay.perim_y]),
        _drain_depth=wc.drain_depth_m,
    )
    _paint_ground(world, lay, wc)
    _ground_mesh(world, lay, wc, rng)

    b = _Builder(world.height)
    shop = _shop(b, lay, wc, rng)
    pole_h = rng.uniform(7.0, 9.0)
    trees = _islands(b, lay, wc, rng, pole_h)
    world.bushes = _border(b, lay, shop, wc, rng, trees)
    bike_spots = _sidewalk_furniture(b, lay, shop, wc)
    _street(b, lay, wc, rng, trees, pole_h)
    if cfg.sim.street.enabled:  # its own random stream: the rest of the world is the same without it
        _clutter(b, lay, cfg.sim.street, wc.kerb_m, rng_for(seed, 20), trees)
    _tree_trunks(b, trees)
    world.trees = trees
    world.static = concat(b.parts)
    world.footprints = b.footprints
    world.strips = np.asarray(b.strips, np.float64).reshape(-1, 5)

    world.day_spots = _day_spots(lay, shop, rng, bike_spots)
    world.nodes, world.edges, world.outside_nodes = _drive_graph(world.lanes_y, lay)
    world.walk_paths = _walk_paths(lay, shop, wc)
    if cfg.sim.street.enabled:  # people also walk along the slot rows, past the parked cars' ends
        world.walk_paths += _row_walks(lay, wc)
    return world


# ---------------------------------------------------------------------------------------------
# per-day changeable things
# ---------------------------------------------------------------------------------------------


def _bin(x: float, y: float, z: float, yaw: float, rng: np.random.Generator) -> Mesh:
    c = rng.uniform(0.2, 0.6)
    return concat(
        [
            box((x, y, z + 0.5), (0.6, 0.7, 1.0), sk.OTHER_OBJECT, c, yaw=yaw),
            box((x, y, z + 1.04), (0.66, 0.76, 0.08), sk.OTHER_OBJECT, c, yaw=yaw),
        ]
    )


def _trolley(x: float, y: float, z: float, yaw: float) -> Mesh:
    parts = [box((x, y, z + 0.7), (0.9, 0.55, 0.42), sk.OTHER_OBJECT, METAL, yaw=yaw)]
    c, s = np.cos(yaw), np.sin(yaw)
    for u in (-0.35, 0.35):
        for v in (-0.22, 0.22):
            parts.append(
                box(
                    (x + u * c - v * s, y + u * s + v * c, z + 0.25),
                    (0.04, 0.04, 0.5),
                    sk.OTHER_OBJECT,
                    METAL,
                )
            )
    parts.append(box((x - 0.5 * c, y - 0.5 * s, z + 1.0), (0.04, 0.55, 0.04), sk.OTHER_OBJECT, 0.5, yaw=yaw))
    return concat(parts)


def _aframe(x: float, y: float, z: float, yaw: float) -> Mesh:
    return box((x, y, z + 0.5), (0.35, 0.7, 1.0), sk.TRAFFIC_SIGN, 0.85, yaw=yaw)


def day_mesh(world: World, day, seed: int) -> Mesh:
    """What changes by day in the static world: foliage volume (each crown and bush keeps its shape,
    scaled by ``day.foliage_scale``), bins, trolleys and A-frame signs at other places."""
    rng = rng_for(seed, 2, day.day)
    parts = []
    for k, t in enumerate(world.trees):
        z = float(world.height(t.x, t.y))
        r = t.crown_r * day.foliage_scale
        hz = t.crown_h * day.foliage_scale
        parts.append(
            ellipsoid(
                (t.x, t.y, z + t.trunk_h + hz / 2 - 0.2),
                (r, r, hz / 2),
                sk.VEGETATION,
                LEAVES,
                rng=rng_for(seed, 10, k),
                bumpiness=0.18,
                rings=6,
                segments=10,
            )
        )
    for k, (bx, by, br, bh) in enumerate(world.bushes):
        z = float(world.height(bx, by))
        s = day.foliage_scale
        parts.append(
            ellipsoid(
                (bx, by, z + bh * s / 2),
                (br * s, br * s * 0.8, bh * s / 2),
                sk.VEGETATION,
                LEAVES,
                rng=rng_for(seed, 11, k),
                bumpiness=0.2,
                rings=5,
                segments=8,
            )
        )
    spots = world.day_spots["things"]
    n = min(len(spots), day.bins + day.trolleys + day.signs)
    pick = rng.choice(len(spots), size=n, replace=False)
    for k, i in enumerate(pick):
        x, y, yaw = spots[i]
        z = world.walk_z(x, y)
        if k < day.bins:
            parts.append(_bin(x, y, z, yaw, rng))
        elif k < day.bins + day.trolleys:
            parts.append(_trolley(x, y, z, yaw))
        else:
            parts.append(_aframe(x, y, z, yaw))
    return concat(parts)
