"""KITTI odometry reader on folders built here: our simulated layout and real KITTI's layout."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io import Dataset, detect_kind, open_dataset, write_label
from slam_movable.io.kitti_odometry import KittiOdometry
from slam_movable.types import make_pose

ORIGIN = (48.1372, 11.5756, 519.0)


def _pose(i: int) -> np.ndarray:
    c, s = np.cos(0.1 * i), np.sin(0.1 * i)
    return make_pose(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), [2.0 * i, 0.5 * i, 0.01 * i])


def _kitti_line(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in T[:3, :4].reshape(-1))


def build_sim(root: Path, n_frames: int = 3, n_points: int = 50, seq: str = "01") -> dict:
    """The simulator's layout (brief): scans, labels, point times, rings, poses, times, gps, boxes."""
    rng = np.random.default_rng(0)
    sd = root / "sequences" / seq
    for sub in ("velodyne", "labels", "point_times", "rings"):
        (sd / sub).mkdir(parents=True)
    (root / "manifest.json").write_text(json.dumps({"seed": 7, "sequences": [seq], "origin": ORIGIN}))
    scans, labels = [], []
    stamps = 100.0 + 0.1 * np.arange(n_frames)
    for i in range(n_frames):
        pts = rng.uniform(-20, 20, (n_points, 4)).astype(np.float32)
        pts[:, 3] = rng.uniform(0, 1, n_points)
        lab = sk.compose(
            np.where(np.arange(n_points) % 5 == 0, sk.CAR, sk.ROAD), np.arange(n_points) % 5 == 0
        )
        if i == 1:
            pts[3, 0] = np.nan
            pts[7, 2] = np.inf
        pts.tofile(sd / "velodyne" / f"{i:06d}.bin")
        write_label(sd / "labels" / f"{i:06d}.label", lab)
        np.linspace(0, 0.099, n_points, dtype=np.float32).tofile(sd / "point_times" / f"{i:06d}.bin")
        (np.arange(n_points) % 64).astype(np.uint8).tofile(sd / "rings" / f"{i:06d}.bin")
        scans.append(pts)
        labels.append(lab)
    (sd / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    (sd / "poses.txt").write_text("\n".join(_kitti_line(_pose(i)) for i in range(n_frames)) + "\n")
    (sd / "times.txt").write_text("\n".join(f"{t:.6f}" for t in stamps) + "\n")
    cov = "0.25 0 0 0 0.25 0 0 0 1.0"
    enu = LocalENU(*ORIGIN)
    gps_lines = []
    for i in (0, 2)[: (n_frames + 1) // 2]:  # frame 1 has a dropout
        lat, lon, alt = enu.to_geodetic(_pose(i)[:3, 3])
        gps_lines.append(f"{stamps[i] + 0.01:.6f} {lat:.10f} {lon:.10f} {alt:.4f} {cov}")
    (sd / "gps.txt").write_text("\n".join(gps_lines) + "\n")
    boxes = (
        f"0 4 {sk.CAR} 1 5.0 1.0 -0.8 4.2 1.8 1.5 0.3\n"
        f"2 4 {sk.CAR} 1 6.0 1.0 -0.8 4.2 1.8 1.5 0.3\n"
        f"2 9 {sk.PERSON} 0 -3.0 2.0 -0.9 0.6 0.6 1.8 0.0\n"
    )
    (sd / "boxes.txt").write_text(boxes if n_frames >= 3 else boxes.splitlines()[0] + "\n")
    (sd / "origin.txt").write_text(" ".join(map(str, ORIGIN)) + "\n")
    return {"scans": scans, "labels": labels, "stamps": stamps}


def test_sim_layout_round_trip(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    built = build_sim(tmp_path)
    assert detect_kind(tmp_path) == "kitti-odometry"
    ds = open_dataset(tmp_path)
    assert isinstance(ds, Dataset) and ds.kind == "sim" and len(ds) == 3
    assert ds.origin == LocalENU(*ORIGIN)
    f0 = ds[0]
    np.testing.assert_array_equal(f0.points, built["scans"][0])
    np.testing.assert_array_equal(f0.labels, built["labels"][0])
    assert f0.times.dtype == np.float32 and f0.times[-1] == pytest.approx(0.099)
    assert f0.rings.dtype == np.int16 and f0.rings[10] == 10
    assert f0.stamp == pytest.approx(100.0)
    np.testing.assert_allclose(f0.gt_pose, _pose(0), atol=1e-9)
    np.testing.assert_allclose(ds[2].gt_pose, _pose(2), atol=1e-9)
    # GPS: fix in [stamp, stamp + period), dropout -> None; ENU of the fix is the pose's position
    assert ds[1].gps is None
    g2 = ds[2].gps
    np.testing.assert_allclose(ds.origin.to_enu(g2.lat, g2.lon, g2.alt), _pose(2)[:3, 3], atol=1e-3)
    np.testing.assert_allclose(g2.covariance, np.diag([0.25, 0.25, 1.0]))
    # boxes grouped per frame
    assert ds[1].boxes == [] and len(ds[2].boxes) == 2
    b = ds[0].boxes[0]
    assert b.label == sk.CAR and b.track_id == 4 and b.moving and b.yaw == pytest.approx(0.3)
    np.testing.assert_allclose(b.size, [4.2, 1.8, 1.5])
    # NaN/inf points dropped together with their times, rings and labels, with one warning
    with caplog.at_level(logging.WARNING, logger="slam_movable.io"):
        f1 = ds[1]
    assert len(f1) == 48 and len(f1.times) == 48 and len(f1.labels) == 48 and len(f1.rings) == 48
    assert np.isfinite(f1.points).all()
    assert any("dropped 2 of 50" in r.message and "000001.bin" in r.message for r in caplog.records)
    # negative index, iteration, sequence folder given directly
    assert ds[-1].index == 2
    assert [f.index for f in ds] == [0, 1, 2]
    ds2 = open_dataset(tmp_path / "sequences" / "01")
    assert ds2.kind == "sim" and len(ds2) == 3
    info = ds.info()
    assert info.frames == 3 and info.point_range == (50, 50) and info.has_gps and info.has_labels
    assert info.time_span == pytest.approx((100.0, 100.2))


def test_real_kitti_layout_converts_camera_poses(tmp_path: Path) -> None:
    sd = tmp_path / "sequences" / "00"
    (sd / "velodyne").mkdir(parents=True)
    (tmp_path / "poses").mkdir()
    for i in range(2):
        np.ones((10, 4), np.float32).tofile(sd / "velodyne" / f"{i:06d}.bin")
    # KITTI's Tr: velodyne -> camera (x right, y down, z forward)
    Tr = np.array([[0, -1, 0, 0.1], [0, 0, -1, -0.2], [1, 0, 0, -0.3], [0, 0, 0, 1.0]])
    (sd / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + _kitti_line(Tr) + "\n")
    (sd / "times.txt").write_text("0.0\n0.1\n")
    T_lidar = [np.eye(4), _pose(3)]
    cam = [Tr @ T @ np.linalg.inv(Tr) for T in T_lidar]
    (tmp_path / "poses" / "00.txt").write_text("\n".join(_kitti_line(T) for T in cam) + "\n")
    ds = open_dataset(tmp_path, sequence=0)
    assert ds.kind == "kitti-odometry" and ds.origin is None
    np.testing.assert_allclose(ds[1].gt_pose, T_lidar[1], atol=1e-9)
    assert ds[0].gps is None and ds[0].labels is None and ds[0].times is None


def test_kitti_without_calib_when_needed(tmp_path: Path) -> None:
    build_sim(tmp_path, n_frames=2)
    (tmp_path / "sequences" / "01" / "calib.txt").unlink()
    with pytest.raises(DataError, match=r"calib\.txt.*needed.*poses\.txt"):
        KittiOdometry(tmp_path)


def test_kitti_timestamps_backwards_name_the_frames(tmp_path: Path) -> None:
    build_sim(tmp_path, n_frames=3)
    (tmp_path / "sequences" / "01" / "times.txt").write_text("0.0\n0.2\n0.1\n")
    with pytest.raises(DataError, match=r"times\.txt.*backwards.*frame 2 \(000002\).*frame 1 \(000001\)"):
        open_dataset(tmp_path)


def test_bin_not_multiple_of_16_and_empty(tmp_path: Path) -> None:
    build_sim(tmp_path, n_frames=2)
    scan = tmp_path / "sequences" / "01" / "velodyne" / "000001.bin"
    scan.write_bytes(b"\0" * 20)
    ds = open_dataset(tmp_path)
    ds[0]  # the other frame still reads
    with pytest.raises(DataError, match=r"000001\.bin.*20 bytes, not a multiple of 16"):
        ds[1]
    scan.write_bytes(b"")
    with pytest.raises(DataError, match=r"000001\.bin.*empty"):
        ds[1]


def test_label_count_mismatch_and_several_sequences(tmp_path: Path) -> None:
    build_sim(tmp_path, n_frames=1)
    write_label(tmp_path / "sequences" / "01" / "labels" / "000000.label", np.zeros(7, np.uint32))
    with pytest.raises(DataError, match=r"000000\.label: 7 labels for a scan of 50 points"):
        open_dataset(tmp_path)[0]
    (tmp_path / "sequences" / "02" / "velodyne").mkdir(parents=True)
    with pytest.raises(DataError, match=r"2 sequences \(01, 02\).*--sequence"):
        open_dataset(tmp_path)
    with pytest.raises(DataError, match=r"no sequence '05'"):
        open_dataset(tmp_path, sequence="05")


def test_cli_info_on_sim_layout(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from slam_movable.cli import main

    build_sim(tmp_path, n_frames=3)
    assert main(["info", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "kind:         sim" in out and "frames:       3" in out and "gps:          yes" in out
    assert "points:       50 .. 50 per scan" in out
    (tmp_path / "sequences" / "01" / "velodyne" / "000001.bin").write_bytes(b"\0" * 17)
    (tmp_path / "sequences" / "01" / "times.txt").write_text("0.0\n0.2\n0.1\n")
    assert main(["info", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "times.txt" in err and "frame 2" in err and "Traceback" not in err


def test_cli_info_prints_each_sequence(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from slam_movable.cli import main

    build_sim(tmp_path, n_frames=2, seq="01")
    sd = tmp_path / "sequences" / "02"
    (sd / "velodyne").mkdir(parents=True)
    for i in range(4):
        np.zeros((3, 4), np.float32).tofile(sd / "velodyne" / f"{i:06d}.bin")
    assert main(["info", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "sequence:     01" in out and "sequence:     02" in out
    assert "frames:       2" in out and "frames:       4" in out
    assert main(["info", str(tmp_path), "--sequence", "2"]) == 0
    out = capsys.readouterr().out
    assert "sequence:     02" in out and "sequence:     01" not in out
