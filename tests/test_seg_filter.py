"""MovableFilter: oracle / none modes, and the paper's fusion (clusters >= 50 points, weighted mean
probability vs 0.13, 10 cm removal) on a cast scene with a car, a wall and a pole."""

import dataclasses

import numpy as np
import pytest
from scenes.toy import ToyBox, ToyCylinder, toy_frame
from scipy.spatial import cKDTree

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.errors import ConfigError, DataError
from slam_movable.segmentation.filter import (
    MovableFilter,
    euclidean_clusters,
    fuse_scores,
    lacks_reflectivity,
    outside_domain,
    reflectivity_median,
    select_movable,
    within_radius,
)


@pytest.fixture(scope="module")
def scene():
    cfg = default_config()
    z0 = -cfg.sensor.mount_height_m
    boxes = [ToyBox((9.0, 3.0, z0 + 0.75), (4.3, 1.8, 1.5), 0.3, sk.CAR),
             ToyBox((16.0, 0.0, z0 + 2.5), (0.4, 30.0, 5.0), 0.0, sk.BUILDING)]
    cyl = [ToyCylinder((6.0, -5.0), 0.12, (z0, z0 + 6.0), sk.POLE)]
    frame = toy_frame(cfg.sensor.elevations_deg, 1000, cfg.sensor.mount_height_m, boxes, cyl, index=3)
    return cfg, frame


def test_oracle_and_none(scene):
    cfg, frame = scene
    car = sk.semantic(frame.labels) == sk.CAR
    res = MovableFilter.from_config(cfg, "oracle")(frame)
    assert res.mode == "oracle"
    np.testing.assert_array_equal(res.removed, car)
    assert len(res.static) == len(frame) - car.sum()
    assert not np.any(sk.is_movable(res.static.labels))
    res = MovableFilter.from_config(cfg, "none")(frame)
    assert not res.removed.any() and len(res.static) == len(frame)
    bare = dataclasses.replace(frame, labels=None, boxes=None)
    with pytest.raises(DataError, match="#3"):
        MovableFilter.from_config(cfg, "oracle")(bare)
    with pytest.raises(ConfigError, match="unknown mode"):
        MovableFilter.from_config(cfg, "magic")
    with pytest.raises(ConfigError, match="weights not found"):
        MovableFilter.from_config(cfg, "learned", weights_dir="/nonexistent")


def test_fusion_removes_car_keeps_wall_and_pole(scene):
    cfg, frame = scene
    fus = cfg.paper.fusion
    sem = sk.semantic(frame.labels)
    car, wall, pole = sem == sk.CAR, sem == sk.BUILDING, sem == sk.POLE
    assert car.sum() > 300 and pole.sum() > 60 and wall.sum() > 1000
    rng = np.random.default_rng(0)
    p_fv = np.where(car, 0.9, 0.02).astype(np.float32)
    p_bev = np.where(car, 0.8, 0.01).astype(np.float32)
    # The pole fools the front view only: 0.2 * 0.1 + 0.1 * 0.9 = 0.11 < 0.13 -> rejected.
    p_fv[pole] = 0.9
    p_bev[pole] = 0.1
    # A few wall points fool both views, but they are a cluster of fewer than 50 points.
    fooled = np.flatnonzero(wall)[:30]
    p_fv[fooled] = 0.95
    p_bev[fooled] = 0.95
    # Five points on the car's near side are missed by both views: they lie within 10 cm of accepted
    # neighbours (ray spacing ~5 cm there), so the removal radius takes them too.
    near_side = np.flatnonzero(car & (frame.xyz[:, 0] < 7.5))
    missed = rng.choice(near_side, 5, replace=False)
    p_fv[missed] = 0.0
    p_bev[missed] = 0.0
    score = fuse_scores(p_fv, p_bev, fus.fv_weight, fus.bev_weight)
    assert score[pole].max() < fus.cluster_threshold
    cand = (p_fv >= 0.5) | (p_bev >= 0.5)
    removed = select_movable(frame.xyz, score, cand, tolerance=cfg.segmentation.cluster_tolerance_m,
                             min_points=fus.cluster_min_points, threshold=fus.cluster_threshold,
                             radius=fus.removal_radius_m)
    assert removed[missed].all()
    # The car goes, except thin roof strips seen at grazing angles (> 0.5 m apart, < 50 points each).
    assert removed[car].mean() > 0.95
    assert not removed[pole].any()
    assert not removed[wall].any()
    # Ground right next to the car's bottom lies within 10 cm and goes too, but nothing far away.
    gone_ground = removed & (sem == sk.ROAD)
    if gone_ground.any():
        d = np.linalg.norm(frame.xyz[gone_ground][:, None] - frame.xyz[car][None, ::7], axis=2)
        assert d.min(axis=1).max() < 0.5


