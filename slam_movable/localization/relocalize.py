"""Initial pose (GPS + rotation sweep + ICP) and continuous re-localization (ICP at the predicted
pose) against a prior map, paper Sec. III-B. Poses are T_world_sensor (map ENU frame, metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable.config import Config
from slam_movable.mapping.prior_map import PriorMap, Submap
from slam_movable.registration.icp import register
from slam_movable.types import make_pose


@dataclass
class Match:
    """One registration against the map: ``T`` = T_world_sensor found, ``accepted`` by the paper's
    fitness threshold, with the map keyframe nearest to it (the other end of the map-match factor)."""

    T: np.ndarray
    fitness: float
    overlap: float
    accepted: bool
    map_letter: str
    map_idx: int
    map_pose: np.ndarray
    rotation_deg: float = 0.0  # initial pose: the winning T_Rot
    time_ms: float = 0.0
    kind: str = "reloc"  # "initial" (rotation sweep) or "reloc" (continuous)


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))


def crop_range(xyz: np.ndarray, max_range_m: float) -> np.ndarray:
    """Points (N, 3) of the sensor frame within ``max_range_m`` metres (x/y) of the sensor."""
    xyz = np.asarray(xyz)
    return xyz[np.hypot(xyz[:, 0], xyz[:, 1]) <= max_range_m]


class Relocalizer:
    """``initial(source, gps_xyz)`` and ``match(source, T_pred)`` against ``prior_map``."""

    def __init__(self, cfg: Config, prior_map: PriorMap):
        self.cfg = cfg.localization
        self.paper = cfg.paper.localization
        self.map = prior_map
        self._submap: Submap | None = None

    @property
    def submap(self) -> Submap | None:
        """The submap of the latest registration (None before the first)."""
        return self._submap

    def _target(self, xy: np.ndarray, radius: float) -> Submap:
        sm = self._submap
        moved = np.inf if sm is None else float(np.hypot(*(sm.center - xy[:2])))
        if sm is None or sm.radius != radius or moved > self.cfg.reloc.submap_rebuild_m:
            sm = self.map.submap(xy, radius, self.cfg.icp)
            self._submap = sm
        return sm

    def _finish(self, T: np.ndarray, fitness: float, overlap: float, threshold: float, rot: float,
                ms: float, kind: str) -> Match:
        letter, kf, _ = self.map.nearest_keyframe(T[:2, 3])
        ok = bool(np.isfinite(fitness) and fitness < threshold and overlap >= self.cfg.fitness.min_overlap)
        return Match(T, fitness, overlap, ok, letter, kf.idx, kf.pose, rot, ms, kind)

    def initial(self, source: np.ndarray, gps_xyz: np.ndarray, threshold: float | None = None
                ) -> Match | None:
        """Paper's initial pose: submap around the GPS position, ICP over rotations of the current
        features in steps of ``init_rotation_step_deg``; the best fitness is accepted below
        ``init_fitness_max`` (or ``threshold``). T_init = T_GPS * T_ICP * T_Rot (the ICP runs in the
        GPS-centred frame; the height of T_GPS is the nearest map keyframe's, consumer GPS altitude being
        poor)."""
        src = crop_range(source, self.cfg.fitness.source_range_m)
        _, kf, dist = self.map.nearest_keyframe(gps_xyz)
        if dist > self.cfg.initial.submap_radius_m:
            return None
        T_gps = make_pose(t=[gps_xyz[0], gps_xyz[1], kf.pose[2, 3]])
        sm = self._target(np.asarray(gps_xyz, dtype=np.float64), self.cfg.initial.submap_radius_m)
        ini, fr = self.cfg.initial, self.cfg.fitness
        best: tuple[float, float, np.ndarray, float] | None = None
        ms = 0.0
        steps = round(360.0 / self.paper.init_rotation_step_deg)
        for k in range(steps):
            deg = k * self.paper.init_rotation_step_deg
            T0 = T_gps @ rot_z(deg)  # = T_GPS * T_Rot; ICP refines the middle factor T_ICP
            coarse = register(src, sm.target, T0, fr.max_range_m, ini.coarse_max_correspondence_m,
                              ini.coarse_iterations, ini.coarse_downsample_m)
            fine = register(src, sm.target, coarse.T, fr.max_range_m)
            ms += coarse.time_ms + fine.time_ms
            if fine.overlap < fr.min_overlap:
                continue
            if best is None or fine.fitness < best[0]:
                best = (fine.fitness, fine.overlap, fine.T, deg)
        if best is None:
            return Match(T_gps, float("inf"), 0.0, False, "", -1, T_gps, 0.0, ms, "initial")
        thr = self.paper.init_fitness_max if threshold is None else threshold
        return self._finish(best[2], best[0], best[1], thr, best[3], ms, "initial")

    def recover(self, source: np.ndarray, T_pred: np.ndarray) -> Match:
        """Re-localization after the track was lost: the initial pose's wide coarse pass, but from the
        predicted pose (no rotation sweep), accepted below ``reloc_fitness_max``."""
        src = crop_range(source, self.cfg.fitness.source_range_m)
        sm = self._target(T_pred[:3, 3], self.cfg.reloc.submap_radius_m)
        ini, fr = self.cfg.initial, self.cfg.fitness
        coarse = register(src, sm.target, T_pred, fr.max_range_m, ini.coarse_max_correspondence_m,
                          ini.coarse_iterations, ini.coarse_downsample_m)
        fine = register(src, sm.target, coarse.T, fr.max_range_m)
        return self._finish(fine.T, fine.fitness, fine.overlap, self.paper.reloc_fitness_max, 0.0,
                            coarse.time_ms + fine.time_ms, "recover")

    def match(self, source: np.ndarray, T_pred: np.ndarray) -> Match:
        """Continuous re-localization: ICP from the predicted pose T_c, T_reloc = T_ICP * T_c, accepted
        below ``reloc_fitness_max``. A fit worse than ``reloc.refine_above`` is retried from headings
        ``reloc.refine_yaw_deg`` about the prediction and the best fitness kept."""
        src = crop_range(source, self.cfg.fitness.source_range_m)
        rc = self.cfg.reloc
        sm = self._target(T_pred[:3, 3], rc.submap_radius_m)
        res = register(src, sm.target, T_pred, self.cfg.fitness.max_range_m)
        ms = res.time_ms
        if res.fitness > rc.refine_above:  # a doubtful fit: the heading may be off (a sharp turn)
            for deg in rc.refine_yaw_deg:
                alt = register(src, sm.target, T_pred @ rot_z(deg), self.cfg.fitness.max_range_m)
                ms += alt.time_ms
                if alt.fitness < res.fitness and alt.overlap >= self.cfg.fitness.min_overlap:
                    res = alt
        return self._finish(res.T, res.fitness, res.overlap, self.paper.reloc_fitness_max, 0.0, ms, "reloc")


class GpsDeadReckoning:
    """Pose before the initial map match: odometry anchored to GPS (paper: "until then the pose comes
    from GPS"). The odometry track is fitted (yaw + translation, x/y) to the GPS fixes seen so far once
    they span ``min_span_m``; before that the newest fix plus the odometry travelled since."""

    def __init__(self, min_span_m: float = 5.0):
        self.min_span_m = min_span_m
        self._odo: list[np.ndarray] = []
        self._gps: list[np.ndarray] = []
        self._fit: np.ndarray | None = None

    def add_fix(self, T_odo: np.ndarray, gps_xyz: np.ndarray) -> None:
        self._odo.append(np.asarray(T_odo[:3, 3], dtype=np.float64).copy())
        self._gps.append(np.asarray(gps_xyz, dtype=np.float64).copy())
        g = np.asarray(self._gps)
        if np.ptp(g[:, 0]) ** 2 + np.ptp(g[:, 1]) ** 2 >= self.min_span_m ** 2:
            self._fit = self._kabsch2d(np.asarray(self._odo), g)

    @staticmethod
    def _kabsch2d(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        ms, md = src.mean(axis=0), dst.mean(axis=0)
        H = (src[:, :2] - ms[:2]).T @ (dst[:, :2] - md[:2])
        yaw = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
        T = rot_z(np.degrees(yaw))
        T[:3, 3] = md - T[:3, :3] @ ms
        return T

    @property
    def aligned(self) -> bool:
        """True once the odometry track is fitted to the GPS track (heading known)."""
        return self._fit is not None

    def pose(self, T_odo: np.ndarray) -> np.ndarray:
        """T_world_sensor estimate for the odometry pose ``T_odo`` (odometry frame)."""
        if self._fit is not None:
            return self._fit @ T_odo
        if self._gps:
            T = np.asarray(T_odo, dtype=np.float64).copy()
            T[:3, 3] = self._gps[-1] + (T_odo[:3, 3] - self._odo[-1])
            return T
        return np.asarray(T_odo, dtype=np.float64).copy()
