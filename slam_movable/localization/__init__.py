"""Localization in a prior map: initial pose (GPS + rotation sweep + ICP), continuous re-localization."""

from slam_movable.localization.relocalize import GpsDeadReckoning, Match, Relocalizer

__all__ = ["GpsDeadReckoning", "Match", "Relocalizer"]
