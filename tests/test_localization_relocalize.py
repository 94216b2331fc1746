"""Initial pose (GPS + rotation sweep + ICP, fitness < 0.4) and continuous re-localization (< 0.3) in a
map store built from a synthetic lot; the fitness thresholds come from cfg.paper.localization."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_registration_icp import scene, yaw_pose

from slam_movable.config import default_config
from slam_movable.localization import GpsDeadReckoning, Relocalizer
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import invert, transform_points


def visible(world: np.ndarray, T: np.ndarray, radius: float = 35.0) -> np.ndarray:
    """Scene points within ``radius`` of the sensor at T (sensor frame)."""
    local = transform_points(invert(T), world)
    return local[np.hypot(local[:, 0], local[:, 1]) < radius].astype(np.float32)


@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    world = scene(seed=3, n=30000)
    path = tmp_path_factory.mktemp("map") / "map.db"
    poses = [yaw_pose(0.0, [x, -10.0, 1.7]) for x in np.arange(-20.0, 21.0, 4.0)]
    rng = np.random.default_rng(0)
    with MapStore(path, create=True) as store, store.session_writer("day1", pose_source="dgps") as w:
        for i, T in enumerate(poses):
            pts = visible(world, T)
            half = rng.random(len(pts)) < 0.5
            w.add_keyframe(i, float(i), T, {"edge": pts[half], "surface": pts[~half]}, dgps=T)
    with MapStore(path) as store:
        prior = PriorMap(store, voxel_m=default_config().localization.map_voxel_m)
    return world, prior


def test_initial_pose_finds_heading_and_position(lot):
    world, prior = lot
    cfg = default_config()
    T_true = yaw_pose(np.radians(130.0), [3.0, -8.0, 1.7])
    src = visible(world, T_true) + np.random.default_rng(1).normal(0, 0.02, (1, 3)).astype(np.float32)
    gps = T_true[:3, 3] + [1.8, -1.2, 4.0]  # metres off, altitude poor
    m = Relocalizer(cfg, prior).initial(src, gps)
    assert m is not None and m.accepted and m.kind == "initial"
    assert m.fitness < cfg.paper.localization.init_fitness_max
    err = invert(T_true) @ m.T
    assert np.linalg.norm(err[:3, 3]) < 0.1
    assert abs(np.degrees(np.arctan2(err[1, 0], err[0, 0]))) < 0.5
    assert m.rotation_deg % cfg.paper.localization.init_rotation_step_deg == 0  # one of the T_Rot


def test_gps_far_from_map_gives_no_initial_pose(lot):
    _, prior = lot
    assert Relocalizer(default_config(), prior).initial(np.zeros((100, 3)), np.array([500.0, 0, 0])) is None


def test_continuous_relocalization_corrects_drift_and_rejects_elsewhere(lot):
    world, prior = lot
    cfg = default_config()
    T_true = yaw_pose(0.3, [-6.0, -9.0, 1.7])
    src = visible(world, T_true)
    reloc = Relocalizer(cfg, prior)
    m = reloc.match(src, T_true @ yaw_pose(0.02, [0.4, -0.3, 0.0]))
    assert m.accepted and m.fitness < cfg.paper.localization.reloc_fitness_max
    assert np.linalg.norm(m.T[:3, 3] - T_true[:3, 3]) < 0.05
    assert m.map_letter == "a" and abs(prior.keyframes[m.map_idx].pose[0, 3] - T_true[0, 3]) <= 2.0
    # a scan of a different place (the lot of another seed) does not fit
    other = visible(scene(seed=11, n=30000), T_true)
    assert not reloc.match(other, T_true).accepted


def test_recovery_after_a_lost_track_is_ambiguity_checked(lot):
    world, prior = lot
    cfg = default_config()
    T_true = yaw_pose(4.0, [-6.0, -9.0, 1.7])
    src = visible(world, T_true)
    reloc = Relocalizer(cfg, prior)
    m = reloc.recover(src, T_true @ yaw_pose(3.0, [2.5, -1.5, 0.0]))  # the wide pass closes 2.9 m, 3 deg
    assert m.kind == "recover" and m.accepted and m.reason == "accepted" and m.hypotheses == 2
    assert np.linalg.norm(m.T[:2, 3] - T_true[:2, 3]) < 0.1
    # far from the GPS fixes: refused by the consistency gate, whatever the fit
    m = reloc.recover(src, T_true @ yaw_pose(0.0, [1.0, 0.0, 0.0]), gps_chi2=lambda T: 50.0)
    assert not m.accepted and m.reason == "gps"
    # a scan of another place fits nowhere near the prediction
    m = reloc.recover(visible(scene(seed=11, n=30000), T_true), T_true)
    assert not m.accepted


def test_a_scan_too_sparse_to_tell_a_place_is_never_matched(lot):
    """An open place leaves a few dozen points after the filter: GICP 'fits' them anywhere."""
    world, prior = lot
    cfg = default_config()
    T_true = yaw_pose(0.0, [-6.0, -9.0, 1.7])
    dense = visible(world, T_true)
    sparse = dense[np.random.default_rng(1).choice(len(dense), 150, replace=False)]
    reloc = Relocalizer(cfg, prior)
    assert reloc.match(dense, T_true).accepted
    m = reloc.match(sparse, T_true)
    assert not m.accepted and m.reason == "few_points"
    m = reloc.recover(sparse, T_true)
    assert not m.accepted and m.reason == "few_points"
    m = reloc.initial(sparse, T_true[:3, 3])
    assert m is not None and not m.accepted and m.reason == "no_hypothesis"


def test_gps_dead_reckoning_fits_heading():
    dead = GpsDeadReckoning(min_span_m=5.0)
    T_w_odo = yaw_pose(np.radians(70.0), [100.0, 50.0, 0.0])
    for x in np.arange(0.0, 10.0, 1.0):
        T_odo = yaw_pose(0.0, [x, 0.0, 0.0])
        dead.add_fix(T_odo, (T_w_odo @ T_odo)[:3, 3])
    assert dead.aligned
    T_odo = yaw_pose(0.1, [12.0, 1.0, 0.0])
    np.testing.assert_allclose(dead.pose(T_odo), T_w_odo @ T_odo, atol=1e-6)


def test_correlative_matching_finds_a_start_far_from_every_keyframe_without_gps(lot):
    """No GPS and 14 m beside the map's keyframes (whose viewpoints Scan Context would need): the
    correlation of the scan's occupancy with the map's finds the place, ICP and the ambiguity check
    accept it."""
    from slam_movable.localization.correlative import matcher_for

    world, prior = lot
    cfg = default_config()
    p = cfg.localization.placerec.correlative
    cm = matcher_for(prior, p, 1.7, cfg.localization.fitness.source_range_m)
    for yaw, t in ((120.0, [3.0, 4.0, 1.7]), (62.0, [-8.0, 2.0, 1.7])):  # 62 deg: between two steps
        T_true = yaw_pose(yaw, t)
        src = visible(world, T_true)
        cands = cm.query(src)
        assert 0 < len(cands) <= p.candidates
        best = cands[0]
        assert np.hypot(*(best.T[:2, 3] - T_true[:2, 3])) < 1.5
        assert abs((np.degrees(np.arctan2(best.T[1, 0], best.T[0, 0])) - yaw + 180) % 360 - 180) <= 5.0
        assert all(a.score >= b.score for a, b in itertools.pairwise(cands))
        m = Relocalizer(cfg, prior).initial(src, None, cfg.localization.hypotheses.no_gps_fitness_max,
                                            seeds=[(c.T, "correlative") for c in cands])
        assert m is not None and m.accepted, m
        assert np.hypot(*(m.T[:2, 3] - T_true[:2, 3])) < 0.2
    assert cm.query(np.zeros((0, 3))) == []
    assert cm.query(np.array([[5.0, 0.0, 0.0]])) == []  # one cell: too little to place
