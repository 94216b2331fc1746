"""Odometry for any cloud: the range-image layout test, the switch to scan-to-map GICP, its results,
and the other sensors' tables (scenes ray-cast in the test)."""

from __future__ import annotations

import numpy as np
import pytest
from scenes.synthetic import parking_lot, render

from slam_movable.config import default_config
from slam_movable.errors import ConfigError
from slam_movable.features.extractor import FeatureExtractor
from slam_movable.odometry.cloud import AdaptiveThreshold
from slam_movable.odometry.odometry import Odometry, exp_so3_r3, log_so3_r3
from slam_movable.types import Frame, invert

STEP = np.array([0.0, 0.0, 0.03, 0.8, 0.0, 0.0])  # per frame: 0.8 m forward, 1.7 deg left


@pytest.fixture(scope="module")
def cfg():
    return default_config()


@pytest.fixture(scope="module")
def scene():
    return parking_lot(seed=5)


def thin(frame: Frame, voxel: float, rng: np.random.Generator) -> Frame:
    """One point per voxel, shuffled, without rings and per-point times."""
    key = np.floor(frame.xyz / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    keep = first[rng.permutation(len(first))]
    return Frame(frame.index, frame.stamp, frame.points[keep], gt_pose=frame.gt_pose)


def _start() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [-15.0, 1.0, 1.73]
    return T


def test_layout_tells_organised_from_thinned_and_foreign_scans(cfg, scene):
    ex = FeatureExtractor(cfg)
    frame = render(scene, cfg.sensor, _start(), seed=1)
    no_rings = Frame(0, 0.0, frame.points)
    for f in (frame, no_rings):
        lay = ex.layout(f, ex.range_image(f))
        assert lay.organised and lay.on_table > 0.95 and lay.row_continuity > 0.95
    thinned = thin(frame, 0.15, np.random.default_rng(0))
    lay = ex.layout(thinned, ex.range_image(thinned))
    assert not lay.organised and "not continuous" in lay.reason
    # an HDL-32E scan without rings: elevations 1.33 deg apart, mostly off the HDL-64E table
    h32 = cfg.sensor.model_table("HDL-32E")
    other = render(scene, h32, _start(), seed=1)
    other = Frame(0, 0.0, other.points)
    lay = ex.layout(other, ex.range_image(other))
    assert not lay.organised and "elevations off the table" in lay.reason
    # ... which the HDL-32E table holds
    cfg32 = cfg.replace("sensor", model="HDL-32E")
    ex32 = FeatureExtractor(cfg32)
    assert ex32.layout(other, ex32.range_image(other)).organised


def test_sensor_tables(cfg):
    for name, n, top, bottom in (("VLP-16", 16, 15.0, -15.0), ("HDL-32E", 32, 10.67, -30.67),
                                 ("OS1-64", 64, 16.6, -16.6), ("OS1-128", 128, 22.5, -22.5)):
        s = cfg.sensor.model_table(name)
        el = s.elevations_deg
        assert s.name == name and s.n_lasers == n and len(el) == n
        assert el[0] == pytest.approx(top) and el[-1] == pytest.approx(bottom)
        assert np.all(np.diff(el) < 0)
        assert s.azimuth_step_deg * s.columns == pytest.approx(360.0)
    steps = np.diff(cfg.sensor.model_table("VLP-16").elevations_deg)
    np.testing.assert_allclose(steps, -2.0)
    with pytest.raises(ConfigError, match=r"not in sensor\.models"):
        cfg.replace("sensor", model="HDL-128")


def test_thinned_shuffled_scans_are_registered_by_gicp(cfg, scene):
    """Thinned to 0.15 m, shuffled, no rings, no times: the run switches to GICP at frame 0 and
    recovers each step to 3 cm / 0.15 deg, with the same OdometryResult as the feature path."""
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    rng = np.random.default_rng(1)
    pose = _start()
    for i in range(8):
        frame = thin(render(scene, cfg.sensor, pose, seed=i, stamp=0.1 * i, index=i), 0.15, rng)
        feats = ex(odo.deskew(frame))
        assert not feats.organised and len(feats.edges) == 0 and len(feats.surfaces) > 100
        res = odo.register(feats)
        assert odo.mode == "gicp" and odo.switch["frame"] == 0
        assert res.covariance.shape == (6, 6) and np.all(np.isfinite(res.covariance))
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
        if i >= 1:
            err = log_so3_r3(invert(exp_so3_r3(STEP)) @ res.delta)
            assert np.linalg.norm(err[3:]) < 0.03 and np.degrees(np.linalg.norm(err[:3])) < 0.15, (i, err)
            assert res.converged and len(res.degenerate_directions) == 0
        pose = pose @ exp_so3_r3(STEP)


def test_too_small_feature_set_switches_and_is_logged_once(cfg, scene, caplog):
    """An organised scan whose feature set is below cloud.min_edges (here raised above what the scene
    gives): GICP from the first frame, one log line."""
    cloud = {**cfg.odometry.cloud.model_dump(), "min_edges": 100_000}
    cfg = cfg.replace("odometry", cloud=cloud)
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    with caplog.at_level("INFO", logger="slam_movable.odometry"):
        for i in range(3):
            frame = render(scene, cfg.sensor, _start() @ exp_so3_r3(STEP * i), seed=i, stamp=0.1 * i, index=i)
            feats = ex(odo.deskew(frame))
            assert feats.organised
            res = odo.register(feats)
    assert odo.mode == "gicp" and "feature set too small" in odo.switch["reason"]
    assert odo.switch["frame"] == 0
    assert caplog.text.count("scan-to-map GICP") == 1
    assert np.all(np.isfinite(res.delta)) and np.all(np.linalg.eigvalsh(res.covariance) > 0)


def test_a_plane_leaves_three_directions_degenerate(cfg):
    """GICP of a flat plane onto itself: x, y and yaw are unconstrained and reported so, with the
    large degenerate sigma in the covariance along them."""
    from slam_movable.odometry.cloud import CloudOdometry

    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.arange(-20, 20, 0.2), np.arange(-20, 20, 0.2)), -1).reshape(-1, 2)
    plane = np.column_stack([g, rng.normal(0, 0.01, len(g)) - 1.7])
    co = CloudOdometry(cfg.odometry.cloud)
    co.seed(plane, np.eye(4))
    sol = co.register(plane + rng.normal(0, 0.01, plane.shape), np.eye(4), insert=False)
    cov, degenerate = co.covariance(sol)
    assert len(degenerate) == 3
    weak = np.abs(degenerate)  # spans x, y translation and yaw (indices 3, 4, 2)
    assert np.all(weak[:, [0, 1, 5]].max(axis=0) < 0.05)
    assert np.sqrt(cov[3, 3]) == pytest.approx(cfg.odometry.cloud.degenerate_sigma, rel=0.01)


def test_organised_scans_stay_on_the_features(cfg, scene):
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    pose = _start()
    for i in range(3):
        odo.register(ex(odo.deskew(render(scene, cfg.sensor, pose, seed=i, stamp=0.1 * i, index=i))))
        pose = pose @ exp_so3_r3(STEP)
    assert odo.mode == "features" and odo.switch is None and odo.rescued == []


def test_adaptive_threshold_follows_the_model_deviation():
    th = AdaptiveThreshold(initial_m=2.0, min_motion_m=0.1, max_range_m=100.0)
    assert th.sigma == 2.0
    small = exp_so3_r3(np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0]))
    th.update(small)  # below min_motion: not sampled
    assert th.sigma == 2.0
    for d in (0.3, 0.4):
        th.update(exp_so3_r3(np.array([0.0, 0.0, 0.0, d, 0.0, 0.0])))
    assert th.sigma == pytest.approx(np.sqrt((0.3 ** 2 + 0.4 ** 2) / 2))
    th.update(exp_so3_r3(np.array([0.0, 0.0, 0.001, 0.0, 0.0, 0.0])))  # 1 mrad = 0.1 m at 100 m
    assert th.samples == 2  # 2 * 100 * sin(0.0005) = 0.1: not above min_motion
