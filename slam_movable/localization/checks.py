"""Checks of a localization run that the user must hear about.

Before the run (called by the ``localize`` and ``extend-map`` commands): the data's GPS against the
map's georeference (:func:`check_gps_near_map`, :func:`check_extension_gps`), a DataError when every
fix lies farther than ``sensor.gps.max_map_distance_m`` from the map ("the GPS is 111 km from the
map"). After it: warnings, logged once (logger ``slam_movable.localization``) and recorded under
``warnings`` in the run's metrics.json."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from slam_movable.config import Config
from slam_movable.errors import DataError
from slam_movable.geodesy import describe_distance
from slam_movable.io.base import Dataset
from slam_movable.types import GpsFix

log = logging.getLogger("slam_movable.localization")


def initial_pose_warning(attempts: Iterable[Any], frames: int, cfg: Config, fixes_came: bool = False
                         ) -> str | None:
    """The warning when no initial pose was found: every initial-pose attempt (made only when a GPS
    fix is recent) rejected, i.e. GPS and map never agreed; or no attempt at all (no GPS fix, or with
    ``fixes_came`` fixes that all lay too far from the map). None when an initial pose was found.
    ``attempts``: a run's match log (``LocalizationResult.attempts``)."""
    initial = [a.match for a in attempts if a.match is not None and a.match.kind == "initial"]
    if any(m.accepted for m in initial):
        return None
    if not initial:
        if not frames:
            return None
        if fixes_came:  # fixes on time, but none near enough to the map for an attempt
            return (f"no initial pose in {frames} frames: GPS fixes came, but none within "
                    f"localization.initial.submap_radius_m = {cfg.localization.initial.submap_radius_m:g} m "
                    f"of a map keyframe, so no initial-pose attempt was made; the trajectory is GPS dead "
                    f"reckoning. Is the GPS in the map's frame, and is this the mapped place?")
        return (f"no initial pose in {frames} frames: no GPS fix came within "
                f"{cfg.localization.initial.max_gps_age_s:g} s of a keyframe, so no initial-pose attempt "
                f"was made; the trajectory is odometry alone")
    best = min(float(m.fitness) for m in initial)
    return (f"GPS and the map never agreed: all {len(initial)} initial-pose attempts (at the GPS "
            f"position, rotation sweep + ICP) were rejected while GPS fixes kept arriving (best fitness "
            f"{best:.3f} m^2, threshold {cfg.paper.localization.init_fitness_max:g}); no initial pose, the "
            f"trajectory is GPS dead reckoning. Is the GPS in the map's frame, and is this the mapped "
            f"place?")


def run_warnings(res, cfg: Config, label: str = "") -> list[str]:
    """Warnings about a :class:`~slam_movable.loops.localization.LocalizationResult`, each logged once."""
    first = initial_pose_warning(res.attempts, len(res.records), cfg, gps_came(res.records))
    out = [w for w in (first,) if w]
    for w in out:
        log.warning("%s%s", f"{label}: " if label else "", w)
    return out


def gps_came(records: Iterable[Any]) -> bool:
    """Whether GPS fixes reached a run before its initial pose: a frame not yet localized whose pose is
    finite holds GPS dead reckoning (without a fix it is NaN)."""
    return any(not r.localized and not r.skipped and bool(np.all(np.isfinite(r.online))) for r in records)


def gps_positions(ds: Dataset) -> tuple[np.ndarray, list[tuple[int, GpsFix]]] | None:
    """(ENU positions (N, 3) of the frames' valid GPS fixes in ``ds``'s world frame, (frame index, fix)
    of each), from what the reader knows on open (``frame_gps``: no scan read); None when the reader
    cannot tell, has no geodetic origin or no valid fix."""
    fixes = getattr(ds, "frame_gps", None)  # readers with GPS (KITTI, bags) and FirstFrames have it
    if fixes is None or ds.origin is None:
        return None
    used = [(i, f) for i, f in enumerate(fixes) if f is not None and f.valid]
    if not used:
        return None
    lat, lon, alt = (np.array([getattr(f, k) for _, f in used]) for k in ("lat", "lon", "alt"))
    return np.atleast_2d(ds.origin.to_enu(lat, lon, alt)), used


def check_gps_near_map(ds: Dataset, map_xy: np.ndarray, cfg: Config, data: object, map_name: object) -> None:
    """DataError, before any work, when every GPS fix of ``ds`` lies farther (x/y) than
    ``sensor.gps.max_map_distance_m`` from the map's keyframes ``map_xy`` (N, >= 2: x, y in the map's
    ENU world frame, its georeference): such GPS is in another frame or another place, and the run
    would end with nothing localized. ``data`` and ``map_name`` name the two in the message. Nothing is
    checked when the data has no GPS (or no geodetic origin) or the map no keyframe."""
    found = gps_positions(ds)
    map_xy = np.asarray(map_xy, dtype=np.float64).reshape(len(map_xy), -1)[:, :2]
    if found is None or not len(map_xy):
        return
    enu, used = found
    dist = np.atleast_1d(np.asarray(cKDTree(map_xy).query(enu[:, :2])[0], dtype=np.float64))
    k = int(np.argmin(dist))
    d, bound = float(dist[k]), cfg.sensor.gps.max_map_distance_m
    if d <= bound:
        return
    frame, fix = used[k]
    raise DataError(f"{data}: the GPS is {describe_distance(d)} from the map {map_name}: the nearest of "
                    f"its {len(used)} fixes (frame {frame}, lat {fix.lat:.6f} lon {fix.lon:.6f}) lies "
                    f"{d:,.0f} m from the nearest map keyframe, beyond sensor.gps.max_map_distance_m = "
                    f"{bound:g} m. Is this the mapped place, and is the GPS in the map's frame (the same "
                    f"geodetic origin)?")


def check_extension_gps(root: Path, sequences: Sequence[str], map_path: Path, cfg: Config,
                        frames: int | None = None, fresh: bool = False) -> None:
    """:func:`check_gps_near_map` for ``extend-map``, before any work: each sequence's GPS against the
    map's keyframes, or -- for a map made anew (none at ``map_path``, or ``fresh``) -- each next
    sequence's GPS against the first one's fixes, where the new map is built."""
    from slam_movable.io import open_sequence
    from slam_movable.mapping.store import MapStore

    todo = [(s, open_sequence(root, s, frames, cfg.sensor)) for s in sequences]
    ref: np.ndarray | None = None
    ref_name = str(map_path)
    if not fresh and Path(map_path).is_file():
        with MapStore(map_path) as store:
            kfs = store.keyframes()
        if kfs:
            ref = np.array([k.pose[:2, 3] for k in kfs])
    if ref is None and todo:
        first, ds0 = todo.pop(0)
        found = gps_positions(ds0)
        if found is None:
            return
        ref, ref_name = found[0], f"{map_path} (to be built from sequence {first}, its GPS)"
    if ref is None:
        return
    for seq, ds in todo:
        check_gps_near_map(ds, ref, cfg, f"{root} sequence {seq}", ref_name)
