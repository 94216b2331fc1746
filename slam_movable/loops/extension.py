"""One more day for a map (paper Sec. IV-C): the localization loop over the new day's data with the
map's sessions free in the same iSAM2 graph, the keyframe rule picking the new session's keyframes,
and the new session and the re-optimised earlier ones written in one transaction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable.config import Config
from slam_movable.errors import DataError, MapStoreError
from slam_movable.io.base import Dataset
from slam_movable.localization.relocalize import Match
from slam_movable.loops.frontend import FrontEnd, config_hash, map_clouds, map_descriptors
from slam_movable.loops.localization import LocalizationResult, LocalizationRun, LocalizedFrame, drive
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import KeyframeGps, MapMatchRecord, MapStore, OdometryRecord
from slam_movable.odometry.keyframes import compose
from slam_movable.types import OdometryResult, invert
from slam_movable.viz.recorder import NO_RECORDER, Recorder


@dataclass(frozen=True)
class _Kept:
    """A frame of the localization loop that the keyframe rule makes a keyframe of the new session."""

    frame_pos: int  # position in the records list
    index: int
    stamp: float
    clouds: dict[str, np.ndarray]
    gps: KeyframeGps | None
    dgps: np.ndarray | None
    step: OdometryResult  # odometry since the previous keyframe, composed by the KeyframeSelector
    match: Match | None = None  # the accepted Match of this frame, if any


def extend_session(dataset: Dataset, store: MapStore, cfg: Config, filter_mode: str, session: str,
                   show_progress: bool = True, front_end: FrontEnd | None = None, joint: bool = True,
                   recorder: Recorder = NO_RECORDER) -> tuple[dict, LocalizationResult]:
    """Map extension (paper Sec. IV-C), one new day: the localization loop
    (:class:`~slam_movable.loops.localization.LocalizationRun`) over ``dataset`` in every session of
    ``store``, with the earlier sessions as FREE variables of the same iSAM2 graph
    (:func:`slam_movable.graph.map_factors.map_session_factors`); the keyframe rule
    (:class:`slam_movable.odometry.keyframes.KeyframeSelector`) picks the new session's keyframes from
    it. Then writes it as session ``session`` (our poses, DGPS beside them for evaluation) and rewrites
    the earlier sessions' poses, all in one transaction. ``joint=False`` (ablation): the map is held by
    tight priors as in :func:`~slam_movable.loops.localization.localize` and not rewritten. Returns
    (info dict, LocalizationResult)."""
    from slam_movable.graph.map_factors import map_session_factors

    infos = store.sessions()
    if not infos:
        raise MapStoreError(f"{store.path}: the map holds no session to extend")
    prior = PriorMap.for_localization(store, cfg)
    fe = front_end or FrontEnd.build(cfg, filter_mode)
    run = LocalizationRun(cfg, prior, fe, dataset.origin)
    counts: dict[str, int] = {}
    if joint:
        values, factors, counts = map_session_factors(store, cfg, infos[0])
        run.loc.graph.add_map_session(values, factors)
    kept: list[_Kept] = []

    def keep(lf: LocalizedFrame) -> None:
        step = fe.keyframes.update(lf.step)
        if step is not None:
            clouds = map_clouds(lf.features, lf.static, cfg)
            kept.append(_Kept(lf.position, lf.frame.index, lf.frame.stamp, clouds,
                              KeyframeGps.from_fix(lf.gps), lf.frame.gt_pose, step,
                              lf.match if lf.accepted else None))

    recorder.scope(session)
    res = drive(run, dataset, recorder, show_progress, f"extend {session}", keep)
    where = getattr(dataset, "path", "")
    if not kept:
        raise DataError(f"{where}: no usable frame to add as session '{session}'")
    # our final (smoothed) estimate of the kept frames; frames before any GPS fix or map pose have none
    poses = [res.final.poses[k.frame_pos] for k in kept]
    if not any(np.all(np.isfinite(T)) for T in poses):
        raise DataError(f"{where}: no frame of session '{session}' has a pose (no GPS fix and no map match)")
    map_est = run.loc.graph.map_estimates() if run.loc.has_graph and joint else {}
    letter, n, moved = _write_extension(store, cfg, session, dataset, run, kept, poses, map_est)
    info = {"letter": letter, "keyframes": n, "frames": len(res.records), "map_factors": counts,
            "map_keyframes_moved_mean_m": float(np.mean(moved)) if moved else 0.0,
            "map_keyframes_moved_max_m": float(np.max(moved)) if moved else 0.0}
    return info, res


def _write_extension(store: MapStore, cfg: Config, session: str, dataset: Dataset, run: LocalizationRun,
                     kept: list[_Kept], poses: list[np.ndarray], map_est: dict[int, np.ndarray]
                     ) -> tuple[str, int, list[float]]:
    """The new session (its kept frames with a pose; the odometry of a frame left out is composed into
    the next link) and the earlier sessions' re-optimised poses, in one transaction. Returns (letter,
    keyframes written, how far each earlier keyframe moved in m)."""
    import gtsam

    graph = run.loc.graph
    infos = store.sessions()
    n = 0
    with store.session_writer(session, day=None, sensor=cfg.sensor.name, config_hash=config_hash(cfg),
                              pose_source="extension", source=str(getattr(dataset, "path", ""))) as w:
        if w.letter != graph.letter:
            raise MapStoreError(f"{store.path}: the map was changed while extend-map ran (the new session "
                                f"would be '{w.letter}', the run's graph is '{graph.letter}'); nothing "
                                "was written: run it again")
        link: OdometryResult | None = None  # odometry since the last keyframe written
        for k, pose in zip(kept, poses, strict=True):
            link = k.step if link is None else compose(link, k.step)
            if not np.all(np.isfinite(pose)):
                continue
            i = w.add_keyframe(k.index, k.stamp, pose, k.clouds, dgps=k.dgps, gps=k.gps,
                               descriptors=map_descriptors(k.clouds, cfg))
            if i:
                w.add_factor(OdometryRecord(link.delta, link.covariance), i - 1, i)
            link = None
            n += 1
            m = k.match
            if m is not None:
                rec = MapMatchRecord(invert(m.map_pose) @ m.T, m.fitness, graph.match_noise(m.fitness))
                w.add_factor(rec, gtsam.symbol(m.map_letter, m.map_idx), gtsam.symbol(w.letter, i))
        moved = []
        for s in infos:
            for kf in store.keyframes(s.id):
                T = map_est.get(gtsam.symbol(s.letter, kf.idx))
                if T is not None:
                    moved.append(float(np.linalg.norm(T[:3, 3] - kf.pose[:3, 3])))
                    w.update_pose(s.id, kf.idx, T)
        letter = w.letter
    return letter, n, moved
