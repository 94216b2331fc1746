"""Multi-day map extension (paper Sec. IV-C): map the first sequence, then localize every next one in the
map so far and append it to the map as a new session.

While a sequence is being added, ONE iSAM2 graph holds every keyframe of the map: the first session
anchored by its stored factors (DGPS priors of a GT-Map, or a prior on its first keyframe + its
odometry), every later session FREE (its odometry chain, its GPS fixes and the map matches it was added
with), so the map matches of the new day refine the whole map; the earlier sessions' poses are rewritten
with the new one, in one transaction. The new session's keyframe poses are our estimate (odometry + GPS +
map matches); DGPS is stored beside them as ground truth for evaluation only.

Poses are T_world_sensor in the map's ENU world frame (metres). Map-match factors are stored with gtsam
keys (``gtsam.symbol(letter, idx)``) in ``key1`` (map keyframe) and ``key2`` (new keyframe), measurement =
16 float64 T_map_new (row-major) + the match's PCL fitness (m^2), noise = 6 sigmas (rad, rad, rad, m, m, m);
odometry and prior factors with keyframe indices within their session, as ``build-map`` writes them.
"""

from __future__ import annotations

import csv
import itertools
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gtsam
import numpy as np
from scipy.spatial import cKDTree

from slam_movable.config import Config
from slam_movable.errors import DataError, MapStoreError, OutputError, SlamMovableError
from slam_movable.io.base import Dataset
from slam_movable.jsonio import write_json
from slam_movable.localization.checks import run_warnings
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore, SessionInfo
from slam_movable.outputs import atomic_folder
from slam_movable.types import Trajectory, invert
from slam_movable.viz.recorder import NO_RECORDER, Recorder

log = logging.getLogger("slam_movable.extend")


# ======================================================================================== results
@dataclass
class SessionMetrics:
    """One session of the extended map. ``mae``: mean x/y/z distance (m) of its stored keyframe poses to
    DGPS, no alignment (None without DGPS); for a localized session also the localization figures."""

    sequence: str
    session: str
    letter: str
    keyframes: int
    frames: int
    mae: float | None
    mode: str  # "mapped" (first session), "existing" (already in the map) or "extended"
    n_reloc: int = 0
    first_reloc: int | None = None
    mae_online: float | None = None
    mae_final: float | None = None
    seconds: float = 0.0
    graph: dict = field(default_factory=dict)  # back-end diagnostics of an added day


@dataclass
class ExtensionResult:
    """``fitness``: map-extension fitness (m^2), the paper's metric: the composed keyframe trajectories of
    every session aligned to their ground truth by ICP, then the mean squared distance that remains
    (paper: 0.26 unfiltered, 0.13 filtered). None without ground truth."""

    fitness: float | None
    sessions: list[SessionMetrics]
    store_path: Path
    filter_mode: str
    metrics: dict = field(default_factory=dict)


# ======================================================================================== data
class FrameCap:
    """The first ``n`` frames of a dataset (a section of a sequence, as in the paper)."""

    def __init__(self, dataset: Dataset, n: int):
        self._ds, self._n = dataset, min(int(n), len(dataset))
        self.kind, self.path, self.origin = dataset.kind, dataset.path, dataset.origin

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int):
        if not -self._n <= i < self._n:
            raise IndexError(i)
        return self._ds[i % self._n]

    def __iter__(self):
        for i in range(self._n):
            yield self._ds[i]

    def info(self):
        return self._ds.info()


def open_sequence(root: Path, sequence: str, frames: int | None) -> Dataset:
    from slam_movable.io import open_dataset

    ds = open_dataset(root, sequence=sequence)
    if frames is not None:
        if frames < 2:
            raise DataError(f"{root}: --frames {frames}: need at least 2 frames per sequence")
        ds = FrameCap(ds, frames)
    if len(ds) == 0:
        raise DataError(f"{root}: sequence {sequence} holds no frame")
    return ds


# ======================================================================================== map graph
def _pose3(a: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(a, dtype=np.float64).reshape(4, 4))


