"""Place recognition for a start without GPS: Scan Context with a ring key, descriptors stored per map
keyframe (computed on load for a map without them), each candidate verified by ICP and the ambiguity
check."""

from __future__ import annotations

import numpy as np
import pytest
from test_localization_relocalize import visible
from test_registration_icp import scene, yaw_pose

from slam_movable.config import default_config
from slam_movable.localization import Relocalizer
from slam_movable.localization.placerec import keyframe_descriptors, recognizer_for, scan_context
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore


def build(path, world, with_descriptors: bool):
    cfg = default_config()
    p, h = cfg.localization.placerec, cfg.sensor.mount_height_m
    poses = [yaw_pose(0.0, [x, -10.0, 1.7]) for x in np.arange(-20.0, 21.0, 4.0)]
    with MapStore(path, create=True) as store, store.session_writer("day1", pose_source="dgps") as w:
        for i, T in enumerate(poses):
            pts = visible(world, T)
            clouds = {"edge": pts[::2], "surface": pts[1::2]}
            w.add_keyframe(i, float(i), T, clouds, dgps=T,
                           descriptors=keyframe_descriptors(clouds, p, h) if with_descriptors else None)
    with MapStore(path) as store:
        return PriorMap(store, voxel_m=cfg.localization.map_voxel_m)


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    world = scene(seed=3, n=30000)
    d = tmp_path_factory.mktemp("pr")
    return world, build(d / "stored.db", world, True), build(d / "older.db", world, False)


def test_descriptors_stored_and_computed_on_load_agree(maps):
    _, stored, older = maps
    cfg = default_config()
    p, h = cfg.localization.placerec, cfg.sensor.mount_height_m
    assert len(stored.stored_descriptors) == len(stored) and not older.stored_descriptors
    a, b = recognizer_for(stored, p, h), recognizer_for(older, p, h)
    np.testing.assert_allclose(a.desc, b.desc)
    assert a.desc.shape == (len(stored), p.rings, p.sectors) and a.desc.max() > 0


def test_scan_context_heading_shift():
    cfg = default_config()
    p = cfg.localization.placerec
    world = scene(seed=4, n=20000)
    T = yaw_pose(0.0, [2.0, 1.0, 1.7])
    d0 = scan_context(visible(world, T), p, 1.73)
    d1 = scan_context(visible(world, T @ yaw_pose(60.0, [0, 0, 0])), p, 1.73)
    from slam_movable.localization.placerec import shifted_distance

    dist, s = shifted_distance(d1, d0)
    assert s * 360 / p.sectors == pytest.approx(60.0, abs=6.0) and dist < 0.1


def test_start_without_gps_from_place_recognition(maps):
    world, stored, _ = maps
    cfg = default_config()
    p, h = cfg.localization.placerec, cfg.sensor.mount_height_m
    T_true = yaw_pose(-115.0, [5.0, -9.0, 1.7])
    src = visible(world, T_true)
    cands = recognizer_for(stored, p, h).query(src)
    assert cands and min(np.hypot(*(c.T[:2, 3] - T_true[:2, 3])) for c in cands) < 4.0
    m = Relocalizer(cfg, stored).initial(src, None, seeds=[(c.T, "placerec") for c in cands])
    assert m is not None and m.accepted, m
    assert np.linalg.norm(m.T[:2, 3] - T_true[:2, 3]) < 0.1
    assert abs(np.degrees(np.arctan2(m.T[1, 0], m.T[0, 0])) + 115.0) < 1.0
    # a scan of another place finds nothing it would accept
    other = visible(scene(seed=11, n=30000), T_true)
    seeds = [(c.T, "placerec") for c in recognizer_for(stored, p, h).query(other)]
    m = Relocalizer(cfg, stored).initial(other, None, seeds=seeds)
    assert m is None or not m.accepted
