"""Point-level training augmentation (segmentation/augment.py) and the point cache that feeds it
(segmentation/pointdata.py): each step does what it says, on scans built here."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scenes.toy import toy_parking_frame

from slam_movable.config import default_config
from slam_movable.errors import ConfigError
from slam_movable.segmentation import augment as A
from slam_movable.segmentation.pointdata import PointSet, cache_point_frames
from slam_movable.segmentation.projection import FrontViewGrid


def toy_scan(seed: int = 0) -> A.PointScan:
    """A ring-structured scan: 64 lasers x 720 columns hitting a ground plane and walls, and two
    'objects' (ids 0 and 1): points in two boxes."""
    rng = np.random.default_rng(seed)
    n = 5000
    xyz = np.c_[rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-1.7, 1.0, n)]
    obj = np.full(n, -1, np.int32)
    car = np.c_[rng.uniform(8, 12, 400), rng.uniform(1, 3, 400), rng.uniform(-1.7, -0.2, 400)]
    ped = np.c_[rng.uniform(-6.2, -5.8, 100), rng.uniform(-0.2, 0.2, 100), rng.uniform(-1.7, 0.1, 100)]
    xyz = np.r_[xyz, car, ped]
    obj = np.r_[obj, np.zeros(400, np.int32), np.ones(100, np.int32)]
    refl = rng.uniform(0.1, 0.9, len(xyz))
    rings = rng.integers(0, 64, len(xyz))
    return A.PointScan(np.c_[xyz, refl].astype(np.float32), rings, obj)


def aug_cfg(**kw):
    """The configured augmentation with everything off except ``kw``."""
    base = default_config().segmentation.augment
    off = {"resize_probability": 0.0, "sensor_height_m": (0.0, 0.0), "pitch_deg": (0.0, 0.0),
           "roll_deg": (0.0, 0.0), "range_noise_m": (0.0, 0.0), "drop_points": (0.0, 0.0),
           "drop_beams_probability": 0.0, "fov_crop_probability": 0.0, "reflectivity_zero_probability": 0.0,
           "reflectivity_scale": (1.0, 1.0), "reflectivity_offset": (0.0, 0.0),
           "reflectivity_noise": (0.0, 0.0), "reflectivity_zero_share": (0.0, 0.0),
           "reflectivity_movable_factor": (1.0, 1.0), "reflectivity_movable_zero_share": (0.0, 0.0),
           "reflectivity_kitti_probability": 0.0, "static_patch_probability": 0.0,
           "ringless_elevation_jitter_deg": (0.0, 0.0), "ringless_vertical_offset_m": (0.0, 0.0),
           "ringless_probability": 0.0}
    return base.model_copy(update={**off, **kw})


def test_everything_off_is_the_identity() -> None:
    s = toy_scan()
    out = A.augment(s, aug_cfg(), np.random.default_rng(1), 64)
    assert np.array_equal(out.points, s.points) and np.array_equal(out.obj, s.obj) and not out.ringless


def test_reflectivity_zeroed_scaled_and_zero_share() -> None:
    s = toy_scan()
    rng = np.random.default_rng(2)
    z = A.augment(s, aug_cfg(reflectivity_zero_probability=1.0), rng, 64)
    assert (z.points[:, 3] == 0).all() and np.array_equal(z.points[:, :3], s.points[:, :3])
    h = A.reflectivity(s, rng, False, 0.5, 0.0, 0.0, 0.0)
    assert np.allclose(h.points[:, 3], 0.5 * s.points[:, 3])
    zs = A.reflectivity(s, rng, False, 1.0, 0.0, 0.0, 0.3)
    assert 0.25 < (zs.points[:, 3] == 0).mean() < 0.35
    mf = A.reflectivity(s, rng, False, 1.0, 0.0, 0.0, 0.0, movable_factor=0.5, movable_zero_share=0.4)
    mov = s.obj >= 0
    assert np.array_equal(mf.points[~mov, 3], s.points[~mov, 3])
    nz = mov & (mf.points[:, 3] > 0)
    assert np.allclose(mf.points[nz, 3], 0.5 * s.points[nz, 3])
    assert 0.3 < (mf.points[mov, 3] == 0).mean() < 0.5
    clipped = A.reflectivity(s, rng, False, 1.0, 0.5, 0.0, 0.0)
    assert clipped.points[:, 3].max() <= 1.0 and (clipped.points[:, 3] == 1.0).any()


def test_dropped_points_and_beams() -> None:
    s = toy_scan()
    out = A.drop(s, np.random.default_rng(3), 0.3, 5, 64)
    assert len(np.unique(out.rings)) == 59
    kept_share = len(out.points) / len(s.points)
    assert 0.7 * 59 / 64 - 0.05 < kept_share < 0.7 * 59 / 64 + 0.05
    # what survives is unchanged, objects keep their ids
    assert set(np.unique(out.obj)) <= {-1, 0, 1}


def test_sensor_pose_and_range_noise() -> None:
    s = toy_scan()
    lifted = A.tilt_and_lift(s, 0.2, 0.0, 0.0)
    assert np.allclose(lifted.points[:, 2], s.points[:, 2] - 0.2, atol=1e-5)
    pitched = A.tilt_and_lift(s, 0.0, 3.0, 0.0)
    r0 = np.linalg.norm(s.points[:, :3], axis=1)
    assert np.allclose(np.linalg.norm(pitched.points[:, :3], axis=1), r0, rtol=1e-5)  # a rotation
    far = s.points[:, 0] > 5
    # pitching the head down (+y rotation) raises what lies ahead in the sensor frame... by sin(3 deg) x
    dz = pitched.points[far, 2] - s.points[far, 2]
    expect = -np.sin(np.radians(3.0)) * s.points[far, 0] + (np.cos(np.radians(3.0)) - 1) * s.points[far, 2]
    assert np.allclose(dz, expect, atol=1e-4)
    noisy = A.range_noise(s, np.random.default_rng(4), 0.05)
    r1 = np.linalg.norm(noisy.points[:, :3], axis=1)
    assert 0.04 < np.std(r1 - r0) < 0.06
    # along the ray: the direction is unchanged
    u0 = s.points[:, :3] / r0[:, None]
    u1 = noisy.points[:, :3] / r1[:, None]
    assert np.allclose(u0, u1, atol=1e-4)


def test_fov_crop_keeps_the_frustum() -> None:
    s = toy_scan()
    out = A.fov_crop(s, 0.0, 41.0, -15.0)
    az = np.degrees(np.arctan2(out.points[:, 1], out.points[:, 0]))
    el = np.degrees(np.arctan2(out.points[:, 2], np.hypot(out.points[:, 0], out.points[:, 1])))
    assert (np.abs(az) <= 41.0).all() and (el >= -15.0).all()
    az_all = np.degrees(np.arctan2(s.points[:, 1], s.points[:, 0]))
    el_all = np.degrees(np.arctan2(s.points[:, 2], np.hypot(s.points[:, 0], s.points[:, 1])))
    assert len(out.points) == int(((np.abs(az_all) <= 41.0) & (el_all >= -15.0)).sum())
    back = A.fov_crop(s, 180.0, 30.0, -90.0)  # wraps around +-180
    az_b = np.degrees(np.arctan2(back.points[:, 1], back.points[:, 0]))
    assert (np.abs(az_b) >= 150.0).all() and len(back.points) > 0


def test_resized_objects_keep_their_bottom_and_scale() -> None:
    s = toy_scan()
    out = A.resize_objects(s, np.random.default_rng(5), 1.0, (1.2, 1.2))
    for k in (0, 1):
        m = s.obj == k
        a, b = s.points[m, :3], out.points[m, :3]
        assert np.isclose(b[:, 2].min(), a[:, 2].min(), atol=1e-5)  # stands on the same ground
        assert np.isclose(np.ptp(b[:, 0]), 1.2 * np.ptp(a[:, 0]), rtol=1e-4)
        assert np.isclose(np.ptp(b[:, 2]), 1.2 * np.ptp(a[:, 2]), rtol=1e-4)
    assert np.array_equal(out.points[s.obj == -1], s.points[s.obj == -1])  # static points untouched


def test_kitti_like_reflectivity() -> None:
    s = toy_scan()
    s.points[:, 3] = 0.1
    k = default_config().sim.kitti
    out = A.kitti_like(s, np.random.default_rng(8), k, 1.43)
    rng_m = np.linalg.norm(s.points[:, :3], axis=1)
    ground = (s.obj == -1) & (s.points[:, 2] < -1.43) & (rng_m < 15)
    g = out.points[ground, 3]
    expect = 0.1 * k.ground_reflectivity[0] + k.ground_reflectivity[1]
    assert np.isclose(np.median(g[g > 0]), expect, atol=1e-5)
    far = (s.obj == -1) & (rng_m > 40)
    assert (out.points[far, 3] == 0).mean() > 0.3 > (out.points[ground, 3] == 0).mean()
    assert (out.points[s.obj >= 0, 3] == 0).mean() > 0.1


def test_static_patches_get_the_movable_treatment() -> None:
    """Static patches above the ground take their own factor and zero share, from the movable points'
    ranges; the ground and the objects are not patches, and probability 0 leaves the scan as it was."""
    s = toy_scan()
    rng = np.random.default_rng(9)
    at, patch = A.static_patches(s, rng, 0.0, 2.0, 1.43)
    assert len(at) == 0 and len(patch) == 0
    at, patch = A.static_patches(s, rng, 0.5, 2.0, 1.43)
    above = (s.obj == -1) & (s.points[:, 2] >= -1.43)
    assert (s.obj[at] == -1).all() and (s.points[at, 2] >= -1.43).all()
    assert 0.35 < len(at) / above.sum() < 0.65  # about half of the 2 m squares
    assert patch.min() == 0 and len(np.unique(patch)) == patch.max() + 1
    cells = np.floor(s.points[at, :2] / 2.0).astype(int)
    for k in np.unique(patch)[:20]:  # a patch is one square
        assert len(np.unique(cells[patch == k], axis=0)) == 1
    out = A.reflectivity(s, rng, False, 1.0, 0.0, 0.0, 0.0, patches=(at, patch), factor_range=(0.5, 0.5),
                         zero_share_range=(0.4, 0.4))
    r0, r1 = s.points[:, 3], out.points[:, 3]
    rest = np.ones(len(s.points), bool)
    rest[at] = False
    assert np.array_equal(r1[rest], r0[rest])  # ground, objects and unchosen squares unchanged
    lit = r1[at] > 0
    assert np.allclose(r1[at][lit], 0.5 * r0[at][lit])
    assert 0.3 < (r1[at] == 0).mean() < 0.5
    k = default_config().sim.kitti
    s.points[:, 3] = 0.1
    plain = A.kitti_like(s, np.random.default_rng(8), k, 1.43)
    holes = A.kitti_like(s, np.random.default_rng(8), k, 1.43, (at, patch))
    assert (holes.points[at, 3] == 0).mean() > (plain.points[at, 3] == 0).mean() + 0.1
    # in augment: with every square a patch, static points above the ground lose as many returns as
    # the objects (without: far fewer)
    for prob, close in ((1.0, True), (0.0, False)):
        cfg = aug_cfg(static_patch_probability=prob, reflectivity_movable_zero_share=(0.5, 0.5))
        o = A.augment(toy_scan(), cfg, np.random.default_rng(1), 64)
        st = (o.obj == -1) & (o.points[:, 2] >= -1.43)
        z_static, z_mov = (o.points[st, 3] == 0).mean(), (o.points[o.obj >= 0, 3] == 0).mean()
        assert (abs(z_static - z_mov) < 0.1) == close


def test_small_objects_keep_their_returns_when_told() -> None:
    """``small_object_zero_share``: the person (object 1, 0.4 m wide) draws its zero share from that
    range, the car (object 0) from the vehicles' ranges, in the generic step and in the kitti mapping;
    unset, both draw from the vehicles' (the shipped recipe)."""
    k = default_config().sim.kitti.model_copy(update={"movable_zero_share": (0.6, 0.6)})
    for few, person_zero in (((0.0, 0.0), False), (None, True)):
        cfg = aug_cfg(reflectivity_movable_zero_share=(0.5, 0.5), small_object_zero_share=few)
        s = toy_scan()
        o = A.augment(s, cfg, np.random.default_rng(4), 64)
        car, ped = ((o.points[o.obj == i, 3] == 0).mean() for i in (0, 1))
        assert 0.4 < car < 0.6
        assert (ped > 0.3) == person_zero and (ped == 0.0) != person_zero
        cfg = cfg.model_copy(update={"reflectivity_kitti_probability": 1.0,
                                     "reflectivity_movable_zero_share": (0.0, 0.0)})
        o = A.augment(s, cfg, np.random.default_rng(4), 64, kitti=k)
        car, ped = ((o.points[o.obj == i, 3] == 0).mean() for i in (0, 1))
        assert car > 0.5
        assert (ped > 0.45) == person_zero


