"""HDL-64E S3 raycaster on Open3D's ``RaycastingScene``.

The laser table is ``cfg.sensor.elevations_deg`` (row 0 = top); ``cfg.sensor.columns`` firings per turn,
the head turning clockwise (seen from above) from the rear (azimuth 180 deg) at ``cfg.sensor.rate_hz``.
Column ``c`` fires at ``c / columns * period`` after the frame stamp from the sensor pose *at that time*
(ego motion during the sweep); each point is written in the sensor frame at its own firing time, as
a real driver does (not de-skewed). Returns are dropped outside [min_range, max_range], at random
(``cfg.sim.lidar.dropout``) and more often for dark far targets; ranges get Gaussian noise
(``cfg.sensor.range_noise_m``); reflectivity = material x incidence factor + noise, in [0, 1].

The static world and the parked cars of one constellation are one scene built once; movers are cast
in a small second scene, only with the rays of the columns that can see them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable import labels as sk
from slam_movable.sim.mesh import Mesh

_MOVING_LUT = np.arange(1 << 16, dtype=np.uint32)
for _c, _m in sk.MOVING_OF.items():
    _MOVING_LUT[_c] = _m
_MOVING_LUT[sk.BICYCLE] = sk.MOVING_BICYCLIST


def _tensor(a: np.ndarray):
    import open3d as o3d

    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(a))


class StaticScene:
    """Ground + one mesh of everything else that does not move during a sequence."""

    def __init__(
        self, ground: Mesh, objects: Mesh, ground_code_fn, ground_sem: np.ndarray, ground_refl: np.ndarray
    ) -> None:
        import open3d as o3d

        self.scene = o3d.t.geometry.RaycastingScene()
        self.ground_id = self.scene.add_triangles(
            _tensor(ground.vertices.astype(np.float32)), _tensor(ground.triangles.astype(np.uint32))
        )
        self.objects_id = self.scene.add_triangles(
            _tensor(objects.vertices.astype(np.float32)), _tensor(objects.triangles.astype(np.uint32))
        )
        self.objects = objects
        self.ground_code_fn = ground_code_fn
        self.ground_sem = ground_sem
        self.ground_refl = ground_refl


@dataclass
class Mover:
    """A moving object at one instant: its mesh in world coordinates (labels already moving-*)."""

    mesh: Mesh
    center: np.ndarray  # (2,) xy of the bounding circle
    radius: float


@dataclass
class Scan:
    """One sweep: points in the sensor frame at each point's firing time."""

    points: np.ndarray  # (N, 4) float32 x, y, z, reflectivity
    labels: np.ndarray  # (N,) uint32
    times: np.ndarray  # (N,) float32 s after the stamp
    rings: np.ndarray  # (N,) uint8, 0 = top
    world: np.ndarray  # (N, 3) float64 noise-free hit points in the world frame (for checks)


