"""KITTI raw drives and KITTI tracking sequences built here: OXTS poses/GPS, tracklets, label_02 boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU
from slam_movable.io import Dataset, detect_kind, open_dataset
from slam_movable.io.kitti_raw import KittiRaw
from slam_movable.io.kitti_tracking import KittiTracking

ORIGIN = LocalENU(49.011, 8.423, 112.0)
# velodyne -> camera: cam x = -velo y, cam y = -velo z, cam z = velo x
TR_VELO_CAM = np.array([[0, -1, 0, 0.0], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1.0]])
T_VELO_IMU = np.array([[1, 0, 0, -0.81], [0, 1, 0, 0.32], [0, 0, 1, -0.8], [0, 0, 0, 1.0]])


def _oxts_line(east: float, yaw: float, acc: float = 0.5) -> str:
    lat, lon, alt = ORIGIN.to_geodetic(np.array([east, 0.0, 0.0]))
    vals = [lat, lon, alt, 0.0, 0.0, yaw] + [0.0] * 17 + [acc, 0.1, 4, 10, 5, 5, 6]
    return " ".join(f"{v:.12f}" for v in vals)


def _twelve(T: np.ndarray) -> str:
    return " ".join(f"{v:.9f}" for v in T[:3, :4].reshape(-1))


def build_raw(root: Path, with_calib: bool = True) -> Path:
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0005_sync"
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    if with_calib:
        (date / "calib_imu_to_velo.txt").write_text(
            "calib_time: 25-May-2012 16:47:16\nR: "
            + " ".join(f"{v}" for v in T_VELO_IMU[:3, :3].reshape(-1))
            + "\nT: "
            + " ".join(f"{v}" for v in T_VELO_IMU[:3, 3])
            + "\n"
        )
    stamps = ["2011-09-26 13:02:25.964389445", "2011-09-26 13:02:26.068000000"]
    (drive / "velodyne_points" / "timestamps_start.txt").write_text("\n".join(stamps) + "\n")
    (drive / "oxts" / "timestamps.txt").write_text(
        "2011-09-26 13:02:26.000000000\n2011-09-26 13:02:26.100000000\n"
    )
    for i, (east, yaw) in enumerate([(0.0, 0.0), (10.0, np.pi / 2)]):
        np.full((20, 4), 0.5, np.float32).tofile(drive / "velodyne_points" / "data" / f"{i:010d}.bin")
        (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(_oxts_line(east, yaw) + "\n")
    xml = """<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>
<!DOCTYPE boost_serialization>
<boost_serialization signature="serialization::archive" version="9">
<tracklets class_id="0" tracking_level="0" version="0">
  <count>3</count>
  <item_version>1</item_version>
  {items}