def test_fuse_scores_single_view_and_clusters():
    s = fuse_scores(np.array([0.5, np.nan, 0.5, np.nan]), np.array([0.5, 0.6, np.nan, np.nan]), 0.1, 0.2)
    np.testing.assert_allclose(s, [0.15, 0.18, 0.15, 0.0], atol=1e-6)
    xyz = np.array([[0, 0, 0], [0.3, 0, 0], [0.6, 0, 0], [5, 5, 5], [5.2, 5, 5]], float)
    lab = euclidean_clusters(xyz, 0.5)
    assert lab[0] == lab[1] == lab[2] and lab[3] == lab[4] and lab[0] != lab[3]


def test_within_radius_matches_brute_force():
    rng = np.random.default_rng(5)
    # Dense clumps (objects) plus scattered points, with some exactly on the seeds' box border.
    pts = np.concatenate([rng.normal((5.0, 2.0, 0.0), 0.3, (3000, 3)), rng.uniform(-20, 20, (5000, 3)),
                          rng.normal((-8.0, 7.0, 1.0), 0.05, (800, 3))]).astype(np.float32)
    seeds = np.zeros(len(pts), dtype=bool)
    seeds[:1500] = True
    seeds[-400:] = True
    # (0.1, 1.5, 400): so few cells that the grid's cells grow to ~1 m, far beyond the radius
    for radius, factor, cells in ((0.1, 1.5, 1 << 21), (0.25, 1.001, 1 << 21), (0.1, 3.0, 1 << 21),
                                  (0.1, 1.5, 400)):
        dist, _ = cKDTree(pts[seeds]).query(pts, k=1)
        expect = dist <= radius
        got = within_radius(pts, seeds, radius, factor, cells)
        assert got[seeds].all()
        assert (got == expect).all(), f"radius {radius}: {np.sum(got != expect)} points differ"
        assert 0 < (got & ~seeds).sum() < (~seeds).sum()  # grows the seeds, but not to everything
    assert not within_radius(pts, np.zeros(len(pts), dtype=bool), 0.1).any()


def test_lacks_reflectivity_counts_zero_and_non_finite_returns():
    """A scan lacks reflectivity when >= the share of its finite returns read 0 (or NaN); points with
    non-finite coordinates do not count, and an empty scan has nothing to route."""
    from slam_movable.types import Frame

    rng = np.random.default_rng(0)
    pts = np.c_[rng.normal(size=(1000, 3)) * 10, rng.uniform(0.05, 1.0, 1000)].astype(np.float32)
    assert not lacks_reflectivity(Frame(0, 0.0, pts), 0.98)
    pts[:, 3] = 0.0
    pts[:15, 3] = 0.4  # 1.5 % with a value: still none
    assert lacks_reflectivity(Frame(0, 0.0, pts), 0.98)
    pts[15:40, 3] = np.nan  # NaN reads as none too
    assert lacks_reflectivity(Frame(0, 0.0, pts), 0.98)
    pts[:100, 3] = 0.3  # 10 % with a value, as in a real KITTI scan (6-15 % zeros): not routed
    assert not lacks_reflectivity(Frame(0, 0.0, pts), 0.98)
    pts[100:, :3] = np.nan  # the zeros sit on non-finite points: only the 100 finite ones count
    assert not lacks_reflectivity(Frame(0, 0.0, pts), 0.98)
    assert not lacks_reflectivity(Frame(0, 0.0, np.zeros((0, 4), np.float32)), 0.98)


def test_reflectivity_median_reads_the_returns_that_have_one():
    """The domain statistic: the median over the returns with reflectivity > 0 (zeros and NaN left
    out), NaN for a scan with none; outside_domain holds only for a finite median beyond the range."""
    from slam_movable.types import Frame

    rng = np.random.default_rng(1)
    pts = np.c_[rng.normal(size=(4000, 3)) * 10, rng.uniform(0.2, 0.4, 4000)].astype(np.float32)
    pts[:1000, 3] = 0.0  # a quarter at 0 (real KITTI far returns): they do not pull the median down
    pts[1000:1100, 3] = np.nan
    m = reflectivity_median(Frame(0, 0.0, pts))
    assert 0.28 < m < 0.32
    assert abs(m - reflectivity_median(Frame(0, 0.0, pts), stride=1)) < 0.01
    assert outside_domain(m, (0.058, 0.233)) and not outside_domain(m, (0.1, 0.4))
    assert not outside_domain(m, None)
    pts[:, 3] = 0.0
    assert np.isnan(reflectivity_median(Frame(0, 0.0, pts)))
    assert not outside_domain(reflectivity_median(Frame(0, 0.0, pts)), (0.058, 0.233))
    assert np.isnan(reflectivity_median(Frame(0, 0.0, np.zeros((0, 4), np.float32))))
