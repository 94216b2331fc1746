"""slam-movable: LiDAR localization and multi-day mapping with movable objects removed by a learned
dual-view segmenter (Vaquero et al.), in one GTSAM iSAM2 graph.

The streaming API (docs/api.md)::

    from slam_movable import Localizer
    with Localizer.open("map.db", config="my.yaml") as loc:
        est = loc.step(points, stamp, gps=None)

:class:`Localizer`, :class:`Odometry`, :class:`MapBuilder` and :class:`Estimate` are imported on first
use (``import slam_movable`` stays light for the command line and the readers)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from slam_movable.loops.api import Estimate, Localizer, MapBuilder, Odometry

__all__ = ["Estimate", "Localizer", "MapBuilder", "Odometry"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from slam_movable.loops import api

        return getattr(api, name)
    raise AttributeError(f"module 'slam_movable' has no attribute {name!r}")
