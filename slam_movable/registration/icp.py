"""ICP over fast C++: small_gicp (default) or Open3D, both scored with PCL's fitness.

A :class:`Target` is prepared once (downsampled, k-d tree, covariances/normals) and matched many
times: the initial pose sweeps 8 rotations against one target; re-localization reuses the submap
until the vehicle moves on. All clouds are (N, 3) metres; ``T`` is always ``T_target_source``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import small_gicp

from slam_movable.registration.fitness import Fitness, fitness_score
from slam_movable.types import finite_rows

if TYPE_CHECKING:  # the ICP settings live in configs/localization.yaml
    from slam_movable.localization.config import IcpParams

_SMALL_GICP_TYPE = {"icp": "ICP", "plane_icp": "PLANE_ICP", "gicp": "GICP"}


def min_points(method: str) -> int:
    """Points a cloud needs for ``method``: point-to-point ICP 3 (a rigid fit); the plane / GICP
    variants 10 (normals or covariances from 10 neighbours)."""
    return 3 if method == "icp" else 10


@dataclass
class RegistrationResult:
    """``T`` = T_target_source after ICP; ``fitness`` = PCL fitness score (m^2) at ``T``."""

    T: np.ndarray
    fitness: float
    overlap: float
    converged: bool
    iterations: int
    time_ms: float
    n_source: int = 0  # source points registered (after the downsampling)


def voxel_downsample(xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """Centroid per ``voxel_m`` cube (small_gicp, single thread: deterministic); (M, 3) float64 with
    non-finite points dropped. ``voxel_m <= 0`` keeps every finite point.

    The feature odometry uses :func:`slam_movable.features.extractor.voxel_centroids` instead: the same
    centroids, in another order and type (see there), which its results depend on."""
    xyz = np.asarray(xyz, dtype=np.float64)[:, :3]
    xyz = xyz[finite_rows(xyz)]
    if voxel_m <= 0 or len(xyz) == 0:
        return xyz
    return np.asarray(small_gicp.voxelgrid_sampling(xyz, voxel_m, 1).points())[:, :3].copy()


class Target:
    """A registration target prepared for one backend (and for fitness queries)."""

    def __init__(self, xyz: np.ndarray, params: IcpParams, voxel_m: float = 0.0):
        self.params = params
        self.points = voxel_downsample(xyz, voxel_m)
        self.tree = small_gicp.KdTree(self.points, num_threads=params.threads) if len(self.points) else None
        self._sg_cloud: small_gicp.PointCloud | None = None
        self._o3d = None
        if len(self.points) >= min_points(params.method):
            if params.backend == "small_gicp":
                self._sg_cloud = small_gicp.PointCloud(self.points)
                if params.method == "gicp":
                    small_gicp.estimate_covariances(self._sg_cloud, self.tree, num_neighbors=10,
                                                   num_threads=params.threads)
                elif params.method == "plane_icp":
                    small_gicp.estimate_normals(self._sg_cloud, self.tree, num_neighbors=10,
                                               num_threads=params.threads)
            else:
                import open3d as o3d

                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
                if params.method == "plane_icp":
                    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(10))
                self._o3d = pc

    def __len__(self) -> int:
        return len(self.points)

    def fitness(self, source: np.ndarray, T: np.ndarray, max_range_m: float) -> Fitness:
        if self.tree is None:
            return Fitness(float("inf"), 0.0, 0)
        return fitness_score(source, self.tree, T, max_range_m, self.params.threads)


class Source:
    """A source cloud prepared once for many registrations against targets of the same params (the
    re-localization's heading retries, the initial pose's hypotheses): downsampled, and for small_gicp
    its point cloud with covariances. :func:`register` prepares one itself when given points; the
    results are the same either way (every step is deterministic)."""

    def __init__(self, xyz: np.ndarray, params: IcpParams, voxel_m: float):
        t0 = time.perf_counter()
        self.params = params
        self.voxel_m = voxel_m
        self.points = voxel_downsample(xyz, voxel_m)
        self._sg: small_gicp.PointCloud | None = None
        self.prep_ms = (time.perf_counter() - t0) * 1e3  # the downsampling (and the covariances, once made)

    def __len__(self) -> int:
        return len(self.points)

    def small_gicp_cloud(self) -> small_gicp.PointCloud:
        if self._sg is None:
            t0 = time.perf_counter()
            self._sg = small_gicp.PointCloud(self.points)
            if self.params.method == "gicp":
                small_gicp.estimate_covariances(self._sg, num_neighbors=10, num_threads=self.params.threads)
            self.prep_ms += (time.perf_counter() - t0) * 1e3
        return self._sg


def prepare_source(source: np.ndarray, target: Target, downsample_m: float | None = None) -> Source:
    """``source`` (N, 3) prepared for :func:`register` against targets with ``target``'s params, at
    their ``downsample_m`` unless given."""
    p = target.params
    return Source(source, p, p.downsample_m if downsample_m is None else downsample_m)


def register(source: np.ndarray | Source, target: Target, init: np.ndarray, fitness_range_m: float,
             max_correspondence_m: float | None = None, max_iterations: int | None = None,
             downsample_m: float | None = None) -> RegistrationResult:
    """ICP of ``source`` (N, 3, source frame; or a :class:`Source` prepared by :func:`prepare_source`,
    whose downsampling then holds) onto ``target`` starting at ``init`` (T_target_source);
    ``fitness_range_m`` is PCL's fitness max range; the other arguments override the target's params.
    ``time_ms`` includes the source's preparation when this call made it, not a prepared one's."""
    p = target.params
    t0 = time.perf_counter()
    corr = p.max_correspondence_m if max_correspondence_m is None else max_correspondence_m
    iters = p.max_iterations if max_iterations is None else max_iterations
    if not isinstance(source, Source):
        source = prepare_source(source, target, downsample_m)
    elif downsample_m is not None and downsample_m != source.voxel_m:
        raise ValueError(f"register: source prepared at {source.voxel_m} m, asked for {downsample_m} m")
    src = source.points
    init = np.asarray(init, dtype=np.float64)
    if len(src) < min_points(p.method) or len(target) < min_points(p.method):
        return RegistrationResult(init.copy(), float("inf"), 0.0, False, 0, (time.perf_counter() - t0) * 1e3,
                                  len(src))
    if p.backend == "small_gicp":
        sg_src = source.small_gicp_cloud()
        res = small_gicp.align(target._sg_cloud, sg_src, target.tree, init_T_target_source=init,
                               registration_type=_SMALL_GICP_TYPE[p.method], max_correspondence_distance=corr,
                               num_threads=p.threads, max_iterations=iters)
        T, converged, n_iter = np.asarray(res.T_target_source), bool(res.converged), int(res.iterations)
    else:
        import open3d as o3d

        reg = o3d.pipelines.registration
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
        crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters)
        if p.method == "gicp":  # Open3D estimates the covariances itself (pre-set ones give NaN)
            res = reg.registration_generalized_icp(pc, target._o3d, corr, init,
                                                   reg.TransformationEstimationForGeneralizedICP(), crit)
        else:
            est = reg.TransformationEstimationPointToPoint() if p.method == "icp" \
                else reg.TransformationEstimationPointToPlane()
            res = reg.registration_icp(pc, target._o3d, corr, init, est, crit)
        T, converged, n_iter = np.asarray(res.transformation).copy(), True, iters
    fit = target.fitness(src, T, fitness_range_m)
    return RegistrationResult(T, fit.score, fit.overlap, converged, n_iter, (time.perf_counter() - t0) * 1e3,
                              len(src))