def test_elevation_jitter_moves_each_laser_on_its_own() -> None:
    """Each laser's points move in elevation by one angle of their own (the same for the whole ring,
    another for the next), the horizontal position kept; a height offset moves near points more than
    far ones; sigma 0 leaves the scan alone; in augment it comes with the ringless scans only."""
    s = toy_scan()
    assert A.elevation_jitter(s, np.random.default_rng(0), 0.0, 0.0, 64) is s
    out = A.elevation_jitter(s, np.random.default_rng(0), 0.2, 0.0, 64)
    assert np.array_equal(out.points[:, [0, 1, 3]], s.points[:, [0, 1, 3]])
    hd = np.hypot(s.points[:, 0], s.points[:, 1])
    d_el = np.degrees(np.arctan2(out.points[:, 2], hd) - np.arctan2(s.points[:, 2], hd))
    per_ring = [d_el[s.rings == r] for r in range(64) if (s.rings == r).sum() > 5]
    assert max(np.ptp(d) for d in per_ring) < 1e-3  # one angle per laser
    means = np.array([d.mean() for d in per_ring])
    assert 0.1 < means.std() < 0.3 and np.ptp(means) > 0.3  # lasers differ
    up = A.elevation_jitter(s, np.random.default_rng(0), 0.0, 0.1, 64)
    d_el = np.abs(np.arctan2(up.points[:, 2], hd) - np.arctan2(s.points[:, 2], hd))
    near, far = (hd > 2) & (hd < 6), hd > 20
    assert np.median(d_el[near]) > 3 * np.median(d_el[far])
    cfg = aug_cfg(ringless_elevation_jitter_deg=(0.2, 0.2))
    assert np.array_equal(A.augment(s, cfg, np.random.default_rng(1), 64).points, s.points)
    cfg = cfg.model_copy(update={"ringless_probability": 1.0})
    ringless = A.augment(s, cfg, np.random.default_rng(1), 64)
    assert ringless.ringless and not np.array_equal(ringless.points[:, 2], s.points[:, 2])


