"""ROS2 bag (sqlite3, rosbags' Writer) of one simulated sequence, as a Velodyne driver and a car GPS
would record it.

* ``/velodyne_points`` ``sensor_msgs/msg/PointCloud2``, frame ``velodyne``: fields x, y, z, intensity
  (float32; intensity = reflectivity x 255 as velodyne_pointcloud publishes it), ring (uint16, the
  Velodyne numbering: 0 = *bottom* beam), time (float32 s after the header stamp); point_step 22.
* ``/gps/fix`` ``sensor_msgs/msg/NavSatFix``, frame ``gps``: lat/lon/alt with the ENU covariance
  (type KNOWN); dropouts are missing messages.

Header stamps are the sequence's stamps plus ``base_stamp`` (default: the sequence's date and hour
from the manifest, as UTC).
"""

from __future__ import annotations

import json
import shutil
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from slam_movable.errors import DataError

CLOUD_TOPIC = "/velodyne_points"
GPS_TOPIC = "/gps/fix"
_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 18],
        "itemsize": 22,
    }
)


def _base_stamp(seq_dir: Path) -> float:
    manifest = seq_dir.parent.parent / "manifest.json"
    try:
        info = json.loads(manifest.read_text())
        seq = next(s for s in info["sequences"] if s["name"] == seq_dir.name)
        day = datetime.strptime(seq["date"], "%Y-%m-%d").replace(tzinfo=UTC)
        return day.timestamp() + float(seq["hour"]) * 3600.0
    except (OSError, KeyError, StopIteration, ValueError):
        return 1.5e9


def write_bag(seq_dir: Path, bag_dir: Path, cfg=None, base_stamp: float | None = None) -> Path:
    """Write the sequence folder ``seq_dir`` (simulator layout) as a ROS2 bag folder ``bag_dir``."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    seq_dir, bag_dir = Path(seq_dir), Path(bag_dir)
    n_rings = int(cfg.sensor.n_lasers) if cfg is not None else 64
    base = _base_stamp(seq_dir) if base_stamp is None else float(base_stamp)
    try:
        stamps = np.atleast_1d(np.loadtxt(seq_dir / "times.txt", ndmin=1))
        gps = (
            np.loadtxt(seq_dir / "gps.txt", ndmin=2)
            if (seq_dir / "gps.txt").stat().st_size
            else np.zeros((0, 13))
        )
    except OSError as exc:
        raise DataError(f"{seq_dir}: cannot read times.txt / gps.txt ({exc})") from exc
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    PointField, PointCloud2 = T["sensor_msgs/msg/PointField"], T["sensor_msgs/msg/PointCloud2"]
    NavSatFix, NavSatStatus = T["sensor_msgs/msg/NavSatFix"], T["sensor_msgs/msg/NavSatStatus"]
    fields = [
        PointField(name="x", offset=0, datatype=7, count=1),
        PointField(name="y", offset=4, datatype=7, count=1),
        PointField(name="z", offset=8, datatype=7, count=1),
        PointField(name="intensity", offset=12, datatype=7, count=1),
        PointField(name="ring", offset=16, datatype=4, count=1),
        PointField(name="time", offset=18, datatype=7, count=1),
    ]

    def stamp_msg(t: float):
        ns = round(t * 1e9)
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), ns

    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    events: list[tuple[int, int, int]] = []  # (ns, kind, frame or GPS row)
    for i, s in enumerate(stamps):
        events.append((stamp_msg(base + s)[1], 0, i))
    for k, row in enumerate(gps):
        events.append((stamp_msg(base + row[0])[1], 1, k))
    events.sort(key=lambda e: (e[0], e[1]))
    with Writer(bag_dir, version=8) as writer:
        c_cloud = writer.add_connection(CLOUD_TOPIC, PointCloud2.__msgtype__, typestore=ts)
        c_gps = writer.add_connection(GPS_TOPIC, NavSatFix.__msgtype__, typestore=ts)
        for ns, kind, idx in events:
            if kind == 0:
                name = f"{idx:06d}"
                pts = np.fromfile(seq_dir / "velodyne" / f"{name}.bin", np.float32).reshape(-1, 4)
                tms = np.fromfile(seq_dir / "point_times" / f"{name}.bin", np.float32)
                rings = np.fromfile(seq_dir / "rings" / f"{name}.bin", np.uint8)
                rec = np.zeros(len(pts), _DTYPE)
                rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
                rec["intensity"] = pts[:, 3] * 255.0
                rec["ring"] = (n_rings - 1 - rings.astype(np.int64)).astype(np.uint16)
                rec["time"] = tms
                stamp, _ = stamp_msg(base + stamps[idx])
                msg = PointCloud2(
                    header=Header(stamp=stamp, frame_id="velodyne"),
                    height=1,
                    width=len(pts),
                    fields=fields,
                    is_bigendian=False,
                    point_step=22,
                    row_step=22 * len(pts),
                    data=rec.view(np.uint8).reshape(-1),
                    is_dense=True,
                )
                writer.write(c_cloud, ns, ts.serialize_cdr(msg, PointCloud2.__msgtype__))
            else:
                row = gps[idx]
                stamp, _ = stamp_msg(base + row[0])
                msg = NavSatFix(
                    header=Header(stamp=stamp, frame_id="gps"),
                    status=NavSatStatus(status=0, service=1),
                    latitude=float(row[1]),
                    longitude=float(row[2]),
                    altitude=float(row[3]),
                    position_covariance=np.asarray(row[4:13], np.float64),
                    position_covariance_type=3,
                )
                writer.write(c_gps, ns, ts.serialize_cdr(msg, NavSatFix.__msgtype__))
    return bag_dir
