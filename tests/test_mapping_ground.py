"""The map's ground grid (per cell, the median of the ground-band points of the keyframes that saw it from
nearest; the lowest point without viewpoints) and the height it gives a pose: map matching without
ground features barely sees z, the ground does."""

from __future__ import annotations

import numpy as np
import pytest
from test_registration_icp import scene, yaw_pose

from slam_movable.config import default_config
from slam_movable.localization.localizer import MapLocalizer
from slam_movable.localization.relocalize import Match
from slam_movable.mapping.ground import GroundGrid
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import OdometryResult, invert, transform_points

SLOPE = 0.04  # the lot rises 4 cm per metre eastwards: 1.6 m over the keyframes' 40 m


def ground_z(x: np.ndarray) -> np.ndarray:
    return SLOPE * np.asarray(x)


def sloped_ground(rng: np.random.Generator, n: int = 40000, half: float = 30.0) -> np.ndarray:
    xy = rng.uniform(-half, half, (n, 2))
    return np.column_stack([xy, ground_z(xy[:, 0]) + rng.normal(0, 0.01, n)])


def in_view(world: np.ndarray, T: np.ndarray, radius: float = 30.0) -> np.ndarray:
    local = transform_points(invert(T), world)
    return local[np.hypot(local[:, 0], local[:, 1]) < radius].astype(np.float32)


def test_grid_holds_the_lowest_point_per_cell_and_nan_elsewhere():
    rng = np.random.default_rng(0)
    ground = sloped_ground(rng, half=10.0)
    pole = np.column_stack([np.full(50, 2.3), np.full(50, 2.3), np.linspace(0.1, 4.0, 50)])  # above ground
    grid = GroundGrid(np.vstack([ground, pole]), 1.0)
    xy = np.array([[2.3, 2.3], [-7.5, 4.5], [40.0, 0.0], [-40.0, -40.0]])
    h = grid.heights(xy)
    assert h[0] == pytest.approx(ground_z(2.3), abs=0.06)  # the pole's cell: its ground, not the pole
    assert h[1] == pytest.approx(ground_z(-7.5), abs=0.06)
    assert np.isnan(h[2]) and np.isnan(h[3])  # never mapped


def test_offset_is_the_height_error_of_the_pose_that_placed_the_scan_ground():
    rng = np.random.default_rng(1)
    grid = GroundGrid(sloped_ground(rng), 1.0)
    scan = sloped_ground(rng, n=3000, half=20.0)
    off = grid.offset(scan + np.array([0.0, 0.0, 2.0]), min_points=50)  # placed 2 m too high
    assert off is not None and off.n > 2500
    assert off.dz == pytest.approx(-2.0, abs=0.05) and off.spread < 0.05
    outside = scan[:, :2] + 100.0
    assert grid.offset(np.column_stack([outside, scan[:, 2]]), min_points=50) is None
    assert grid.offset(scan[:10], min_points=50) is None
    assert GroundGrid(np.zeros((0, 3)), 1.0).offset(scan, min_points=1) is None


@pytest.fixture(scope="module")
def sloped_lot(tmp_path_factory):
    """A map of a sloped lot: keyframes at the mount height over the ground, static clouds with it."""
    rng = np.random.default_rng(2)
    world = scene(seed=4, n=30000)
    world[:, 2] += ground_z(world[:, 0])
    ground = sloped_ground(rng)
    path = tmp_path_factory.mktemp("map") / "map.db"
    poses = [yaw_pose(0.0, [x, -10.0, 1.7 + ground_z(x)]) for x in np.arange(-20.0, 21.0, 4.0)]
    with MapStore(path, create=True) as store, store.session_writer("day1", pose_source="dgps") as w:
        for i, T in enumerate(poses):
            pts = in_view(world, T)
            half = rng.random(len(pts)) < 0.5
            static = np.vstack([pts, in_view(ground, T)])
            w.add_keyframe(i, float(i), T, {"edge": pts[half], "surface": pts[~half], "static": static},
                           dgps=T)
    cfg = default_config()
    with MapStore(path) as store:
        prior = PriorMap.for_localization(store, cfg)
        bare = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    return world, ground, prior, bare