def map_session_factors(store: MapStore, cfg: Config, anchored: SessionInfo | None
                        ) -> tuple[dict[int, np.ndarray], gtsam.NonlinearFactorGraph, dict[str, int]]:
    """Every keyframe of ``store`` as (gtsam key -> stored pose) and the factors that tie them. A session
    with stored priors (a DGPS GT-Map) is held by them; the ``anchored`` session without priors gets one
    on its first keyframe; every session keeps its stored odometry (or, without any, its stored poses
    chained with the fallback odometry noise); every session without priors also its GPS fixes (every
    ``graph.gps.min_spacing_m``, robust) and its stored map matches (robust). Returns also the counts."""
    from slam_movable.graph.backend import GraphBackend, _robust

    g = cfg.graph
    helper = GraphBackend(g, "x")  # for its noise models only
    values: dict[int, np.ndarray] = {}
    graph = gtsam.NonlinearFactorGraph()
    counts = {"prior": 0, "odometry": 0, "gps": 0, "map_match": 0}
    infos = store.sessions()
    kf_of = {s.id: store.keyframes(s.id) for s in infos}
    for s in infos:
        for k in kf_of[s.id]:
            values[gtsam.symbol(s.letter, k.idx)] = k.pose
    fallback = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(g.odometry.fallback_sigmas))
    for s in infos:
        kfs = kf_of[s.id]
        facs = store.factors(s.id)
        priors = [f for f in facs if f.type == "prior"]
        for f in priors:
            graph.add(gtsam.PriorFactorPose3(gtsam.symbol(s.letter, f.key1), _pose3(f.measurement),
                                             gtsam.noiseModel.Diagonal.Sigmas(f.noise)))
            counts["prior"] += 1
        if priors:
            continue  # ground truth: its priors hold it
        if anchored is not None and s.id == anchored.id and kfs:
            graph.add(gtsam.PriorFactorPose3(gtsam.symbol(s.letter, kfs[0].idx), _pose3(kfs[0].pose),
                                             gtsam.noiseModel.Diagonal.Sigmas(np.asarray(g.prior.map_sigmas))))
            counts["prior"] += 1
        have_odo = set()
        for f in facs:
            if f.type == "odometry" and f.key2 is not None:
                noise, _ = helper.odometry_noise(f.noise.reshape(6, 6))
                graph.add(gtsam.BetweenFactorPose3(gtsam.symbol(s.letter, f.key1),
                                                   gtsam.symbol(s.letter, f.key2), _pose3(f.measurement),
                                                   noise))
                have_odo.add(f.key2)
                counts["odometry"] += 1
            elif f.type == "map_match" and f.key2 is not None and f.key1 in values and f.key2 in values:
                noise = _robust(g.map_match.robust, g.map_match.robust_k,
                                gtsam.noiseModel.Diagonal.Sigmas(f.noise))
                graph.add(gtsam.BetweenFactorPose3(f.key1, f.key2, _pose3(f.measurement[:16]), noise))
                counts["map_match"] += 1
        for a, b in itertools.pairwise(kfs):
            if b.idx not in have_odo:
                graph.add(gtsam.BetweenFactorPose3(gtsam.symbol(s.letter, a.idx),
                                                   gtsam.symbol(s.letter, b.idx),
                                                   _pose3(invert(a.pose) @ b.pose), fallback))
                counts["odometry"] += 1
        last = None
        for k in kfs:
            if k.gps is None or not np.all(np.isfinite(k.gps)):
                continue
            if last is not None and np.hypot(*(k.gps[:2] - last)) < g.gps.min_spacing_m:
                continue
            cov = k.gps[3:].reshape(3, 3).copy()
            cov[2, 2] = max(cov[2, 2], g.gps.min_vertical_sigma_m ** 2)
            noise = _robust(g.gps.robust, g.gps.robust_k, gtsam.noiseModel.Gaussian.Covariance(cov))
            graph.add(gtsam.GPSFactor(gtsam.symbol(s.letter, k.idx), gtsam.Point3(*k.gps[:3]), noise))
            last = k.gps[:2].copy()
            counts["gps"] += 1
    return values, graph, counts


# ======================================================================================== one new day
@dataclass
class _Kept:
    """A frame that becomes a keyframe of the new session."""

    frame_pos: int  # position in the records list
    index: int
    stamp: float
    T_odo: np.ndarray
    clouds: dict
    gps: tuple | None
    dgps: np.ndarray | None
    cov_since: np.ndarray  # summed odometry covariance since the previous kept frame
    match: object | None = None  # the accepted Match of this frame, if any


