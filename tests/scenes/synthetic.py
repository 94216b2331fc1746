"""Analytic ray-cast scenes for the front-end's tests and benchmarks (no simulator needed).

A scene is a rough ground plane ``z = 0`` (world frame) plus axis-aligned boxes (walls, buildings, car
bodies) and vertical poles. :func:`render` casts the HDL-64E pattern of ``cfg.sensor`` (row 0 = top,
column 0 looking backwards, clockwise) from a sensor that may move during the sweep, and returns a
:class:`~slam_movable.types.Frame` in the sensor frame at the sweep start with per-point times, rings
and the ground-truth pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from slam_movable.config import SensorConfig
from slam_movable.types import Frame


@dataclass
class Box:
    lo: tuple[float, float, float]  # world min corner (m)
    hi: tuple[float, float, float]  # world max corner (m)


@dataclass
class Pole:
    x: float
    y: float
    radius: float
    height: float


@dataclass
class Scene:
    boxes: list[Box] = field(default_factory=list)
    poles: list[Pole] = field(default_factory=list)
    ground_roughness_m: float = 0.02  # amplitude of the smooth ground undulation
    ground: bool = True

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        a = self.ground_roughness_m
        return a * (np.sin(1.7 * x) * np.cos(1.3 * y) + 0.5 * np.sin(0.37 * x + 0.91 * y))


def _hit_ground(o: np.ndarray, d: np.ndarray, scene: Scene) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[:, 2] / d[:, 2]
        for _ in range(2):  # fixed point on z = h(x, y)
            p = o + d * t[:, None]
            t = (scene.ground_height(p[:, 0], p[:, 1]) - o[:, 2]) / d[:, 2]
    return np.where((t > 0) & np.isfinite(t), t, np.inf)


def _hit_box(o: np.ndarray, d: np.ndarray, box: Box) -> np.ndarray:
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def _hit_pole(o: np.ndarray, d: np.ndarray, pole: Pole) -> np.ndarray:
    ox, oy = o[:, 0] - pole.x, o[:, 1] - pole.y
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    c = ox ** 2 + oy ** 2 - pole.radius ** 2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    z = o[:, 2] + d[:, 2] * t
    ok = (disc >= 0) & (t > 0) & (z >= 0) & (z <= pole.height)
    return np.where(ok, t, np.inf)


def render(scene: Scene, sensor: SensorConfig, pose: np.ndarray, velocity: np.ndarray | None = None,
           noise_m: float | None = None, seed: int = 0, stamp: float = 0.0, index: int = 0) -> Frame:
    """Cast one sweep. ``pose`` is T_world_sensor at the sweep start; ``velocity`` (6,) = (rx, ry, rz,
    tx, ty, tz) the body twist per sweep (the sensor at time t is ``pose @ Exp(t / period * velocity)``);
    ``noise_m`` the 1-sigma range noise (default ``sensor.range_noise_m``)."""
    rows, cols = sensor.n_lasers, sensor.columns
    el = np.radians(sensor.elevations_deg)[:, None] * np.ones((1, cols))
    col = np.arange(cols)[None, :] * np.ones((rows, 1))
    az = np.pi - (col + 0.5) * np.radians(sensor.azimuth_step_deg)
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    times = (col / cols * sensor.period_s).reshape(-1)
    ring = np.repeat(np.arange(rows), cols)
    if velocity is None:
        T_t = np.broadcast_to(pose, (len(dirs), 4, 4))
    else:
        s = times / sensor.period_s
        v = np.asarray(velocity, dtype=np.float64)
        R = Rotation.from_rotvec(s[:, None] * v[None, :3]).as_matrix()
        T_rel = np.tile(np.eye(4), (len(s), 1, 1))
        T_rel[:, :3, :3] = R
        T_rel[:, :3, 3] = s[:, None] * v[None, 3:]
        T_t = pose[None] @ T_rel
    o = T_t[:, :3, 3]
    d = np.einsum("nij,nj->ni", T_t[:, :3, :3], dirs)
    t = np.full(len(dirs), np.inf)
    if scene.ground:
        t = np.minimum(t, _hit_ground(o, d, scene))
    for b in scene.boxes:
        t = np.minimum(t, _hit_box(o, d, b))
    for p in scene.poles:
        t = np.minimum(t, _hit_pole(o, d, p))
    rng = np.random.default_rng(seed)
    sigma = sensor.range_noise_m if noise_m is None else noise_m
    t = t + rng.normal(0.0, sigma, len(t)) * np.isfinite(t)
    ok = np.isfinite(t) & (t >= sensor.min_range_m) & (t <= sensor.max_range_m)
    # a LiDAR reports each return in the sensor frame at its firing time: along the ray from there
    local = dirs[ok] * t[ok, None]
    pts = np.column_stack([local, np.full(len(local), 0.5)]).astype(np.float32)
    return Frame(index=index, stamp=stamp, points=pts, times=times[ok].astype(np.float32),
                 rings=ring[ok].astype(np.int16), gt_pose=pose.copy(), source="synthetic")


def parking_lot(seed: int = 0, n_cars: int = 12, n_poles: int = 10, extent_m: float = 40.0) -> Scene:
    """A reproducible scene: buildings around a lot, parked cars (1.5 m boxes), lamp poles."""
    rng = np.random.default_rng(seed)
    e = extent_m
    boxes = [Box((-e, e, 0), (e, e + 2, 8)), Box((-e, -e - 2, 0), (e, -e, 6)),
             Box((e, -e, 0), (e + 2, e, 7)), Box((-e - 2, -e, 0), (-e, 0.3 * e, 9)),
             Box((0.3 * e, 0.4 * e, 0), (0.6 * e, 0.7 * e, 4)),
             Box((-0.7 * e, -0.6 * e, 0), (-0.4 * e, -0.3 * e, 5))]
    for _ in range(n_cars):
        cx, cy = rng.uniform(-0.8 * e, 0.8 * e, 2)
        if abs(cy) < 5:  # keep the driving lane along y = 0 free
            cy += 10 * np.sign(cy + 1e-9)
        ln, wd = (4.5, 1.8) if rng.random() < 0.5 else (1.8, 4.5)
        boxes.append(Box((cx - ln / 2, cy - wd / 2, 0.2), (cx + ln / 2, cy + wd / 2, 1.5)))
    poles = []
    for _ in range(n_poles):
        px, py = rng.uniform(-0.9 * e, 0.9 * e, 2)
        if abs(py) < 4:
            py += 8 * np.sign(py + 1e-9)
        poles.append(Pole(px, py, 0.15, 6.0))
    return Scene(boxes=boxes, poles=poles)
