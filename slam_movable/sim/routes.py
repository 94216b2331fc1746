"""Routes on the drive graph: walks with turns, smoothed corners, speed profiles with stops, and the
continuous pose of the ego sensor (and of every mover) as a function of time.

A :class:`Path` maps time (s, from the sequence start) to a planar position, heading (rad, about z,
x east = 0) and speed; :func:`sensor_poses` lifts it to 6-DoF sensor poses on the ground model
(roll/pitch follow the slope, z = ground + mount height).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

DS = 0.25  # m, resampling step of paths


@dataclass
class Path:
    """Time-parametrised planar path: samples ``t`` (s), arc length ``s`` (m), positions ``xy`` over
    the arc-length grid ``grid_s`` with heading ``heading`` (unwrapped, rad)."""

    t: np.ndarray
    s: np.ndarray
    grid_s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (N, 2) and heading (N,) at times ``t`` (clamped to the path's span)."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        s = np.interp(t, self.t, self.s)
        x = np.interp(s, self.grid_s, self.xy[:, 0])
        y = np.interp(s, self.grid_s, self.xy[:, 1])
        h = np.interp(s, self.grid_s, self.heading)
        return np.column_stack([x, y]), h

    def speed(self, t: np.ndarray) -> np.ndarray:
        dt = 0.05
        s1 = np.interp(np.asarray(t) + dt, self.t, self.s)
        s0 = np.interp(np.asarray(t) - dt, self.t, self.s)
        return (s1 - s0) / (2 * dt)


def _graph(nodes: np.ndarray, edges: list[tuple[int, int]]) -> tuple[list[list[int]], csr_matrix]:
    adj: list[list[int]] = [[] for _ in range(len(nodes))]
    rows, cols, w = [], [], []
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
        d = float(np.hypot(*(nodes[a] - nodes[b])))
        rows += [a, b]
        cols += [b, a]
        w += [d, d]
    return adj, csr_matrix((w, (rows, cols)), shape=(len(nodes), len(nodes)))


def shortest_path(nodes: np.ndarray, edges: list[tuple[int, int]], a: int, b: int) -> list[int]:
    _, mat = _graph(nodes, edges)
    _, preds = dijkstra(mat, indices=np.array([a]), return_predecessors=True)
    pred = preds[0]
    out = [b]
    while out[-1] != a and pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def random_walk(
    nodes: np.ndarray,
    edges: list[tuple[int, int]],
    start: int,
    length_m: float,
    rng: np.random.Generator,
    allowed: np.ndarray | None = None,
    prefix: list[int] | None = None,
) -> list[int]:
    """Node sequence from ``start`` (or continuing ``prefix``) without immediate U-turns, at least
    ``length_m`` long; ``allowed`` (N,) bool restricts the nodes it may enter."""
    adj, _ = _graph(nodes, edges)
    walk = list(prefix) if prefix else [start]
    total = sum(float(np.hypot(*(nodes[a] - nodes[b]))) for a, b in itertools.pairwise(walk))
    while total < length_m:
        cur = walk[-1]
        prev = walk[-2] if len(walk) > 1 else None
        options = [n for n in adj[cur] if n != prev and (allowed is None or allowed[n])]
        if not options:
            options = [n for n in adj[cur] if allowed is None or allowed[n]] or adj[cur]
        nxt = int(rng.choice(options))
        total += float(np.hypot(*(nodes[cur] - nodes[nxt])))
        walk.append(nxt)
    return walk


def smooth_polyline(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Polyline with corners replaced by circular arcs of ``radius``, resampled every DS metres.
    Returns the points (M, 2) and for each input vertex the arc length where the path passes it."""
    pts = np.asarray(points, np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        a, b, c = pts[i - 1], pts[i], pts[i + 1]
        u, v = b - a, c - b
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        u, v = u / lu, v / lv
        cosang = float(np.clip(u @ v, -1, 1))
        turn = np.arccos(cosang)
        if turn < 1e-3:
            out.append(b)
            continue
        if turn > np.pi - 1e-3:  # U-turn: a tight loop
            out.append(b)
            continue
        d = min(radius * np.tan(turn / 2), 0.45 * lu, 0.45 * lv)
        r = d / np.tan(turn / 2)
        p0, p1 = b - u * d, b + v * d
        normal = np.array([-u[1], u[0]]) * np.sign(u[0] * v[1] - u[1] * v[0])
        centre = p0 + normal * r
        a0 = np.arctan2(*(p0 - centre)[::-1])
        a1 = np.arctan2(*(p1 - centre)[::-1])
        da = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
        k = max(2, int(abs(da) * r / DS))
        ang = a0 + da * np.linspace(0, 1, k)
        out.extend(centre + r * np.column_stack([np.cos(ang), np.sin(ang)]))
    out.append(pts[-1])
    poly = np.asarray(out)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    grid = np.arange(0, s[-1], DS)
    xy = np.column_stack([np.interp(grid, s, poly[:, 0]), np.interp(grid, s, poly[:, 1])])
    # arc length at each input vertex: nearest resampled point
    at_vertex = np.array([grid[np.argmin(np.linalg.norm(xy - p, axis=1))] for p in pts])
    return xy, at_vertex


def make_path(
    points: np.ndarray,
    rng: np.random.Generator,
    speed: tuple[float, float],
    radius: float,
    lateral_accel: float,
    accel: float,
    decel: float,
    keep_right: float = 0.0,
    stop_probability: float = 0.0,
    stop_s: tuple[float, float] = (1.0, 3.0),
    start_speed: float | None = 0.0,
) -> Path:
    """Path through ``points`` (corners rounded), offset ``keep_right`` to the right, with a speed
    profile: a cruise speed per leg in ``speed``, slower in turns, stops at some vertices."""
    xy, s_vertex = smooth_polyline(points, radius)
    heading = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    if keep_right:
        xy = xy + keep_right * np.column_stack([np.sin(heading), -np.cos(heading)])
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        s_new = np.concatenate([[0], np.cumsum(seg)])
        s_vertex = np.interp(s_vertex, np.arange(len(xy)) * DS, s_new)
        grid = np.arange(0, s_new[-1], DS)
        xy = np.column_stack([np.interp(grid, s_new, xy[:, 0]), np.interp(grid, s_new, xy[:, 1])])
        heading = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    n = len(xy)
    grid_s = np.arange(n) * DS
    # curvature-limited speed
    kappa = np.abs(np.gradient(heading, DS))
    kappa = np.convolve(kappa, np.ones(5) / 5, mode="same")
    vlim = np.sqrt(lateral_accel / np.maximum(kappa, 1e-6))
    legs = np.searchsorted(s_vertex, grid_s, side="right")
    cruise = rng.uniform(*speed, size=len(s_vertex) + 1)
    vlim = np.minimum(vlim, cruise[legs])
    vlim = np.maximum(vlim, min(speed[0], 1.5))
    dwell = np.zeros(n)
    for sv in s_vertex[1:-1]:
        if rng.random() < stop_probability:
            i = int(np.clip(round(sv / DS) - int(4.0 / DS), 1, n - 2))  # stop a few metres before
            vlim[i] = 0.0
            dwell[i] = rng.uniform(*stop_s)
    v = vlim.copy()
    if start_speed is not None:
        v[0] = min(v[0], start_speed)
    for i in range(1, n):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * accel * DS))
    for i in range(n - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel * DS))
    vm = np.maximum((v[:-1] + v[1:]) / 2, 0.05)
    dt = DS / vm
    t_grid = np.concatenate([[0.0], np.cumsum(dt)])
    # insert dwell times: duplicate the stop sample
    stops = np.nonzero(dwell > 0)[0]
    t_list, s_list = [], []
    offset = 0.0
    last = 0
    for stop in stops:
        t_list.append(t_grid[last : stop + 1] + offset)
        s_list.append(grid_s[last : stop + 1])
        offset += dwell[stop]
        last = int(stop)
    t_list.append(t_grid[last:] + offset)
    s_list.append(grid_s[last:])
    t = np.concatenate(t_list)
    s = np.concatenate(s_list)
    # strictly increasing times for np.interp
    t = t + np.arange(len(t)) * 1e-9
    return Path(t, s, grid_s, xy, heading)


