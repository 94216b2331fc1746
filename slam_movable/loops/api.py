"""The public streaming interface: a robot's own loop, a ROS 2 node or a notebook hands scans over
one at a time and gets a pose back (docs/api.md)::

    from slam_movable import Localizer
    with Localizer.open("map.db", config="my.yaml") as loc:
        est = loc.step(points, stamp, gps=None)   # N x 4 float32 (x, y, z, reflectivity), seconds
        est.pose, est.covariance, est.status, est.match

The same stages as the command line run underneath (the paper's filter, features, odometry and map
matching in :class:`~slam_movable.loops.localization.LocalizationRun`), one frame at a time: no
read-ahead, no child processes. :class:`Odometry` is the odometry alone; :class:`MapBuilder` adds a
map session from streamed scans.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from slam_movable.config import Config, load_config
from slam_movable.errors import DataError, MapStoreError
from slam_movable.geodesy import LocalENU
from slam_movable.loops.frontend import FrontEnd
from slam_movable.loops.localization import GpsEnu, LocalizationResult, LocalizationRun
from slam_movable.loops.mapping import MapSession
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import Frame, GpsFix

#: a GPS fix as the API takes it: geodetic (converted with the map's ``origin``), or already in the
#: map's ENU frame as (position m (3,), covariance m^2 (3, 3))
Gps = GpsFix | GpsEnu


@dataclass(frozen=True)
class Estimate:
    """What :meth:`Localizer.step` returns for one scan."""

    stamp: float
    #: 4x4 T_world_sensor in the map's ENU frame; NaN before any GPS fix or map pose
    pose: np.ndarray
    #: 6x6 over (rx, ry, rz, tx, ty, tz) in rad^2 / m^2: the graph's marginal on the map, the GPS
    #: covariance in position (rotation 1e4) off it
    covariance: np.ndarray
    #: the localizer's state: ``initializing``, ``tracking``, ``lost`` or ``suspended``
    status: str
    #: fitness (m^2) of this scan's map match when the graph took one, else None
    match: float | None
    #: the movable filter left nothing of the scan (the pose repeats the previous one)
    skipped: bool = False

    @property
    def localized(self) -> bool:
        """The pose comes from the map (``tracking`` or ``lost``)."""
        return self.status in ("tracking", "lost")


def _config(config: Config | str | Path | None) -> Config:
    return config if isinstance(config, Config) else load_config(config)


class _Scans:
    """Streamed scans as :class:`Frame` objects, checked and numbered."""

    def __init__(self) -> None:
        self.n = 0

    def frame(self, points: np.ndarray, stamp: float, gps: Gps | None, times: np.ndarray | None,
              rings: np.ndarray | None, gt_pose: np.ndarray | None = None) -> tuple[Frame, GpsEnu | None]:
        i, self.n = self.n, self.n + 1
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] not in (3, 4):
            raise DataError(f"scan {i} (t={stamp}): points must be N x 4 (x, y, z, reflectivity) or N x 3, "
                            f"got shape {pts.shape}")
        if not np.isfinite(stamp):
            raise DataError(f"scan {i}: its stamp is {stamp}, not a time")
        if pts.shape[1] == 3:
            pts = np.hstack([pts, np.zeros((len(pts), 1), np.float32)])
        keep = np.all(np.isfinite(pts[:, :3]), axis=1)  # NaN points (no return) are dropped
        if not keep.all():
            pts = pts[keep]
            times = None if times is None else np.asarray(times)[keep]
            rings = None if rings is None else np.asarray(rings)[keep]
        enu = None
        if gps is not None and not isinstance(gps, GpsFix):
            enu = (np.asarray(gps[0], dtype=np.float64).reshape(3), np.asarray(gps[1], dtype=np.float64))
            gps = None
        return Frame(i, float(stamp), pts, times=times, rings=rings, gps=gps, gt_pose=gt_pose,
                     source=f"scan {i}"), enu


class Localizer:
    """Localize streamed scans in a map (paper Sec. III-B with our iSAM2 graph): :meth:`step` each scan,
    :meth:`close` (or leave the ``with`` block) at the end; :attr:`result` then holds the whole run
    (online and smoothed trajectories, per-frame records, the match log), as ``slam-movable localize``
    computes it."""

    def __init__(self, prior_map: PriorMap, cfg: Config, filter_mode: str = "learned",
                 origin: LocalENU | None = None, reloc: bool = True):
        self.cfg = cfg
        fe = FrontEnd.build(cfg, filter_mode, reads_ahead=False)  # step(): the filter runs inline
        self._run = LocalizationRun(cfg, prior_map, fe, origin, reloc=reloc)
        self._scans = _Scans()
        self.result: LocalizationResult | None = None

    @classmethod
    def open(cls, map_path: str | Path, config: Config | str | Path | None = None,
             filter_mode: str = "learned", origin: LocalENU | None = None,
             sessions: list[str] | None = None) -> Localizer:
        """The map file ``map_path`` (``slam-movable build-map``), read once and closed. ``config``: a
        Config or a YAML file overriding the defaults; ``filter_mode``: learned, oracle or none;
        ``origin``: the georeference of the map's world frame, for geodetic :class:`GpsFix` fixes."""
        cfg = _config(config)
        with MapStore(map_path) as store:
            prior = PriorMap.for_localization(store, cfg, sessions)
        return cls(prior, cfg, filter_mode, origin)

    @property
    def status(self) -> str:
        """The state now: ``initializing``, ``tracking``, ``lost`` or ``suspended``."""
        return self._run.loc.state.value

    def step(self, points: np.ndarray, stamp: float, gps: Gps | None = None, *,
             times: np.ndarray | None = None, rings: np.ndarray | None = None) -> Estimate:
        """One scan: ``points`` N x 4 float32 (x, y, z, reflectivity) in the sensor frame, ``stamp`` in
        seconds, ``gps`` an optional fix; ``times`` (per point, seconds from ``stamp``) and ``rings``
        (laser index, 0 = topmost) when the driver gives them."""
        if self.result is not None:
            raise DataError("Localizer.step after close(): open a new Localizer")
        frame, enu = self._scans.frame(points, stamp, gps, times, rings)
        done = self._run.step(frame, enu)
        rec, loc = self._run.records[-1], self._run.loc
        fitness = float(done.match.fitness) if done is not None and done.match is not None and done.accepted \
            else None
        return Estimate(rec.stamp, rec.online.copy(), loc.covariance(), loc.state.value, fitness,
                        skipped=rec.skipped)

    def close(self) -> LocalizationResult:
        """End the run: the final (smoothed) trajectory and the rest, also kept in :attr:`result`."""
        if self.result is None:
            self.result = self._run.finish()
        return self.result

    def __enter__(self) -> Localizer:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class Odometry:
    """The odometry alone over streamed scans (the movable filter, LeGO-LOAM features, scan-to-scan
    odometry): :meth:`step` returns T_odo, the pose in the first scan's sensor frame."""

    def __init__(self, config: Config | str | Path | None = None, filter_mode: str = "none"):
        self.cfg = _config(config)
        self.fe = FrontEnd.build(self.cfg, filter_mode, reads_ahead=False)
        self._scans = _Scans()

    def step(self, points: np.ndarray, stamp: float, *, times: np.ndarray | None = None,
             rings: np.ndarray | None = None) -> np.ndarray:
        """One scan (as for :meth:`Localizer.step`); returns the 4x4 pose (an emptied scan keeps the last)."""
        frame, _ = self._scans.frame(points, stamp, None, times, rings)
        static = self.fe.movable_filter(frame).static
        if len(static):
            self.fe.odometry.register(self.fe.extractor(self.fe.odometry.deskew(static)))
        return self.fe.odometry.pose.copy()


