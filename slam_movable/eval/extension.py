"""Multi-day map extension (paper Sec. IV-C) as an experiment: map the first sequence, then localize
every next one in the map so far and append it to the map as a new session
(:func:`slam_movable.loops.extension.extend_session`), and score the result with the paper's map-extension
fitness.

Poses are T_world_sensor in the map's ENU world frame (metres). A keyframe without a finite pose or
DGPS (none should be stored; the counts say so) is left out of every alignment, so that no NaN reaches
an SVD.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from slam_movable.config import Config
from slam_movable.errors import DataError, OutputError, SlamMovableError
from slam_movable.io import open_sequence
from slam_movable.localization.checks import run_warnings
from slam_movable.localization.config import IcpParams
from slam_movable.loops.extension import extend_session
from slam_movable.loops.frontend import FrontEnd
from slam_movable.loops.mapping import build_map
from slam_movable.mapping.store import MapStore
from slam_movable.registration.align import apply, finite_pairs, kabsch
from slam_movable.registration.icp import Target, register
from slam_movable.types import Trajectory, finite_rows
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


# ======================================================================================== fitness
def extension_fitness(est: np.ndarray, gt: np.ndarray, iterations: int = 30) -> tuple[float, np.ndarray]:
    """The paper's map-extension fitness (m^2): ``est`` (N, 3) composed estimated positions aligned to the
    ground-truth positions ``gt`` (M, 3) by point-to-point ICP
    (:func:`slam_movable.registration.icp.register`: every point, no correspondence limit, started from
    identity: the map is georeferenced), then the mean squared nearest-neighbour distance (PCL's
    getFitnessScore, all points). Non-finite rows of either are
    left out. Returns (fitness, T_gt_est); NaN with fewer than 3 finite rows."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    est, gt = est[finite_rows(est)], gt[finite_rows(gt)]
    if len(est) < 3 or len(gt) < 3:
        return float("nan"), np.eye(4)
    res = register(est, Target(gt, _ALL_POINTS_ICP), np.eye(4), fitness_range_m=np.inf,
                   max_iterations=iterations)
    return res.fitness, res.T


#: point-to-point ICP over every point (no downsampling, no correspondence limit)
_ALL_POINTS_ICP = IcpParams(backend="small_gicp", method="icp", max_correspondence_m=1e9, max_iterations=30,
                            downsample_m=0.0, threads=1)


def session_trajectories(store: MapStore) -> dict[str, tuple[Trajectory, Trajectory | None]]:
    """session name -> (stored keyframe trajectory, DGPS keyframe trajectory or None)."""
    out = {}
    for s in store.sessions():
        kfs = store.keyframes(s.id)
        est = Trajectory.from_list([k.stamp for k in kfs], [k.pose for k in kfs])
        gt = None
        if kfs and all(k.dgps is not None for k in kfs):
            gt = Trajectory.from_list([k.stamp for k in kfs], [k.dgps for k in kfs if k.dgps is not None])
        out[s.name] = (est, gt)
    return out


def _mae(est: np.ndarray, gt: np.ndarray) -> float | None:
    e, g, _ = finite_pairs(est, gt)
    return float(np.linalg.norm(e - g, axis=1).mean()) if len(e) else None