</tracklets>
</boost_serialization>
"""

    def item(kind: str, first: int, poses: list[tuple[float, float, float, float]]) -> str:
        ps = "".join(
            f"<item><tx>{tx}</tx><ty>{ty}</ty><tz>{tz}</tz><rx>0</rx><ry>0</ry><rz>{rz}</rz>"
            f"<state>1</state><occlusion>0</occlusion><occlusion_kf>0</occlusion_kf>"
            f"<truncation>0</truncation><amt_occlusion>0</amt_occlusion><amt_occlusion_kf>0"
            f"</amt_occlusion_kf><amt_border_l>0</amt_border_l><amt_border_r>0</amt_border_r>"
            f"<amt_border_kf>0</amt_border_kf></item>"
            for tx, ty, tz, rz in poses
        )
        return (
            f'<item class_id="1" tracking_level="0" version="1"><objectType>{kind}</objectType>'
            f"<h>1.5</h><w>1.8</w><l>4.0</l><first_frame>{first}</first_frame>"
            f'<poses class_id="2" tracking_level="0" version="0"><count>{len(poses)}</count>'
            f"<item_version>2</item_version>{ps}</poses><finished>1</finished></item>"
        )

    # a parked car (the same world position seen from both frames) and a pedestrian that moves with us
    T0 = _pose_world_velo(0.0, 0.0)
    T1 = _pose_world_velo(10.0, np.pi / 2)
    world = T0 @ np.array([5.0, 0.0, -1.7, 1.0])
    in1 = np.linalg.inv(T1) @ world
    items = [
        item("Car", 0, [(5.0, 0.0, -1.7, 0.2), (in1[0], in1[1], in1[2], 0.2 - np.pi / 2)]),
        item("Pedestrian", 0, [(8.0, 2.0, -1.7, 0.0), (8.0, 2.0, -1.7, 0.0)]),
        item("DontCare", 1, [(1.0, 1.0, 1.0, 0.0)]),
    ]
    (drive / "tracklet_labels.xml").write_text(xml.format(items="".join(items)))
    return drive


def _pose_world_velo(east: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T_world_imu = np.array([[c, -s, 0, east], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    return T_world_imu @ np.linalg.inv(T_VELO_IMU)


def test_kitti_raw_drive(tmp_path: Path) -> None:
    drive = build_raw(tmp_path)
    for path in (drive, drive.parent):
        assert detect_kind(path) == "kitti-raw"
    ds = open_dataset(drive.parent, sequence="0005")
    assert isinstance(ds, KittiRaw) and isinstance(ds, Dataset) and ds.kind == "kitti-raw" and len(ds) == 2
    f0, f1 = ds[0], ds[1]
    assert f0.stamp == pytest.approx(1317042145.964389445, abs=1e-6)
    assert f1.stamp - f0.stamp == pytest.approx(0.103610555, abs=1e-6)
    np.testing.assert_allclose(f0.gt_pose, _pose_world_velo(0.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(f1.gt_pose, _pose_world_velo(10.0, np.pi / 2), atol=1e-6)
    assert f1.gps is not None and f1.gps.covariance[0, 0] == pytest.approx(0.25)
    np.testing.assert_allclose(ds.origin.to_enu(f1.gps.lat, f1.gps.lon, f1.gps.alt), [10, 0, 0], atol=1e-6)
    # tracklets: tz is the box bottom; DontCare skipped; the parked car is not moving, the pedestrian is
    assert len(f0.boxes) == 2 and len(f1.boxes) == 2
    car0 = next(b for b in f0.boxes if b.label == sk.CAR)
    np.testing.assert_allclose(car0.center, [5.0, 0.0, -0.95])
    np.testing.assert_allclose(car0.size, [4.0, 1.8, 1.5])
    assert not car0.moving
    ped = next(b for b in f1.boxes if b.label == sk.PERSON)
    assert ped.moving
    assert f0.movable_mask() is not None


def test_kitti_raw_without_calib(tmp_path: Path) -> None:
    drive = build_raw(tmp_path, with_calib=False)
    with pytest.raises(DataError, match=r"calib_imu_to_velo\.txt: calibration file not found.*OXTS"):
        KittiRaw(drive)


def build_tracking(root: Path, with_calib: bool = True) -> Path:
    base = root / "training"
    (base / "velodyne" / "0003").mkdir(parents=True)
    for sub in ("label_02", "oxts", "calib"):
        (base / sub).mkdir()
    for i in range(3):
        np.ones((12, 4), np.float32).tofile(base / "velodyne" / "0003" / f"{i:06d}.bin")
    if with_calib:
        (base / "calib" / "0003.txt").write_text(
            "P0: "
            + " ".join(["0"] * 12)
            + "\nR_rect 1 0 0 0 1 0 0 0 1\nTr_velo_cam "
            + _twelve(TR_VELO_CAM)
            + "\nTr_imu_velo "
            + _twelve(T_VELO_IMU)
            + "\n"
        )
    (base / "oxts" / "0003.txt").write_text("\n".join(_oxts_line(2.0 * i, 0.0) for i in range(3)) + "\n")
    # frame track type trunc occ alpha x1 y1 x2 y2 h w l x y z ry
    (base / "label_02" / "0003.txt").write_text(
        "0 1 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 1.0 1.73 10.0 0.0\n"
        "0 -1 DontCare -1 -1 -10 1 1 2 2 -1 -1 -1 -1000 -1000 -1000 -10\n"
        "2 2 Cyclist 0 0 0.3 100 100 200 200 1.7 0.6 1.8 -2.0 1.6 6.0 1.5707963\n"
    )
    return base


def test_kitti_tracking_sequence(tmp_path: Path) -> None:
    base = build_tracking(tmp_path)
    assert detect_kind(tmp_path) == "kitti-tracking"
    ds = open_dataset(tmp_path, sequence=3)
    assert isinstance(ds, KittiTracking) and isinstance(ds, Dataset) and len(ds) == 3
    f0 = ds[0]
    assert f0.stamp == 0.0 and ds[2].stamp == pytest.approx(0.2)
    (car,) = f0.boxes
    assert car.label == sk.CAR and car.track_id == 1
    # camera bottom-centre (1, 1.73, 10) -> centre (1, 0.98, 10) -> velodyne (10 + 0.27, -1, -(0.98 + 0.08))
    np.testing.assert_allclose(car.center, [10.27, -1.0, -1.06], atol=1e-9)
    assert car.yaw == pytest.approx(-np.pi / 2)  # ry = 0 faces the camera's x (right) = velodyne -y
    (cyc,) = ds[2].boxes
    assert cyc.label == sk.BICYCLIST
    assert abs(abs(cyc.yaw) - np.pi) < 1e-6  # ry = 90 deg faces the camera's -z = velodyne -x
    assert ds[1].boxes == []
    np.testing.assert_allclose(ds[2].gt_pose[:3, 3], np.array([4.0, 0, 0]) - T_VELO_IMU[:3, 3], atol=1e-6)
    assert ds[2].gps is not None
    (base / "calib" / "0003.txt").unlink()
    with pytest.raises(DataError, match=r"0003\.txt: calibration file not found.*label_02"):
        KittiTracking(base, 3)
