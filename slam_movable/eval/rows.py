"""Rows of a run's match log (relocalization.csv): one per map-match attempt and per integrity event,
built from the typed :class:`~slam_movable.loops.localization.Attempt` entries of a run."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from slam_movable.localization.integrity import IntegrityEvent
from slam_movable.localization.relocalize import Match
from slam_movable.loops.localization import Attempt

#: columns of relocalization.csv (one row per match attempt and per integrity event)
MATCH_COLUMNS = ["frame", "accepted", "fitness", "map_keyframe", "kind", "fitness_ok", "overlap", "icp_ms",
                 "reason", "gps_chi2", "rival_fitness", "hypotheses"]


def _num(v: float, nd: int = 4) -> float | str:
    return round(float(v), nd) if np.isfinite(v) else ""


def match_row(index: int, match: Match, accepted: bool) -> dict:
    return {"frame": index, "accepted": int(accepted), "fitness": float(match.fitness),
            "map_keyframe": f"{match.map_letter}{match.map_idx}" if match.map_idx >= 0 else "",
            "fitness_ok": int(match.accepted), "overlap": round(float(match.overlap), 4),
            "kind": match.kind, "icp_ms": round(match.time_ms, 2), "reason": match.reason,
            "gps_chi2": _num(match.gps_chi2, 3), "rival_fitness": _num(match.rival_fitness),
            "hypotheses": match.hypotheses or ""}


def event_row(index: int, ev: IntegrityEvent) -> dict:
    """An integrity event as a row (kind = the event, reason = its detail)."""
    return {"frame": index, "accepted": 0, "fitness": "", "map_keyframe": "", "fitness_ok": "",
            "overlap": "", "kind": ev.kind, "icp_ms": "", "reason": ev.detail, "gps_chi2": _num(ev.chi2, 3),
            "rival_fitness": "", "hypotheses": ""}


def match_rows(attempts: Iterable[Attempt]) -> list[dict]:
    """The rows of relocalization.csv, in the run's order."""
    rows = []
    for a in attempts:
        if a.match is not None:
            rows.append(match_row(a.frame, a.match, a.accepted))
        elif a.event is not None:
            rows.append(event_row(a.frame, a.event))
    return rows
