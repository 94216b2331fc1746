"""LeGO-LOAM front-end on analytic ray-cast scenes: ground, segmentation, edge / planar features."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from scenes.synthetic import Box, Pole, Scene, render

from slam_movable.config import default_config
from slam_movable.features.extractor import FeatureExtractor
from slam_movable.features.range_image import project, rows_from_elevation
from slam_movable.features.range_segments import segment
from slam_movable.types import FeatureSet, Frame, make_pose

MOUNT = [0.0, 0.0, 1.73]


@pytest.fixture(scope="module")
def cfg():
    return default_config()


def _scene() -> Scene:
    """Walls on three sides, two free-standing boxes (sharp vertical corners), three poles, a car."""
    return Scene(
        boxes=[Box((-30, 20, 0), (30, 21, 6)),  # wall y = 20
               Box((25, -20, 0), (26, 20, 6)),  # wall x = 25
               Box((-30, -21, 0), (30, -20, 6)),  # wall y = -20
               Box((8, 6, 0), (11, 9, 3)), Box((-12, -9, 0), (-9, -6, 2.5)),
               Box((4, -6, 0.2), (8.5, -4.2, 1.5))],  # a parked car: roof at 1.5 m
        poles=[Pole(6, 3, 0.15, 5), Pole(-6, 4, 0.15, 5), Pole(-4, -12, 0.15, 5)],
        ground_roughness_m=0.02)


@pytest.fixture(scope="module")
def scan(cfg):
    scene = _scene()
    frame = render(scene, cfg.sensor, make_pose(t=MOUNT), seed=1)
    return scene, frame, FeatureExtractor(cfg)(frame)


def _world(xyz: np.ndarray) -> np.ndarray:
    return np.asarray(xyz, dtype=np.float64) + np.asarray(MOUNT)


def _dist_to_box_edges(p: np.ndarray, box: Box) -> np.ndarray:
    """Distance of points (N, 3) to the 12 edges of an axis-aligned box."""
    lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)
    best = np.full(len(p), np.inf)
    for axis in range(3):  # edges parallel to ``axis``
        o1, o2 = [a for a in range(3) if a != axis]
        for c1 in (lo[o1], hi[o1]):
            for c2 in (lo[o2], hi[o2]):
                along = np.clip(p[:, axis], lo[axis], hi[axis])
                d = np.sqrt((p[:, o1] - c1) ** 2 + (p[:, o2] - c2) ** 2 + (p[:, axis] - along) ** 2)
                best = np.minimum(best, d)
    return best


def _dist_to_pole(p: np.ndarray, pole: Pole) -> np.ndarray:
    return np.abs(np.hypot(p[:, 0] - pole.x, p[:, 1] - pole.y) - pole.radius)


def test_edges_fall_on_box_corners_and_poles(cfg, scan):
    # LeGO-LOAM's curvature threshold (0.1, unnormalised) is only ~2.3x the curvature noise floor of a
    # 2 cm range noise (110 sigma^2 = 0.044), so in sub-regions without any corner a few noise points
    # are picked as sharp (harmless: their map neighbours fail the line test). Geometry first: 5 mm.
    scene = scan[0]
    feats = FeatureExtractor(cfg)(render(scene, cfg.sensor, make_pose(t=MOUNT), seed=1, noise_m=0.005))
    sharp = _world(feats.sharp)
    assert len(sharp) >= 20
    d = np.full(len(sharp), np.inf)
    for b in scene.boxes:
        d = np.minimum(d, _dist_to_box_edges(sharp, b))
    for p in scene.poles:
        d = np.minimum(d, _dist_to_pole(sharp, p))
    assert np.mean(d < 0.3) > 0.8
    # at the sensor's noise every pole still carries edge features and the ground none
    edges = _world(scan[2].edges)
    for pole in scene.poles:
        assert np.sum(_dist_to_pole(edges, pole) < 0.1) >= 3
    # and no edge is on the ground
    assert np.mean(edges[:, 2] < 0.1) < 0.05


def test_planar_features_on_walls_and_ground(scan):
    scene, _, feats = scan
    flat = _world(feats.flat)
    assert len(flat) >= 100
    on_ground = np.abs(flat[:, 2]) < 0.1
    on_wall = np.zeros(len(flat), dtype=bool)
    for b in scene.boxes:  # walls and the faces of boxes are planes; poles are not
        lo, hi = np.asarray(b.lo), np.asarray(b.hi)
        on_wall |= np.all((flat > lo - 0.1) & (flat < hi + 0.1), axis=1)
    assert np.mean(on_ground | on_wall) > 0.95
    on_walls = np.zeros(len(flat), dtype=bool)
    for b in scene.boxes[:3]:
        on_walls |= np.all((flat > np.asarray(b.lo) - 0.1) & (flat < np.asarray(b.hi) + 0.1), axis=1)
    assert on_walls.sum() >= 50 and on_ground.sum() >= 50
    on_pole = np.zeros(len(flat), dtype=bool)
    for p in scene.poles:
        on_pole |= _dist_to_pole(flat, p) < 0.1
    assert on_pole.mean() < 0.01  # a 15 cm pole's middle is smooth enough to pass as flat, rarely
    # the ground mask marks the planar features that are on the ground
    surf = _world(feats.surfaces)
    assert np.mean(np.abs(surf[feats.ground, 2]) < 0.15) > 0.98
    assert np.mean(surf[~feats.ground, 2] > 0.15) > 0.9
    assert np.array_equal(feats.map_points(), np.vstack([feats.edges, feats.surfaces[~feats.ground]]))


def test_ground_on_rough_plane_not_on_car_roof(cfg, scan):
    scene, frame, _ = scan
    ex = FeatureExtractor(cfg)
    img = ex.range_image(frame)
    ground = ex.ground(img)
    w = _world(img.xyz.reshape(-1, 3))
    valid = img.valid.reshape(-1)
    g = ground.reshape(-1)
    first_ground_row = cfg.sensor.n_lasers - cfg.features.ground.ground_rows
    rows = np.repeat(np.arange(cfg.sensor.n_lasers), cfg.sensor.columns)
    on_plane = valid & (np.abs(w[:, 2]) < 0.1) & (rows >= first_ground_row)
    assert on_plane.sum() > 10000
    assert np.mean(g[on_plane]) > 0.95
    car = scene.boxes[5]
    roof = valid & (np.abs(w[:, 2] - car.hi[2]) < 0.05) & (w[:, 0] > car.lo[0]) & (w[:, 0] < car.hi[0]) \
        & (w[:, 1] > car.lo[1]) & (w[:, 1] < car.hi[1])
    assert roof.sum() > 100
    assert not g[roof].any()
    # nothing above 0.3 m is ground
    assert not g[valid & (w[:, 2] > 0.3)].any()


def _bfs_labels(r: np.ndarray, cand: np.ndarray, elevations: np.ndarray, az_step: float, theta: float):
    """LeGO-LOAM's labelComponents, written as its breadth-first loop (the reference)."""
    rows_n, cols_n = r.shape
    lab = -np.ones((rows_n, cols_n), dtype=int)
    nxt = 0
    for i0 in range(rows_n):
        for j0 in range(cols_n):
            if not cand[i0, j0] or lab[i0, j0] >= 0:
                continue
            lab[i0, j0] = nxt
            q = deque([(i0, j0)])
            while q:
                i, j = q.popleft()
                for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    ii, jj = i + di, (j + dj) % cols_n
                    if not 0 <= ii < rows_n or not cand[ii, jj] or lab[ii, jj] >= 0:
                        continue
                    step = az_step if di == 0 else abs(elevations[i] - elevations[ii])
                    alpha = np.radians(step)
                    d1, d2 = max(r[i, j], r[ii, jj]), min(r[i, j], r[ii, jj])
                    if np.arctan2(d2 * np.sin(alpha), d1 - d2 * np.cos(alpha)) > np.radians(theta):
                        lab[ii, jj] = nxt
                        q.append((ii, jj))
            nxt += 1
    return lab


