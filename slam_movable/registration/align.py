"""Rigid alignment of corresponding point sets (Kabsch / Umeyama without scale), the project's one solver:
the map-extension fitness (:mod:`slam_movable.eval.extension`) and the odometry ATE
(:mod:`slam_movable.eval.odometry_metrics`) both align with it.

Rows that are not finite in either set (a frame or keyframe without a pose is NaN) are dropped before
the SVD, so it never sees a NaN (``numpy.linalg.LinAlgError: SVD did not converge``);
:func:`finite_pairs` says how many.
"""

from __future__ import annotations

import numpy as np

from slam_movable.types import finite_rows


def finite_pairs(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(src, dst, dropped): the rows of two (N, 3) arrays that are finite in both, and how many were not."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape:
        raise ValueError(f"kabsch: {src.shape} source rows against {dst.shape} target rows")
    ok = finite_rows(src) & finite_rows(dst)
    return src[ok], dst[ok], int(len(ok) - ok.sum())


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """4x4 rigid ``T`` minimising ``sum |T src_i - dst_i|^2`` over corresponding rows of two (N, 3) arrays
    (non-finite rows dropped first; identity when none is left). Fewer than 3 pairs do not fix the
    rotation: the SVD then picks one."""
    src, dst, _ = finite_pairs(src, dst)
    T = np.eye(4)
    if len(src) == 0:
        return T
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T[:3, :3], T[:3, 3] = R, cd - R @ cs
    return T


def kabsch_yaw(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """4x4 ``T`` (a rotation about z and a translation) minimising ``sum |T src_i - dst_i|^2`` over the
    x/y of corresponding rows of two finite (N, 3) arrays, the z offset from their means: a track
    fitted to another when only the heading is unknown (odometry to GPS)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    H = (src[:, :2] - ms[:2]).T @ (dst[:, :2] - md[:2])
    T = rot_z(np.degrees(np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])))
    T[:3, 3] = md - T[:3, :3] @ ms
    return T


def rot_z(deg: float) -> np.ndarray:
    """4x4 rotation by ``deg`` degrees about z."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    return T


def apply(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(N, 3) points moved by the 4x4 ``T``."""
    return np.asarray(xyz, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