def map_fitness(store: MapStore) -> dict:
    """Map-extension fitness of every session of ``store`` composed (m^2) and per-session MAE (m).
    ``keyframes_non_finite``: keyframes left out because their pose or DGPS is not finite."""
    trajs = session_trajectories(store)
    pairs = [(e.positions, g.positions) for e, g in trajs.values() if g is not None and len(e)]
    per = {name: (_mae(e.positions, g.positions) if g is not None and len(e) else None)
           for name, (e, g) in trajs.items()}
    if not pairs or len(pairs) != len(trajs):
        return {"fitness": None, "fitness_corresponding": None, "mae_per_session": per}
    E, G, dropped = finite_pairs(np.vstack([p[0] for p in pairs]), np.vstack([p[1] for p in pairs]))
    if dropped:
        log.warning("%s: %d keyframe(s) without a finite pose or DGPS left out of the fitness", store.path,
                    dropped)
    if len(E) < 3:  # too few keyframes to align: no fitness (None, never NaN)
        return {"fitness": None, "fitness_corresponding": None, "mae_per_session": per, "keyframes": len(E),
                "keyframes_non_finite": dropped}
    fit, T = extension_fitness(E, G)
    Tc = kabsch(E, G)  # the same with known correspondences (rows match by keyframe)
    corr = float(np.mean(np.sum((apply(Tc, E) - G) ** 2, axis=1)))
    raw = float(np.mean(np.sum((E - G) ** 2, axis=1)))
    # the same over the sessions whose poses are estimated (a GT-Map session scores 0 by construction)
    infos = {s.name: s for s in store.sessions()}
    own = [finite_pairs(e.positions, g.positions)[:2] for n, (e, g) in trajs.items()
           if g is not None and len(e) and infos[n].pose_source != "dgps"]
    fit_own = extension_fitness(np.vstack([o[0] for o in own]), np.vstack([o[1] for o in own]))[0] \
        if own else None
    fit_own = fit_own if fit_own is not None and np.isfinite(fit_own) else None
    return {"fitness": fit, "fitness_corresponding": corr, "mse_unaligned": raw,
            "fitness_estimated_sessions": fit_own, "alignment_T_gt_est": T.tolist(), "mae_per_session": per,
            "keyframes": len(E), "keyframes_non_finite": dropped}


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


def _add_days(store: MapStore, store_path: Path, sequences: list[str], datasets: list, cfg: Config,
              filter_mode: str, fe: FrontEnd, progress: bool, joint: bool, recorder: Recorder
              ) -> tuple[list[SessionMetrics], dict, list[str]]:
    """Map the first sequence unless the map holds sessions, then add every next one as a new day (a
    fresh front end each; ``fe`` for the first). Returns (per-session metrics, localization result per
    added day, warnings)."""
    from slam_movable.eval.metrics import localization_metrics

    sessions: list[SessionMetrics] = []
    runs: dict = {}
    warnings: list[str] = []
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
                                   front_end=fe if n == 0 else FrontEnd.build(cfg, filter_mode), joint=joint,
                                   recorder=recorder)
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
    return sessions, runs, warnings


def extend_map(dataset_root: Path, sequences: list[str], store_path: Path, cfg: Config, filter_mode: str,
               frames: int | None = None, out: Path | None = None, progress: bool = True,
               joint: bool = True, recorder: Recorder = NO_RECORDER) -> ExtensionResult:
    """Map ``sequences[0]`` (skipped when the map already holds a session of that sequence; an existing
    map file is extended as it is), then add each next sequence as a new session localized in, and
    jointly optimised with, the map so far. ``frames`` caps the frames of each sequence (a section, as
    in the paper). With ``out``, writes the run folder
    (:func:`slam_movable.eval.run_folder.write_extension_run`). ``joint=False`` is the ablation where
    earlier sessions are held by tight priors (``localize``) and never rewritten. ``recorder``
    (slam_movable.viz) records each added day under its session name."""
    from slam_movable.eval.run_folder import write_extension_run

    if not sequences:
        raise DataError("extend-map: no sequence given")
    dataset_root, store_path = Path(dataset_root), Path(store_path)
    # fail before touching the map
    datasets = [open_sequence(dataset_root, s, frames, cfg.sensor) for s in sequences]
    fe = FrontEnd.build(cfg, filter_mode)  # a missing learned filter fails before the map is touched
    created = not store_path.exists()
    t_all = time.perf_counter()
    try:
        with MapStore(store_path, create=True, zlib_level=cfg.mapping.zlib_level) as store:
            sessions, runs, warnings = _add_days(store, store_path, sequences, datasets, cfg, filter_mode, fe,
                                                 progress, joint, recorder)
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
               "keyframes_non_finite": fit.get("keyframes_non_finite", 0),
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