def test_prior_map_builds_the_ground_grid_from_the_static_clouds(sloped_lot):
    _, _, prior, bare = sloped_lot
    assert bare.ground is None  # not asked for
    assert prior.ground is not None and len(prior.ground) > 1000
    xy = np.array([[-15.0, -10.0], [15.0, -10.0], [0.0, 5.0]])
    assert np.allclose(prior.ground.heights(xy), ground_z(xy[:, 0]), atol=0.08)


def test_an_accepted_match_too_high_is_put_on_the_ground_and_the_graph_follows(sloped_lot):
    """Outside the keyframes (22 m east of the last one, 5 m north): the keyframes' heights say nothing
    there, the scan's ground over the mapped ground does."""
    _, ground, prior, _ = sloped_lot
    cfg = default_config()
    T_true = yaw_pose(30.0, [42.0, -5.0, 1.7 + ground_z(42.0)])
    scan_ground = in_view(ground, T_true)
    T_match = T_true.copy()
    T_match[2, 3] += 2.0  # map matching left z 2 m too high
    loc = MapLocalizer(cfg, prior)
    loc.add_odometry(OdometryResult(np.eye(4), np.eye(6) * 1e-6), np.eye(4))
    letter, kf, _ = prior.nearest_keyframe(T_match[:2, 3])
    match = Match(T_match, 0.05, 0.9, True, letter, kf.idx, kf.pose, kind="initial", reason="accepted")
    assert loc.height(T_match, None)[2] == "keyframes"  # no scan ground: the keyframes' z, 22 m off
    z, sigma, source = loc.height(T_match, scan_ground)
    assert source == "ground" and z == pytest.approx(T_true[2, 3], abs=0.05) and sigma < 0.1
    ok, added = loc.add_map_match(match, scan_ground)
    assert ok
    loc.update()
    assert match.T[2, 3] == pytest.approx(T_true[2, 3] + 2.0)  # the match itself is left as it was
    assert added.T[2, 3] == pytest.approx(T_true[2, 3], abs=0.05)
    assert loc.graph.predicted_pose()[2, 3] == pytest.approx(T_true[2, 3], abs=0.05)
    assert loc.height_sources["ground"] == 1 and loc.height_sources["keyframes"] == 0


def test_without_a_map_height_a_match_keeps_the_predicted_z(sloped_lot):
    """75 m beyond the last keyframe, no scan ground: the map has no height to give, and a match whose
    ICP put the scan 1 m too high keeps the height the odometry predicts (not the ICP's)."""
    _, _, prior, _ = sloped_lot
    cfg = default_config()
    T0 = yaw_pose(0.0, [0.0, -10.0, 1.7 + ground_z(0.0)])
    loc = MapLocalizer(cfg, prior)
    loc.add_odometry(OdometryResult(np.eye(4), np.eye(6) * 1e-6), np.eye(4))
    letter, kf, _ = prior.nearest_keyframe(T0[:2, 3])
    assert loc.add_map_match(Match(T0, 0.05, 0.9, True, letter, kf.idx, kf.pose, kind="initial",
                                   reason="accepted"))[0]
    loc.update()
    T_true = yaw_pose(0.0, [95.0, -10.0, 1.7 + ground_z(95.0)])
    step = invert(T0) @ T_true
    loc.add_odometry(OdometryResult(step, np.eye(6) * 1e-4), step)
    loc.update()
    assert loc.height(T_true, None) is None  # beyond graph.height.max_distance_m of every keyframe
    predicted_z = loc.graph.predicted_pose()[2, 3]
    assert predicted_z == pytest.approx(T_true[2, 3], abs=0.02)
    T_match = T_true.copy()
    T_match[2, 3] += 1.0  # map matching left z 1 m too high
    letter, kf, _ = prior.nearest_keyframe(T_match[:2, 3])
    match = Match(T_match, 0.05, 0.9, True, letter, kf.idx, kf.pose, kind="reloc", reason="accepted")
    ok, added = loc.add_map_match(match, None)
    assert ok
    loc.update()
    assert added.T[2, 3] == pytest.approx(predicted_z, abs=1e-9)
    assert loc.graph.predicted_pose()[2, 3] == pytest.approx(T_true[2, 3], abs=0.05)