def test_ranges_and_probabilities_are_validated() -> None:
    base = default_config().segmentation.augment
    with pytest.raises(ValueError, match="probability"):
        type(base).model_validate({**base.model_dump(), "ringless_probability": 1.5})
    with pytest.raises(ValueError, match="low <= high"):
        type(base).model_validate({**base.model_dump(), "pitch_deg": [2.0, -2.0]})


def test_point_cache_batches_without_reflectivity_and_rings(tmp_path: Path) -> None:
    """Batches from a point cache: augmented crops of the right shape whose reflectivity is all 0 when
    the config says so, and whose rows come from the elevation when the rings are dropped."""
    cfg = default_config()
    e, cols, h = cfg.sensor.elevations_deg, cfg.sensor.columns, cfg.sensor.mount_height_m
    frames = [toy_parking_frame(e, cols, h, seed=s, index=s) for s in range(3)]
    cache_point_frames(((f, {"k": k}, "val" if k == 2 else "train") for k, f in enumerate(frames)), cfg,
                       tmp_path / "pc", progress=False, total=3)
    zero = cfg.replace("segmentation", augment=aug_cfg(reflectivity_zero_probability=1.0,
                                                      ringless_probability=1.0).model_dump())
    fv = PointSet.open(tmp_path / "pc", "fv", zero)
    assert len(fv.train_idx) == 2 and fv.images.shape[0] == 2  # one val frame: plain + real-like
    phi = 180.0 - (np.arange(fv.grid.width) + 0.5) * 360.0 / fv.grid.width
    behind = np.abs(phi) > 60.0
    assert (fv.images[0, 0][:, behind] > 0).any() and (fv.images[1, 0][:, behind] == 0).all()  # FoV crop
    x, y = fv.batch(np.random.default_rng(6), 16, (64, 256), 0.5)
    assert x.shape == (16, 2, 64, 256) and y.shape == (16, 64, 256)
    assert (x[:, 1] == 0).all() and (y == 1).any() and (y == 0).any()
    # rows from the elevation: the same as projecting the frame without its rings
    scan = fv.scan(0)
    proj, _ = fv.project(A.PointScan(scan.points, scan.rings, scan.obj, ringless=True))
    frame = frames[0]
    ref = FrontViewGrid.from_config(cfg).project(type(frame)(0, 0.0, frame.points, source="no rings"))
    assert np.array_equal(proj.index, ref.index)
    bev = PointSet.open(tmp_path / "pc", "bev", zero)
    xb, yb = bev.batch(np.random.default_rng(7), 3, (160, 160), 0.5)
    assert xb.shape == (3, 6, 160, 160) and (xb[:, 2] == 0).all() and (yb >= 0).any()