def test_connected_components_equal_bfs_region_growing(cfg):
    rng = np.random.default_rng(3)
    rows_n, cols_n = 12, 60
    # piecewise-smooth ranges (objects) with jumps, some holes
    base = np.repeat(rng.uniform(5, 30, size=(rows_n, 6)), 10, axis=1)
    r = base + rng.normal(0, 0.02, size=(rows_n, cols_n))
    cand = rng.random((rows_n, cols_n)) > 0.1
    el = np.asarray(cfg.sensor.elevations_deg)[:rows_n]
    seg_cfg = cfg.features.segment
    labels, kept = segment(r, cand, el, 1.5, seg_cfg)
    ref = _bfs_labels(r, cand, el, 1.5, seg_cfg.theta_deg)
    # same partition: a one-to-one map between label sets
    pairs = np.unique(np.stack([labels[cand], ref[cand]], axis=1), axis=0)
    assert len(pairs) == len(np.unique(labels[cand])) == len(np.unique(ref[cand]))
    # LeGO-LOAM's size test on the reference labels
    size = np.bincount(ref[cand])
    span = np.array([np.ptp(np.nonzero(ref == k)[0]) + 1 for k in range(len(size))])
    keep = (size >= seg_cfg.min_points) | ((size >= seg_cfg.valid_points) & (span >= seg_cfg.valid_rows))
    assert np.array_equal(kept[cand], keep[ref[cand]])


