"""Checks of a finished localization run that the user must hear about: warned once (logger
``slam_movable.localization``) and recorded under ``warnings`` in the run's metrics.json."""

from __future__ import annotations

import logging

from slam_movable.config import Config

log = logging.getLogger("slam_movable.localization")


def initial_pose_warning(matches: list[dict], frames: int, cfg: Config) -> str | None:
    """The warning when no initial pose was found: every initial-pose attempt (made only when a GPS
    fix is recent) rejected, i.e. GPS and map never agreed; or no attempt at all (no GPS fix). None
    when an initial pose was found."""
    initial = [m for m in matches if m.get("kind") == "initial"]
    if any(m.get("fitness_ok") for m in initial):
        return None
    if not initial:
        if not frames:
            return None
        return (f"no initial pose in {frames} frames: no GPS fix came within "
                f"{cfg.localization.initial.max_gps_age_s:g} s of a keyframe, so no initial-pose attempt "
                f"was made; the trajectory is odometry alone")
    best = min(float(m["fitness"]) for m in initial)
    return (f"GPS and the map never agreed: all {len(initial)} initial-pose attempts (at the GPS "
            f"position, rotation sweep + ICP) were rejected while GPS fixes kept arriving (best fitness "
            f"{best:.3f} m^2, threshold {cfg.paper.localization.init_fitness_max:g}); no initial pose, the "
            f"trajectory is GPS dead reckoning. Is the GPS in the map's frame, and is this the mapped "
            f"place?")


def run_warnings(res, cfg: Config, label: str = "") -> list[str]:
    """Warnings about a :class:`~slam_movable.pipeline.LocalizationResult`, each logged once."""
    out = [w for w in (initial_pose_warning(res.matches, len(res.records), cfg),) if w]
    for w in out:
        log.warning("%s%s", f"{label}: " if label else "", w)
    return out
