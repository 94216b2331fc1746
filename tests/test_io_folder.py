"""Folders of .bin/.pcd/.ply scans, and how open_dataset picks a reader from the path."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from slam_movable.errors import DataError
from slam_movable.io import Dataset, detect_kind, open_dataset, write_pcd, write_ply
from slam_movable.io.folder import ScanFolder


def test_bin_folder(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(5)
    scans = [rng.normal(0, 5, (30, 4)).astype(np.float32) for _ in range(3)]
    scans[2][4] = [np.inf, 0, 0, 0.5]
    for i, s in enumerate(scans):
        s.tofile(tmp_path / f"{i:04d}.bin")
    assert detect_kind(tmp_path) == "folder"
    ds = open_dataset(tmp_path)
    assert isinstance(ds, ScanFolder) and isinstance(ds, Dataset) and len(ds) == 3 and ds.origin is None
    np.testing.assert_array_equal(ds[1].points, scans[1])
    assert ds[1].stamp == pytest.approx(0.1)
    with caplog.at_level(logging.WARNING, logger="slam_movable.io"):
        assert len(ds[2]) == 29
    assert any("0002.bin" in r.message and "dropped 1 of 30" in r.message for r in caplog.records)
    info = ds.info()
    assert info.frames == 3 and info.point_range == (30, 30) and not info.has_gps
    (tmp_path / "times.txt").write_text("5.0\n5.5\n6.0\n")
    assert ScanFolder(tmp_path)[2].stamp == 6.0
    (tmp_path / "times.txt").write_text("5.0\n4.0\n6.0\n")
    with pytest.raises(DataError, match=r"times\.txt: timestamps go backwards: frame 1 \(0001\.bin\)"):
        ScanFolder(tmp_path)


@pytest.mark.parametrize("fmt", ["pcd", "ply"])
def test_pcd_ply_folder_scales_intensity(tmp_path: Path, fmt: str) -> None:
    xyz = np.arange(30, dtype=np.float32).reshape(10, 3)
    intensity = np.linspace(0, 255, 10).astype(np.float32)  # driver units 0..255
    for i in range(2):
        (write_pcd if fmt == "pcd" else write_ply)(tmp_path / f"s{i}.{fmt}", xyz, {"intensity": intensity})
    ds = open_dataset(tmp_path, kind="folder")
    f = ds[0]
    np.testing.assert_allclose(f.points[:, :3], xyz)
    np.testing.assert_allclose(f.points[:, 3], intensity / 255.0, rtol=1e-6)
    assert f.points[:, 3].max() <= 1.0


def test_folder_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"no \.bin, \.pcd or \.ply scans"):
        ScanFolder(tmp_path)
    np.zeros((2, 4), np.float32).tofile(tmp_path / "a.bin")
    write_ply(tmp_path / "b.ply", np.zeros((2, 3), np.float32))
    with pytest.raises(DataError, match=r"mixes scan formats \(\.bin, \.ply\)"):
        ScanFolder(tmp_path)
    (tmp_path / "b.ply").unlink()
    (tmp_path / "c.bin").write_bytes(b"")
    ds = ScanFolder(tmp_path)
    with pytest.raises(DataError, match=r"c\.bin: scan file is empty"):
        ds[1]
    (tmp_path / "c.bin").write_bytes(b"\0" * 33)
    with pytest.raises(DataError, match=r"c\.bin: scan has 33 bytes, not a multiple of 16"):
        ds[1]


def test_unreadable_scan(tmp_path: Path) -> None:
    import os

    np.zeros((2, 4), np.float32).tofile(tmp_path / "a.bin")
    if os.geteuid() == 0:  # root reads anything: make the path a folder instead of a file
        (tmp_path / "a.bin").unlink()
        np.zeros((2, 4), np.float32).tofile(tmp_path / "b.bin")
        ds = ScanFolder(tmp_path)
        (tmp_path / "b.bin").unlink()
        (tmp_path / "b.bin").mkdir()
        with pytest.raises(DataError, match=r"b\.bin: cannot read scan file"):
            ds[0]
    else:
        ds = ScanFolder(tmp_path)
        (tmp_path / "a.bin").chmod(0)
        with pytest.raises(DataError, match=r"a\.bin: cannot read scan file"):
            ds[0]


def test_detection_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"nothing: no such file or folder"):
        open_dataset(tmp_path / "nothing")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DataError, match=r"notes\.txt: cannot tell the dataset"):
        open_dataset(tmp_path / "notes.txt")
    with pytest.raises(DataError, match=r"not a dataset this tool knows"):
        open_dataset(tmp_path)
    with pytest.raises(DataError, match=r"unknown dataset kind 'velodyne'"):
        open_dataset(tmp_path, kind="velodyne")