def test_ground_from_the_nearest_keyframes_is_unbiased_by_noise_and_far_pitch_errors():
    """Each keyframe's scan sees the ground with 3 cm noise, and a keyframe pitched by 0.7 deg (a real
    unit's calibration against its reference poses) sees it tilted: 0.12 m off 10 m away. The lowest of
    every keyframe's points lies far under the ground; the median of the nearest keyframes' does not."""
    rng = np.random.default_rng(5)
    pts, origins = [], []
    for x0 in np.arange(0.0, 41.0, 1.0):
        xy = rng.uniform(-15.0, 15.0, (3000, 2)) + np.array([x0, 0.0])
        pitch = np.tan(np.radians(0.7)) * (xy[:, 0] - x0)  # the keyframe's pitch error, seen at distance
        z = ground_z(xy[:, 0]) + pitch + rng.normal(0, 0.03, len(xy))
        pts.append(np.column_stack([xy, z]))
        origins.append(np.tile([x0, 0.0], (len(xy), 1)))
    pts, origins = np.vstack(pts), np.vstack(origins)
    probe = np.column_stack([np.arange(5.0, 36.0, 2.0) + 0.5, np.full(16, 0.5)])
    truth = ground_z(probe[:, 0])
    lowest = GroundGrid(pts, 1.0).heights(probe)
    nearest = GroundGrid(pts, 1.0, origins, quantile=0.5, nearest_m=2.0).heights(probe)
    assert np.min(lowest - truth) < -0.15  # the lowest of all keyframes' returns: far under the ground
    assert np.max(np.abs(nearest - truth)) < 0.03


def test_beyond_the_mapped_cells_the_ground_plane_gives_the_height_with_a_growing_sigma(sloped_lot):
    """A scan whose ground the map never saw (70-90 m east, the grid ends near 30 m): the plane fitted to
    the grid carries the lot's grade there; the keyframes' z (22 m at the last one) would be 2 m off."""
    _, _, prior, _ = sloped_lot
    grid = prior.ground
    a, b, c = grid.plane()
    assert a == pytest.approx(SLOPE, abs=0.003) and abs(b) < 0.003 and abs(c) < 0.05
    rng = np.random.default_rng(7)
    xy = np.column_stack([rng.uniform(70.0, 90.0, 3000), rng.uniform(-20.0, 0.0, 3000)])
    far_ground = np.column_stack([xy, ground_z(xy[:, 0]) + rng.normal(0, 0.01, len(xy))])
    T_true = yaw_pose(0.0, [80.0, -10.0, 1.7 + ground_z(80.0)])
    T_test = T_true.copy()
    T_test[2, 3] -= 1.5  # the pose under test 1.5 m low
    local = transform_points(invert(T_true), far_ground)
    assert grid.offset(transform_points(T_test, local), 50) is None  # no mapped cell under it
    cfg = default_config()
    loc = MapLocalizer(cfg, prior)
    z, sigma, source = loc.height(T_test, local)
    assert source == "plane" and z == pytest.approx(T_true[2, 3], abs=0.1)
    d = grid.distance(T_test[:2, 3])
    h = cfg.graph.height
    assert 40.0 < d < 60.0 and sigma == pytest.approx(h.ground_sigma_m + h.plane_sigma_per_m * d, abs=0.02)
    near = yaw_pose(0.0, [35.0, -10.0, 1.7 + ground_z(35.0)])
    assert loc.height(near, in_view(far_ground, near, 5.0))[2] != "plane"  # not when nothing is in view
    T_far = yaw_pose(0.0, [300.0, -10.0, 0.0])  # beyond plane_max_distance_m: the plane says nothing
    far = transform_points(invert(T_far), far_ground + np.array([220.0, 0.0, 0.0]))
    assert (loc.height(T_far, far) or (0, 0, "none"))[2] != "plane"
