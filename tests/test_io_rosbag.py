"""ROS1 and ROS2 bags written here with rosbags' own writers, read back through RosbagDataset."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from slam_movable.errors import DataError
from slam_movable.io import Dataset, detect_kind, open_dataset
from slam_movable.io.rosbag import RosbagDataset

PF = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def header(ts, stamp: float, frame_id: str):
    """std_msgs/Header at ``stamp`` seconds (ROS1's carries a ``seq`` too)."""
    T = ts.types
    sec = int(stamp)
    time = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp - sec) * 1e9))
    extra = {"seq": 0} if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__ else {}
    return T["std_msgs/msg/Header"](stamp=time, frame_id=frame_id, **extra)


def cloud_msg(ts, stamp: float, fields: dict[str, np.ndarray], frame_id: str = "velodyne", pad: int = 0):
    """A PointCloud2 with the given fields in the given order (plus ``pad`` unused bytes per point)."""
    T = ts.types
    names = list(fields)
    dt = np.dtype({"names": names, "formats": [fields[k].dtype.newbyteorder("<") for k in names]})
    step = dt.itemsize + pad
    dt = np.dtype(
        {
            "names": names,
            "formats": [dt[k] for k in names],
            "offsets": [dt.fields[k][1] for k in names],
            "itemsize": step,
        }
    )
    n = len(fields[names[0]])
    rec = np.zeros(n, dtype=dt)
    for k in names:
        rec[k] = fields[k]
    pfs = [
        T["sensor_msgs/msg/PointField"](name=k, offset=dt.fields[k][1], datatype=PF[dt[k].str[1:]], count=1)
        for k in names
    ]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(ts, stamp, frame_id),
        height=1,
        width=n,
        fields=pfs,
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        data=np.frombuffer(rec.tobytes(), np.uint8),
        is_dense=False,
    )


def fix_msg(ts, stamp: float, lat: float, lon: float, alt: float, status: int = 0):
    T = ts.types
    return T["sensor_msgs/msg/NavSatFix"](
        header=header(ts, stamp, "gps"),
        status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
        latitude=lat,
        longitude=lon,
        altitude=alt,
        position_covariance=np.array([4.0, 0, 0, 0, 4.0, 0, 0, 0, 9.0]),
        position_covariance_type=2,
    )


def imu_msg(ts, stamp: float):
    T = ts.types
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["sensor_msgs/msg/Imu"](
        header=header(ts, stamp, "imu"),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=zero,
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=zero,
        linear_acceleration_covariance=np.zeros(9),
    )


def velodyne_fields(rng: np.random.Generator, n: int, nan_at: int | None = None) -> dict[str, np.ndarray]:
    """Velodyne driver order: x y z intensity(0..255 float) ring(uint16, 0 = bottom) time(float s)."""
    ring = np.arange(n) % 16
    elev = np.radians(-15.0 + 2.0 * ring)  # ring 0 is the lowest beam
    az = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(5, 30, n)
    x, y, z = r * np.cos(elev) * np.cos(az), r * np.cos(elev) * np.sin(az), r * np.sin(elev)
    if nan_at is not None:
        x[nan_at] = np.nan
    return {
        "x": x.astype(np.float32),
        "y": y.astype(np.float32),
        "z": z.astype(np.float32),
        "intensity": rng.uniform(0, 255, n).astype(np.float32),
        "ring": ring.astype(np.uint16),
        "time": np.linspace(0, 0.09, n).astype(np.float32),
    }


def write_bag(
    path: Path, ros: int, n_frames: int = 3, extra_cloud_topic: bool = False, with_cloud: bool = True
) -> list[dict]:
    ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(1)
    frames = [velodyne_fields(rng, 40, nan_at=5 if i == 1 else None) for i in range(n_frames)]
    writer = Writer1(path) if ros == 1 else Writer2(path, version=9)
    ser = ts.serialize_ros1 if ros == 1 else ts.serialize_cdr
    with writer:
        topics = []
        if with_cloud:
            topics.append(
                writer.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=ts)
            )
        if extra_cloud_topic:
            topics.append(writer.add_connection("/os_cloud", "sensor_msgs/msg/PointCloud2", typestore=ts))
        gps = writer.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=ts)
        imu = writer.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        for i, fields in enumerate(frames):
            stamp = 1000.0 + 0.1 * i
            t_ns = round(stamp * 1e9) + 5_000_000  # recorded a little after the header stamp
            for conn in topics:
                writer.write(conn, t_ns, ser(cloud_msg(ts, stamp, fields), "sensor_msgs/msg/PointCloud2"))
            status = -1 if i == 2 else 0
            writer.write(
                gps,
                t_ns + 1,
                ser(
                    fix_msg(ts, stamp + 0.02, 48.0 + 1e-5 * i, 11.0, 500.0, status),
                    "sensor_msgs/msg/NavSatFix",
                ),
            )
            writer.write(imu, t_ns + 2, ser(imu_msg(ts, stamp), "sensor_msgs/msg/Imu"))
    return frames


