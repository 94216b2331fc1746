"""``slam-movable odometry`` on data written in the test: a KITTI odometry folder of ray-cast scans with
ground-truth poses, and a folder of thinned, shuffled .pcd scans without rings and times."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scenes.synthetic import parking_lot, render

from slam_movable.cli import main
from slam_movable.config import default_config
from slam_movable.io.writers import read_kitti_poses, read_tum, write_pcd
from slam_movable.odometry.odometry import exp_so3_r3

STEP = np.array([0.0, 0.0, 0.02, 0.6, 0.05, 0.0])  # per frame: 0.6 m forward, 1.1 deg yaw


def _line(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in T[:3, :4].reshape(-1))


def _poses(n: int) -> list[np.ndarray]:
    start = np.eye(4)
    start[:3, 3] = [-12.0, 0.0, 1.73]
    out = [start]
    for _ in range(n - 1):
        out.append(out[-1] @ exp_so3_r3(STEP))
    return out


def _frames(n: int):
    cfg = default_config()
    scene = parking_lot(seed=3)
    return [render(scene, cfg.sensor, T, seed=i, stamp=0.1 * i, index=i) for i, T in enumerate(_poses(n))]


@pytest.fixture(scope="module")
def kitti_folder(tmp_path_factory) -> Path:
    """KITTI odometry layout: sequences/00/velodyne/*.bin, calib.txt (Tr = identity), times.txt and
    poses/00.txt (camera = LiDAR frame here)."""
    root = tmp_path_factory.mktemp("kitti")
    sd = root / "sequences" / "00"
    (sd / "velodyne").mkdir(parents=True)
    (root / "poses").mkdir()
    frames = _frames(8)
    for f in frames:
        f.points.tofile(sd / "velodyne" / f"{f.index:06d}.bin")
    (sd / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    (sd / "times.txt").write_text("\n".join(f"{f.stamp:.6f}" for f in frames) + "\n")
    (root / "poses" / "00.txt").write_text("\n".join(_line(f.gt_pose) for f in frames) + "\n")
    return root


def thinned(xyz: np.ndarray, voxel: float, rng: np.random.Generator) -> np.ndarray:
    """One point per ``voxel`` (the first one in it), in a random order: no rings, no times."""
    key = np.floor(xyz / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    pts = xyz[first]
    return pts[rng.permutation(len(pts))]


def test_odometry_on_a_kitti_folder_writes_the_run(kitti_folder: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["odometry", str(kitti_folder), "--sequence", "00", "--out", str(out), "-q"]) == 0
    for name in ("odometry.tum", "odometry.kitti", "groundtruth.tum", "metrics.json", "trajectory.png"):
        assert (out / name).is_file(), name
    tum = read_tum(out / "odometry.tum")
    kitti = read_kitti_poses(out / "odometry.kitti")
    assert len(tum) == 8 and kitti.shape == (8, 4, 4)
    np.testing.assert_allclose(tum.poses, kitti, atol=1e-6)
    np.testing.assert_allclose(tum.poses[0], np.eye(4), atol=1e-9)  # world = first scan's frame
    m = json.loads((out / "metrics.json").read_text())
    assert m["registration"] == "features" and m["switch_to_gicp"] is None
    assert m["frames"] == 8 and m["fps"] > 0 and set(m["stage_ms_per_frame"]) >= {"features", "odometry"}
    assert m["drift"]["rte_percent"] < 2.0 and m["drift"]["ate_m"] < 0.1
    # the last pose: 7 steps of the known motion
    truth = np.linalg.inv(_poses(8)[0]) @ _poses(8)[-1]
    assert np.linalg.norm(tum.poses[-1][:3, 3] - truth[:3, 3]) < 0.1
    assert "features registration" in capsys.readouterr().out


def test_odometry_first_frames_only(kitti_folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "run3"
    assert main(["odometry", str(kitti_folder), "-s", "00", "--out", str(out), "--frames", "3", "-q"]) == 0
    assert len(read_tum(out / "odometry.tum")) == 3


def test_odometry_out_is_a_file_is_a_clear_error(kitti_folder: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "taken"
    out.write_text("x")
    assert main(["odometry", str(kitti_folder), "-s", "00", "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "taken" in err and "not a folder" in err and "Traceback" not in err


def test_odometry_on_thinned_pcd_scans_switches_to_gicp(tmp_path: Path) -> None:
    """Scans thinned to a 0.15 m voxel and shuffled, without rings and times, in a .pcd folder: no range
    image holds them; the run registers them with GICP and stays within 2 % drift."""
    rng = np.random.default_rng(0)
    scans = tmp_path / "scans"
    scans.mkdir()
    frames = _frames(10)
    for f in frames:
        write_pcd(scans / f"{f.index:06d}.pcd", thinned(f.xyz, 0.15, rng))
    out = tmp_path / "run"
    assert main(["odometry", str(scans), "--out", str(out), "-q"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["registration"] == "gicp" and m["switch_to_gicp"]["frame"] == 0
    assert m["drift"] is None  # a folder of scans has no ground truth
    est = read_tum(out / "odometry.tum").poses
    gt = [np.linalg.inv(frames[0].gt_pose) @ f.gt_pose for f in frames]
    path = sum(np.linalg.norm(gt[i + 1][:3, 3] - gt[i][:3, 3]) for i in range(len(gt) - 1))
    assert np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3]) < 0.02 * path


def test_odometry_on_a_vlp16_bag_switches_to_gicp(tmp_path: Path) -> None:
    """A ROS2 bag of VLP-16 sweeps (rings 0..15, elevations 2 deg apart): they fill a quarter of the
    HDL-64E range image, so the run registers them with GICP, within 2 % of the path."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    from test_io_rosbag import cloud_msg

    cfg = default_config()
    vlp = cfg.sensor.model_table("VLP-16")
    scene = parking_lot(seed=3)
    poses = _poses(8)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    bag = tmp_path / "vlp16"
    with Writer(bag, version=9) as w:
        conn = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for i, T in enumerate(poses):
            f = render(scene, vlp, T, seed=i)
            fields = {"x": f.xyz[:, 0].copy(), "y": f.xyz[:, 1].copy(), "z": f.xyz[:, 2].copy(),
                      "intensity": np.full(len(f), 100.0, np.float32),
                      "ring": (15 - f.rings).astype(np.uint16)}  # the driver's ring 0 is the lowest beam
            stamp = 100.0 + 0.1 * i
            w.write(conn, round(stamp * 1e9), ts.serialize_cdr(cloud_msg(ts, stamp, fields),
                                                               "sensor_msgs/msg/PointCloud2"))
    out = tmp_path / "run"
    assert main(["odometry", str(bag), "--out", str(out), "-q"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["registration"] == "gicp"
    assert re.search(r"rings use 1[56] of the 64 rows", m["switch_to_gicp"]["reason"])
    est = read_tum(out / "odometry.tum").poses
    gt = [np.linalg.inv(poses[0]) @ T for T in poses]
    path = sum(np.linalg.norm(gt[i + 1][:3, 3] - gt[i][:3, 3]) for i in range(len(gt) - 1))
    assert len(est) == 8 and np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3]) < 0.02 * path
