"""Registration: PCL fitness definition, ICP recovers known transforms, both backends agree."""

from __future__ import annotations

import numpy as np
import pytest

from slam_movable.config import default_config
from slam_movable.registration import Target, fitness_score_points, register, voxel_downsample
from slam_movable.types import invert, make_pose, transform_points


def scene(seed: int = 0, n: int = 20000) -> np.ndarray:
    """Walls, boxes (cars) and poles of a 60 x 60 m lot, no ground: (n, 3) world metres."""
    rng = np.random.default_rng(seed)
    parts = []
    for x0, y0, x1, y1 in [(-30, -30, 30, -30), (-30, 30, 30, 30), (-30, -30, -30, 30), (30, -30, 30, 10)]:
        t = rng.random(n // 8)
        parts.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), rng.random(n // 8) * 4]))
    for _ in range(12):
        c = rng.uniform(-22, 22, 2)
        yaw = rng.uniform(0, np.pi)
        u = rng.uniform(-1, 1, (n // 40, 3)) * [2.2, 0.9, 0.75]
        face = rng.integers(0, 3, len(u))
        u[np.arange(len(u)), face] = np.sign(u[np.arange(len(u)), face]) * [2.2, 0.9, 0.75][0]
        u[:, 2] += 0.75
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        parts.append(np.column_stack([u[:, :2] @ R.T + c, u[:, 2]]))
    for _ in range(10):
        c = rng.uniform(-25, 25, 2)
        a = rng.uniform(0, 2 * np.pi, n // 100)
        ring = np.column_stack([c[0] + 0.15 * np.cos(a), c[1] + 0.15 * np.sin(a), rng.random(len(a)) * 5])
        parts.append(ring)
    return np.vstack(parts)


def yaw_pose(deg: float, t) -> np.ndarray:
    a = np.radians(deg)
    return make_pose(np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]), t)


def test_fitness_is_pcl_mean_squared_nearest_distance():
    target = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    source = np.array([[0.1, 0, 0], [10.0, 0.2, 0], [50.0, 0, 0]])
    f = fitness_score_points(source, target, np.eye(4), max_range_m=1.0)
    assert f.score == pytest.approx((0.1 ** 2 + 0.2 ** 2) / 2)  # the far point is out of range
    assert f.inliers == 2 and f.overlap == pytest.approx(2 / 3)
    moved = fitness_score_points(source, target, make_pose(t=[0.0, -0.2, 0.0]), max_range_m=1.0)
    assert moved.score == pytest.approx((0.1 ** 2 + 0.2 ** 2 + 0.0) / 2 + 0.0, abs=0.03)
    assert fitness_score_points(source, target, make_pose(t=[0, 5.0, 0]), 1.0).score == float("inf")


@pytest.mark.parametrize("backend", ["small_gicp", "open3d"])
def test_icp_recovers_known_transform(backend):
    cfg = default_config().replace("localization", icp={"backend": backend})
    world = scene()
    T_true = yaw_pose(7.0, [1.2, -0.8, 0.05])  # T_world_sensor
    rng = np.random.default_rng(1)
    src = transform_points(invert(T_true), world[rng.random(len(world)) < 0.5]) + rng.normal(0, 0.02, (1, 3))
    target = Target(world, cfg.localization.icp, voxel_m=0.1)
    res = register(src, target, np.eye(4), 1.0, max_correspondence_m=3.0, max_iterations=50)
    res = register(src, target, res.T, 1.0)
    err = invert(T_true) @ res.T
    assert np.linalg.norm(err[:3, 3]) < 0.05
    assert abs(np.degrees(np.arctan2(err[1, 0], err[0, 0]))) < 0.3
    assert res.fitness < default_config().paper.localization.reloc_fitness_max
    # and the same cloud 2.5 m off (one parking slot) scores worse
    off = target.fitness(voxel_downsample(src, 0.25), make_pose(t=[2.5, 0, 0]) @ res.T, 1.0)
    assert off.score > res.fitness and off.overlap < res.overlap


def test_empty_and_tiny_clouds_do_not_crash():
    cfg = default_config()
    target = Target(scene(n=2000), cfg.localization.icp)
    res = register(np.zeros((0, 3)), target, np.eye(4), 1.0)
    assert not res.converged and res.fitness == float("inf")
    res = register(scene(n=2000), Target(np.zeros((0, 3)), cfg.localization.icp), np.eye(4), 1.0)
    assert res.fitness == float("inf")
    nan_cloud = np.full((50, 3), np.nan)
    assert len(voxel_downsample(nan_cloud, 0.2)) == 0


@pytest.mark.parametrize("backend", ["small_gicp", "open3d"])
def test_a_prepared_source_registers_as_its_points_do(backend):
    """``prepare_source`` once, then many starts (the heading retries): every result equals that of
    the raw points (bit for bit on small_gicp, the default; Open3D's threaded sums vary in the last
    digits from call to call); a prepared source at another voxel size is refused, not silently used."""
    from slam_movable.registration.icp import prepare_source

    cfg = default_config().replace("localization", icp={"backend": backend})
    world = scene(3)
    T_true = yaw_pose(4.0, [0.6, 0.3, 0.0])
    src = transform_points(invert(T_true), world[::2])
    target = Target(world, cfg.localization.icp, voxel_m=0.1)
    prepared = prepare_source(src, target)
    assert len(prepared) == len(voxel_downsample(src, cfg.localization.icp.downsample_m))
    for deg in (-6.0, 0.0, 6.0):
        start = yaw_pose(deg, [0.5, 0.2, 0.0])
        a, b = register(src, target, start, 1.0), register(prepared, target, start, 1.0)
        assert a.n_source == b.n_source
        if backend == "small_gicp":
            assert np.array_equal(a.T, b.T) and a.fitness == b.fitness
        else:
            assert np.allclose(a.T, b.T, atol=1e-6) and a.fitness == pytest.approx(b.fitness, rel=1e-6)
    with pytest.raises(ValueError, match="prepared at"):
        register(prepared, target, np.eye(4), 1.0, downsample_m=1.0)