def extend_session(dataset: Dataset, store: MapStore, cfg: Config, filter_mode: str, session: str,
                   show_progress: bool = True, front_end=None, joint: bool = True,
                   recorder: Recorder = NO_RECORDER):
    """Localize ``dataset`` in every session of ``store`` with the earlier sessions as free variables of
    the same iSAM2 graph, then write it as session ``session`` (our poses) and rewrite the earlier
    sessions' poses, all in one transaction. ``joint=False`` (ablation): the map is held by tight priors
    as in ``localize`` and not rewritten. Returns (info dict, LocalizationResult)."""
    from slam_movable.pipeline import (
        FrameRecord,
        FrontEnd,
        Localizer,
        StageClock,
        config_hash,
        finish_localization,
        localization_steps,
        map_clouds,
        map_descriptors,
    )

    infos = store.sessions()
    if not infos:
        raise MapStoreError(f"{store.path}: the map holds no session to extend")
    prior = PriorMap.for_localization(store, cfg)
    fe = front_end or FrontEnd.build(cfg, filter_mode)
    clock, t0 = StageClock(), time.perf_counter()
    loc = Localizer(cfg, prior)
    counts: dict[str, int] = {}
    if joint:
        values, factors, counts = map_session_factors(store, cfg, infos[0])
        loc.graph.add_map_session(values, factors)
    records: list[FrameRecord] = []
    matches: list[dict] = []
    kept: list[_Kept] = []
    cov_since = np.zeros((6, 6))
    last_T: np.ndarray | None = None
    kd, ka = cfg.mapping.keyframe_distance_m, cfg.mapping.keyframe_angle_rad
    recorder.scope(session)
    recorder.attach(fe, prior, dataset)
    for lf in localization_steps(dataset, fe, loc, clock, records, matches, show_progress,
                                 f"extend {session}"):
        recorder.localized(lf, records[-1], loc, clock)
        frame, step, match, accepted = lf.frame, lf.step, lf.match, lf.accepted
        cov_since = cov_since + (step.covariance if np.all(np.isfinite(step.covariance)) else 0.0)
        T = fe.odometry.pose.copy()
        if last_T is not None:  # keyframe rule of build-map, on our odometry (1 m / 0.2 rad)
            d = invert(last_T) @ T
            angle = float(np.arccos(np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
            if np.linalg.norm(d[:3, 3]) < kd and angle < ka:
                continue
        clouds = map_clouds(lf.features, lf.static, cfg)
        kept.append(_Kept(len(records) - 1, frame.index, frame.stamp, T, clouds, lf.gps, frame.gt_pose,
                          cov_since, match if accepted else None))
        cov_since, last_T = np.zeros((6, 6)), T
    res = finish_localization(records, matches, loc, prior, clock, time.perf_counter() - t0)
    recorder.finished(res)
    if not kept:
        raise DataError(f"{getattr(dataset, 'path', '')}: no usable frame to add as session '{session}'")
    # our final (smoothed) estimate of the kept frames; the earlier sessions as re-optimised
    poses = [res.final.poses[k.frame_pos] for k in kept]
    keep = [bool(np.all(np.isfinite(T))) for T in poses]  # frames before any GPS fix or map pose
    kept, poses = [k for k, ok in zip(kept, keep, strict=True) if ok], [T for T, ok in zip(poses, keep,
                                                                                          strict=True) if ok]
    if not kept:
        raise DataError(f"{getattr(dataset, 'path', '')}: no frame of session '{session}' has a pose "
                        "(no GPS fix and no map match)")
    map_est = loc.graph.map_estimates() if loc.localized and joint else {}
    with store.session_writer(session, day=None, sensor=cfg.sensor.name, config_hash=config_hash(cfg),
                              pose_source="extension", source=str(getattr(dataset, "path", ""))) as w:
        if w.letter != loc.graph.letter:
            raise MapStoreError(f"{store.path}: session letter {w.letter} differs from the graph's "
                                f"{loc.graph.letter}: the map's letters are not in order")
        for j, (k, pose) in enumerate(zip(kept, poses, strict=True)):
            gps_blob = None if k.gps is None else np.concatenate([k.gps[0], k.gps[1].ravel()])
            i = w.add_keyframe(k.index, k.stamp, pose, k.clouds, dgps=k.dgps, gps=gps_blob,
                               descriptors=map_descriptors(k.clouds, cfg))
            if j:
                w.add_factor("odometry", i - 1, i, (invert(kept[j - 1].T_odo) @ k.T_odo).ravel(),
                             k.cov_since.ravel())
            m = k.match
            if m is not None:
                sig = loc.graph.match_noise(m.fitness)
                w.add_factor("map_match", gtsam.symbol(m.map_letter, m.map_idx), gtsam.symbol(w.letter, i),
                             np.append((invert(m.map_pose) @ m.T).ravel(), m.fitness), sig)
        moved = []
        for s in infos:
            for kf in store.keyframes(s.id):
                T = map_est.get(gtsam.symbol(s.letter, kf.idx))
                if T is not None:
                    moved.append(float(np.linalg.norm(T[:3, 3] - kf.pose[:3, 3])))
                    w.update_pose(s.id, kf.idx, T)
        letter = w.letter
    info = {"letter": letter, "keyframes": len(kept), "frames": len(records),
            "map_factors": counts, "map_keyframes_moved_mean_m": float(np.mean(moved)) if moved else 0.0,
            "map_keyframes_moved_max_m": float(np.max(moved)) if moved else 0.0}
    return info, res


# ======================================================================================== fitness
def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """4x4 rigid T minimising sum |T src_i - dst_i|^2 (rows correspond)."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, cd - R @ cs
    return T


def extension_fitness(est: np.ndarray, gt: np.ndarray, iterations: int = 30) -> tuple[float, np.ndarray]:
    """The paper's map-extension fitness (m^2): ``est`` (N, 3) composed estimated positions aligned to the
    ground-truth positions ``gt`` (M, 3) by point-to-point ICP (started from identity: the map is
    georeferenced), then the mean squared nearest-neighbour distance (PCL's getFitnessScore, all
    points). Returns (fitness, T_gt_est)."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    est, gt = est[np.isfinite(est).all(1)], gt[np.isfinite(gt).all(1)]  # a pose never estimated is NaN
    if len(est) < 3 or len(gt) < 3:
        return float("nan"), np.eye(4)
    tree = cKDTree(gt)
    T = np.eye(4)
    prev = np.inf
    for _ in range(iterations):
        moved = est @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(moved)
        T = kabsch(est, gt[j])
        err = float(np.mean(d ** 2))
        if abs(prev - err) < 1e-10:
            break
        prev = err
    d, _ = tree.query(est @ T[:3, :3].T + T[:3, 3])
    return float(np.mean(d ** 2)), T


def session_trajectories(store: MapStore) -> dict[str, tuple[Trajectory, Trajectory | None]]:
    """session name -> (stored keyframe trajectory, DGPS keyframe trajectory or None)."""
    out = {}
    for s in store.sessions():
        kfs = store.keyframes(s.id)
        est = Trajectory.from_list([k.stamp for k in kfs], [k.pose for k in kfs])
        gt = None
        if kfs and all(k.dgps is not None for k in kfs):
            gt = Trajectory.from_list([k.stamp for k in kfs], [k.dgps for k in kfs])
        out[s.name] = (est, gt)
    return out


def map_fitness(store: MapStore) -> dict:
    """Map-extension fitness of every session of ``store`` composed (m^2) and per-session MAE (m)."""
    trajs = session_trajectories(store)
    est = [e.positions for e, g in trajs.values() if g is not None and len(e)]
    gt = [g.positions for e, g in trajs.values() if g is not None and len(e)]
    per = {name: (float(np.linalg.norm(e.positions - g.positions, axis=1).mean()) if g is not None and len(e)
                  else None) for name, (e, g) in trajs.items()}
    if not est or len(gt) != len(trajs):
        return {"fitness": None, "fitness_corresponding": None, "mae_per_session": per}
    E, G = np.vstack(est), np.vstack(gt)
    ok = np.isfinite(E).all(1) & np.isfinite(G).all(1)  # keyframes without a pose are left out
    E, G = E[ok], G[ok]
    fit, T = extension_fitness(E, G)
    if len(E) < 3:  # too few keyframes to align: no fitness (None, never NaN)
        return {"fitness": None, "fitness_corresponding": None, "mae_per_session": per, "keyframes": len(E)}
    Tc = kabsch(E, G)  # the same with known correspondences (rows match by keyframe)
    corr = float(np.mean(np.sum((E @ Tc[:3, :3].T + Tc[:3, 3] - G) ** 2, axis=1)))
    raw = float(np.mean(np.sum((E - G) ** 2, axis=1)))
    # the same over the sessions whose poses are estimated (a GT-Map session scores 0 by construction)
    infos = {s.name: s for s in store.sessions()}
    own = [(e.positions, g.positions) for n, (e, g) in trajs.items()
           if g is not None and len(e) and infos[n].pose_source != "dgps"]
    fit_own = extension_fitness(np.vstack([o[0] for o in own]), np.vstack([o[1] for o in own]))[0] \
        if own else None
    fit_own = fit_own if fit_own is not None and np.isfinite(fit_own) else None
    return {"fitness": fit, "fitness_corresponding": corr, "mse_unaligned": raw,
            "fitness_estimated_sessions": fit_own, "alignment_T_gt_est": T.tolist(), "mae_per_session": per,
            "keyframes": len(E)}


# ======================================================================================== the command
def nothing_to_extend(sequences: list[str], store_path: Path, fresh: bool = False) -> None:
    """DataError, before any work, when ``sequences`` would add no day to a map: a single sequence and
    no map (or one already holding it). ``fresh``: the map file is to be made anew."""
    if len(sequences) != 1:
        return
    name = f"seq{sequences[0]}"
    held: list[str] = []
    if not fresh and Path(store_path).is_file():
        with MapStore(store_path) as store:
            held = [s.name for s in store.sessions()]
    if not held:
        raise DataError(f"{store_path}: nothing to extend: one sequence ({sequences[0]}) and no map to add "
                        f"it to; give two or more sequences (the first is mapped, each next extends it) or "
                        f"map one with build-map")
    if name in held:
        raise DataError(f"{store_path}: nothing to extend: the map already holds session '{name}' "
                        f"(sessions: {', '.join(held)})")


def extend_map(dataset_root: Path, sequences: list[str], store_path: Path, cfg: Config, filter_mode: str,
               frames: int | None = None, out: Path | None = None, progress: bool = True,
               joint: bool = True, recorder: Recorder = NO_RECORDER) -> ExtensionResult:
    """Map ``sequences[0]`` (skipped when the map already holds a session of that sequence; an existing
    map file is extended as it is), then add each next sequence as a new session localized in, and
    jointly optimised with, the map so far. ``frames`` caps the frames of each sequence (a section, as
    in the paper). With ``out``, writes metrics.json, per-session TUM trajectories (stored keyframes,
    ``<session>.tum``, with ``<session>_gt.tum``), the localization trajectories of each added day and
    ``map_extension.png`` (composed trajectories vs ground truth, the paper's Fig. 5). ``joint=False`` is
    the ablation where earlier sessions are held by tight priors (``localize``) and never rewritten.
    ``recorder`` (slam_movable.viz) records each added day under its session name."""
    from slam_movable.pipeline import FrontEnd, build_map

    if not sequences:
        raise DataError("extend-map: no sequence given")
    dataset_root, store_path = Path(dataset_root), Path(store_path)
    datasets = [open_sequence(dataset_root, s, frames) for s in sequences]  # fail before touching the map
    fe_factory = lambda: FrontEnd.build(cfg, filter_mode)  # noqa: E731  a fresh odometry per day
    fe = fe_factory()  # a missing learned filter fails before the map is touched
    created = not store_path.exists()
    sessions: list[SessionMetrics] = []
    runs: dict[str, object] = {}
    warnings: list[str] = []
    t_all = time.perf_counter()
    try:
        with MapStore(store_path, create=True, zlib_level=cfg.mapping.zlib_level) as store:
            for n, (seq, ds) in enumerate(zip(sequences, datasets, strict=True)):
                name = f"seq{seq}"
                existing = {s.name for s in store.sessions()}
                if name in existing:
                    s = store.session(name)
                    log.warning("%s: session '%s' already in the map; used as it is", store_path, name)
                    sessions.append(SessionMetrics(seq, name, s.letter, s.keyframes, 0, None, "existing"))
                    continue
                t0 = time.perf_counter()
                if n == 0 and not existing:
                    r = build_map(ds, store, cfg, filter_mode, name, show_progress=progress, front_end=fe)
                    sessions.append(SessionMetrics(seq, name, r.letter, r.keyframes, r.frames, None, "mapped",
                                                   seconds=time.perf_counter() - t0))
                    continue
                info, res = extend_session(ds, store, cfg, filter_mode, name, show_progress=progress,
                                           front_end=fe if n == 0 else fe_factory(), joint=joint,
                                           recorder=recorder)
                from slam_movable.eval.metrics import localization_metrics

                acc = np.array([r.accepted for r in res.records], dtype=bool)
                lm = localization_metrics(res.online, res.final, res.groundtruth, acc, res.overlap)
                runs[name] = res
                warnings += run_warnings(res, cfg, name)
                sessions.append(SessionMetrics(seq, name, info["letter"], info["keyframes"], info["frames"],
                                               None, "extended", lm["n_reloc"], lm["first_reloc"],
                                               lm.get("mae_online"), lm.get("mae_final"),
                                               time.perf_counter() - t0, {**res.diagnostics, **info}))
                if progress:
                    log.info("%s: %s", name, info)
            fit = map_fitness(store)
            for s in sessions:
                s.mae = fit["mae_per_session"].get(s.session)
            trajs = session_trajectories(store) if out is not None else {}
    except BaseException:
        if created and store_path.exists():
            with MapStore(store_path) as store:
                empty = not store.sessions()
            if empty:  # nothing of ours made it in; completed sessions are kept
                store_path.unlink()
        raise
    metrics = {"fitness": fit["fitness"], "fitness_corresponding": fit.get("fitness_corresponding"),
               "mse_unaligned": fit.get("mse_unaligned"),
               "fitness_estimated_sessions": fit.get("fitness_estimated_sessions"),
               "alignment_T_gt_est": fit.get("alignment_T_gt_est"),
               "filter": filter_mode, "joint": joint, "sequences": sequences, "frames_cap": frames,
               "map": str(store_path),
               "dataset": str(dataset_root), "seconds": time.perf_counter() - t_all,
               "sessions": [asdict(s) for s in sessions], "warnings": warnings}
    result = ExtensionResult(fit["fitness"], sessions, store_path, filter_mode, metrics)
    if out is not None:
        try:
            write_extension_run(Path(out), result, trajs, runs)
        except (OSError, SlamMovableError) as exc:  # the map is extended already: say so
            added = [s.session for s in sessions if s.mode != "existing"]
            raise OutputError(f"{out}: cannot write the run folder ({exc}); the map {store_path} was "
                              f"changed all the same: session(s) {', '.join(added) or 'none'} added") from exc
    return result


def write_extension_run(out: Path, result: ExtensionResult, trajs: dict, runs: dict) -> None:
    """metrics.json, ``<session>.tum`` / ``<session>_gt.tum`` (stored keyframes), ``<session>_online.tum``
    / ``_final.tum`` (every frame of an added day) and ``map_extension.png``."""
    with atomic_folder(out) as tmp:  # complete, or not there at all
        _write_extension_run(tmp, result, trajs, runs)


def _write_extension_run(out: Path, result: ExtensionResult, trajs: dict, runs: dict) -> None:
    from slam_movable.io.writers import write_tum

    for name, (est, gt) in trajs.items():
        write_tum(out / f"{name}.tum", est)
        if gt is not None:
            write_tum(out / f"{name}_gt.tum", gt)
    for name, res in runs.items():
        write_tum(out / f"{name}_online.tum", res.online)
        write_tum(out / f"{name}_final.tum", res.final)
        if res.groundtruth is not None:
            write_tum(out / f"{name}_frames_gt.tum", res.groundtruth)
        with (out / f"{name}_relocalization.csv").open("w", newline="") as fh:
            from slam_movable.pipeline import MATCH_COLUMNS

            w = csv.DictWriter(fh, fieldnames=MATCH_COLUMNS)
            w.writeheader()
            w.writerows(res.matches)
    write_json(out / "metrics.json", result.metrics)
    plot_extension(out / "map_extension.png", trajs, result)


def plot_extension(path: Path, trajs: dict, result: ExtensionResult) -> None:
    """Top view of the composed per-day trajectories over their ground truth (the paper's Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for k, (name, (est, gt)) in enumerate(trajs.items()):
        c = f"C{k % 10}"
        if gt is not None and len(gt):
            ax.plot(gt.positions[:, 0], gt.positions[:, 1], color=c, lw=5, alpha=0.25)
        if len(est):
            mae = next((s.mae for s in result.sessions if s.session == name), None)
            lab = f"{name}" + (f" (MAE {mae:.3f} m)" if mae is not None else "")
            ax.plot(est.positions[:, 0], est.positions[:, 1], color=c, lw=1.2, label=lab)
    ax.plot([], [], color="0.5", lw=5, alpha=0.25, label="ground truth (DGPS)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    f = result.fitness
    ax.set_title(f"Map extension, filter {result.filter_mode}: fitness "
                 + ("n/a" if f is None else f"{f:.4f} m^2"))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