def test_training_runs_on_a_point_cache(tmp_path: Path) -> None:
    from slam_movable.segmentation.train import train_view

    cfg = default_config()
    e, cols, h = cfg.sensor.elevations_deg, cfg.sensor.columns, cfg.sensor.mount_height_m
    frames = [toy_parking_frame(e, cols, h, seed=s, index=s) for s in range(3)]
    cache_point_frames(((f, {"k": k}, "val" if k == 2 else "train") for k, f in enumerate(frames)), cfg,
                       tmp_path / "pc", progress=False, total=3)
    small = cfg.replace("segmentation", fv_channels=(4, 4, 4))
    meta = train_view(small, "fv", tmp_path / "pc", tmp_path / "fv.pt", iterations=4, progress=False,
                      log=lambda s: None, val_every=2, snapshot_every=2)
    assert (tmp_path / "fv.pt").is_file() and (tmp_path / "fv_it000004.pt").is_file()
    assert len(meta["history"]) == 2 and np.isfinite(meta["history"][-1]["val_iou"])
    with pytest.raises(ConfigError):
        train_view(small, "xx", tmp_path / "pc", tmp_path / "x.pt", iterations=1, progress=False)


def test_small_object_points_are_the_people_not_the_cars():
    """The crop anchor for ``small_object_anchor_probability``: the points of movable objects that span
    less than ``small_object_extent_m`` (a person), never a car's or a static point."""
    from slam_movable.segmentation.augment import PointScan, small_object_points

    rng = np.random.default_rng(0)
    car = np.column_stack([rng.uniform(8, 12.2, 300), rng.uniform(-1, 0.8, 300), rng.uniform(-1.5, 0, 300)])
    person = np.column_stack([rng.uniform(5, 5.5, 80), rng.uniform(3, 3.4, 80), rng.uniform(-1.7, 0, 80)])
    wall = np.column_stack([np.full(200, 20.0), rng.uniform(-5, 5, 200), rng.uniform(-1.7, 2, 200)])
    pts = np.vstack([car, person, wall])
    scan = PointScan(np.column_stack([pts, np.full(len(pts), 0.3)]).astype(np.float32), None,
                     np.r_[np.full(300, 4), np.full(80, 9), np.full(200, -1)].astype(np.int32))
    idx = small_object_points(scan, 1.5)
    assert set(scan.obj[idx]) == {9} and len(idx) == 80
    assert len(small_object_points(scan, 0.1)) == 0