class Lidar:
    """Ray table and casting for ``cfg.sensor`` with the effects of ``cfg.sim.lidar``."""

    def __init__(self, sensor_cfg, lidar_cfg, kitti_cfg=None, foliage_depth_m: float = 0.0) -> None:
        self.s = sensor_cfg
        self.c = lidar_cfg
        self.kitti = kitti_cfg  # profile "kitti": calibrated reflectivity (None: the default simulator)
        #: mean extra range (exponential) of returns from vegetation (street realism; 0: a hard surface,
        #: and no draw, so the default simulator is unchanged)
        self.foliage_depth_m = float(foliage_depth_m)
        el = np.radians(np.asarray(sensor_cfg.elevations_deg, np.float64))
        self.rows = len(el)
        self.cols = int(sensor_cfg.columns)
        az = np.pi - 2 * np.pi * np.arange(self.cols) / self.cols  # clockwise from the rear
        self.azimuth = az
        E, A = np.meshgrid(el, az)  # (cols, rows)
        self.dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1)  # (C, R, 3)
        self.col_times = np.arange(self.cols) / self.cols * sensor_cfg.period_s
        self.ray_rings = np.tile(np.arange(self.rows, dtype=np.uint8), self.cols)
        self.ray_times = np.repeat(self.col_times, self.rows).astype(np.float32)
        self._dirs_flat = self.dirs.reshape(-1, 3).astype(np.float32)
        self.dirs32 = self.dirs.astype(np.float32)

    def scan(
        self,
        static: StaticScene,
        poses: np.ndarray,
        movers: list[Mover],
        rng: np.random.Generator,
        keep_world: bool = False,
    ) -> Scan:
        """Cast one sweep; ``poses`` (cols, 4, 4) T_world_sensor at each column's firing time."""
        C, R = self.cols, self.rows
        Rw = poses[:, :3, :3].astype(np.float32)
        rays: np.ndarray = np.empty((C, R, 6), np.float32)
        rays[:, :, :3] = poses[:, None, :3, 3]
        np.matmul(self.dirs32, Rw.transpose(0, 2, 1), out=rays[:, :, 3:])
        rays = rays.reshape(-1, 6)
        res = static.scene.cast_rays(_tensor(rays))
        t = res["t_hit"].numpy()
        geom = res["geometry_ids"].numpy()
        prim = res["primitive_ids"].numpy()
        normal = res["primitive_normals"].numpy()
        hit = np.isfinite(t)
        is_obj = geom == static.objects_id
        is_ground = geom == static.ground_id
        p = prim[is_obj]
        sem = np.zeros(C * R, np.uint16)
        inst = np.zeros(C * R, np.uint32)
        refl = np.zeros(C * R, np.float32)
        sem[is_obj] = static.objects.sem[p]
        inst[is_obj] = static.objects.inst[p]
        refl[is_obj] = static.objects.refl[p]
        if movers:
            t = t.copy()
            normal = normal.copy()
            self._cast_movers(rays, poses, movers, t, sem, inst, refl, normal, hit, is_ground)
        if is_ground.any():
            gi = np.nonzero(is_ground)[0]
            gx = rays[gi, 0] + rays[gi, 3] * t[gi]
            gy = rays[gi, 1] + rays[gi, 4] * t[gi]
            code = static.ground_code_fn(gx, gy)
            sem[gi] = static.ground_sem[code]
            refl[gi] = static.ground_refl[code]
        valid = hit & (t >= self.s.min_range_m) & (t <= self.s.max_range_m)
        idx = np.nonzero(valid)[0]
        n = len(idx)
        d = rays[idx, 3:]
        nr = normal[idx]
        cosi = np.abs(nr[:, 0] * d[:, 0] + nr[:, 1] * d[:, 1] + nr[:, 2] * d[:, 2])
        floor = np.float32(self.c.incidence_floor)
        ref = refl[idx] * (floor + (1 - floor) * cosi)
        ref += rng.standard_normal(n, dtype=np.float32) * np.float32(self.c.reflectivity_noise)
        np.clip(ref, 0.0, 1.0, out=ref)
        tv = t[idx]
        frac = tv / np.float32(self.s.max_range_m)
        p_drop = np.float32(self.c.dropout) + np.float32(self.c.far_dropout) * frac * frac * (1.0 - ref)
        keep = rng.random(n, dtype=np.float32) >= p_drop
        idx, tv, ref = idx[keep], tv[keep], ref[keep]
        if self.foliage_depth_m > 0:
            leaf = np.flatnonzero(sem[idx] == sk.VEGETATION)
            tv[leaf] += rng.exponential(self.foliage_depth_m, len(leaf)).astype(np.float32)
        rn = tv + rng.standard_normal(len(idx), dtype=np.float32) * np.float32(self.s.range_noise_m)
        pts = np.empty((len(idx), 4), np.float32)
        np.multiply(self._dirs_flat[idx], rn[:, None], out=pts[:, :3])
        pts[:, 3] = ref
        if self.kitti is not None:  # after every other draw: the profile changes reflectivity only
            pts[:, 3] = kitti_reflectivity(ref, sem[idx], inst[idx], tv, rng, self.kitti)
        labels = (inst[idx] << 16) | sem[idx]
        world = np.zeros((0, 3))
        if keep_world:
            world = rays[idx, :3].astype(np.float64) + rays[idx, 3:].astype(np.float64) * tv[:, None]
        return Scan(pts, labels, self.ray_times[idx], self.ray_rings[idx], world)

    def _cast_movers(
        self,
        rays: np.ndarray,
        poses: np.ndarray,
        movers: list[Mover],
        t: np.ndarray,
        sem: np.ndarray,
        inst: np.ndarray,
        refl: np.ndarray,
        normal: np.ndarray,
        hit: np.ndarray,
        is_ground: np.ndarray,
    ) -> None:
        import open3d as o3d

        from slam_movable.sim.mesh import concat

        C, R = self.cols, self.rows
        yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
        col_az = yaw + self.azimuth  # world azimuth of each column
        o = poses[:, :2, 3]
        cols = np.zeros(C, bool)
        near = []
        for m in movers:
            d = m.center - o.mean(axis=0)
            dist = float(np.hypot(*d))
            if dist - m.radius > self.s.max_range_m:
                continue
            near.append(m)
            half = np.pi if dist <= m.radius + 0.5 else np.arcsin(min(1.0, (m.radius + 0.3) / dist)) + 0.01
            diff = (col_az - np.arctan2(d[1], d[0]) + np.pi) % (2 * np.pi) - np.pi
            cols |= np.abs(diff) <= half
        if not near or not cols.any():
            return
        mesh = concat([m.mesh for m in near])
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            _tensor(mesh.vertices.astype(np.float32)), _tensor(mesh.triangles.astype(np.uint32))
        )
        ray_idx = (np.nonzero(cols)[0][:, None] * R + np.arange(R)).ravel()
        res = scene.cast_rays(_tensor(rays[ray_idx]))
        tm = res["t_hit"].numpy()
        closer = np.isfinite(tm) & (tm < t[ray_idx])
        sel = ray_idx[closer]
        pm = res["primitive_ids"].numpy()[closer]
        t[sel] = tm[closer]
        sem[sel] = mesh.sem[pm]
        inst[sel] = mesh.inst[pm]
        refl[sel] = mesh.refl[pm]
        normal[sel] = res["primitive_normals"].numpy()[closer]
        hit[sel] = True
        is_ground[sel] = False


