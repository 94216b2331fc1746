"""Learned movable-object filter (paper Sec. III-A): front-view and bird's-eye-view nets, their
projections and ground-truth masks, the loss, training, and the 3D fusion that removes movable points.

Import :class:`MovableFilter` from :mod:`slam_movable.segmentation.filter`; torch is imported only
when a learned filter is built.
"""
