"""Triangle meshes with per-triangle semantic class, instance id and reflectivity, and the primitives
the world and the vehicles are built from. Coordinates are metres in whatever frame the caller uses
(object frame: x forward, y left, z up, origin on the ground under the centre)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """Vertices (V, 3) float64, triangles (T, 3) int64, and per-triangle ``sem`` (uint16 SemanticKITTI
    class), ``inst`` (uint32 track id, 0 for static things) and ``refl`` (float32 base reflectivity)."""

    vertices: np.ndarray
    triangles: np.ndarray
    sem: np.ndarray
    inst: np.ndarray
    refl: np.ndarray

    @staticmethod
    def empty() -> Mesh:
        return Mesh(
            np.zeros((0, 3)),
            np.zeros((0, 3), np.int64),
            np.zeros(0, np.uint16),
            np.zeros(0, np.uint32),
            np.zeros(0, np.float32),
        )

    @staticmethod
    def of(vertices: np.ndarray, triangles: np.ndarray, sem: int, refl: float, inst: int = 0) -> Mesh:
        n = len(triangles)
        return Mesh(
            np.asarray(vertices, np.float64),
            np.asarray(triangles, np.int64),
            np.full(n, sem, np.uint16),
            np.full(n, inst, np.uint32),
            np.full(n, refl, np.float32),
        )

    def __len__(self) -> int:
        return len(self.triangles)

    def transformed(self, R: np.ndarray | None = None, t: np.ndarray | None = None) -> Mesh:
        v = self.vertices if R is None else self.vertices @ np.asarray(R).T
        if t is not None:
            v = v + np.asarray(t)
        return Mesh(v, self.triangles, self.sem, self.inst, self.refl)

    def placed(self, x: float, y: float, z: float, yaw: float) -> Mesh:
        return self.transformed(rot_z(yaw), np.array([x, y, z]))

    def with_inst(self, inst: int) -> Mesh:
        return Mesh(self.vertices, self.triangles, self.sem, np.full(len(self), inst, np.uint32), self.refl)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


def concat(meshes: list[Mesh]) -> Mesh:
    meshes = [m for m in meshes if len(m)]
    if not meshes:
        return Mesh.empty()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]),
        np.concatenate([m.sem for m in meshes]),
        np.concatenate([m.inst for m in meshes]),
        np.concatenate([m.refl for m in meshes]),
    )


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


_BOX_T = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ]
)


def box(
    center: tuple[float, float, float],
    size: tuple[float, float, float],
    sem: int,
    refl: float,
    yaw: float = 0.0,
    inst: int = 0,
) -> Mesh:
    """Axis-aligned box (rotated by ``yaw`` about its centre)."""
    h = np.asarray(size, np.float64) / 2.0
    corners = (
        np.array(
            [
                [-1, -1, -1],
                [1, -1, -1],
                [1, 1, -1],
                [-1, 1, -1],
                [-1, -1, 1],
                [1, -1, 1],
                [1, 1, 1],
                [-1, 1, 1],
            ],
            np.float64,
        )
        * h
    )
    v = corners @ rot_z(yaw).T + np.asarray(center, np.float64)
    return Mesh.of(v, _BOX_T, sem, refl, inst)


def cylinder(
    center: tuple[float, float, float],
    radius: float,
    height: float,
    sem: int,
    refl: float,
    sides: int = 8,
    axis: str = "z",
    inst: int = 0,
) -> Mesh:
    """Closed prism with ``sides`` sides around ``axis`` ("x", "y" or "z") through ``center``."""
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    bottom = np.column_stack([ring, np.full(sides, -height / 2)])
    top = np.column_stack([ring, np.full(sides, height / 2)])
    v = np.vstack([bottom, top, [[0, 0, -height / 2], [0, 0, height / 2]]])
    i = np.arange(sides)
    j = (i + 1) % sides
    tris = np.concatenate(
        [
            np.stack([i, j, sides + j], 1),
            np.stack([i, sides + j, sides + i], 1),
            np.stack([np.full(sides, 2 * sides), j, i], 1),
            np.stack([np.full(sides, 2 * sides + 1), sides + i, sides + j], 1),
        ]
    )
    if axis == "x":
        v = v @ rot_y(np.pi / 2).T
    elif axis == "y":
        v = v @ rot_x(np.pi / 2).T
    return Mesh.of(v + np.asarray(center, np.float64), tris, sem, refl, inst)


def ellipsoid(
    center: tuple[float, float, float],
    radii: tuple[float, float, float],
    sem: int,
    refl: float,
    rng: np.random.Generator | None = None,
    bumpiness: float = 0.0,
    rings: int = 6,
    segments: int = 10,
    inst: int = 0,
) -> Mesh:
    """UV ellipsoid; ``bumpiness`` > 0 perturbs the radius per vertex (foliage)."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    unit = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    unit = np.vstack([unit, [[0, 0, 1], [0, 0, -1]]])
    scale = np.ones(len(unit))
    if rng is not None and bumpiness > 0:
        scale = 1.0 + bumpiness * rng.uniform(-1, 1, len(unit))
    v = unit * scale[:, None] * np.asarray(radii, np.float64) + np.asarray(center, np.float64)
    tris = []
    n_r = rings - 1
    for r in range(n_r - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            tris += [[a, b, d], [a, d, c]]
    top, bot = n_r * segments, n_r * segments + 1
    for s in range(segments):
        tris.append([top, (s + 1) % segments, s])
        base = (n_r - 1) * segments
        tris.append([bot, base + s, base + (s + 1) % segments])
    return Mesh.of(v, np.asarray(tris), sem, refl, inst)


def extrude_profile(
    xs: np.ndarray,
    top: np.ndarray,
    bottom: np.ndarray,
    width: float,
    sem: int,
    refl: float,
    y0: float = 0.0,
    inst: int = 0,
) -> Mesh:
    """Closed solid from an x-monotone side profile (z between ``bottom(x)`` and ``top(x)``), extruded
    over y in [y0 - width/2, y0 + width/2]."""
    xs, top, bottom = (np.asarray(a, np.float64) for a in (xs, top, bottom))
    k = len(xs)
    left = np.concatenate(
        [
            np.column_stack([xs, np.full(k, y0 + width / 2), bottom]),
            np.column_stack([xs, np.full(k, y0 + width / 2), top]),
        ]
    )
    right = left.copy()
    right[:, 1] = y0 - width / 2
    v = np.vstack([left, right])  # left: bottom 0..k-1, top k..2k-1; right: + 2k
    i = np.arange(k - 1)
    L_b, L_t, R_b, R_t = i, k + i, 2 * k + i, 3 * k + i
    tris = np.concatenate(
        [
            np.stack([L_b, L_b + 1, L_t + 1], 1),
            np.stack([L_b, L_t + 1, L_t], 1),  # left side
            np.stack([R_b, R_t + 1, R_b + 1], 1),
            np.stack([R_b, R_t, R_t + 1], 1),  # right side
            np.stack([L_t, L_t + 1, R_t + 1], 1),
            np.stack([L_t, R_t + 1, R_t], 1),  # top
            np.stack([L_b, R_b + 1, L_b + 1], 1),
            np.stack([L_b, R_b, R_b + 1], 1),  # bottom
            [
                [0, k, 3 * k],
                [0, 3 * k, 2 * k],  # rear cap
                [k - 1, 3 * k - 1, 4 * k - 1],
                [k - 1, 4 * k - 1, 2 * k - 1],
            ],  # front cap
        ]
    )
    return Mesh.of(v, tris, sem, refl, inst)


def grid(xs: np.ndarray, ys: np.ndarray, z: np.ndarray, sem: int, refl: float) -> Mesh:
    """Height field over the grid ``xs`` x ``ys`` with heights ``z`` (len(ys), len(xs))."""
    X, Y = np.meshgrid(xs, ys)
    v = np.column_stack([X.ravel(), Y.ravel(), np.asarray(z).ravel()])
    nx, ny = len(xs), len(ys)
    ci, cj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    a = (cj * nx + ci).ravel()
    tris = np.concatenate([np.stack([a, a + 1, a + nx + 1], 1), np.stack([a, a + nx + 1, a + nx], 1)])
    return Mesh.of(v, tris, sem, refl)
