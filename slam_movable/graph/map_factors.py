"""The stored map as a factor graph: the store's typed records (:mod:`slam_movable.mapping.store`)
turned into gtsam factors with the back-end's noise models (:mod:`slam_movable.graph.noise`). Map
extension optimises this graph jointly with the new day (:func:`slam_movable.loops.extension.extend_session`);
``graph-info --g2o`` and the factor diagnostics read it too.

Keys are ``gtsam.symbol(session letter, keyframe index)``; poses T_world_sensor in the map's ENU frame.
"""

from __future__ import annotations

import itertools

import gtsam
import numpy as np

from slam_movable.config import Config
from slam_movable.graph.config import GraphConfig
from slam_movable.graph.noise import (
    fallback_odometry_noise,
    gps_noise,
    match_noise,
    odometry_noise,
    prior_noise,
)
from slam_movable.mapping.store import (
    Keyframe,
    MapMatchRecord,
    MapStore,
    OdometryRecord,
    PriorRecord,
    SessionInfo,
)
from slam_movable.types import invert, pose_to_gtsam


def map_session_factors(store: MapStore, cfg: Config, anchored: SessionInfo | None
                        ) -> tuple[dict[int, np.ndarray], gtsam.NonlinearFactorGraph, dict[str, int]]:
    """Every keyframe of ``store`` as (gtsam key -> stored pose) and the factors that tie them. A session
    with stored priors (a DGPS GT-Map) is held by them; the ``anchored`` session without priors gets one
    on its first keyframe; every session keeps its stored odometry (or, without any, its stored poses
    chained with the fallback odometry noise); every session without priors also its GPS fixes (every
    ``graph.gps.min_spacing_m``, robust) and its stored map matches (robust). Returns also the counts."""
    g = cfg.graph
    values: dict[int, np.ndarray] = {}
    graph = gtsam.NonlinearFactorGraph()
    counts = {"prior": 0, "odometry": 0, "gps": 0, "map_match": 0}
    infos = store.sessions()
    kf_of = {s.id: store.keyframes(s.id) for s in infos}
    for s in infos:
        for k in kf_of[s.id]:
            values[gtsam.symbol(s.letter, k.idx)] = k.pose
    for s in infos:
        kfs = kf_of[s.id]
        facs = store.factors(s.id)
        priors = [f for f in facs if f.type == PriorRecord.TYPE]
        for f in priors:
            rec = f.record
            assert isinstance(rec, PriorRecord)
            graph.add(gtsam.PriorFactorPose3(gtsam.symbol(s.letter, f.key1), pose_to_gtsam(rec.pose),
                                             prior_noise(rec.sigmas)))
            counts["prior"] += 1
        if priors:
            continue  # ground truth: its priors hold it
        if anchored is not None and s.id == anchored.id and kfs:
            graph.add(gtsam.PriorFactorPose3(gtsam.symbol(s.letter, kfs[0].idx), pose_to_gtsam(kfs[0].pose),
                                             prior_noise(g.prior.map_sigmas)))
            counts["prior"] += 1
        have_odo: set[int] = set()
        for f in facs:
            if f.key2 is None:
                continue
            edge = f.record if f.type in (OdometryRecord.TYPE, MapMatchRecord.TYPE) else None
            if isinstance(edge, OdometryRecord):
                k1, k2 = gtsam.symbol(s.letter, f.key1), gtsam.symbol(s.letter, f.key2)
                noise = odometry_noise(g, edge.covariance)[0]
                graph.add(gtsam.BetweenFactorPose3(k1, k2, pose_to_gtsam(edge.delta), noise))
                have_odo.add(f.key2)
                counts["odometry"] += 1
            elif isinstance(edge, MapMatchRecord) and f.key1 in values and f.key2 in values:
                graph.add(gtsam.BetweenFactorPose3(f.key1, f.key2, pose_to_gtsam(edge.T_map_new),
                                                   match_noise(g, edge.sigmas)))
                counts["map_match"] += 1
        counts["odometry"] += _chain_unlinked(graph, s, kfs, have_odo, g)
        counts["gps"] += _gps_factors(graph, s, kfs, g)
    return values, graph, counts


def _chain_unlinked(graph: gtsam.NonlinearFactorGraph, s: SessionInfo, kfs: list[Keyframe],
                    have_odo: set[int], g: GraphConfig) -> int:
    """Consecutive keyframes without a stored odometry factor: their stored poses chained with the
    fallback odometry noise. Returns how many."""
    n = 0
    for a, b in itertools.pairwise(kfs):
        if b.idx not in have_odo:
            k1, k2 = gtsam.symbol(s.letter, a.idx), gtsam.symbol(s.letter, b.idx)
            graph.add(gtsam.BetweenFactorPose3(k1, k2, pose_to_gtsam(invert(a.pose) @ b.pose),
                                               fallback_odometry_noise(g)))
            n += 1
    return n


def _gps_factors(graph: gtsam.NonlinearFactorGraph, s: SessionInfo, kfs: list[Keyframe],
                 g: GraphConfig) -> int:
    """The session's stored GPS fixes, one every ``gps.min_spacing_m`` (robust). Returns how many."""
    last = None
    n = 0
    for k in kfs:
        if k.gps is None or not k.gps.finite:
            continue
        if last is not None and np.hypot(*(k.gps.position[:2] - last)) < g.gps.min_spacing_m:
            continue
        graph.add(gtsam.GPSFactor(gtsam.symbol(s.letter, k.idx), gtsam.Point3(*k.gps.position),
                                  gps_noise(g, k.gps.covariance)))
        last = k.gps.position[:2].copy()
        n += 1
    return n
