"""Rings and per-point times recovered from the point order (slam_movable/io/rings.py), on scans built
here laser by laser as a KITTI-family .bin stores them: 64, 16 and 128 lasers, a camera crop, a shuffled
scan, and the readers that use it (KITTI odometry, a folder, KITTI raw's compensation note)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slam_movable.config import default_config
from slam_movable.features.layout import check_layout
from slam_movable.features.range_image import project
from slam_movable.io import open_dataset
from slam_movable.io.rings import ScanOrganiser, rings_from_order

PERIOD = 0.1


def laser_ordered_scan(n_lasers: int, top: float, bottom: float, columns: int = 2000, seed: int = 0,
                       half_fov_deg: float = 180.0, start_deg: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 4) points stored laser by laser (top first), each laser's points in azimuth order from
    ``start_deg`` counter-clockwise, of a street: ground 1.73 m below, walls 12-20 m away, with dropped
    returns; and each point's true laser and azimuth share of the turn."""
    rng = np.random.default_rng(seed)
    half = n_lasers // 2  # two blocks, as the configured table (the lower one sparser)
    mid = top + (bottom - top) * 0.4
    table = np.r_[np.linspace(top, mid, half), np.linspace(mid - 0.5, bottom, n_lasers - half)]
    elev = np.radians(table + rng.normal(0, 0.05, n_lasers))
    pts, lasers, shares = [], [], []
    share = np.arange(columns) / columns
    az = np.radians(start_deg) + 2 * np.pi * share
    for laser, e in enumerate(elev):
        wall = 16.0 + 4.0 * np.sin(3 * az) + rng.normal(0, 0.02, columns)
        rng_m = wall / np.cos(e)
        z = wall * np.tan(e)
        hit_ground = z < -1.73
        rng_m = np.where(hit_ground, -1.73 / np.sin(e), rng_m)
        z = np.where(hit_ground, -1.73, z)
        keep = (z < 8.0) & (rng.random(columns) > 0.1)
        wrapped = (az + np.pi) % (2 * np.pi) - np.pi
        keep &= np.abs(np.degrees(wrapped)) <= half_fov_deg
        hd = rng_m * np.cos(e)
        p = np.stack([hd * np.cos(az), hd * np.sin(az), z, rng.random(columns)], axis=1)[keep]
        pts.append(p)
        lasers.append(np.full(len(p), laser))
        shares.append(share[keep])
    return (np.concatenate(pts).astype(np.float32), np.concatenate(lasers), np.concatenate(shares))


def test_64_lasers_rings_and_times() -> None:
    pts, laser, share = laser_ordered_scan(64, 2.0, -24.9)
    got = rings_from_order(pts[:, :3], 64, PERIOD)
    assert got.ok, got.reason
    assert got.turns == 64
    assert np.mean(got.rings == laser) > 0.999
    assert got.times is not None
    assert got.times.min() >= 0.0 and got.times.max() < PERIOD
    # the head turns clockwise: a point's time is the turn from the cut (forward) down to its azimuth,
    # so along each laser, stored counter-clockwise, the times run backwards (within one column)
    expected = ((1.0 - share) % 1.0) * PERIOD
    err = np.abs(got.times - expected)
    assert np.max(np.minimum(err, PERIOD - err)) < PERIOD / 1000 + 1e-6
    ccw = rings_from_order(pts[:, :3], 64, PERIOD, spin="counterclockwise")
    assert ccw.times is not None and np.max(np.abs(ccw.times - share * PERIOD)) < PERIOD / 1000 + 1e-6
    # measured elevations come out top first, near the lasers' own
    assert got.elevations_deg is not None and np.all(np.diff(got.elevations_deg) < 0)
    assert got.elevations_deg[0] == pytest.approx(2.0, abs=0.3)


def test_cut_elsewhere_and_reversed_spin() -> None:
    pts, laser, share = laser_ordered_scan(64, 2.0, -24.9, start_deg=130.0, seed=1)
    assert np.mean(rings_from_order(pts[:, :3], 64, PERIOD).rings == laser) > 0.999
    mirrored = pts.copy()
    mirrored[:, 1] *= -1  # the azimuth now falls along the points: stored clockwise, in firing order
    got = rings_from_order(mirrored[:, :3], 64, PERIOD)
    assert got.ok and np.mean(got.rings == laser) > 0.999
    assert got.times is not None and np.max(np.abs(got.times - share * PERIOD)) < PERIOD / 1000 + 1e-6


def test_shuffled_scan_is_refused_with_its_reason() -> None:
    pts, _, _ = laser_ordered_scan(64, 2.0, -24.9)
    shuffled = pts[np.random.default_rng(3).permutation(len(pts))]
    got = rings_from_order(shuffled[:, :3], 64, PERIOD)
    assert not got.ok and "not in azimuth order" in got.reason
    assert got.describe().startswith("none (")


