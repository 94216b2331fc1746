"""Initial pose (GPS + rotation sweep + ICP) and continuous re-localization (ICP at the predicted
pose) against a prior map, paper Sec. III-B. Poses are T_world_sensor (map ENU frame, metres)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from slam_movable.config import Config
from slam_movable.localization.hypotheses import Hypothesis, decide, unique
from slam_movable.mapping.prior_map import PriorMap, Submap
from slam_movable.registration.align import kabsch_yaw, rot_z
from slam_movable.registration.icp import Source, register
from slam_movable.types import make_pose


@dataclass(frozen=True)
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
    kind: str = "reloc"  # "initial" (rotation sweep), "reloc" (continuous), "recover", "reinit"
    #: the ambiguity check / consistency gate: "accepted", "fitness", "gps", "ambiguous", ...
    reason: str = ""
    gps_chi2: float = float("nan")  # squared Mahalanobis distance to the recent GPS fixes
    rival_fitness: float = float("nan")  # fitness of the best distinct rival hypothesis
    hypotheses: int = 0  # distinct hypotheses scored


def crop_range(xyz: np.ndarray, max_range_m: float) -> np.ndarray:
    """Points (N, 3) of the sensor frame within ``max_range_m`` metres (x/y) of the sensor."""
    xyz = np.asarray(xyz)
    return xyz[np.hypot(xyz[:, 0], xyz[:, 1]) <= max_range_m]


class Relocalizer:
    """``initial(source, gps_xyz)`` and ``match(source, T_pred)`` against ``prior_map``."""

    def __init__(self, cfg: Config, prior_map: PriorMap):
        self.cfg = cfg.localization
        self.paper = cfg.paper.localization
        self.hyp = cfg.localization.hypotheses
        self.map = prior_map
        self._submap: Submap | None = None
        #: who runs the registrations (:meth:`initial_hypotheses`, :meth:`recover_hypotheses`,
        #: :meth:`match`): this object, or a :class:`~slam_movable.localization.worker.MatchWorker`
        #: process holding a copy of it (the submap cache lives there, the checks stay here)
        self.registrar: Any = self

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
                ms: float, kind: str, n_source: int | None = None) -> Match:
        letter, kf, _ = self.map.nearest_keyframe(T[:2, 3])
        ok = bool(np.isfinite(fitness) and fitness < threshold and overlap >= self.cfg.fitness.min_overlap)
        m = Match(T, fitness, overlap, ok, letter, kf.idx, kf.pose, rot, ms, kind)
        if n_source is not None and n_source < self.cfg.fitness.min_points:
            m = replace(m, accepted=False, reason="few_points")
        return m

    def initial(self, source: np.ndarray, gps_xyz: np.ndarray | None, threshold: float | None = None,
                gps_chi2: Callable[[np.ndarray], float] | None = None,
                seeds: list[tuple[np.ndarray, str]] | None = None) -> Match | None:
        """Initial pose (paper Sec. III-B) made safe against aliasing: ICP over rotations of the current
        features in steps of ``init_rotation_step_deg`` from the GPS fix and from seeds on rings around
        it (``hypotheses.seed_rings_m``), plus any ``seeds`` (T_world_sensor, source name: place
        recognition, the prediction). Every hypothesis is scored by its fitness and by ``gps_chi2(T)``
        (its consistency with the recent GPS fixes), and the ambiguity check
        (:func:`~slam_movable.localization.hypotheses.decide`) accepts the best only when it is clearly
        better than the best DISTINCT one; the paper's ``init_fitness_max`` (or ``threshold``) stays
        necessary. T_init = T_GPS * T_ICP * T_Rot (the height of T_GPS is the nearest map keyframe's,
        consumer GPS altitude being poor). None when neither a fix near the map nor a seed is given."""
        thr = self.paper.init_fitness_max if threshold is None else threshold
        found = self.registrar.initial_hypotheses(source, gps_xyz, seeds)
        if found is None:
            return None
        hyps, ms, T_fallback = found
        return self._judge(hyps, thr, ms, T_fallback, gps_chi2, "initial")

    def initial_hypotheses(self, source: np.ndarray, gps_xyz: np.ndarray | None,
                           seeds: list[tuple[np.ndarray, str]] | None = None
                           ) -> tuple[list[Hypothesis], float, np.ndarray] | None:
        """The registrations of :meth:`initial` (hypotheses, ICP ms, the first start), before any GPS
        consistency or ambiguity check; None without a start."""
        src = crop_range(source, self.cfg.fitness.source_range_m)
        starts: list[tuple[np.ndarray, str, float, np.ndarray]] = []  # (T0, source, rotation, centre)
        if gps_xyz is not None:
            _, kf, dist = self.map.nearest_keyframe(gps_xyz)
            if dist <= self.cfg.initial.submap_radius_m:
                starts += self._gps_starts(np.asarray(gps_xyz, dtype=np.float64), kf.pose[2, 3])
        for T, name in seeds or []:
            starts.append((np.asarray(T, dtype=np.float64), name, 0.0, np.asarray(T)[:3, 3]))
        if not starts:
            return None
        hyps, ms = self._hypotheses(src, starts)
        return hyps, ms, starts[0][0]

    def _gps_starts(self, gps: np.ndarray, z: float) -> list[tuple[np.ndarray, str, float, np.ndarray]]:
        hp, step = self.hyp, self.paper.init_rotation_step_deg
        centres = []
        for r in hp.seed_rings_m:
            n = 1 if r <= 0 else hp.seeds_per_ring
            for j in range(n):
                a = 2.0 * np.pi * j / n
                centres.append(np.array([gps[0] + r * np.cos(a), gps[1] + r * np.sin(a), z]))
        out = []
        for c in centres:
            T_gps = make_pose(t=c)
            for k in range(round(360.0 / step)):
                out.append((T_gps @ rot_z(k * step), "gps", k * step, gps))  # T_GPS * T_Rot
        return out

    def _hypotheses(self, src: np.ndarray, starts: list) -> tuple[list[Hypothesis], float]:
        """Coarse ICP from every start, the best distinct results refined by the fine pass (against the
        submap of their start: it reaches ``submap_radius_m`` - ``source_range_m`` beyond the seeds)."""
        ini, fr = self.cfg.initial, self.cfg.fitness
        out_m2 = self._outlier_m2
        coarse: list[Hypothesis] = []
        centre_of: dict[int, np.ndarray] = {}
        ms = 0.0
        # prepared once for every start (every submap has the ICP params cfg.icp); covariances lazily
        src_coarse, src_fine = Source(src, self.cfg.icp, ini.coarse_downsample_m), self._prepared(src)
        for T0, name, deg, centre in starts:
            sm = self._target(centre, ini.submap_radius_m)
            c = register(src_coarse, sm.target, T0, fr.max_range_m, ini.coarse_max_correspondence_m,
                         ini.coarse_iterations)
            ms += c.time_ms
            if c.overlap >= fr.min_overlap and np.isfinite(c.fitness):
                h = Hypothesis(c.T, c.fitness, c.overlap, name, deg, outlier_m2=out_m2)
                centre_of[id(h)] = centre
                coarse.append(h)
        out = []
        for h in unique(coarse, self.hyp, self.hyp.max_fine):
            sm = self._target(centre_of[id(h)], ini.submap_radius_m)
            f = register(src_fine, sm.target, h.T, fr.max_range_m)
            ms += f.time_ms
            if f.n_source < fr.min_points:  # too sparse a scan to tell a place by
                continue
            out.append(Hypothesis(f.T, f.fitness, f.overlap, h.source, h.rotation_deg, time_ms=f.time_ms,
                                  outlier_m2=out_m2))
        return unique(out, self.hyp), ms + src_coarse.prep_ms + src_fine.prep_ms

    def _prepared(self, src: np.ndarray) -> Source:
        """``src`` prepared for the fine registrations against the map's submaps (``cfg.icp``)."""
        return Source(src, self.cfg.icp, self.cfg.icp.downsample_m)

    @property
    def _outlier_m2(self) -> float:
        """What a scan point without a map point in range costs a hypothesis (0: rank by fitness)."""
        return self.cfg.fitness.max_range_m ** 2 if self.hyp.rank_with_outliers else 0.0

    def _judge(self, hyps: list[Hypothesis], thr: float, ms: float, T_fallback: np.ndarray,
               gps_chi2: Callable[[np.ndarray], float] | None, kind: str,
               n_source: int | None = None) -> Match:
        """Score ``hyps`` against GPS, run the ambiguity check and turn its verdict into a Match."""
        for one in hyps:
            one.gps_chi2 = float("nan") if gps_chi2 is None else float(gps_chi2(one.T))
        v = decide(unique(hyps, self.hyp), thr, self.cfg.fitness.min_overlap, self.hyp)
        h = v.best
        if h is None:
            return Match(T_fallback, float("inf"), 0.0, False, "", -1, T_fallback, 0.0, ms, kind,
                         v.reason, hypotheses=len(hyps))
        m = self._finish(h.T, h.fitness, h.overlap, thr, h.rotation_deg, ms, kind, n_source)
        return replace(m, accepted=bool(m.accepted and v.accepted),
                       reason=m.reason if m.reason == "few_points" else v.reason, gps_chi2=h.gps_chi2,
                       rival_fitness=float("nan") if v.rival is None else v.rival.fitness,
                       hypotheses=len(hyps))

    def recover(self, source: np.ndarray, T_pred: np.ndarray,
                gps_chi2: Callable[[np.ndarray], float] | None = None) -> Match:
        """Re-localization after the track was lost: the initial pose's wide coarse pass from the
        predicted pose (no rotation sweep), then the fine pass, beside the fine pass from the prediction
        itself. Both are hypotheses of the ambiguity check (below ``reloc_fitness_max``, inside the GPS
        consistency gate ``hypotheses.gps_gate`` on ``gps_chi2(T)`` when a fix is recent): a wide pass
        that jumped to a distinct place must be clearly better than where the prediction converges."""
        hyps, ms, n_source = self.registrar.recover_hypotheses(source, T_pred)
        return self._judge(hyps, self.paper.reloc_fitness_max, ms, T_pred, gps_chi2, "recover", n_source)

    def recover_hypotheses(self, source: np.ndarray, T_pred: np.ndarray
                           ) -> tuple[list[Hypothesis], float, int]:
        """The registrations of :meth:`recover`: (hypotheses "recover" and "prediction", ICP ms, scan
        points of the fine pass from the prediction)."""
        src = crop_range(source, self.cfg.fitness.source_range_m)
        sm = self._target(T_pred[:3, 3], self.cfg.reloc.submap_radius_m)
        ini, fr = self.cfg.initial, self.cfg.fitness
        coarse = register(src, sm.target, T_pred, fr.max_range_m, ini.coarse_max_correspondence_m,
                          ini.coarse_iterations, ini.coarse_downsample_m)
        fine = self._prepared(src)
        wide = register(fine, sm.target, coarse.T, fr.max_range_m)
        near = register(fine, sm.target, T_pred, fr.max_range_m)
        ms = coarse.time_ms + wide.time_ms + near.time_ms + fine.prep_ms
        hyps = [Hypothesis(r.T, r.fitness, r.overlap, name, outlier_m2=self._outlier_m2)
                for r, name in ((wide, "recover"), (near, "prediction"))]
        return hyps, ms, near.n_source

    def match(self, source: np.ndarray, T_pred: np.ndarray) -> Match:
        """Continuous re-localization: ICP from the predicted pose T_c, T_reloc = T_ICP * T_c, accepted
        below ``reloc_fitness_max``. A fit worse than ``reloc.refine_above`` is retried from headings
        ``reloc.refine_yaw_deg`` about the prediction and the best fitness kept."""
        if self.registrar is not self:
            return self.registrar.match(source, T_pred)
        src = crop_range(source, self.cfg.fitness.source_range_m)
        rc = self.cfg.reloc
        sm = self._target(T_pred[:3, 3], rc.submap_radius_m)
        prepared = self._prepared(src)  # once for the retries too
        res = register(prepared, sm.target, T_pred, self.cfg.fitness.max_range_m)
        ms = res.time_ms
        if res.fitness > rc.refine_above:  # a doubtful fit: the heading may be off (a sharp turn)
            for deg in rc.refine_yaw_deg:
                alt = register(prepared, sm.target, T_pred @ rot_z(deg), self.cfg.fitness.max_range_m)
                ms += alt.time_ms
                if alt.fitness < res.fitness and alt.overlap >= self.cfg.fitness.min_overlap:
                    res = alt
        ms += prepared.prep_ms
        return self._finish(res.T, res.fitness, res.overlap, self.paper.reloc_fitness_max, 0.0, ms, "reloc",
                            res.n_source)


class GpsDeadReckoning:
    """Pose before the initial map match: odometry anchored to GPS (paper: "until then the pose comes
    from GPS"). The odometry track is fitted (yaw + translation, x/y) to the GPS fixes seen so far once
    they span ``min_span_m`` (``localization.dead_reckoning.min_span_m``); before that the newest fix
    plus the odometry travelled since."""

    def __init__(self, min_span_m: float):
        self.min_span_m = min_span_m
        self._odo: list[np.ndarray] = []
        self._gps: list[np.ndarray] = []
        self._fit: np.ndarray | None = None

    def add_fix(self, T_odo: np.ndarray, gps_xyz: np.ndarray) -> None:
        self._odo.append(np.asarray(T_odo[:3, 3], dtype=np.float64).copy())
        self._gps.append(np.asarray(gps_xyz, dtype=np.float64).copy())
        g = np.asarray(self._gps)
        if np.ptp(g[:, 0]) ** 2 + np.ptp(g[:, 1]) ** 2 >= self.min_span_m ** 2:
            self._fit = kabsch_yaw(np.asarray(self._odo), g)

    @property
    def has_fix(self) -> bool:
        """True once a GPS fix was seen (before it there is no world pose to give)."""
        return bool(self._gps)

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
