"""A tiny analytic scene cast with the configured laser table: ground plane, oriented boxes (cars,
walls) and vertical cylinders (poles, people). For tests and examples of the segmentation stage -- the
benchmark data come from :mod:`slam_movable.sim`.

Everything is in the sensor frame, metres; the ground is ``z = -mount_height``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable import labels as sk
from slam_movable.types import Box3D, Frame


@dataclass(frozen=True)
class ToyBox:
    center: tuple[float, float, float]
    size: tuple[float, float, float]  # length (along yaw), width, height
    yaw: float
    label: int
    reflectivity: float = 0.4


@dataclass(frozen=True)
class ToyCylinder:
    center_xy: tuple[float, float]
    radius: float
    z_range: tuple[float, float]
    label: int
    reflectivity: float = 0.3


def _hit_box(origin_dirs: np.ndarray, box: ToyBox) -> np.ndarray:
    """Ray parameter t (range, unit directions from the origin) of the first hit, inf on a miss."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    ctr = np.asarray(box.center)
    o = -ctr  # the sensor sits at the origin
    ol = np.array([c * o[0] + s * o[1], -s * o[0] + c * o[1], o[2]])
    d = origin_dirs
    dl = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    half = np.asarray(box.size) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - ol) / dl
        t2 = (half - ol) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    t = np.where(tmin > 0, tmin, tmax)
    return np.where(hit, t, np.inf)


def _hit_cylinder(d: np.ndarray, cyl: ToyCylinder) -> np.ndarray:
    cx, cy = cyl.center_xy
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = -2.0 * (d[:, 0] * cx + d[:, 1] * cy)
    cc = cx * cx + cy * cy - cyl.radius ** 2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    z = t * d[:, 2]
    ok = (disc >= 0) & (t > 0) & (z >= cyl.z_range[0]) & (z <= cyl.z_range[1])
    return np.where(ok, t, np.inf)


def toy_frame(elevations_deg: np.ndarray, columns: int, mount_height: float, boxes: list[ToyBox],
              cylinders: list[ToyCylinder] | None = None, max_range: float = 80.0, index: int = 0,
              noise_m: float = 0.0, seed: int = 0, column_phase: float = 0.5) -> Frame:
    """Cast every (laser, column) ray and return the returns as a Frame with rings, labels and the
    movable objects' 3D boxes (movable = box/cylinder label in MOVABLE_CLASSES). Column k's ray points
    at 180 - (k + ``column_phase``) * 360 / ``columns`` deg (0: as the simulator casts them)."""
    cylinders = cylinders or []
    elev = np.radians(np.asarray(elevations_deg, dtype=np.float64))
    az = np.radians(180.0 - (np.arange(columns) + column_phase) * 360.0 / columns)
    E, A = np.meshgrid(elev, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    rings = np.repeat(np.arange(len(elev), dtype=np.int16), columns)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, -mount_height / d[:, 2], np.inf)
    ts = [t_ground] + [_hit_box(d, b) for b in boxes] + [_hit_cylinder(d, c) for c in cylinders]
    labels_of = [sk.ROAD] + [b.label for b in boxes] + [c.label for c in cylinders]
    refl_of = [0.2] + [b.reflectivity for b in boxes] + [c.reflectivity for c in cylinders]
    T = np.stack(ts, axis=1)
    which = np.argmin(T, axis=1)
    t = T[np.arange(len(T)), which]
    keep = np.isfinite(t) & (t < max_range) & (t > 1.0)
    if noise_m > 0:
        t = t + np.random.default_rng(seed).normal(0.0, noise_m, len(t))
    xyz = d[keep] * t[keep, None]
    lab = np.asarray(labels_of, dtype=np.uint32)[which[keep]]
    refl = np.asarray(refl_of, dtype=np.float32)[which[keep]]
    pts = np.column_stack([xyz, refl]).astype(np.float32)
    movable_boxes = [Box3D(np.asarray(b.center), np.asarray(b.size), b.yaw, b.label)
                     for b in boxes if b.label in sk.MOVABLE_CLASSES]
    for c in cylinders:
        if c.label in sk.MOVABLE_CLASSES:
            zc = 0.5 * (c.z_range[0] + c.z_range[1])
            movable_boxes.append(Box3D(np.array([*c.center_xy, zc]), np.array([2 * c.radius, 2 * c.radius,
                                       c.z_range[1] - c.z_range[0]]), 0.0, c.label))
    return Frame(index, 0.1 * index, pts, rings=rings[keep], labels=lab, boxes=movable_boxes, source="toy")


def toy_parking_frame(elevations_deg: np.ndarray, columns: int, mount_height: float, seed: int = 0,
                      n_cars: int = 4, index: int = 0) -> Frame:
    """A random small scene: a wall, two poles, ``n_cars`` cars and a person around the sensor."""
    rng = np.random.default_rng(seed)
    z0 = -mount_height
    boxes = [ToyBox((float(rng.uniform(14, 20)), 0.0, z0 + 2.5), (0.4, 30.0, 5.0), 0.0, sk.BUILDING, 0.6)]
    for _ in range(n_cars):
        r = rng.uniform(5, 12)
        a = rng.uniform(-np.pi, np.pi)
        boxes.append(ToyBox((float(r * np.cos(a)), float(r * np.sin(a)), z0 + 0.75), (4.3, 1.8, 1.5),
                            float(rng.uniform(-np.pi, np.pi)), sk.CAR, float(rng.uniform(0.3, 0.9))))
    pole = (z0, z0 + 6.0)
    cyl = [ToyCylinder((float(rng.uniform(-8, -4)), float(rng.uniform(-6, 6))), 0.12, pole, sk.POLE),
           ToyCylinder((float(rng.uniform(4, 8)), float(rng.uniform(-9, -7))), 0.12, pole, sk.POLE),
           ToyCylinder((float(rng.uniform(-6, 6)), float(rng.uniform(8, 10))), 0.25, (z0, z0 + 1.75),
                       sk.PERSON, 0.5)]
    return toy_frame(elevations_deg, columns, mount_height, boxes, cyl, index=index, seed=seed)
