"""The factor-graph back-end (GTSAM iSAM2): keys per session, odometry / GPS / map-match factors."""

from slam_movable.graph.backend import Decision, Diagnostics, GraphBackend, GraphError, key_name

__all__ = ["Decision", "Diagnostics", "GraphBackend", "GraphError", "key_name"]
