"""HDL-64E raycaster on tiny scenes: laser table, rings, noise, ego motion during the sweep, labels."""

from __future__ import annotations

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.sim.mesh import box, concat, grid
from slam_movable.sim.sensor import Lidar, Mover, StaticScene, moving_label

CFG = default_config()
G_SEM = np.array([sk.ROAD], np.uint16)
G_REFL = np.array([0.2], np.float32)


def _scene(wall_x: float = 20.0) -> StaticScene:
    xs = np.arange(-60, 61, 2.0)
    ground = grid(xs, xs, np.zeros((len(xs), len(xs))), sk.ROAD, 0.2)
    wall = box((wall_x + 0.5, 0.0, 3.0), (1.0, 80.0, 6.0), sk.BUILDING, 0.6)
    dark = box((0.0, -wall_x - 0.5, 3.0), (80.0, 1.0, 6.0), sk.BUILDING, 0.1)
    rear = box((-wall_x - 0.5, 0.0, 3.0), (1.0, 30.0, 6.0), sk.FENCE, 0.4)
    return StaticScene(
        ground, concat([wall, dark, rear]), lambda x, y: np.zeros(len(x), np.uint8), G_SEM, G_REFL
    )


def _still(lidar: Lidar, x: float = 0.0) -> np.ndarray:
    T = np.tile(np.eye(4), (lidar.cols, 1, 1))
    T[:, 0, 3] = x
    T[:, 2, 3] = CFG.sensor.mount_height_m
    return T


@pytest.fixture(scope="module")
def lidar() -> Lidar:
    return Lidar(CFG.sensor, CFG.sim.lidar)


def test_laser_table_rings_and_times(lidar):
    scan = lidar.scan(_scene(), _still(lidar), [], np.random.default_rng(0), keep_world=True)
    el = np.degrees(np.arctan2(scan.points[:, 2], np.hypot(scan.points[:, 0], scan.points[:, 1])))
    table = np.asarray(CFG.sensor.elevations_deg)
    assert np.all(np.diff(table) < 0)  # row 0 = top
    # every point's elevation is its ring's laser angle (range noise does not move it)
    np.testing.assert_allclose(el, table[scan.rings], atol=1e-3)
    assert scan.rings.min() == 0 and scan.rings.max() == CFG.sensor.n_lasers - 1
    assert scan.times.min() >= 0.0 and scan.times.max() < CFG.sensor.period_s
    r = np.linalg.norm(scan.points[:, :3], axis=1)
    assert r.min() >= CFG.sensor.min_range_m - 0.1 and r.max() <= CFG.sensor.max_range_m + 0.1
    assert (scan.points[:, 3] >= 0).all() and (scan.points[:, 3] <= 1).all()
    az = np.arctan2(scan.points[:, 1], scan.points[:, 0])
    # the head starts at the rear and turns clockwise: time grows as the azimuth falls
    first = scan.times < 0.002
    assert np.all(np.abs(np.abs(az[first]) - np.pi) < 0.15)


def test_range_noise_dropout_and_reflectivity(lidar):
    scan = lidar.scan(_scene(20.0), _still(lidar), [], np.random.default_rng(1))
    sem = sk.semantic(scan.labels)
    wall = (sem == sk.BUILDING) & (scan.points[:, 0] > 15)
    normal = wall & (np.abs(scan.points[:, 1]) < 1.0) & (np.abs(scan.points[:, 2]) < 1.0)
    residual = scan.points[normal, 0] - 20.0
    assert abs(residual.mean()) < 0.01
    assert 0.6 * CFG.sensor.range_noise_m < residual.std() < 1.5 * CFG.sensor.range_noise_m
    dark = (sem == sk.BUILDING) & (scan.points[:, 1] < -15)
    assert scan.points[wall, 3].mean() > scan.points[dark, 3].mean() + 0.2  # material reflectivity
    # random dropouts: compare with a sensor that drops nothing
    perfect = Lidar(CFG.sensor, CFG.sim.lidar.model_copy(update={"dropout": 0.0, "far_dropout": 0.0}))
    full = perfect.scan(_scene(20.0), _still(perfect), [], np.random.default_rng(1))
    kept = wall.sum() / ((sk.semantic(full.labels) == sk.BUILDING) & (full.points[:, 0] > 15)).sum()
    assert abs((1.0 - kept) - CFG.sim.lidar.dropout) < 0.01


def test_ego_motion_during_the_sweep(lidar):
    v = 10.0  # m/s along x, towards the wall at x = 20 m
    T = _still(lidar)
    T[:, 0, 3] = v * lidar.col_times
    scan = lidar.scan(_scene(20.0), T, [], np.random.default_rng(2), keep_world=True)
    rear = sk.semantic(scan.labels) == sk.FENCE
    # each point is in the sensor frame at its own firing time: the rear wall, seen at the start and
    # at the end of the sweep, is 1 m farther at the end
    expected = -20.0 - v * scan.times[rear]
    np.testing.assert_allclose(scan.points[rear, 0], expected, atol=0.1)
    assert np.ptp(expected) > 0.8
    np.testing.assert_allclose(scan.world[rear, 0], -20.0, atol=1e-3)


def test_movers_hide_static_and_get_moving_labels(lidar):
    car = box((8.0, 0.0, 0.8), (4.0, 1.8, 1.6), sk.CAR, 0.5)
    car.inst[:] = 77
    car.sem[:] = moving_label(car.sem)
    scan = lidar.scan(
        _scene(20.0),
        _still(lidar),
        [Mover(car, np.array([8.0, 0.0]), 2.3)],
        np.random.default_rng(3),
        keep_world=True,
    )
    hit = sk.semantic(scan.labels) == sk.MOVING_CAR
    assert hit.sum() > 200
    assert (sk.instance(scan.labels[hit]) == 77).all()
    assert (scan.world[hit, 0] > 5.9).all() and (scan.world[hit, 0] < 10.1).all()
    behind = (np.abs(np.arctan2(scan.points[:, 1], scan.points[:, 0])) < 0.05) & (scan.points[:, 2] < -0.5)
    assert not (behind & (sk.semantic(scan.labels) == sk.BUILDING)).any()  # the wall is occluded
