"""The feature registration of :class:`slam_movable.odometry.odometry.Odometry`: the SO(3) x R^3 chart
of its increments, the k-d tree, the edge / surface targets, and :func:`solve`, the robust Gauss-Newton
of source features against a target (point-to-line for edges, point-to-plane for surfaces, Geman-McClure
weights, the information's eigen-directions below ``degeneracy_threshold`` left at the start value), with
the closed-form PCA of the neighbourhoods it fits lines and planes to. Split from ``odometry.py``
unchanged (the same operations in the same order)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import small_gicp
from scipy.spatial.transform import Rotation

from slam_movable.odometry.config import RegistrationConfig


# ------------------------------------------------------------------------------------ SE(3) helpers
# The odometry's increments live on SO(3) x R^3, not SE(3): a tangent vector (rx, ry, rz, tx, ty, tz)
# is the rotation vector and the translation as they are. This is not SE(3)'s exponential
# (``gtsam.Pose3.Expmap``, whose translation is V(w) t); the two agree to first order, so the Gauss-Newton
# steps and the covariance keep gtsam's tangent order and meaning, but the odometry's results depend on
# this chart (the constant-velocity prediction, the deskew, the yaw search): it is kept on purpose.
def exp_so3_r3(xi: np.ndarray) -> np.ndarray:
    """(4, 4) of the tangent vector (rx, ry, rz, tx, ty, tz) of SO(3) x R^3: the rotation of the
    rotation vector, the translation as is (not SE(3)'s exponential; see above)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    T[:3, 3] = xi[3:]
    return T


def rigid(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation block projected back onto SO(3) (products of many poses drift off it,
    and the rigid-inverse formula amplifies that drift). ValueError for a non-finite ``T`` (an SVD of it
    would fail with an opaque ``LinAlgError``)."""
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)):
        raise ValueError(f"rigid: the pose holds non-finite values ({int(np.sum(~np.isfinite(T)))} of "
                         f"{T.size} entries NaN or inf): it cannot be projected onto SE(3)")
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


def log_so3_r3(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp_so3_r3`: (rotation vector, translation) = (rx, ry, rz, tx, ty, tz)."""
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


class KdTree:
    """Exact k nearest neighbours of (N, 3) float64 points: small_gicp's C++ k-d tree (nanoflann), one
    thread. Its 5-NN queries take about half the CPU time of scipy's ``cKDTree`` on our feature clouds
    and return the same neighbours in the same (ascending distance) order."""

    def __init__(self, points: np.ndarray):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self._tree = small_gicp.KdTree(self.points, num_threads=1)

    def __len__(self) -> int:
        return len(self.points)

    def query(self, q: np.ndarray, k: int, distance_upper_bound: float = np.inf, workers: int = 1
              ) -> tuple[np.ndarray, np.ndarray]:
        """As ``cKDTree.query`` for k >= 1 (always 2-D results): distances (M, k), ``inf`` where a
        neighbour is not strictly closer than ``distance_upper_bound``, and indices (M, k) int64,
        ``len(self)`` there. ``workers``: query threads (-1: every core)."""
        threads = (os.cpu_count() or 1) if workers < 0 else max(1, workers)
        idx, sq = self._tree.batch_knn_search(np.ascontiguousarray(q, dtype=np.float64), k,
                                              num_threads=threads)
        idx = np.asarray(idx).astype(np.int64)
        d = np.sqrt(np.asarray(sq))
        far = ~(sq < distance_upper_bound * distance_upper_bound)
        if far.any():
            d[far] = np.inf
            idx[far] = len(self.points)
        return d, idx


@dataclass
class Target:
    """Edge and surface clouds (float64 (N, 3)) with their k-d trees."""

    edges: np.ndarray
    surfaces: np.ndarray

    def __post_init__(self) -> None:
        self.edge_tree = KdTree(self.edges) if len(self.edges) >= 5 else None
        self.surf_tree = KdTree(self.surfaces) if len(self.surfaces) >= 5 else None
        # x, y, z as separate contiguous arrays: neighbourhoods are gathered one coordinate at a time
        self.edge_xyz = tuple(np.ascontiguousarray(self.edges[:, d], dtype=np.float64) for d in range(3))
        self.surf_xyz = tuple(np.ascontiguousarray(self.surfaces[:, d], dtype=np.float64) for d in range(3))


@dataclass
class Solution:
    T: np.ndarray
    H: np.ndarray  # information J^T W J (6, 6)
    rows: int
    sigma2: float  # weighted mean squared residual (m^2)
    degenerate: np.ndarray  # (k, 6) unit vectors
    converged: bool


def solve(rc: RegistrationConfig, workers: int, src_edges: np.ndarray, src_surfs: np.ndarray,
          target: Target | None, T0: np.ndarray, anneal: bool = True) -> Solution:
    """Robust Gauss-Newton of ``T`` (target <- source) from ``T0``; ``anneal`` starts with a wide
    robust kernel (for a prediction that may be far off) and narrows it to ``kernel_m``."""
    T = T0.copy()
    H = np.zeros((6, 6))
    rows, sigma2, degenerate, converged = 0, 0.0, np.zeros((0, 6)), False
    if target is None:
        return Solution(T, H, 0, 0.0, np.eye(6), False)
    corr, small_step = None, False
    for it in range(rc.max_iterations):
        # re-associate while the steps are large; near the optimum a Gauss-Newton step on the
        # same pairs is as good and skips the KD-tree queries and the PCA
        if corr is None or not small_step:
            corr = correspondences(rc, workers, src_edges, src_surfs, target, T)
        n, c, p = corr
        rows = len(n)
        if rows < 6:
            break
        R, t = T[:3, :3], T[:3, 3]
        q = p @ R.T + t
        r = np.einsum("ij,ij->i", n, q - c)
        m = n @ R  # R^T n, row-wise
        J = np.hstack([_cross(p, m), m])
        # annealed kernel: wide while the prediction may be far off, kernel_m once close
        k2 = max(rc.kernel_m, rc.max_correspondence_m * 0.5 ** (it + 1) if anneal else 0.0) ** 2
        w = (k2 / (k2 + r * r)) ** 2  # Geman-McClure
        Jw = J * w[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        sigma2 = float(np.sum(w * r * r) / max(np.sum(w), 1e-9))
        lam, V = np.linalg.eigh(H)
        good = lam > rc.degeneracy_threshold
        degenerate = V[:, ~good].T
        dx = -(V[:, good] @ ((V[:, good].T @ g) / lam[good]))
        T = rigid(T @ exp_so3_r3(dx))
        rot_deg, trans_m = np.degrees(np.linalg.norm(dx[:3])), np.linalg.norm(dx[3:])
        small_step = bool(rot_deg < 10 * rc.stop_rotation_deg and trans_m < 10 * rc.stop_translation_m)
        if k2 <= rc.kernel_m ** 2 and rot_deg < rc.stop_rotation_deg and trans_m < rc.stop_translation_m:
            converged = True
            break
    return Solution(T, H, rows, sigma2, degenerate, converged)


def correspondences(rc: RegistrationConfig, workers: int, src_edges: np.ndarray, src_surfs: np.ndarray,
                    target: Target, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows (normal n, point c on the target feature, source point p): residual n . (T p - c).
    An edge gives two rows (the two directions across its line)."""
    ns, cs, ps = [], [], []
    if target.edge_tree is not None and len(src_edges):
        nb, ok, p = neighbours(rc, workers, target.edge_tree, target.edge_xyz, src_edges, T)
        if ok.any():
            p = p[ok]
            mean, lam, _, direction, d = _pca(*(c[ok] for c in nb))
            along = _dot3(d, [u[:, None] for u in direction.T])
            off = np.sqrt(np.maximum(_dot3(d, d) - along ** 2, 0.0)).max(axis=1)
            line = (lam[:, 1] < rc.line_max_ratio * lam[:, 2]) & (off < rc.line_max_distance_m)
            for across in _perpendiculars(direction[line]):  # two directions across the line
                ns.append(across)
                cs.append(mean[line])
                ps.append(p[line])
    if target.surf_tree is not None and len(src_surfs):
        nb, ok, p = neighbours(rc, workers, target.surf_tree, target.surf_xyz, src_surfs, T)
        if ok.any():
            p = p[ok]
            mean, lam, normal, _, d = _pca(*(c[ok] for c in nb))
            thick = np.abs(_dot3(d, [u[:, None] for u in normal.T])).max(axis=1)
            plane = (lam[:, 0] < rc.plane_max_ratio * lam[:, 1]) & (thick < rc.plane_max_thickness_m)
            ns.append(normal[plane])
            cs.append(mean[plane])
            ps.append(p[plane])
    if not ns:
        z = np.zeros((0, 3))
        return z, z, z
    return np.vstack(ns), np.vstack(cs), np.vstack(ps)


def neighbours(rc: RegistrationConfig, workers: int, tree: KdTree, cloud: tuple[np.ndarray, ...],
               src: np.ndarray, T: np.ndarray) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """The ``knn`` nearest target points of each source point moved by ``T``, as x, y, z arrays
    (M, k) gathered from ``cloud`` (the target's coordinates); ``ok``: all k within
    ``max_correspondence_m``."""
    p = src.astype(np.float64)
    q = p @ T[:3, :3].T + T[:3, 3]
    k = min(rc.knn, len(tree))
    d, idx = tree.query(q, k=k, distance_upper_bound=rc.max_correspondence_m, workers=workers)
    ok = np.isfinite(d[:, -1])
    idx = np.where(ok[:, None], idx, 0)
    return tuple(np.take(c, idx) for c in cloud), ok, p  # np.take: several times faster than c[idx]


def _pca(nx: np.ndarray, ny: np.ndarray, nz: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Mean (M, 3), eigenvalues ascending (M, 3), smallest and largest eigenvector (M, 3) each, and the
    deviations from the mean (x, y, z, (M, k) each) of the neighbourhoods given by their coordinates
    ``nx``, ``ny``, ``nz`` (M, k) each."""
    m = [c.mean(axis=1) for c in (nx, ny, nz)]
    x, y, z = (c - mc[:, None] for c, mc in zip((nx, ny, nz), m, strict=True))
    cov = ((x * x).mean(1), (y * y).mean(1), (z * z).mean(1), (x * y).mean(1), (x * z).mean(1),
           (y * z).mean(1))
    lam, v_small, v_large = sym3_eig(cov)
    return np.stack(m, axis=1), lam, v_small, v_large, (x, y, z)


def _dot3(a: tuple[np.ndarray, ...] | list[np.ndarray], b: tuple[np.ndarray, ...] | list[np.ndarray]
          ) -> np.ndarray:
    """Dot products of 3-vectors given by their components, summed as ``(x + z) + y``: the order
    ``np.einsum`` sums three products in (its pairwise SIMD loop), so the results are bit-identical
    to the einsum on (..., 3) arrays this replaces."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]


def _null_vector(a: tuple[np.ndarray, ...], lam: np.ndarray) -> np.ndarray:
    """Unit vector spanning the null space of ``A - lam I`` (A given by its six entries a00, a11, a22,
    a01, a02, a12): the largest cross product of two of its rows."""
    a00, a11, a22, a01, a02, a12 = a
    r0 = (a00 - lam, a01, a02)
    r1 = (a01, a11 - lam, a12)
    r2 = (a02, a12, a22 - lam)
    def cross(u: tuple, v: tuple) -> tuple:
        return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])

    best = cross(r0, r1)
    best_n = _dot3(best, best)
    for u, v in ((r0, r2), (r1, r2)):
        c = cross(u, v)
        n = _dot3(c, c)
        take = n > best_n
        best = tuple(np.where(take, ci, bi) for ci, bi in zip(c, best, strict=True))
        best_n = np.where(take, n, best_n)
    norm = np.sqrt(best_n)
    ok = norm > 1e-30
    div = np.maximum(norm, 1e-30)
    return np.stack([np.where(ok, b / div, fill) for b, fill in zip(best, (0.0, 0.0, 1.0), strict=True)],
                    axis=1)


def sym3_eig(A: np.ndarray | tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form eigen-decomposition of symmetric 3x3 matrices (M, 3, 3), or their six entries
    (a00, a11, a22, a01, a02, a12) (trigonometric method, ~10x faster than a LAPACK call per matrix):
    eigenvalues ascending (M, 3), the eigenvectors of the smallest and of the largest. Vectors are
    arbitrary where those eigenvalues repeat."""
    if isinstance(A, np.ndarray):
        A = (A[:, 0, 0], A[:, 1, 1], A[:, 2, 2], A[:, 0, 1], A[:, 0, 2], A[:, 1, 2])
    a00, a11, a22, a01, a02, a12 = A
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = np.sqrt(np.maximum(p2, 0.0) / 6.0)
    ps = np.where(p > 1e-30, p, 1.0)
    b00, b11, b22 = (a00 - q) / ps, (a11 - q) / ps, (a22 - q) / ps
    b01, b02, b12 = a01 / ps, a02 / ps, a12 / ps
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    big = q + 2.0 * p * np.cos(phi)
    small = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    mid = 3.0 * q - big - small
    lam = np.stack([small, mid, big], axis=1)
    return lam, _null_vector(A, small), _null_vector(A, big)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _perpendiculars(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (M, 3) perpendicular to the unit directions ``d`` and to each other."""
    helper = np.where(np.abs(d[:, [0]]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = _cross(d, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, _cross(d, e1)