def test_16_and_128_lasers() -> None:
    pts16, laser16, _ = laser_ordered_scan(16, 15.0, -15.0, columns=1800)
    got = rings_from_order(pts16[:, :3], 16, PERIOD)
    assert got.ok and got.turns == 16 and np.mean(got.rings == laser16) > 0.999
    refused = rings_from_order(pts16[:, :3], 64, PERIOD)  # 16 turns cannot be a 64-laser scan
    assert not refused.ok and "turns 16 times" in refused.reason

    pts128, laser128, _ = laser_ordered_scan(128, 22.5, -22.5, columns=1024)
    got = rings_from_order(pts128[:, :3], 128, PERIOD)
    assert got.ok and got.turns == 128 and np.mean(got.rings == laser128) > 0.999
    refused = rings_from_order(pts128[:, :3], 64, PERIOD)
    assert not refused.ok and "more than the 64 lasers" in refused.reason


def test_camera_crop_keeps_the_rows_of_the_lasers_it_sees() -> None:
    # a front crop: the lowest lasers hit the ground under the car, outside the image
    pts, laser, _ = laser_ordered_scan(64, 2.0, -24.9, half_fov_deg=40.0)
    near = np.hypot(pts[:, 0], pts[:, 1]) < 6.0
    pts, laser = pts[~near], laser[~near]
    assert len(np.unique(laser)) < 64
    table = default_config().sensor.elevations_deg
    got = rings_from_order(pts[:, :3], 64, PERIOD, reference_deg=table)
    assert got.ok, got.reason
    assert got.turns == len(np.unique(laser))
    assert np.mean(got.rings == laser) > 0.99


def test_recovered_rings_make_the_scan_organised() -> None:
    cfg = default_config()
    pts, _, _ = laser_ordered_scan(64, 2.0, -24.9)
    got = rings_from_order(pts[:, :3], 64, PERIOD)
    img = project(pts[:, :3], got.rings, cfg.sensor)
    lay = check_layout(pts[:, :3], got.rings, img.valid, cfg.sensor, cfg.odometry.cloud.min_on_table,
                       cfg.odometry.cloud.min_row_continuity)
    assert lay.organised, lay.reason
    # without rings, a real unit's elevations off the nominal table fail the same test
    off = pts.copy()
    off[:, 2] += np.hypot(off[:, 0], off[:, 1]) * np.tan(np.radians(0.4))
    img = project(off[:, :3], None, cfg.sensor)
    assert not check_layout(off[:, :3], None, img.valid, cfg.sensor, cfg.odometry.cloud.min_on_table,
                            cfg.odometry.cloud.min_row_continuity).organised


def _kitti_odometry(root: Path, scans: list[np.ndarray]) -> Path:
    velo = root / "sequences" / "00" / "velodyne"
    velo.mkdir(parents=True)
    for i, p in enumerate(scans):
        p.astype(np.float32).tofile(velo / f"{i:06d}.bin")
    (root / "sequences" / "00" / "times.txt").write_text("".join(f"{i * PERIOD:.6f}\n"
                                                                 for i in range(len(scans))))
    return root


def test_kitti_odometry_reader_gives_rings_not_times(tmp_path: Path) -> None:
    pts, laser, _ = laser_ordered_scan(64, 2.0, -24.9)
    root = _kitti_odometry(tmp_path / "kitti", [pts, pts])
    ds = open_dataset(root, sequence="00")
    frame = ds[0]
    assert frame.rings is not None and np.mean(frame.rings == laser) > 0.999
    assert frame.times is None  # KITTI odometry scans are motion-compensated: nothing to deskew
    info = ds.info()
    assert info.extra["rings"] == "from point order (64) (first scan)"
    assert info.extra["deskew"].startswith("no (")
    # the user says these scans were not compensated: the recovered times come with them
    sensor = default_config().sensor.model_copy(update={"motion_compensated": False})
    frame = open_dataset(root, sequence="00", sensor=sensor)[1]
    assert frame.times is not None and frame.times.max() < PERIOD
    assert "sensor.motion_compensated: false" in open_dataset(root, sequence="00", sensor=sensor).info(
    ).extra["deskew"]


def test_folder_reader_deskews_and_says_why_not_rings(tmp_path: Path) -> None:
    pts, _, _ = laser_ordered_scan(64, 2.0, -24.9)
    folder = tmp_path / "scans"
    folder.mkdir()
    pts.tofile(folder / "000000.bin")
    pts[np.random.default_rng(0).permutation(len(pts))].tofile(folder / "000001.bin")
    ds = open_dataset(folder)
    first, second = ds[0], ds[1]
    assert first.rings is not None and first.times is not None  # a folder: not compensated
    assert second.rings is None and second.times is None  # shuffled: no rings, no times
    assert ds.info().extra["deskew"].startswith("yes (")


def test_organiser_counts_what_it_did() -> None:
    pts, _, _ = laser_ordered_scan(64, 2.0, -24.9)
    org = ScanOrganiser(None, compensated=False, dataset="test")
    org.organise(pts[:, :3], None, None)
    org.organise(pts[::-1][np.random.default_rng(1).permutation(len(pts))][:, :3], None, None)
    own = np.zeros(len(pts), dtype=np.int16)
    rings, _ = org.organise(pts[:, :3], own, None)  # a scan with its own rings keeps them
    assert rings is own
    s = org.summary()
    assert s["rings_from_order"] == 1 and s["rings_refused"] == 1
