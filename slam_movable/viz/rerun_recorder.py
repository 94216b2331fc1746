"""A Rerun recording of a run (``--rerun FILE.rrd``, ``--rerun-spawn``): what the loop saw and did, frame
by frame, in the map's ENU frame (x east, y north, z up, metres), on the timeline ``frame`` (the
dataset's frame index). Open a file with ``rerun FILE.rrd``.

Entity paths (``world/<scope>/...`` and ``plots/<scope>/...`` under a :meth:`scope`):

==============================  =============================================================
``world``                       the ENU frame (view coordinates right-handed, z up)
``world/map``                   the map cloud, once (voxelled, ``viz.map_voxel_m``)
``world/submap``                the submap the matcher registers against, when it changes
``world/vehicle``               the online pose (a transform: the scan below is in the sensor frame)
``world/vehicle/scan/kept``     the scan's kept points (every ``viz.scan_stride``-th), grey
``world/vehicle/scan/removed``  the points the movable filter removed, red
``world/trajectory/online``     the online trajectory so far (what the system knew at each frame)
``world/trajectory/groundtruth`` the ground truth (DGPS) so far
``world/trajectory/final``      the final (smoothed) trajectory, at the last frame
``world/gps/fix``               the frame's GPS fix: an ellipsoid of ``viz.gps_sigmas`` std devs
``world/gps/track``             every GPS fix so far
``world/matches/accepted``      positions of the accepted map matches so far, green
``world/matches/rejected``      positions of the rejected ones, red
``world/matches/current``       this frame's match: its pose, a line to the map keyframe, the fitness
``plots/fitness/accepted``      fitness (m^2) of each accepted match (scalars)
``plots/fitness/rejected``      fitness of each rejected match
``plots/timing_ms/<stage>``     milliseconds of each stage in the frame (filter, features, ...)
``plots/error_m/online``        online position error vs ground truth (m)
==============================  =============================================================
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from slam_movable.registration.icp import voxel_downsample
from slam_movable.viz.recorder import Recorder

log = logging.getLogger("slam_movable.viz.rerun")

GREY, RED, GREEN, BLUE, ORANGE, PURPLE = ((170, 170, 170), (230, 40, 40), (40, 200, 60), (40, 110, 240),
                                          (250, 150, 20), (160, 80, 220))
MAP_COLOUR = (110, 120, 140)

#: every entity a localization run records (relative to ``world`` / ``plots``), for docs and tests
ENTITIES = ("map", "submap", "vehicle", "vehicle/scan/kept", "vehicle/scan/removed", "trajectory/online",
            "trajectory/groundtruth", "trajectory/final", "gps/fix", "gps/track", "matches/accepted",
            "matches/rejected", "matches/current")
PLOTS = ("fitness/accepted", "fitness/rejected", "timing_ms", "error_m/online")


def gps_ellipsoid(cov: np.ndarray, sigmas: float) -> tuple[np.ndarray, rr.Quaternion] | None:
    """Half-axes (m) and orientation of the ``sigmas``-sigma ellipsoid of a 3x3 covariance; None when
    it is not a finite covariance."""
    cov = np.asarray(cov, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(cov)):
        return None
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    from scipy.spatial.transform import Rotation

    return sigmas * np.sqrt(np.clip(w, 0.0, None)), rr.Quaternion(xyzw=Rotation.from_matrix(V).as_quat())


class RerunRecorder(Recorder):
    """Writes the recording to ``path`` (as ``path.part`` until :meth:`close`) and/or streams it to a
    viewer it spawns (``spawn``)."""

    enabled = True

    def __init__(self, cfg: Any, path: Path | None, spawn: bool = False, name: str = "slam-movable"):
        self.viz = cfg.viz
        self.path = None if path is None else Path(path)
        self.part = None if self.path is None else self.path.with_name(self.path.name + ".part")
        self.rec = rr.RecordingStream("slam-movable", make_default=False)
        self.rec.set_log_time_enabled(False)  # the frame timeline only: deterministic, smaller
        self.rec.set_log_tick_enabled(False)
        sinks: list[Any] = []
        if spawn:
            self.rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        if self.part is not None:
            self.part.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.part)))
        self.rec.set_sinks(*sinks)
        self.rec.send_recording_name(name)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._scope = ""
        self.hook_s = 0.0  # time spent in the loop's hooks (what the loop waits for; tools/bench_rerun.py)
        self._removed: dict[int, np.ndarray] = {}
        self._lock = threading.Lock()
        self._reset()

    # ------------------------------------------------------------------ paths and state
    def _reset(self) -> None:
        self._online: list[np.ndarray] = []
        self._gt: list[np.ndarray] = []
        self._gps: list[np.ndarray] = []
        self._accepted: list[np.ndarray] = []
        self._rejected: list[np.ndarray] = []
        self._submap = None
        self._clock: dict[str, float] = {}
        self._last_index: int | None = None

    def _w(self, name: str) -> str:
        return f"world/{self._scope}/{name}" if self._scope else f"world/{name}"

    def _p(self, name: str) -> str:
        return f"plots/{self._scope}/{name}" if self._scope else f"plots/{name}"

    def scope(self, name: str) -> None:
        self._scope = name.strip("/")
        self._reset()

    # ------------------------------------------------------------------ hooks
    def attach(self, front_end: Any, prior_map: Any = None, dataset: Any = None) -> None:
        t0 = time.perf_counter()
        self._attach(front_end, prior_map)
        self.hook_s += time.perf_counter() - t0

    def _attach(self, front_end: Any, prior_map: Any) -> None:
        self._reset()
        if front_end is not None and not getattr(front_end.movable_filter, "_records_removed", False):
            front_end.movable_filter = _RemovedPoints(front_end.movable_filter, self)
        if prior_map is not None and len(prior_map.cloud):
            cloud = voxel_downsample(prior_map.cloud, self.viz.map_voxel_m).astype(np.float32)
            self.rec.log(self._w("map"), rr.Points3D(cloud, colors=MAP_COLOUR, radii=self.viz.point_radius_m),
                         static=True)

    def _keep_removed(self, index: int, removed: np.ndarray) -> None:  # the filter's thread
        with self._lock:
            self._removed[index] = removed

    def pose(self, index: int, stamp: float, T_world_sensor: np.ndarray, *, frame: Any = None,
             static: Any = None, gt: np.ndarray | None = None, gps: tuple | None = None,
             clock: Any = None) -> None:
        rec, viz = self.rec, self.viz
        rec.set_time("frame", sequence=int(index))
        self._last_index = int(index)
        T = np.asarray(T_world_sensor, dtype=np.float64)
        rec.log(self._w("vehicle"), rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        if static is not None:
            kept = np.asarray(static.xyz[:: max(viz.scan_stride, 1)], dtype=np.float32)
            rec.log(self._w("vehicle/scan/kept"), rr.Points3D(kept, colors=GREY, radii=viz.point_radius_m))
        with self._lock:
            removed = self._removed.pop(int(index), None)
        if removed is not None:
            rec.log(self._w("vehicle/scan/removed"),
                    rr.Points3D(removed, colors=RED, radii=1.5 * viz.point_radius_m))
        self._online.append(T[:3, 3].copy())
        rec.log(self._w("trajectory/online"), rr.LineStrips3D([np.asarray(self._online)], colors=BLUE))
        if gt is not None:
            self._gt.append(np.asarray(gt)[:3, 3].copy())
            rec.log(self._w("trajectory/groundtruth"), rr.LineStrips3D([np.asarray(self._gt)], colors=GREEN))
            rec.log(self._p("error_m/online"), rr.Scalars(float(np.linalg.norm(T[:3, 3] - self._gt[-1]))))
        if gps is not None:
            self._gps_fix(*gps)
        if clock is not None:
            for stage, ms in clock.ms.items():
                d = ms - self._clock.get(stage, 0.0)
                self._clock[stage] = ms
                rec.log(self._p(f"timing_ms/{stage}"), rr.Scalars(d))

    def _gps_fix(self, xyz: np.ndarray, cov: np.ndarray) -> None:
        xyz = np.asarray(xyz, dtype=np.float64)
        self._gps.append(xyz.copy())
        self.rec.log(self._w("gps/track"), rr.Points3D(np.asarray(self._gps), colors=ORANGE, radii=0.15))
        ell = gps_ellipsoid(cov, self.viz.gps_sigmas)
        if ell is not None:
            self.rec.log(self._w("gps/fix"), rr.Ellipsoids3D(centers=[xyz], half_sizes=[ell[0]],
                                                             quaternions=[ell[1]], colors=ORANGE))

    def localized(self, step: Any, record: Any, localizer: Any, clock: Any) -> None:
        t0 = time.perf_counter()
        self._localized(step, record, localizer, clock)
        self.hook_s += time.perf_counter() - t0

    def _localized(self, step: Any, record: Any, localizer: Any, clock: Any) -> None:
        f = step.frame
        self.pose(f.index, f.stamp, record.online, frame=f, static=step.static, gt=record.gt, gps=step.gps,
                  clock=clock)
        m = step.match
        if m is not None:
            self._match(m, bool(step.accepted))
        sm = getattr(localizer.relocalizer, "submap", None)
        if sm is not None and sm is not self._submap:
            self._submap = sm
            pts = voxel_downsample(sm.target.points, self.viz.submap_voxel_m).astype(np.float32)
            self.rec.log(self._w("submap"), rr.Points3D(pts, colors=PURPLE, radii=self.viz.point_radius_m))

    def _match(self, m: Any, accepted: bool) -> None:
        rec = self.rec
        p = np.asarray(m.T, dtype=np.float64)[:3, 3]
        fitness = float(m.fitness)
        (self._accepted if accepted else self._rejected).append(p.copy())
        what = "accepted" if accepted else "rejected"
        pts = self._accepted if accepted else self._rejected
        rec.log(self._w(f"matches/{what}"), rr.Points3D(np.asarray(pts), colors=GREEN if accepted else RED,
                                                        radii=0.25))
        label = f"{m.kind} fitness {fitness:.3f} {what}"
        colour = GREEN if accepted else RED
        rec.log(self._w("matches/current"), rr.Points3D([p], colors=colour, radii=0.4, labels=[label]))
        if getattr(m, "map_idx", -1) >= 0:
            rec.log(self._w("matches/current/link"),
                    rr.LineStrips3D([[p, np.asarray(m.map_pose)[:3, 3]]], colors=colour))
        if np.isfinite(fitness):
            rec.log(self._p(f"fitness/{what}"), rr.Scalars(fitness))

    def finished(self, result: Any) -> None:
        if self._last_index is None or not len(result.final):
            return
        self.rec.set_time("frame", sequence=self._last_index)
        self.rec.log(self._w("trajectory/final"),
                     rr.LineStrips3D([result.final.positions.astype(np.float64)], colors=ORANGE))

    def close(self, ok: bool = True) -> None:
        t0 = time.perf_counter()
        self.rec.flush()
        self.rec.disconnect()
        self.hook_s += time.perf_counter() - t0
        if self.part is None or self.path is None or not self.part.exists():
            return
        if ok:
            os.replace(self.part, self.path)
        else:
            log.warning("%s: the run failed; the recording up to the failure is kept in %s",
                        self.path, self.part)


class _RemovedPoints:
    """The front end's movable filter, passing on each frame's removed points to the recorder."""

    _records_removed = True

    def __init__(self, inner: Any, recorder: RerunRecorder):
        self.inner, self.recorder = inner, recorder

    def __call__(self, frame: Any) -> Any:
        res = self.inner(frame)
        if res.removed.any():
            self.recorder._keep_removed(frame.index, np.ascontiguousarray(frame.xyz[res.removed],
                                                                          dtype=np.float32))
        else:
            self.recorder._keep_removed(frame.index, np.zeros((0, 3), np.float32))
        return res

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)