def test_small_clusters_dropped_big_ones_kept(cfg):
    scene = Scene(boxes=[Box((10, -2, 0), (12, 2, 3)), Box((15, 5, 1.0), (15.12, 5.12, 1.12))],
                  ground_roughness_m=0.0)
    frame = render(scene, cfg.sensor, make_pose(t=MOUNT), noise_m=0.0)
    ex = FeatureExtractor(cfg)
    img = ex.range_image(frame)
    ground = ex.ground(img)
    _, kept = ex.segments(img, ground)
    w = _world(img.xyz[img.valid])
    k = kept[img.valid]
    big = (w[:, 0] > 9.9) & (w[:, 0] < 12.1) & (w[:, 2] > 0.3)
    tiny = (np.abs(w[:, 0] - 15) < 0.2) & (np.abs(w[:, 1] - 5) < 0.2) & (w[:, 2] > 0.9)
    assert big.sum() > 100 and k[big].all()
    assert tiny.sum() >= 1 and not k[tiny].any()


def test_rows_from_rings_match_the_elevation_table(cfg):
    frame = render(Scene(boxes=[Box((5, -3, 0), (6, 3, 4))]), cfg.sensor, make_pose(t=MOUNT), noise_m=0.0)
    rows = rows_from_elevation(frame.xyz, np.asarray(cfg.sensor.elevations_deg))
    assert np.mean(rows == frame.rings) > 0.999
    a = project(frame.xyz, frame.rings, cfg.sensor)
    b = project(frame.xyz, None, cfg.sensor)
    assert np.mean(a.index == b.index) > 0.999


def test_constants_come_from_the_config(cfg, scan):
    _, frame, feats = scan
    fewer = cfg.replace("features", selection={"sharp_per_region": 1, "flat_per_region": 2})
    f2 = FeatureExtractor(fewer)(frame)
    regions = cfg.sensor.n_lasers * cfg.features.selection.sub_regions
    assert len(f2.sharp) < len(feats.sharp) and len(f2.sharp) <= regions
    assert len(f2.flat) < len(feats.flat) and len(f2.flat) <= 2 * regions
    assert len(feats.flat) <= cfg.features.selection.flat_per_region * regions
    no_edges = FeatureExtractor(cfg.replace("features", selection={"edge_threshold": 1e9}))(frame)
    assert len(no_edges.edges) == 0
    no_ground = FeatureExtractor(cfg.replace("features", ground={"ground_rows": 0}))(frame)
    assert not no_ground.ground.any()
    coarse = FeatureExtractor(cfg.replace("features", selection={"less_flat_voxel_m": 1.0}))(frame)
    assert len(coarse.surfaces) < len(feats.surfaces) / 2


def test_empty_and_nan_scans_do_not_crash(cfg):
    ex = FeatureExtractor(cfg)
    empty = ex(Frame(index=0, stamp=0.0, points=np.zeros((0, 4), np.float32)))
    assert isinstance(empty, FeatureSet) and len(empty.edges) == len(empty.surfaces) == 0
    pts = np.full((100, 4), np.nan, np.float32)
    feats = ex(Frame(index=1, stamp=0.0, points=pts, rings=np.zeros(100, np.int16)))
    assert len(feats.edges) == 0 and len(feats.ground) == len(feats.surfaces)
