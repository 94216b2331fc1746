"""Map store (SQLite), submaps for localization, map building."""

from slam_movable.mapping.store import (
    KeyframeGps,
    MapMatchRecord,
    MapStore,
    OdometryRecord,
    PriorRecord,
    SessionInfo,
    decode_cloud,
    encode_cloud,
)

__all__ = ["KeyframeGps", "MapMatchRecord", "MapStore", "OdometryRecord", "PriorRecord", "SessionInfo",
           "decode_cloud", "encode_cloud"]