class MapBuilder:
    """A map session from streamed scans: :meth:`add` each scan (with its DGPS / ground-truth pose for
    a GT-Map as the paper builds it, or GPS fixes for our odometry + GPS graph), then :meth:`close`
    writes the session into ``map_path`` in one transaction (nothing is written before)."""

    def __init__(self, map_path: str | Path, session: str, config: Config | str | Path | None = None,
                 filter_mode: str = "learned", posed: bool = True, origin: LocalENU | None = None):
        self.cfg = _config(config)
        self.path, self.session = Path(map_path), session
        fe = FrontEnd.build(self.cfg, filter_mode, reads_ahead=False)  # add(): the filter runs inline
        self._map = MapSession(self.cfg, fe, "dgps" if posed else "graph", origin)
        self._scans = _Scans()
        self.letter: str | None = None

    def add(self, points: np.ndarray, stamp: float, pose: np.ndarray | None = None, gps: Gps | None = None,
            *, times: np.ndarray | None = None, rings: np.ndarray | None = None) -> bool:
        """One scan with its pose (T_world_sensor 4x4; required when ``posed``) and optional GPS fix;
        True when it became a keyframe."""
        if self.letter is not None:
            raise MapStoreError(f"{self.path}: session '{self.session}' is written already")
        if self._map.source == "dgps" and pose is None:
            raise DataError(f"scan {self._scans.n} (t={stamp}): a posed MapBuilder needs each scan's pose")
        gt = None if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4)
        frame, enu = self._scans.frame(points, stamp, gps, times, rings, gt)
        return self._map.add(frame, self._map.fe.movable_filter(frame).static, enu)

    def close(self) -> str:
        """Write the session (the map file is created if needed); returns its letter."""
        if self.letter is None:
            if not self._map.keyframes:
                raise DataError(f"{self.path}: session '{self.session}' has no keyframe "
                                f"({self._map.frames} scans added); nothing written")
            with MapStore(self.path, create=True) as store:
                self.letter = self._map.write(store, self.session, "stream")
        return self.letter