def rotation_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    R = np.empty((len(yaw), 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def sensor_poses(path: Path, t: np.ndarray, height_fn, mount_height: float, attitude_fn=None) -> np.ndarray:
    """(N, 4, 4) T_world_sensor at times ``t``: on the ground (z = mean ground height under the wheels
    + mount height), heading along the path, roll and pitch from ``attitude_fn`` (default
    ``height_fn``) over the wheelbase and track."""
    attitude_fn = attitude_fn or height_fn
    xy, yaw = path.at(t)
    fx, fy = np.cos(yaw), np.sin(yaw)
    half, track = 1.35, 0.8
    wheels = [(half, track), (half, -track), (-half, track), (-half, -track)]
    z = sum(height_fn(xy[:, 0] + a * fx - b * fy, xy[:, 1] + a * fy + b * fx) for a, b in wheels) / 4
    hf = attitude_fn(xy[:, 0] + half * fx, xy[:, 1] + half * fy)
    hb = attitude_fn(xy[:, 0] - half * fx, xy[:, 1] - half * fy)
    hl = attitude_fn(xy[:, 0] - track * fy, xy[:, 1] + track * fx)
    hr = attitude_fn(xy[:, 0] + track * fy, xy[:, 1] - track * fx)
    pitch = -np.arctan2(hf - hb, 2 * half)
    roll = np.arctan2(hl - hr, 2 * track)
    z = z + mount_height
    T = np.tile(np.eye(4), (len(yaw), 1, 1))
    T[:, :3, :3] = rotation_rpy(roll, pitch, yaw)
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = xy[:, 0], xy[:, 1], z
    return T
