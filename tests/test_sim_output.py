"""Simulated data set on disk: determinism, labels vs boxes, point counts, readers (KITTI, bag)."""

from __future__ import annotations

import filecmp
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.sim import simulate
from slam_movable.types import Box3D

CFG = default_config()
FRAMES = 3


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "a"
    return simulate(out, cfg=CFG, sequences=["02", "05"], frames=FRAMES, bag=True, progress=False)


def _files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file() and "bags" not in p.parts)


def test_layout_and_same_seed_identical(small, tmp_path):
    again = simulate(tmp_path / "b", cfg=CFG, sequences=["02", "05"], frames=FRAMES, progress=False)
    files = _files(small)
    assert files == _files(again)
    for sub in ("velodyne", "labels", "point_times", "rings"):
        assert (
            (small / "sequences" / "05" / sub / f"{FRAMES - 1:06d}")
            .with_suffix(".label" if sub == "labels" else ".bin")
            .exists()
        )
    for name in ("calib.txt", "poses.txt", "times.txt", "gps.txt", "boxes.txt", "origin.txt"):
        assert Path("sequences/02") / name in files
    mismatch = [f for f in files if not filecmp.cmp(small / f, again / f, shallow=False)]
    assert mismatch == []
    manifest = json.loads((small / "manifest.json").read_text())
    assert manifest["seed"] == CFG.sim.seed and manifest["benchmark"]
    assert [s["name"] for s in manifest["sequences"]] == ["02", "05"]


def test_other_seed_other_data(small, tmp_path):
    other = simulate(
        tmp_path / "c", cfg=CFG, seed=CFG.sim.seed + 7, sequences=["02"], frames=1, progress=False
    )
    a = np.fromfile(small / "sequences/02/velodyne/000000.bin", np.float32)
    b = np.fromfile(other / "sequences/02/velodyne/000000.bin", np.float32)
    assert a.shape != b.shape or not np.array_equal(a, b)
    assert not json.loads((other / "manifest.json").read_text())["benchmark"]


def _read_boxes(path: Path) -> dict[int, list[Box3D]]:
    rows = np.loadtxt(path, ndmin=2)
    out: dict[int, list[Box3D]] = {}
    for r in rows:
        out.setdefault(int(r[0]), []).append(Box3D(r[4:7], r[7:10], r[10], int(r[2]), int(r[1]), bool(r[3])))
    return out


def _pose_at(poses: np.ndarray, stamps: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Interpolated (N, 4, 4) poses at times t (within the stamps' span)."""
    slerp = Slerp(stamps, Rotation.from_matrix(poses[:, :3, :3]))
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = slerp(t).as_matrix()
    for k in range(3):
        T[:, k, 3] = np.interp(t, stamps, poses[:, k, 3])
    return T


@pytest.mark.parametrize("seq", ["02", "05"])
def test_labels_inside_boxes_and_point_counts(small, seq):
    d = small / "sequences" / seq
    poses = np.loadtxt(d / "poses.txt").reshape(-1, 3, 4)
    poses = np.concatenate([poses, np.tile([[[0, 0, 0, 1.0]]], (len(poses), 1, 1))], axis=1)
    stamps = np.loadtxt(d / "times.txt")
    boxes = _read_boxes(d / "boxes.txt")
    for i in range(FRAMES - 1):  # frames with a successor: per-point poses by interpolation
        pts = np.fromfile(d / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
        lab = np.fromfile(d / "labels" / f"{i:06d}.label", np.uint32)
        tms = np.fromfile(d / "point_times" / f"{i:06d}.bin", np.float32)
        rings = np.fromfile(d / "rings" / f"{i:06d}.bin", np.uint8)
        assert 100_000 <= len(pts) <= 130_000
        assert len(lab) == len(tms) == len(rings) == len(pts)
        assert (sk.semantic(lab) != sk.UNLABELED).all()
        assert tms.min() >= 0 and tms.max() < CFG.sensor.period_s
        assert rings.max() < CFG.sensor.n_lasers
        assert pts[:, 3].min() >= 0 and pts[:, 3].max() <= 1
        # every point into the world frame with the (DGPS) pose at its own time; boxes back into the
        # world with the pose at the stamp (their vertical axis is the world's)
        T = _pose_at(poses, stamps, stamps[i] + tms.astype(np.float64))
        local = np.einsum("nij,nj->ni", T[:, :3, :3], pts[:, :3].astype(np.float64)) + T[:, :3, 3]
        boxes[i] = [b.transformed(poses[i]) for b in boxes[i]]
        mov = sk.is_movable(lab)
        inst = sk.instance(lab)
        assert mov.sum() > 100
        by_id = {b.track_id: b for b in boxes[i]}
        assert all(b.movable for b in boxes[i])
        inside = np.zeros(len(pts), bool)
        core = np.zeros(len(pts), bool)
        for tid in np.unique(inst[mov]):
            box = by_id[int(tid)]  # every movable point belongs to a boxed object ...
            sel = mov & (inst == tid)
            inside[sel] = box.contains(local[sel], margin=0.12)  # ... and lies in its box
        for box in boxes[i]:
            core |= box.contains(local, margin=-0.15)
        assert inside[mov].mean() > 0.999, (seq, i, (~inside[mov]).sum())
        assert not (core & ~mov).any(), (seq, i, (core & ~mov).sum())  # no static point inside an object


def test_kitti_reader_reads_it(small):
    from slam_movable.io import open_dataset

    ds = open_dataset(small / "sequences" / "02")
    assert len(ds) == FRAMES
    poses = np.loadtxt(small / "sequences/02/poses.txt").reshape(-1, 3, 4)
    for i, f in enumerate(ds):
        raw = np.fromfile(small / "sequences/02/velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
        assert np.array_equal(f.points, raw)
        assert f.labels is not None and len(f.labels) == len(raw)
        assert f.times is not None and f.rings is not None
        np.testing.assert_allclose(f.gt_pose[:3], poses[i], atol=1e-6)
    assert ds.origin is not None and abs(ds.origin.lat0 - CFG.sim.origin.lat0) < 1e-9
    assert ds[0].gps is not None  # the first fix falls into frame 0's period


def test_bag_reads_frame_for_frame(small):
    from slam_movable.io import open_dataset

    kitti = open_dataset(small / "sequences" / "05")
    bag = open_dataset(small / "bags" / "05")
    assert len(bag) == len(kitti) == FRAMES
    for a, b in zip(bag, kitti, strict=True):
        np.testing.assert_allclose(a.points, b.points, atol=1e-6)
        assert np.array_equal(a.rings, b.rings)
        np.testing.assert_allclose(a.times, b.times, atol=1e-6)
        assert (a.gps is None) == (b.gps is None)
    np.testing.assert_allclose(np.diff([f.stamp for f in bag]), CFG.sensor.period_s, atol=1e-6)
