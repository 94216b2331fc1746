"""Map store (SQLite), submaps for localization, map building."""

from slam_movable.mapping.store import MapStore, SessionInfo, decode_cloud, encode_cloud

__all__ = ["MapStore", "SessionInfo", "decode_cloud", "encode_cloud"]