def test_crops_around_small_objects_hold_the_person(tmp_path: Path) -> None:
    """With ``small_object_anchor_probability`` 1 every narrow front-view crop is taken around the toy
    scene's person, so each holds movable pixels; around random points many hold none."""
    cfg = default_config()
    e, cols, h = cfg.sensor.elevations_deg, cfg.sensor.columns, cfg.sensor.mount_height_m
    frames = [toy_parking_frame(e, cols, h, seed=s, index=s, n_cars=0) for s in range(3)]
    cache_point_frames(((f, {"k": k}, "val" if k == 2 else "train") for k, f in enumerate(frames)), cfg,
                       tmp_path / "pc", progress=False, total=3)
    hits = {}
    for share in (0.0, 1.0):
        c = cfg.replace("segmentation", augment=aug_cfg(small_object_anchor_probability=share).model_dump())
        _, y = PointSet.open(tmp_path / "pc", "fv", c).batch(np.random.default_rng(4), 24, (64, 48), 0.0)
        hits[share] = int((y == 1).any(axis=(1, 2)).sum())
    assert hits[1.0] == 24 > hits[0.0] + 6


def test_small_object_weight_marks_the_person_in_the_targets(tmp_path: Path) -> None:
    """``segmentation.small_object_weight`` != 1 marks the person's movable pixels 2 in the training
    targets of both views, never a car's or a static pixel; weight 1 leaves the targets as they were."""
    cfg = default_config()
    e, cols, h = cfg.sensor.elevations_deg, cfg.sensor.columns, cfg.sensor.mount_height_m
    frames = []
    for s in range(3):  # the toy labels carry no instances: one per movable box (the cars, the person)
        f = toy_parking_frame(e, cols, h, seed=s, index=s)
        lab = np.asarray(f.labels, dtype=np.uint32).copy()
        for k, box in enumerate(f.boxes):
            lab[box.contains(f.xyz)] |= np.uint32(k + 1) << np.uint32(16)
        frames.append(replace(f, labels=lab))
    cache_point_frames(((f, {"k": k}, "val" if k == 2 else "train") for k, f in enumerate(frames)), cfg,
                       tmp_path / "pc", progress=False, total=3)
    off = cfg.replace("segmentation", augment=aug_cfg(enabled=False).model_dump())
    on = off.replace("segmentation", small_object_weight=4.0)
    for view in ("fv", "bev"):
        _, y0 = PointSet.open(tmp_path / "pc", view, off).batch(np.random.default_rng(1), 2, None, 0.0)
        _, y1 = PointSet.open(tmp_path / "pc", view, on).batch(np.random.default_rng(1), 2, None, 0.0)
        assert not (y0 == 2).any() and (y1 == 2).any(), view
        assert np.array_equal(np.where(y1 == 2, 1, y1), y0), view  # only movable pixels change
        assert (y0 == 1).sum() > 3 * (y1 == 2).sum(), view  # the cars stay 1