@pytest.mark.parametrize("ros", [1, 2])
def test_bag_round_trip(tmp_path: Path, ros: int, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / ("run.bag" if ros == 1 else "run2")
    frames = write_bag(path, ros)
    assert detect_kind(path) == "rosbag"
    with caplog.at_level(logging.WARNING, logger="slam_movable.io"):
        ds = open_dataset(path)
        assert isinstance(ds, RosbagDataset) and isinstance(ds, Dataset)
        assert ds.kind == f"rosbag{ros}" and len(ds) == 3 and ds.topic == "/velodyne_points"
        f0, f1 = ds[0], ds[1]
    assert f0.stamp == pytest.approx(1000.0, abs=1e-6)  # header stamp, not record time
    src = frames[0]
    np.testing.assert_allclose(f0.points[:, 0], src["x"])
    np.testing.assert_allclose(f0.points[:, 3], src["intensity"] / 255.0, rtol=1e-6)
    np.testing.assert_allclose(f0.times, src["time"])
    # Velodyne numbers rings from the bottom: flipped so 0 = top
    np.testing.assert_array_equal(f0.rings, 15 - src["ring"])
    # NaN point dropped with its time and ring, one warning naming the message
    assert len(f1) == 39 and len(f1.times) == 39 and len(f1.rings) == 39
    assert any("dropped 1 of 40" in r.message and "message 1" in r.message for r in caplog.records)
    # GPS: status NO_FIX skipped; fix stamped in [stamp, stamp + period)
    assert f0.gps is not None and f0.gps.lat == pytest.approx(48.0)
    np.testing.assert_allclose(f0.gps.covariance, np.diag([4.0, 4.0, 9.0]))
    assert ds[2].gps is None
    assert ds.origin is not None and ds.origin.lat0 == pytest.approx(48.0)
    # iteration equals random access
    assert [len(f) for f in ds] == [40, 39, 40]
    info = ds.info()
    assert info.frames == 3 and info.has_gps and info.point_range == (40, 40)
    assert info.topics["/imu"] == "sensor_msgs/msg/Imu" and "/fix" in info.topics
    ds.close()


def test_bag_any_field_order_and_types(tmp_path: Path) -> None:
    """Ouster-like: t uint32 ns first, reflectivity uint16, float64 xyz, padding, ring 0 = top."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    n = 30
    ring = (np.arange(n) % 8).astype(np.uint16)
    elev = np.radians(10.0 - 3.0 * ring)  # ring 0 is the top beam
    x, z = 10 * np.cos(elev), 10 * np.sin(elev)
    fields = {
        "t": (np.arange(n) * 1_000_000).astype(np.uint32),
        "reflectivity": (np.arange(n) * 1000).astype(np.uint16),
        "z": z,
        "y": np.zeros(n),
        "x": x,
        "ring": ring,
    }
    path = tmp_path / "ouster"
    with Writer2(path, version=9) as w:
        c = w.add_connection("/ouster/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        w.write(c, 5, ts.serialize_cdr(cloud_msg(ts, 7.5, fields, pad=6), "sensor_msgs/msg/PointCloud2"))
    with RosbagDataset(path) as ds:
        f = ds[0]
    np.testing.assert_allclose(f.points[:, 0], x, rtol=1e-6)
    np.testing.assert_allclose(f.points[:, 2], z, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(f.points[:, 3], fields["reflectivity"] / 65535.0, rtol=1e-6)
    np.testing.assert_allclose(f.times, np.arange(n) * 1e-3, rtol=1e-6)
    np.testing.assert_array_equal(f.rings, ring)
    assert f.gps is None and ds.origin is None


def test_bag_without_pointcloud_lists_topics(tmp_path: Path) -> None:
    path = tmp_path / "nocloud.bag"
    write_bag(path, 1, n_frames=1, with_cloud=False)
    with pytest.raises(DataError, match=r"nocloud\.bag: no sensor_msgs/msg/PointCloud2 topic.*/fix.*/imu"):
        open_dataset(path)


def test_bag_two_pointcloud_topics_needs_topic(tmp_path: Path) -> None:
    path = tmp_path / "two"
    write_bag(path, 2, n_frames=2, extra_cloud_topic=True)
    with pytest.raises(
        DataError, match=r"2 sensor_msgs/msg/PointCloud2 topics \(/os_cloud, /velodyne_points\).*--topic"
    ):
        open_dataset(path)
    with open_dataset(path, topic="/os_cloud") as ds:
        assert ds.topic == "/os_cloud" and len(ds) == 2
    with pytest.raises(DataError, match=r"no topic '/nope'"):
        open_dataset(path, topic="/nope")
    with pytest.raises(DataError, match=r"'/imu' holds sensor_msgs/msg/Imu"):
        open_dataset(path, topic="/imu")


def test_bag_stamps_backwards_names_messages(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(2)
    path = tmp_path / "back"
    with Writer2(path, version=9) as w:
        c = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for i, stamp in enumerate([10.0, 10.1, 10.05]):
            w.write(
                c,
                100 + i,
                ts.serialize_cdr(
                    cloud_msg(ts, stamp, velodyne_fields(rng, 5)), "sensor_msgs/msg/PointCloud2"
                ),
            )
    with pytest.raises(DataError, match=r"backwards: frame 2 \(message 2\).*frame 1 \(message 1\)"):
        open_dataset(path)


def test_bag_damaged(tmp_path: Path) -> None:
    path = tmp_path / "broken.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 10)
    with pytest.raises(DataError, match=r"broken\.bag: cannot open bag"):
        open_dataset(path)


@pytest.mark.parametrize("ros", [1, 2])
def test_cli_info_on_bag(tmp_path: Path, ros: int, capsys: pytest.CaptureFixture) -> None:
    from slam_movable.cli import main

    path = tmp_path / ("day.bag" if ros == 1 else "day")
    write_bag(path, ros, n_frames=4)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"kind:         rosbag{ros}" in out
    assert "frames:       4" in out
    assert "gps:          yes" in out
    for topic, msgtype in [
        ("/velodyne_points", "sensor_msgs/msg/PointCloud2"),
        ("/fix", "sensor_msgs/msg/NavSatFix"),
        ("/imu", "sensor_msgs/msg/Imu"),
    ]:
        assert any(line.split() == [topic, msgtype] for line in out.splitlines()), out
    assert "time span:    1000.000 .. 1000.300 s" in out


def test_cli_info_bad_bag_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from slam_movable.cli import main

    path = tmp_path / "two.bag"
    write_bag(path, 1, n_frames=1, extra_cloud_topic=True)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert "two.bag" in err and "--topic" in err and "Traceback" not in err
    assert main(["info", str(path), "--topic", "/os_cloud"]) == 0


def test_bag_organized_padded_big_endian_cloud(tmp_path: Path) -> None:
    """height 2 with padded rows, big-endian float32 x/y/z, no reflectivity field: read as 0."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    width, height, step, row_step = 3, 2, 12, 40  # 4 padding bytes after each row of 36
    xyz = np.arange(18, dtype=">f4").reshape(height, width, 3)
    xyz[1, 2] = np.nan
    data = np.zeros((height, row_step), np.uint8)
    data[:, : width * step] = np.frombuffer(xyz.tobytes(), np.uint8).reshape(height, width * step)
    fields = [
        T["sensor_msgs/msg/PointField"](name=k, offset=4 * i, datatype=7, count=1)
        for i, k in enumerate("xyz")
    ]
    msg = T["sensor_msgs/msg/PointCloud2"](
        header=header(ts, 3.0, "lidar"),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=True,
        point_step=step,
        row_step=row_step,
        data=data.reshape(-1),
        is_dense=False,
    )
    path = tmp_path / "organized"
    with Writer2(path, version=9) as w:
        c = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        w.write(c, 1, ts.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    db3 = next(path.glob("*.db3"))
    assert detect_kind(db3) == "rosbag"
    with open_dataset(db3) as ds:
        f = ds[0]
    assert len(f) == 5 and f.times is None and f.rings is None
    np.testing.assert_allclose(f.points[:, :3], xyz.reshape(-1, 3)[:5].astype(np.float32))
    assert (f.points[:, 3] == 0).all()
