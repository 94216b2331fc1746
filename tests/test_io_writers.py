"""Writers and their readers: TUM (checked against evo's reader), KITTI poses, PLY/PCD, .label."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from evo.tools.file_interface import read_kitti_poses_file, read_tum_trajectory_file
from scipy.spatial.transform import Rotation

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.io import (
    read_kitti_poses,
    read_label,
    read_pcd,
    read_ply,
    read_tum,
    write_kitti_poses,
    write_label,
    write_pcd,
    write_ply,
    write_tum,
)
from slam_movable.io.folder import read_scan_file
from slam_movable.types import Trajectory


def _trajectory(n: int = 6) -> Trajectory:
    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, (n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 50, (n, 3))
    return Trajectory(1.7e9 + 0.1 * np.arange(n), poses)


def test_tum_read_by_evo_to_same_poses(tmp_path: Path) -> None:
    traj = _trajectory()
    path = tmp_path / "out" / "traj.tum"
    write_tum(path, traj)
    first = path.read_text().splitlines()[0]
    assert len(first.split(" ")) == 8 and "  " not in first and not first.endswith(" ")
    evo_traj = read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(evo_traj.timestamps, traj.stamps, atol=1e-6)
    np.testing.assert_allclose(np.stack(evo_traj.poses_se3), traj.poses, atol=1e-8)
    back = read_tum(path)
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-8)
    np.testing.assert_allclose(back.stamps, traj.stamps, atol=1e-6)


def test_read_tum_rejects_bad_lines(tmp_path: Path) -> None:
    path = tmp_path / "bad.tum"
    path.write_text("# comment\n0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0\n")
    with pytest.raises(DataError, match=r"bad\.tum: line 3 has 7 values, expected 8"):
        read_tum(path)
    path.write_text("0 1 2 3 0 0 0 2\n")
    with pytest.raises(DataError, match=r"bad\.tum: pose 0 has a quaternion of norm 2"):
        read_tum(path)


def test_kitti_poses_round_trip_and_evo(tmp_path: Path) -> None:
    traj = _trajectory()
    path = tmp_path / "poses.txt"
    write_kitti_poses(path, traj)
    np.testing.assert_allclose(read_kitti_poses(path), traj.poses, atol=1e-8)
    np.testing.assert_allclose(np.stack(read_kitti_poses_file(str(path)).poses_se3), traj.poses, atol=1e-8)
    write_kitti_poses(path, traj.poses[:2])
    assert len(read_kitti_poses(path)) == 2


def _cloud(n: int = 25) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    rng = np.random.default_rng(4)
    pts = rng.normal(0, 10, (n, 4)).astype(np.float32)
    pts[:, 3] = rng.uniform(0, 1, n)
    extra = {
        "label": sk.compose(np.full(n, sk.CAR), np.arange(n)),
        "time": np.linspace(0, 0.1, n),
        "ring": (np.arange(n) % 64).astype(np.uint16),
    }
    return pts, extra


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_cloud_round_trip(tmp_path: Path, fmt: str, binary: bool) -> None:
    pts, extra = _cloud()
    path = tmp_path / f"cloud.{fmt}"
    (write_ply if fmt == "ply" else write_pcd)(path, pts, extra, binary=binary)
    fields = (read_ply if fmt == "ply" else read_pcd)(path)
    assert list(fields) == ["x", "y", "z", "reflectivity", "label", "time", "ring"]
    np.testing.assert_allclose(np.column_stack([fields[k] for k in "xyz"]), pts[:, :3], rtol=1e-6)
    np.testing.assert_allclose(fields["reflectivity"], pts[:, 3], rtol=1e-6)
    np.testing.assert_array_equal(fields["label"], extra["label"])
    assert fields["label"].dtype == np.uint32
    np.testing.assert_allclose(fields["time"], extra["time"], rtol=1e-9)
    # the folder reader's scan decoding: reflectivity kept in [0, 1], time and ring kept
    points, times, rings = read_scan_file(path)
    np.testing.assert_allclose(points, pts, rtol=1e-6)
    np.testing.assert_array_equal(rings, extra["ring"])
    np.testing.assert_allclose(times, extra["time"], rtol=1e-6)


def test_open3d_reads_our_clouds(tmp_path: Path) -> None:
    import open3d as o3d

    pts, _ = _cloud()
    for name, writer in (("c.ply", write_ply), ("c.pcd", write_pcd)):
        writer(tmp_path / name, pts)
        cloud = o3d.io.read_point_cloud(str(tmp_path / name))
        np.testing.assert_allclose(np.asarray(cloud.points), pts[:, :3], rtol=1e-6)


def test_ply_bad_inputs(tmp_path: Path) -> None:
    path = tmp_path / "x.ply"
    path.write_bytes(b"not a ply")
    with pytest.raises(DataError, match=r"x\.ply: not a PLY file"):
        read_ply(path)
    write_ply(path, np.zeros((10, 3), np.float32))
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(DataError, match=r"x\.ply: PLY file truncated"):
        read_ply(path)
    with pytest.raises(DataError, match=r"field 'label' has 3 values for 10 points"):
        write_ply(path, np.zeros((10, 3)), {"label": np.zeros(3)})


def test_label_round_trip(tmp_path: Path) -> None:
    labels = sk.compose(np.array([sk.CAR, sk.ROAD, sk.MOVING_PERSON, sk.BUILDING]), np.array([3, 0, 7, 0]))
    path = tmp_path / "labels" / "000000.label"
    write_label(path, labels)
    assert path.stat().st_size == 16
    back = read_label(path, n_points=4)
    np.testing.assert_array_equal(back, labels)
    np.testing.assert_array_equal(sk.instance(back), [3, 0, 7, 0])
    np.testing.assert_array_equal(sk.is_movable(back), [True, False, True, False])
    with pytest.raises(DataError, match=r"000000\.label: 4 labels for a scan of 5 points"):
        read_label(path, n_points=5)
    path.write_bytes(b"\0" * 6)
    with pytest.raises(DataError, match=r"000000\.label: label file has 6 bytes, not a multiple of 4"):
        read_label(path)


def test_pcd_compressed_keeps_every_field(tmp_path: Path) -> None:
    import open3d as o3d

    pts, extra = _cloud()
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts[:, :3]))
    cloud.point["intensity"] = o3d.core.Tensor(pts[:, 3:4])
    cloud.point["ring"] = o3d.core.Tensor(extra["ring"][:, None])
    cloud.point["time"] = o3d.core.Tensor(extra["time"].astype(np.float32)[:, None])
    path = tmp_path / "c.pcd"
    o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=False, compressed=True)
    assert b"DATA binary_compressed" in path.read_bytes()[:400]
    fields = read_pcd(path)
    assert set(fields) == {"x", "y", "z", "intensity", "ring", "time"}
    np.testing.assert_array_equal(np.column_stack([fields[k] for k in "xyz"]), pts[:, :3])
    np.testing.assert_array_equal(fields["ring"], extra["ring"])
    assert fields["ring"].dtype == np.uint16
    np.testing.assert_array_equal(fields["time"], extra["time"].astype(np.float32))
    _, times, rings = read_scan_file(path)
    np.testing.assert_array_equal(rings, extra["ring"])
    assert times is not None and len(times) == len(pts)


def test_pcd_ascii_bad_and_multi_value_fields(tmp_path: Path) -> None:
    head = ("VERSION 0.7\nFIELDS x y z {extra}\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 {count}\nWIDTH 3\n"
            "HEIGHT 1\nPOINTS 3\nDATA ascii\n")
    path = tmp_path / "a.pcd"
    path.write_text(head.format(extra="intensity", count=1) + "1 2 3 4\n5 6 7 8\n")
    with pytest.raises(DataError, match=r"a\.pcd: PCD file truncated \(2 of 3 points\)"):
        read_pcd(path)
    path.write_text(head.format(extra="v", count=2) + "1 2 3 4 5\n6 7 8 9 10\n11 12 13 14 15\n")
    fields = read_pcd(path)  # COUNT 2: Open3D would keep the first value only
    np.testing.assert_array_equal(fields["v"], [[4, 5], [9, 10], [14, 15]])
    np.testing.assert_array_equal(fields["z"], [3, 8, 13])
    path.write_text(head.replace("x y z", "x y q").format(extra="intensity", count=1)
                    + "1 2 3 4\n5 6 7 8\n9 1 2 3\n")
    with pytest.raises(DataError, match=r"no 'z' field \(fields: x, y, q, intensity\)"):
        read_scan_file(path)


def test_tum_leaves_out_frames_without_a_pose(tmp_path: Path) -> None:
    """An online trajectory holds NaN poses for the frames never localized (the whole-length map
    extension crashed here: scipy's rotation SVD does not converge on NaN)."""
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 0, 3] = [0.0, 1.0, 2.0, 3.0]
    poses[1] = np.nan
    write_tum(tmp_path / "online.tum", Trajectory(np.arange(4.0), poses))
    back = read_tum(tmp_path / "online.tum")
    np.testing.assert_allclose(back.stamps, [0.0, 2.0, 3.0])
    np.testing.assert_allclose(back.positions[:, 0], [0.0, 2.0, 3.0])