#: people and cyclists: cloth, not paint and glass (``cfg.sim.kitti.person_zero_share``)
_PEOPLE = np.array([sk.PERSON, sk.MOVING_PERSON, sk.BICYCLIST, sk.MOVING_BICYCLIST], np.uint16)


def kitti_reflectivity(ref: np.ndarray, sem: np.ndarray, inst: np.ndarray, rng_m: np.ndarray,
                       rng: np.random.Generator, k) -> np.ndarray:
    """Profile "kitti" (``cfg.sim.kitti``): per-group linear maps of the reflectivity and the zero
    returns of the real HDL-64E (more with range, many on vehicles: dark paint and glass)."""
    from slam_movable.sim.world import GROUND_SEM

    out = np.empty_like(ref)
    ground = np.isin(sem, GROUND_SEM)
    movable = sk.is_movable(sem.astype(np.uint32))
    other = ~ground & ~movable
    for mask, (a, b) in ((ground, k.ground_reflectivity), (other, k.static_reflectivity),
                         (movable, k.movable_reflectivity)):
        out[mask] = ref[mask] * np.float32(a) + np.float32(b)
    np.clip(out, 0.0, 1.0, out=out)
    p_zero = np.minimum(k.zero_share_near + (rng_m / k.zero_share_range_m) ** k.zero_share_exponent,
                        k.zero_share_max).astype(np.float32)
    if movable.any():  # one share per object, the same in every frame (a property of its paint)
        h = (inst[movable].astype(np.uint64) * np.uint64(2654435761)) % np.uint64(1 << 32)
        people = np.isin(sem[movable], _PEOPLE)
        lo = np.where(people, k.person_zero_share[0], k.movable_zero_share[0])
        hi = np.where(people, k.person_zero_share[1], k.movable_zero_share[1])
        p_obj = lo + (hi - lo) * h.astype(np.float64) / float(1 << 32)
        p_zero[movable] = 1.0 - (1.0 - p_zero[movable]) * (1.0 - p_obj)
    out[rng.random(len(out), dtype=np.float32) < p_zero] = 0.0
    return out


def moving_label(sem: np.ndarray) -> np.ndarray:
    """moving-* SemanticKITTI code of static movable classes (others unchanged)."""
    return _MOVING_LUT[np.asarray(sem, np.int64)].astype(np.uint16)
