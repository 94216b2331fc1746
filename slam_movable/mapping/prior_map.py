"""A map loaded for localization: keyframe poses of the chosen sessions and their feature clouds
merged into one voxelled world-frame cloud, cropped into submaps around a position."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from slam_movable.errors import MapStoreError
from slam_movable.mapping.ground import GroundBand, GroundGrid, ground_candidates
from slam_movable.mapping.store import Keyframe, MapStore
from slam_movable.registration.icp import Target, voxel_downsample
from slam_movable.types import transform_points

if TYPE_CHECKING:
    from slam_movable.config import Config
    from slam_movable.localization.config import IcpParams


@dataclass
class Submap:
    """A registration target around ``center`` (x, y world metres) of radius ``radius`` metres."""

    center: np.ndarray
    radius: float
    target: Target


class PriorMap:
    """Map sessions ``sessions`` (names; None = all) of ``store``, world frame, ``kinds`` clouds; with
    ``ground_cell_m`` also the map's ground height grid (:mod:`slam_movable.mapping.ground`) from the
    keyframes' ``static`` clouds (``ground`` is None for a map stored without them)."""

    def __init__(self, store: MapStore, sessions: list[str] | None = None,
                 kinds: tuple[str, ...] = ("edge", "surface"), voxel_m: float = 0.2,
                 ground_cell_m: float | None = None, ground_band: GroundBand | None = None,
                 ground_quantile: float = 0.0, ground_nearest_m: float = np.inf):
        infos = store.sessions() if sessions is None else [store.session(n) for n in sessions]
        if not infos:
            raise MapStoreError(f"{store.path}: the map holds no session to localize in")
        self.path = store.path
        self.letters = {s.id: s.letter for s in infos}
        self.sessions = infos
        self.keyframes: list[Keyframe] = []
        #: place-recognition descriptors stored in the map (keyframe position -> array), and the
        #: keyframes' own clouds (sensor frame) to compute those an older map lacks
        self.stored_descriptors: dict[int, np.ndarray] = {}
        self.local_clouds: list[np.ndarray] = []
        chunks, ground, ground_from = [], [], []
        want = tuple(kinds) + (("static",) if ground_cell_m and "static" not in kinds else ())
        for s in infos:
            kfs = store.keyframes(s.id)
            clouds = store.clouds([k.id for k in kfs], want)
            desc = store.descriptors([k.id for k in kfs], "scancontext")
            for k in kfs:
                pts = [c for kind, c in clouds[k.id].items() if kind in kinds and len(c)]
                static = clouds[k.id].get("static")
                if ground_cell_m and static is not None and len(static):
                    g = transform_points(k.pose, ground_candidates(static, ground_band))
                    ground.append(g)
                    ground_from.append(np.broadcast_to(k.pose[:2, 3], (len(g), 2)))
                local = np.vstack(pts).astype(np.float64) if pts else np.zeros((0, 3))
                if k.id in desc:
                    self.stored_descriptors[len(self.local_clouds)] = desc[k.id]
                self.local_clouds.append(local.astype(np.float32))
                if pts:
                    chunks.append(transform_points(k.pose, local))
            self.keyframes.extend(kfs)
        if not self.keyframes:
            raise MapStoreError(f"{store.path}: the map's sessions hold no keyframe")
        self.cloud = voxel_downsample(np.vstack(chunks), voxel_m) if chunks else np.zeros((0, 3))
        self.positions = np.array([k.pose[:3, 3] for k in self.keyframes])
        self._kf_tree = cKDTree(self.positions[:, :2])
        self._cloud_tree = cKDTree(self.cloud[:, :2]) if len(self.cloud) else None
        self.ground = (GroundGrid(np.vstack(ground), ground_cell_m, np.vstack(ground_from), ground_quantile,
                                  ground_nearest_m) if ground_cell_m and ground else None)

    @classmethod
    def for_localization(cls, store: MapStore, cfg: Config, sessions: list[str] | None = None,
                         ) -> PriorMap:
        """The map as localization uses it: ``localization.map_voxel_m``, and the ground grid of
        ``graph.height.ground_cell_m``."""
        h = cfg.graph.height
        band = GroundBand(cfg.sensor.mount_height_m, h.ground_range_m, h.ground_band_m, h.ground_band_slope)
        return cls(store, sessions, voxel_m=cfg.localization.map_voxel_m,
                   ground_cell_m=h.ground_cell_m if h.use else None, ground_band=band,
                   ground_quantile=h.ground_quantile, ground_nearest_m=h.ground_nearest_m)

    def __len__(self) -> int:
        return len(self.keyframes)

    def nearest_keyframe(self, xy: np.ndarray) -> tuple[str, Keyframe, float]:
        """(session letter, keyframe, x/y distance m) of the map keyframe nearest to ``xy``."""
        d, i = self._kf_tree.query(np.asarray(xy, dtype=np.float64)[:2])
        k = self.keyframes[int(i)]
        return self.letters[k.session_id], k, float(d)

    def distance_to_map(self, xy: np.ndarray) -> np.ndarray:
        """x/y distance (m) from each point (N, 2) to the nearest map keyframe."""
        return np.asarray(self._kf_tree.query(np.asarray(xy, dtype=np.float64).reshape(-1, 2)[:, :2])[0])

    def height_at(self, xy: np.ndarray, k: int = 3) -> tuple[float, float]:
        """(z, distance): inverse-distance mean z (m) of the ``k`` map keyframes nearest to ``xy`` and the
        x/y distance (m) to the nearest one."""
        k = min(k, len(self.keyframes))
        d, i = self._kf_tree.query(np.asarray(xy, dtype=np.float64)[:2], k=k)
        d, i = np.atleast_1d(d), np.atleast_1d(i)
        w = 1.0 / np.maximum(d, 0.1)
        return float((self.positions[i, 2] * w).sum() / w.sum()), float(d[0])

    def submap(self, center_xy: np.ndarray, radius: float, params: IcpParams) -> Submap:
        c = np.asarray(center_xy, dtype=np.float64)[:2]
        idx = [] if self._cloud_tree is None else self._cloud_tree.query_ball_point(c, radius)
        return Submap(c.copy(), radius, Target(self.cloud[np.sort(np.asarray(idx, dtype=np.int64))], params))
