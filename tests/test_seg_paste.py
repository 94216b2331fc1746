"""Copy-paste of labelled objects (segmentation/augment.py: ObjectBank, paste_objects; pointdata.PointSet's
bank of real objects): on ring-structured scans built here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from test_seg_augment import aug_cfg

from slam_movable.config import default_config
from slam_movable.segmentation import augment as A
from slam_movable.segmentation.pointdata import PointSet, cache_point_frames
from slam_movable.types import Frame

ELEV = np.linspace(2.0, -24.0, 64)  # ring r's elevation (deg), ring 0 the topmost
AZ_STEP = 0.4


def ground_scan(height: float = 1.73, max_range: float = 60.0) -> A.PointScan:
    """Every laser with a downward elevation hits a flat ground ``height`` under the sensor."""
    az = np.radians(np.arange(-180.0, 180.0, AZ_STEP))
    pts, rings = [], []
    for r, el in enumerate(np.radians(ELEV)):
        if el >= -0.5 * np.pi / 180:
            continue
        d = height / np.tan(-el)  # horizontal distance of the ground hit
        if d > max_range:
            continue
        pts.append(np.c_[d * np.cos(az), d * np.sin(az), np.full(len(az), -height), np.full(len(az), 0.3)])
        rings.append(np.full(len(az), r))
    p = np.concatenate(pts).astype(np.float32)
    return A.PointScan(p, np.concatenate(rings).astype(np.int64), np.full(len(p), -1, np.int32))


def object_scan(az_deg: tuple[float, float] = (10.0, 20.0), rings: tuple[int, int] = (30, 45),
                shrink: float = 0.6) -> A.PointScan:
    """The ground scan with the returns of some pixels pulled in to ``shrink`` of their range: an
    object standing in front of the ground there (id 0)."""
    s = ground_scan()
    az = np.degrees(np.arctan2(s.points[:, 1], s.points[:, 0]))
    sel = (az >= az_deg[0]) & (az < az_deg[1]) & (s.rings >= rings[0]) & (s.rings <= rings[1])
    pts = s.points.copy()
    pts[sel, :3] *= shrink
    obj = s.obj.copy()
    obj[sel] = 0
    return A.PointScan(pts, s.rings, obj)


def test_bank_keeps_objects_with_enough_points() -> None:
    s = object_scan()
    n_obj = int((s.obj == 0).sum())
    bank = A.ObjectBank.from_scans([s], min_points=n_obj)
    assert len(bank) == 1
    pts, rings = bank.get(0)
    assert len(pts) == n_obj and rings is not None and set(np.unique(rings)) <= set(range(30, 46))
    assert len(A.ObjectBank.from_scans([s], min_points=n_obj + 1)) == 0
    assert len(A.ObjectBank.from_scans([ground_scan()], min_points=1)) == 0


def test_paste_turns_the_object_and_hides_what_lies_behind_it() -> None:
    bank = A.ObjectBank.from_scans([object_scan()], min_points=50)
    src, src_rings = bank.get(0)
    scan = ground_scan()
    out = A.paste_objects(scan, bank, np.random.default_rng(3), 1)
    new = out.obj >= 0
    assert new.sum() == len(src)
    # turned about z: ranges, heights and rings are those of the object as the sensor saw it
    assert np.allclose(np.sort(np.linalg.norm(out.points[new, :3], axis=1)),
                       np.sort(np.linalg.norm(src[:, :3], axis=1)), atol=1e-4)
    assert np.allclose(np.sort(out.points[new, 2]), np.sort(src[:, 2]), atol=1e-5)
    assert np.array_equal(np.sort(out.rings[new]), np.sort(src_rings))
    # the ground returns behind it are gone: none left inside its azimuth span on its rings
    az_new = np.degrees(np.arctan2(out.points[new, 1], out.points[new, 0]))
    lo, hi = az_new.min() + 1.0, az_new.max() - 1.0
    assert hi - lo > 5.0  # not split across +-180 in this draw
    az = np.degrees(np.arctan2(out.points[:, 1], out.points[:, 0]))
    inside = (~new) & (az > lo) & (az < hi) & np.isin(out.rings, np.unique(src_rings))
    assert not inside.any()
    removed = len(scan.points) + len(src) - len(out.points)
    assert 0.8 * len(src) <= removed <= 1.2 * len(src)  # one ground return per pixel it covers
    # ... and nothing else of the scan changed
    assert np.all(out.obj[~new] == -1)


def test_paste_refuses_spots_with_structure_or_objects() -> None:
    bank = A.ObjectBank.from_scans([object_scan()], min_points=50)
    walls = ground_scan()
    pts = walls.points.copy()
    pts[:, 2] = 0.5  # everything stands above the object's lowest point: no free spot anywhere
    out = A.paste_objects(A.PointScan(pts, walls.rings, walls.obj), bank, np.random.default_rng(0), 3)
    assert len(out.points) == len(pts) and not (out.obj >= 0).any()
    # a scan full of movable points: the same
    crowd = A.PointScan(walls.points, walls.rings, np.zeros(len(walls.points), np.int32))
    assert len(A.paste_objects(crowd, bank, np.random.default_rng(0), 3).points) == len(pts)


def test_paste_keeps_rows_consistent() -> None:
    bank = A.ObjectBank.from_scans([object_scan()], min_points=50)
    ringless = A.ObjectBank(bank.points, np.full(len(bank.points), -1, np.int64), bank.offsets)
    scan = ground_scan()
    # an object without rows is never pasted into a scan with rings
    assert len(A.paste_objects(scan, ringless, np.random.default_rng(1), 2).points) == len(scan.points)
    # into a scan without rings it is, and the result has none
    bare = A.PointScan(scan.points, None, scan.obj)
    out = A.paste_objects(bare, bank, np.random.default_rng(1), 1)
    assert out.rings is None and (out.obj >= 0).sum() == bank.offsets[1]


def test_two_pasted_objects_get_their_own_ids() -> None:
    bank = A.ObjectBank.from_scans([object_scan()], min_points=50)
    out = A.paste_objects(object_scan(), bank, np.random.default_rng(5), 2)
    ids = np.unique(out.obj[out.obj >= 0])
    assert len(ids) >= 2 and ids[0] == 0


def test_augment_pastes_only_when_asked() -> None:
    off = default_config().segmentation.augment.model_copy(update={"paste_probability": 0.0})
    on = aug_cfg(paste_probability=1.0, paste_max_objects=1)
    bank = A.ObjectBank.from_scans([object_scan()], min_points=50)
    scan = ground_scan()
    a = A.augment(scan, off, np.random.default_rng(4), 64)
    b = A.augment(scan, off, np.random.default_rng(4), 64, bank=bank)
    assert np.array_equal(a.points, b.points)  # no draw for the paste: the shipped recipe's stream
    c = A.augment(scan, on, np.random.default_rng(4), 64, bank=bank)
    assert (c.obj >= 0).any() and not (a.obj >= 0).any()


def test_point_set_banks_the_real_training_objects(tmp_path: Path) -> None:
    cfg = default_config()
    seg = cfg.segmentation
    cfg = cfg.replace("segmentation", augment=seg.augment.model_copy(update={"paste_probability": 0.5}))
    obj = object_scan()
    labels = np.where(obj.obj == 0, 10, 40).astype(np.uint32)  # car / road
    real = Frame(0, 0.0, obj.points, rings=obj.rings.astype(np.int16), labels=labels, source="real scan")
    sim = Frame(1, 0.1, obj.points, rings=obj.rings.astype(np.int16), labels=labels, source="sim scan")
    items = [(real, {"real": "r", "group": "g"}, "train"), (sim, {}, "train"), (sim, {}, "val")]
    cache = cache_point_frames(items, cfg, tmp_path / "c", progress=False)
    ps = PointSet.open(cache, "bev", cfg)
    assert ps.bank is not None and len(ps.bank) == 1  # the real frame's car, not the simulated one's
    x, y = ps.sample(int(ps.train_idx[1]), np.random.default_rng(0))
    assert x.shape[1:] == y.shape
    plain = PointSet.open(cache, "bev", default_config())
    assert plain.bank is None