def test_point_cache_draws_by_weight_and_keeps_frames_out_of_views(tmp_path: Path) -> None:
    """A frame's description sets how often batches draw it (``weight``: a few real scans as half of
    every batch) and which views train on it (``views``); a real scan validates as it is, once."""
    cfg = default_config()
    e, cols, h = cfg.sensor.elevations_deg, cfg.sensor.columns, cfg.sensor.mount_height_m
    frames = [toy_parking_frame(e, cols, h, seed=s, index=s) for s in range(4)]
    descs = [{"k": 0, "weight": 1.0}, {"k": 1, "weight": 9.0, "real": "x"},
             {"k": 2, "views": ["bev"]}, {"k": 3, "real": "x"}]
    splits = ["train", "train", "train", "val"]
    cache_point_frames(zip(frames, descs, splits, strict=True), cfg, tmp_path / "pc", progress=False, total=4)
    fv = PointSet.open(tmp_path / "pc", "fv", cfg)
    assert list(fv.train_idx) == [0, 1]  # frame 2 trains the BEV only
    assert fv.train_p is not None and fv.train_p[1] == pytest.approx(0.9)
    assert fv.images.shape[0] == 1  # the real validation scan: its own image, no real-like variant
    rng = np.random.default_rng(0)
    picks = [rng.choice(fv.train_idx, p=fv.train_p) for _ in range(400)]
    assert 0.84 < np.mean(np.array(picks) == 1) < 0.96
    assert list(PointSet.open(tmp_path / "pc", "bev", cfg).train_idx) == [0, 1, 2]
