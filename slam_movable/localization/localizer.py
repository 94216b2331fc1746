"""The localization state machine of one run: where the pose comes from, and which registration each
keyframe gets (the paper's Sec. III-B initial pose and continuous re-localization, with our recovery
and integrity rules).

One field, :attr:`MapLocalizer.state`, says where the run stands:

=============== ============================================= ===========================================
state           the online pose                               each keyframe's registration
=============== ============================================= ===========================================
INITIALIZING    GPS dead reckoning (NaN before any fix)       the initial-pose sweep, every few keyframes
TRACKING        the iSAM2 graph (map matches, odometry, GPS)  continuous re-localization at the prediction
LOST            the graph, no match accepted for a while      re-localization, the wide recovery, and the
                                                              ambiguity-checked sweep every few keyframes
SUSPENDED       GPS dead reckoning (the GPS disagreed)        the ambiguity-checked sweep only
=============== ============================================= ===========================================

Transitions (:meth:`MapLocalizer._go`, each one recorded as a :class:`Transition`):
INITIALIZING -> TRACKING on an accepted initial pose; TRACKING -> LOST after ``reloc.lost_after``
keyframes without an accepted match; LOST -> TRACKING on an accepted match; TRACKING / LOST ->
SUSPENDED when the integrity monitor loses the GPS; SUSPENDED -> TRACKING on an accepted
re-initialisation. ``reloc=False`` (the paper's "LeGO-LOAM" baseline) stops matching after the initial
pose, so such a run goes TRACKING -> LOST and stays there.

Poses are T_world_sensor in the map's ENU frame; ``T_odo`` is the odometry's own accumulated pose.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.config import Config
from slam_movable.errors import MapStoreError
from slam_movable.graph.backend import GraphBackend
from slam_movable.localization.hypotheses import GpsWindow, distinct
from slam_movable.localization.integrity import IntegrityEvent, IntegrityMonitor
from slam_movable.localization.relocalize import GpsDeadReckoning, Match, Relocalizer
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import next_letter
from slam_movable.types import OdometryResult, invert, transform_points

if TYPE_CHECKING:
    from slam_movable.localization.correlative import CorrelativeMatcher
    from slam_movable.localization.placerec import PlaceRecognizer
    from slam_movable.localization.worker import PendingMatch

log = logging.getLogger("slam_movable.localization")


class State(StrEnum):
    """Where a localization run stands (the module's table)."""

    INITIALIZING = "initializing"
    TRACKING = "tracking"
    LOST = "lost"
    SUSPENDED = "suspended"


@dataclass(frozen=True)
class Transition:
    """One change of :class:`State`, at the keyframe stamped ``stamp`` (``frame`` set by the loop)."""

    stamp: float
    before: State
    after: State
    why: str
    frame: int = -1

    def to_dict(self) -> dict:
        return {"frame": self.frame, "stamp": round(self.stamp, 3), "from": self.before.value,
                "to": self.after.value, "why": self.why}


class MapLocalizer:
    """The state of one localization run in ``prior_map``: before the initial pose, GPS dead reckoning
    and a buffer of keyframes; from it on, the iSAM2 graph holding them (every frame is a keyframe: the
    paper re-localizes every frame).

    Every initial pose and re-initialisation passes the ambiguity check of
    :mod:`slam_movable.localization.hypotheses` (fitness AND consistency with the recent GPS fixes, the
    best clearly better than the best distinct rival). While map-localized, the integrity monitor
    (:mod:`slam_movable.localization.integrity`) compares the GPS fixes with the estimate.

    Per keyframe the loop calls, in this order: :meth:`add_odometry`, :meth:`add_gps`, optionally
    :meth:`prefetch_match`, :meth:`match`, :meth:`add_map_match`, :meth:`update`, :meth:`pose`."""

    def __init__(self, cfg: Config, prior_map: PriorMap, reloc: bool = True, use_gps: bool = True):
        self.cfg = cfg
        self.reloc = reloc
        self.use_gps = use_gps  # False: every GPS fix ignored (localize --no-gps)
        self.state = State.INITIALIZING
        self.transitions: list[Transition] = []
        self._new_transitions: list[Transition] = []
        # the Scan Context database and the correlative matcher, built on the first start without GPS
        self._placerec: PlaceRecognizer | None = None
        self._correlative: CorrelativeMatcher | None = None
        letter = next_letter(prior_map.letters.values())
        if letter is None:
            raise MapStoreError(f"the map holds {len(prior_map.letters)} sessions: no session letter is left "
                                "for this run's graph")
        self.graph = GraphBackend(cfg.graph, letter)
        self.relocalizer = Relocalizer(cfg, prior_map)
        self.dead = GpsDeadReckoning(cfg.localization.dead_reckoning.min_span_m)
        hp = cfg.localization.hypotheses
        self.window = GpsWindow(hp.gps_window, hp.gps_window_s)
        self.monitor = IntegrityMonitor(cfg.localization.integrity)
        self.events: list[IntegrityEvent] = []
        self._new_events: list[IntegrityEvent] = []
        self.scans: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(hp.accumulate_scans, 1))
        self.ambiguous_attempts = 0  # consecutive refused (ambiguous) initial / re-initialisation sweeps
        self.keys_since_drop = 0  # keyframes since the run last lost the map (paces the sweeps)
        self.keys_since_match = 0  # keyframes since the last accepted map match
        self.buffered: list[tuple[OdometryResult, np.ndarray]] = []  # (step, T_odo) before the initial pose
        self.T_odo_key = np.eye(4)  # odometry pose at the newest keyframe
        self.last_gps: tuple[float, np.ndarray, np.ndarray] | None = None
        self.last_gps_cov: np.ndarray | None = None
        self.stamp = 0.0
        self.n_keys = 0
        self.height_sources: Counter[str] = Counter()  # height priors by source: ground, keyframes
        self._handlers: dict[State, Callable[[np.ndarray, float, PendingMatch | None], Match | None]] = {
            State.INITIALIZING: self._on_initializing, State.TRACKING: self._on_tracking,
            State.LOST: self._on_lost, State.SUSPENDED: self._on_suspended}

    # ------------------------------------------------------------------ state
    @property
    def has_graph(self) -> bool:
        """An initial pose was accepted once: the graph exists (in every state but INITIALIZING)."""
        return self.graph.started

    @property
    def map_localized(self) -> bool:
        """The pose comes from the map now (TRACKING or LOST)."""
        return self.state in (State.TRACKING, State.LOST)

    def _go(self, after: State, why: str) -> None:
        """The one place the state changes: recorded as a :class:`Transition`."""
        if after is self.state:
            return
        t = Transition(self.stamp, self.state, after, why)
        self.transitions.append(t)
        self._new_transitions.append(t)
        self.state = after

    def _settle(self, why: str) -> None:
        """After a keyframe's map match: TRACKING or LOST by the keyframes since the last match."""
        if self.map_localized:
            lost = self.keys_since_match >= self.cfg.localization.reloc.lost_after
            self._go(State.LOST if lost else State.TRACKING,
                     f"no map match accepted for {self.keys_since_match} keyframes" if lost else why)

    def take_events(self) -> tuple[list[IntegrityEvent], list[Transition]]:
        """Integrity events and state transitions since the last call (the loop stamps their frame)."""
        events, self._new_events = self._new_events, []
        moves, self._new_transitions = self._new_transitions, []
        return events, moves

    def _event(self, ev: IntegrityEvent) -> None:
        self.events.append(ev)
        self._new_events.append(ev)

    # ------------------------------------------------------------------ inputs
    def add_odometry(self, step: OdometryResult, T_odo: np.ndarray) -> None:
        self.T_odo_key = T_odo.copy()
        self.n_keys += 1
        self.keys_since_drop += 1
        if self.has_graph:
            self.graph.add_odometry(step)
        else:
            self.buffered.append((step, T_odo.copy()))

    def add_gps(self, stamp: float, fix: tuple[np.ndarray, np.ndarray] | None, T_odo: np.ndarray) -> None:
        self.stamp = stamp
        if fix is None:
            return
        self.last_gps = (stamp, fix[0], T_odo.copy())
        self.last_gps_cov = np.asarray(fix[1], dtype=np.float64)
        self.dead.add_fix(T_odo, fix[0])
        self.window.add(stamp, fix[0], fix[1], T_odo)
        if self.has_graph and self.reloc:
            if self.map_localized:
                self._check_integrity(stamp, fix)
            self.graph.add_gps(*fix)

    def _check_integrity(self, stamp: float, fix: tuple[np.ndarray, np.ndarray]) -> None:
        est = self.graph.predicted_pose()
        chi2 = self.monitor.gps(fix[0], fix[1], est)
        if self.monitor.lost(chi2):
            r = float(np.hypot(*np.mean([w[0] for w in self.monitor.window], axis=0)))
            self._event(IntegrityEvent("integrity_lost", stamp, chi2=chi2, residual_m=r,
                                       detail=f"mean GPS residual of the last {len(self.monitor.window)} "
                                              f"fixes {r:.1f} m beyond the gate"))
            log.warning("integrity lost at t=%.2f s: the GPS disagrees with the estimate by %.1f m "
                        "(chi2 %.1f > %.2f); re-initialising", stamp, r, chi2, self.monitor.p.gps_gate)
            self._go(State.SUSPENDED, f"integrity lost: GPS residual {r:.1f} m")
            self.keys_since_drop = 0
            self.monitor.reset()

    def gps_guess(self, stamp: float) -> np.ndarray | None:
        """GPS position for the initial pose: the newest fix, if recent enough."""
        if self.last_gps is None or stamp - self.last_gps[0] > self.cfg.localization.initial.max_gps_age_s:
            return None
        return self.last_gps[1]

    def gps_chi2(self, T: np.ndarray) -> float:
        """Consistency of a hypothesis T (pose of the newest keyframe) with the recent GPS fixes."""
        return self.window.chi2(T, self.T_odo_key, self.stamp)

    # ------------------------------------------------------------------ registrations, per state
    def _reloc_due(self) -> bool:
        """This keyframe gets a continuous re-localization (map-localized, matching on, its turn)."""
        every = self.cfg.localization.reloc.every_n_keyframes
        return self.map_localized and self.reloc and not (self.n_keys - 1) % every

    def prefetch_match(self, source: np.ndarray) -> PendingMatch | None:
        """With a :class:`~slam_movable.localization.worker.MatchWorker`: hand it the registration that
        :meth:`match` of ``source`` starts with (the continuous re-localization at the prediction), and
        return at once; pass the result to :meth:`match` as ``early``. None when there is no worker or
        no such registration is due. Nothing may change the localizer in between."""
        reg = self.relocalizer.registrar
        if reg is self.relocalizer or not self._reloc_due():
            return None
        return reg.submit_match(source, self.graph.predicted_pose())

    def match(self, source: np.ndarray, stamp: float, early: PendingMatch | None = None) -> Match | None:
        """The registration this keyframe gets in the current state (None: none due). ``source``: the
        scan's match points (sensor frame); ``early``: the :meth:`prefetch_match` of this ``source``."""
        self.scans.append((self.T_odo_key.copy(), np.asarray(source, dtype=np.float64)))
        return self._handlers[self.state](source, stamp, early)

    def _at_prediction(self, source: np.ndarray, early: PendingMatch | None) -> Match:
        return early.result() if early is not None else self.relocalizer.match(source,
                                                                             self.graph.predicted_pose())

    def _on_tracking(self, source: np.ndarray, stamp: float, early: PendingMatch | None) -> Match | None:
        return self._at_prediction(source, early) if self._reloc_due() else None

    def _on_lost(self, source: np.ndarray, stamp: float, early: PendingMatch | None) -> Match | None:
        """The match at the prediction; failing it, the wide coarse pass from the prediction
        (GPS-gated); every ``reloc.reinit_every`` keyframes, the initial-pose sweep, held to the
        re-localization threshold."""
        if not self._reloc_due():
            return None
        rc, paper = self.cfg.localization.reloc, self.cfg.paper.localization
        m = self._at_prediction(source, early)
        pred = self.graph.predicted_pose()
        if m.accepted and (not rc.gate_while_lost or self._passes_gate(m, pred)):
            return m
        m = self.relocalizer.recover(source, pred, self.gps_chi2)
        if m.accepted or (self.keys_since_match - rc.lost_after) % rc.reinit_every:
            return m
        guess = self.gps_guess(stamp)
        seeds = [(pred, "prediction")] + (self.placerec_seeds(source) if guess is None else [])
        thr = self._bound(paper.reloc_fitness_max, gps=guess is not None)
        r = self.relocalizer.initial(source, guess, thr, self.gps_chi2, seeds)
        return replace(r, kind="reinit") if r is not None else m

    def _passes_gate(self, m: Match, pred: np.ndarray) -> bool:
        """The graph's gate on ``m`` in x/y and heading (its z is the map's height's to give, later)."""
        T = m.T.copy()
        T[2, 3] = pred[2, 3]
        return self.graph.gate(T, m.fitness).accepted

    def _on_initializing(self, source: np.ndarray, stamp: float, early: PendingMatch | None
                         ) -> Match | None:
        return self._sweep(source, stamp, self.cfg.paper.localization.init_fitness_max, "initial")

    def _on_suspended(self, source: np.ndarray, stamp: float, early: PendingMatch | None) -> Match | None:
        return self._sweep(source, stamp, self.cfg.paper.localization.reloc_fitness_max, "reinit")

    def _sweep(self, source: np.ndarray, stamp: float, threshold: float, kind: str) -> Match | None:
        """The ambiguity-checked initial-pose sweep, every ``initial.every_n_keyframes`` keyframes:
        around the GPS fix, or without one from place recognition."""
        if (self.keys_since_drop - 1) % self.cfg.localization.initial.every_n_keyframes:
            return None
        guess = self.gps_guess(stamp)
        src = self._source(source, gps=guess is not None)
        seeds = self.placerec_seeds(src) if guess is None else []  # a start without GPS
        if guess is None and not seeds:
            return None
        start = self.relocalizer.initial(src, guess, self._bound(threshold, gps=guess is not None),
                                         self.gps_chi2, seeds)
        return replace(start, kind=kind) if start is not None and kind != "initial" else start

    def _source(self, source: np.ndarray, gps: bool = True) -> np.ndarray:
        """This scan, or after an ambiguous sweep (or for a start without GPS, with
        ``hypotheses.no_gps_accumulate``) the last keyframes' scans merged by odometry."""
        accumulate = self.cfg.localization.hypotheses.no_gps_accumulate
        merge = self.ambiguous_attempts > 0 or (not gps and accumulate)
        if not merge or len(self.scans) < 2:
            return source
        inv = invert(self.T_odo_key)
        parts = [source] + [transform_points(inv @ T, pts) for T, pts in list(self.scans)[:-1]]
        return np.vstack(parts)

    def _bound(self, threshold: float, gps: bool) -> float:
        """The fitness bound of an initial pose or re-initialisation: ``threshold`` (the paper's), and
        without GPS at most ``hypotheses.no_gps_fitness_max`` (no GPS consistency to check, so the
        fitness carries its weight)."""
        return threshold if gps else min(threshold, self.cfg.localization.hypotheses.no_gps_fitness_max)

    def placerec_seeds(self, source: np.ndarray) -> list[tuple[np.ndarray, str]]:
        """Pose hypotheses from place recognition: global correlative scan matching of the scan's
        occupancy against the map's, and Scan Context against the map keyframes."""
        p = self.cfg.localization.placerec
        if not p.use:
            return []
        seeds: list[tuple[np.ndarray, str]] = []
        if p.correlative.use:
            if self._correlative is None:
                from slam_movable.localization.correlative import matcher_for

                self._correlative = matcher_for(self.relocalizer.map, p.correlative,
                                                self.cfg.sensor.mount_height_m,
                                                self.cfg.localization.fitness.source_range_m)
            seeds += [(c.T, "correlative") for c in self._correlative.query(source)]
        if self._placerec is None:
            from slam_movable.localization.placerec import recognizer_for

            self._placerec = recognizer_for(self.relocalizer.map, p, self.cfg.sensor.mount_height_m)
        return seeds + [(c.T, "placerec") for c in self._placerec.query(source)]

    # ------------------------------------------------------------------ the match into the graph
    def height(self, T: np.ndarray, ground: np.ndarray | None) -> tuple[float, float, str] | None:
        """(z, 1-sigma, source) the map gives pose ``T`` (x/y, heading) whose scan's ground points are
        ``ground`` (sensor frame). ``ground``: the scan's ground over the map's ground grid; else
        ``keyframes``: the nearby map keyframes' z (the mount height over the same ground), within
        ``graph.height.max_distance_m``. None without either (or with ``graph.height.use`` off)."""
        grid, h = self.relocalizer.map.ground, self.cfg.graph.height
        if not h.use:
            return None
        if grid is not None and ground is not None and len(ground):
            world = transform_points(T, ground)
            off = grid.offset(world, h.ground_min_points)
            if off is not None and off.spread <= h.ground_max_mad_m:
                return T[2, 3] + off.dz, h.ground_sigma_m + h.ground_sigma_per_mad * off.spread, "ground"
            d = grid.distance(T[:2, 3])
            off = grid.plane_offset(world, h.ground_min_points) if d <= h.plane_max_distance_m else None
            if off is not None and off.spread <= h.ground_max_mad_m:
                return (T[2, 3] + off.dz, h.ground_sigma_m + h.ground_sigma_per_mad * off.spread
                        + h.plane_sigma_per_m * d, "plane")
        z, d = self.relocalizer.map.height_at(T[:2, 3], h.neighbours)
        if d <= h.max_distance_m:
            return z, h.sigma_m + h.sigma_per_m * d, "keyframes"
        return None

    def add_map_match(self, match: Match | None, ground: np.ndarray | None = None
                      ) -> tuple[bool, Match | None]:
        """Turn an accepted match into a factor (the first one starts the graph). Returns (added, the
        match as added). ``ground``: the scan's ground points (sensor frame). Map matching without
        ground features barely sees z (from far off, an initial ICP went 2 m up along walls), so an
        accepted match takes its z from the map's height (:meth:`height`), and every keyframe gets that
        height as a prior. Where the map gives no height (far from every keyframe, its ground not under
        the scan), a match with a graph keeps the predicted z (odometry, whose ground features see z)
        rather than the ICP's: on the world of seed 2020 the ICP's z crept 2 m up over 90 such frames."""
        if match is not None and match.accepted:
            fix = self.height(match.T, ground)
            z = fix[0] if fix is not None else self.graph.predicted_pose()[2, 3] if self.has_graph else None
            if z is not None:
                T = match.T.copy()
                T[2, 3] = z
                match = replace(match, T=T)
        if match is not None and match.reason == "ambiguous":
            self.ambiguous_attempts += 1
            self._event(IntegrityEvent("ambiguous", self.stamp, chi2=match.gps_chi2,
                                       detail=f"{match.kind}: best fitness {match.fitness:.3f}, distinct "
                                              f"rival {match.rival_fitness:.3f}"))
        before = self.state
        ok = self._add_map_match(match)
        self.keys_since_match = 0 if ok else self.keys_since_match + 1
        self._settle("map match accepted" if before is State.LOST else "")
        if self.has_graph and self.reloc:
            fix = self.height(self.graph.predicted_pose(), ground)
            if fix is not None:
                self.graph.add_height(fix[0], fix[1])
                self.height_sources[fix[2]] += 1
        return ok, match

    def _add_map_match(self, match: Match | None) -> bool:
        if match is None or not match.accepted:
            return False
        self.ambiguous_attempts = 0
        if self.state is State.INITIALIZING:
            return self._start(match)
        if self.state is State.SUSPENDED:  # re-initialised: the ambiguity check accepted a pose again
            self._cut_if_distinct(match)
            self.monitor.reset()
            self._event(IntegrityEvent("reinitialised", self.stamp, chi2=match.gps_chi2,
                                       detail=f"fitness {match.fitness:.3f}, {match.hypotheses} hypotheses"))
            self._go(State.TRACKING, "re-initialised")
            return self.graph.add_map_match(match.map_letter, match.map_idx, match.map_pose, match.T,
                                            match.fitness, gate=False, robust=False).accepted
        if match.kind == "reinit":
            self._cut_if_distinct(match)
        # a recovery or re-initialisation says the prediction is what is wrong: no graph gate, no kernel
        # against the map (it passed the GPS consistency gate, a re-initialisation the ambiguity check);
        # a match at the prediction is gated also while lost (``reloc.gate_while_lost``)
        pred = self.graph.predicted_pose()
        normal = match.kind == "reloc" and (self.state is State.TRACKING
                                            or self.cfg.localization.reloc.gate_while_lost)
        ok = self.graph.add_map_match(match.map_letter, match.map_idx, match.map_pose, match.T,
                                      match.fitness, gate=normal, robust=normal).accepted
        if ok:
            self.monitor.match(pred, match.T)
        return ok

    def _start(self, match: Match) -> bool:
        """The initial pose: the buffered keyframes enter the graph, placed by odometry back from it."""
        T_world_odo = match.T @ invert(self.T_odo_key)
        self.graph.start(T_world_odo @ self.buffered[0][1], None)
        for step, _ in self.buffered[1:]:
            self.graph.add_odometry(step)
        self.buffered = []
        self.monitor.reset()
        self._go(State.TRACKING, f"initial pose, fitness {match.fitness:.3f}")
        return self.graph.add_map_match(match.map_letter, match.map_idx, match.map_pose, match.T,
                                        match.fitness, gate=False, robust=False).accepted

    def _cut_if_distinct(self, match: Match) -> None:
        """A re-initialisation DISTINCT from the prediction (``hypotheses.distinct_m`` / ``_deg``) says
        the track before it was wrong: cut the odometry link into it (:meth:`GraphBackend.cut_odometry`),
        so the earlier keyframes' wrong matches stop holding the new pose; an integrity event says so."""
        pred = self.graph.predicted_pose()
        if not distinct(pred, match.T, self.cfg.localization.hypotheses):
            return
        if self.graph.cut_odometry(match.T):
            jump = float(np.hypot(*(match.T[:2, 3] - pred[:2, 3])))
            self._event(IntegrityEvent("track_cut", self.stamp, chi2=match.gps_chi2, residual_m=jump,
                                       detail=f"re-initialised {jump:.1f} m from the prediction: the "
                                              "track before it was wrong, odometry link cut"))

    # ------------------------------------------------------------------ outputs
    def update(self) -> None:
        if self.has_graph:
            self.graph.update()

    def pose(self, T_odo: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
        """(online T_world_sensor, graph key index or -1, T_key_frame) for the odometry pose T_odo. Off
        the map: GPS dead reckoning; before any GPS fix and map pose there is no pose (NaN), never the
        odometry origin."""
        offset = invert(self.T_odo_key) @ T_odo
        if self.has_graph:
            suspended = self.state is State.SUSPENDED
            pose = self.dead.pose(T_odo) if suspended else self.graph.predicted_pose() @ offset
            return pose, self.graph.n - 1, offset
        pose = self.dead.pose(T_odo) if self.dead.has_fix else np.full((4, 4), np.nan)
        return pose, len(self.buffered) - 1, offset

    def covariance(self) -> np.ndarray:
        """6x6 covariance (rx, ry, rz, tx, ty, tz; rad, m^2) of the newest keyframe's pose: on the map,
        the graph's marginal plus the odometry since; off it, the newest GPS fix's covariance in
        position and an unknown rotation (1e4), or all unknown before any fix."""
        if self.map_localized:
            return self.graph.predicted_covariance()
        cov = np.diag(np.full(6, 1e4))
        if self.last_gps_cov is not None and self.dead.has_fix:
            cov[3:, 3:] = self.last_gps_cov
        return cov

    def integrity_report(self) -> dict:
        """What metrics.json reports under ``integrity``."""
        kinds = [e.kind for e in self.events]
        return {**self.monitor.summary(), "events": [e.to_dict() for e in self.events],
                **{k: kinds.count(k) for k in ("integrity_lost", "reinitialised", "ambiguous", "track_cut")},
                "suspended_at_end": self.state is State.SUSPENDED}

    def state_report(self) -> dict:
        """What metrics.json reports under ``states``: the state at the end and every transition."""
        return {"final": self.state.value, "transitions": [t.to_dict() for t in self.transitions]}
