"""ROS1 ``.bag`` files and ROS2 bag folders (sqlite3 or mcap) through ``rosbags.highlevel.AnyReader``.

* Clouds: ``sensor_msgs/msg/PointCloud2`` with ``x``, ``y``, ``z`` in any order, offset and datatype
  (either endianness, padded rows); reflectivity from a ``reflectivity`` field, else ``intensity``,
  else ``remission`` (else 0). It is scaled to [0, 1] by one divisor chosen on the first cloud of the
  topic: 1 when its largest value is <= 1, 255 when <= 255 (Velodyne drivers), else the field type's
  maximum (65535 for uint16). Optional ``ring`` (row 0 must be the top beam: a driver numbering from
  the bottom, as Velodyne's does, is detected on the first cloud and flipped). Optional per-point time
  from ``t``, ``time`` or ``timestamp``: integers are nanoseconds after the header stamp (Ouster),
  floats above 1e6 are absolute seconds, other floats seconds after the header stamp (Velodyne).
  Points with a NaN/inf coordinate are dropped together with their times and rings, counted in one
  warning per frame; so are points farther than ``sensor.max_point_range_m`` from the sensor (one
  warning per scan).
* GPS: ``sensor_msgs/msg/NavSatFix`` with its ``position_covariance`` (ENU, m^2; the default GpsFix
  covariance when its type is unknown). Fixes with status NO_FIX or non-finite numbers are skipped, and
  so are fixes that cannot be on this planet (latitude outside [-90, 90], longitude outside
  [-180, 180], altitude outside ``sensor.gps.altitude_m``), named in a warning.
  A frame gets the first fix stamped in ``[stamp, stamp + period)``; ``origin`` is the first fix.
* Stamps are the message ``header.stamp`` (the bag's record time where a header stamp is zero).

Topics are chosen by option, or detected when there is exactly one of the type.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import DataError
from slam_movable.geodesy import LocalENU, fix_problem
from slam_movable.io.base import DatasetInfo
from slam_movable.io.common import (
    assign_gps,
    check_stamps,
    finite_mask,
    frame_index,
    frame_period,
    sensor_config,
)
from slam_movable.types import Frame, GpsFix, finite_rows

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig

log = logging.getLogger("slam_movable.io")

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"

#: PointCloud2 ``PointField.datatype`` -> numpy type (without byte order).
_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_REFLECTIVITY_FIELDS = ("reflectivity", "intensity", "remission")
_TIME_FIELDS = ("t", "time", "timestamp")


def _stamp_of(header, fallback_ns: int) -> float:
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if sec == 0 and nsec == 0:
        return fallback_ns * 1e-9
    return sec + nsec * 1e-9


@dataclass
class CloudLayout:
    """How one topic's clouds are scaled and numbered, fixed on the first cloud read."""

    reflectivity_field: str | None
    reflectivity_scale: float
    time_field: str | None
    ring_field: str | None
    ring_flip: int | None  # None: keep; n: ring -> n - 1 - ring


def _structured(msg, source: str) -> np.ndarray:
    """The PointCloud2 buffer as a numpy record array with the message's own fields."""
    names, formats, offsets = [], [], []
    order = ">" if msg.is_bigendian else "<"
    for f in msg.fields:
        if f.datatype not in _PF_TYPES:
            raise DataError(f"{source}: field '{f.name}' has unknown PointField datatype {f.datatype}")
        if f.name in names:
            continue
        names.append(f.name)
        fmt = order + _PF_TYPES[f.datatype]
        formats.append((fmt, (f.count,)) if f.count > 1 else fmt)
        offsets.append(f.offset)
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise DataError(f"{source}: PointCloud2 without a '{axis}' field (fields: {', '.join(names)})")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    n = int(msg.width) * int(msg.height)
    data = np.asarray(msg.data, dtype=np.uint8)
    row = int(msg.width) * int(msg.point_step)
    if n == 0:
        return np.zeros(0, dtype=dtype)
    if msg.row_step != row and msg.height > 1:
        if len(data) < msg.row_step * msg.height:
            raise DataError(f"{source}: PointCloud2 data has {len(data)} bytes, expected "
                            f"{msg.row_step * msg.height}")
        rows = data[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)
        data = np.ascontiguousarray(rows[:, :row]).reshape(-1)
    if len(data) < n * msg.point_step:
        raise DataError(f"{source}: PointCloud2 data has {len(data)} bytes for {n} points of "
                        f"{msg.point_step} bytes")
    return np.frombuffer(np.ascontiguousarray(data), dtype=dtype, count=n)


def _layout(rec: np.ndarray, source: str) -> CloudLayout:
    names = rec.dtype.names or ()
    refl = next((f for f in _REFLECTIVITY_FIELDS if f in names), None)
    scale = 1.0
    if refl is None:
        log.warning("%s: no reflectivity/intensity field; reflectivity set to 0", source)
    elif len(rec):
        values = rec[refl].astype(np.float64)
        top = float(np.nanmax(values)) if np.isfinite(values).any() else 0.0
        if top <= 1.0:
            scale = 1.0
        elif top <= 255.0:
            scale = 255.0
        elif rec.dtype[refl].kind in "iu":
            scale = float(np.iinfo(rec.dtype[refl]).max)
        else:
            scale = top
    tfield = next((f for f in _TIME_FIELDS if f in names), None)
    ring = "ring" if "ring" in names else None
    flip = None
    if ring is not None and len(rec):
        r = rec["ring"].astype(np.int64)
        xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
        ok = finite_rows(xyz)
        elev = np.arctan2(xyz[ok, 2], np.hypot(xyz[ok, 0], xyz[ok, 1]))
        r_ok = r[ok]
        if len(r_ok) and r_ok.min() != r_ok.max():
            low, high = elev[r_ok == r_ok.min()].mean(), elev[r_ok == r_ok.max()].mean()
            if low < high:  # ring 0 is the bottom beam (Velodyne): flip so that 0 is the top
                flip = int(r.max()) + 1
    return CloudLayout(refl, scale, tfield, ring, flip)


def decode_cloud(msg, stamp: float, layout: CloudLayout, source: str, max_range_m: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(points (N, 4) float32, times (N,) float32 s after ``stamp`` or None, rings (N,) int16 or None),
    non-finite points dropped, and points farther than ``max_range_m`` from the sensor."""
    rec = _structured(msg, source)
    n = len(rec)
    points = np.empty((n, 4), dtype=np.float32)
    points[:, 0], points[:, 1], points[:, 2] = rec["x"], rec["y"], rec["z"]
    if layout.reflectivity_field is not None and layout.reflectivity_field in (rec.dtype.names or ()):
        refl = rec[layout.reflectivity_field].astype(np.float64) / layout.reflectivity_scale
        points[:, 3] = np.clip(np.nan_to_num(refl, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    else:
        points[:, 3] = 0.0
    times = None
    if layout.time_field is not None and layout.time_field in (rec.dtype.names or ()):
        t = rec[layout.time_field]
        if t.dtype.kind in "iu":
            times = t.astype(np.float64) * 1e-9
        else:
            times = t.astype(np.float64)
            if n and np.nanmax(np.abs(times)) > 1e6:
                times = times - stamp
        times = times.astype(np.float32)
    rings = None
    if layout.ring_field is not None and layout.ring_field in (rec.dtype.names or ()):
        r = rec[layout.ring_field].astype(np.int32)
        if layout.ring_flip is not None:
            r = np.clip(layout.ring_flip - 1 - r, 0, None)
        rings = r.astype(np.int16)
    ok = finite_mask(points[:, :3], source, max_range_m=max_range_m)
    if ok is not None:
        points = points[ok]
        times = None if times is None else times[ok]
        rings = None if rings is None else rings[ok]
    return points, times, rings


class RosbagDataset:
    """Frames from the PointCloud2 topic of a ROS1 ``.bag`` or a ROS2 bag folder.

    Messages are indexed on open (record time, header stamp, point count); ``ds[i]`` then reads
    message ``i`` alone. Use as a context manager or call :meth:`close` to release the bag.
    """

    def __init__(self, path: Path | str, topic: str | None = None, gps_topic: str | None = None,
                 sensor: SensorConfig | None = None):
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore

        self.sensor = sensor_config(sensor)
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no such file or folder")
        bag_path = path.parent if path.is_file() and path.suffix in (".db3", ".mcap") else path
        self.path = str(path)
        self.kind = "rosbag1" if bag_path.is_file() and bag_path.suffix == ".bag" else "rosbag2"
        if self.kind == "rosbag2" and not (bag_path / "metadata.yaml").is_file():
            raise DataError(f"{bag_path}: not a ROS2 bag folder (no metadata.yaml) and not a .bag file")
        self._errors: tuple[type[BaseException], ...] = (AnyReaderError, KeyError, ValueError, OSError,
                                                         AssertionError)
        store = Stores.ROS1_NOETIC if self.kind == "rosbag1" else Stores.ROS2_HUMBLE
        try:
            self._reader = AnyReader([bag_path], default_typestore=get_typestore(store))
            self._reader.open()
        except Exception as exc:  # rosbags raises several error types for a damaged bag
            raise DataError(f"{bag_path}: cannot open bag ({type(exc).__name__}: {exc})") from None
        try:
            self._index(bag_path, topic, gps_topic)
        except BaseException:
            self.close()
            raise

    # -- opening ---------------------------------------------------------------------------
    def _index(self, bag_path: Path, topic: str | None, gps_topic: str | None) -> None:
        reader = self._reader
        self.topics: dict[str, str] = {c.topic: c.msgtype for c in reader.connections}
        listing = ", ".join(f"{t} [{m}]" for t, m in sorted(self.topics.items())) or "none"
        clouds = sorted({c.topic for c in reader.connections if c.msgtype == POINTCLOUD2})
        if topic is None:
            if not clouds:
                raise DataError(f"{bag_path}: no {POINTCLOUD2} topic; topics in the bag: {listing}")
            if len(clouds) > 1:
                raise DataError(f"{bag_path}: {len(clouds)} {POINTCLOUD2} topics ({', '.join(clouds)}); "
                                f"choose one with --topic")
            topic = clouds[0]
        elif topic not in self.topics:
            raise DataError(f"{bag_path}: no topic '{topic}'; topics in the bag: {listing}")
        elif self.topics[topic] != POINTCLOUD2:
            raise DataError(f"{bag_path}: topic '{topic}' holds {self.topics[topic]}, not {POINTCLOUD2}")
        self.topic = topic
        self._conns = [c for c in reader.connections if c.topic == topic]

        fixes_topics = sorted({c.topic for c in reader.connections if c.msgtype == NAVSATFIX})
        if gps_topic is None:
            if len(fixes_topics) > 1:
                raise DataError(f"{bag_path}: {len(fixes_topics)} {NAVSATFIX} topics "
                                f"({', '.join(fixes_topics)}); choose one with --gps-topic")
            gps_topic = fixes_topics[0] if fixes_topics else None
        elif gps_topic not in self.topics or self.topics[gps_topic] != NAVSATFIX:
            raise DataError(f"{bag_path}: no {NAVSATFIX} topic '{gps_topic}'; topics in the bag: {listing}")
        self.gps_topic = gps_topic

        # index the clouds: record time, rank among equal record times, header stamp, point count
        record_ns: list[int] = []
        rank: list[int] = []
        stamps: list[float] = []
        counts: list[int] = []
        for i, (conn, t_ns, raw) in enumerate(reader.messages(connections=self._conns)):
            msg = self._deserialize(raw, conn.msgtype, f"{bag_path}: {topic} message {i}")
            record_ns.append(t_ns)
            rank.append(rank[-1] + 1 if i and record_ns[-2] == t_ns else 0)
            stamps.append(_stamp_of(msg.header, t_ns))
            counts.append(int(msg.width) * int(msg.height))
        if not record_ns:
            raise DataError(f"{bag_path}: topic '{topic}' holds no messages")
        self._record_ns = np.asarray(record_ns, dtype=np.int64)
        self._rank = np.asarray(rank, dtype=np.int64)
        self.stamps = np.asarray(stamps, dtype=np.float64)
        self._counts = np.asarray(counts, dtype=np.int64)
        check_stamps(self.stamps, f"{bag_path}: {topic} header stamps",
                     [f"message {i}" for i in range(len(stamps))])
        self.period = frame_period(self.stamps)

        self.gps_fixes: list[GpsFix] = []
        skipped = 0
        off: list[str] = []  # fixes that cannot be on this planet: "message i: why"
        if gps_topic is not None:
            gconns = [c for c in reader.connections if c.topic == gps_topic]
            for i, (conn, t_ns, raw) in enumerate(reader.messages(connections=gconns)):
                msg = self._deserialize(raw, conn.msgtype, f"{bag_path}: {gps_topic} message {i}")
                cov = np.asarray(msg.position_covariance, dtype=np.float64).reshape(3, 3)
                fix = GpsFix(stamp=_stamp_of(msg.header, t_ns), lat=float(msg.latitude),
                             lon=float(msg.longitude), alt=float(msg.altitude),
                             **({"covariance": cov} if msg.position_covariance_type != 0 else {}))
                if msg.status.status < 0 or not fix.valid:
                    skipped += 1
                    continue
                problem = fix_problem(fix.lat, fix.lon, fix.alt, self.sensor.gps.altitude_m)
                if problem is not None:
                    off.append(f"message {i}: {problem}")
                    continue
                self.gps_fixes.append(fix)
            total = skipped + len(off) + len(self.gps_fixes)
            if skipped:
                log.warning("%s: skipped %d of %d NavSatFix messages on %s (no fix or invalid numbers)",
                            bag_path, skipped, total, gps_topic)
            if off:
                log.warning("%s: skipped %d of %d NavSatFix messages on %s that cannot be on this planet "
                            "(first: %s)", bag_path, len(off), total, gps_topic, off[0])
        self._gps = assign_gps(self.stamps, self.gps_fixes, self.period)
        f0 = self.gps_fixes[0] if self.gps_fixes else None
        self.origin: LocalENU | None = None if f0 is None else LocalENU(f0.lat, f0.lon, f0.alt)
        self._layout: CloudLayout | None = None
        self._bag_path = bag_path

    def _deserialize(self, raw: bytes, msgtype: str, source: str):
        try:
            return self._reader.deserialize(raw, msgtype)
        except self._errors as exc:
            raise DataError(f"{source}: cannot decode {msgtype} ({exc})") from None

    # -- access ------------------------------------------------------------------------------
    def close(self) -> None:
        """Release the bag (safe to call twice)."""
        if self._reader.stack is not None:
            self._reader.close()

    def __enter__(self) -> RosbagDataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self._record_ns)

    def __iter__(self) -> Iterator[Frame]:
        for i, (conn, _t, raw) in enumerate(self._reader.messages(connections=self._conns)):
            yield self._frame(i, self._deserialize(raw, conn.msgtype, self._source(i)))

    def _source(self, index: int) -> str:
        return f"{self._bag_path}: {self.topic} message {index} (frame {index})"

    def _message(self, index: int):
        t = int(self._record_ns[index])
        hits = self._reader.messages(connections=self._conns, start=t, stop=t + 1)
        for k, (conn, _t, raw) in enumerate(hits):
            if k == self._rank[index]:
                return self._deserialize(raw, conn.msgtype, self._source(index))
        raise DataError(f"{self._source(index)}: message vanished from the bag since it was indexed")

    @property
    def frame_gps(self) -> list[GpsFix | None]:
        """The GPS fix of each frame (None where there is none), known on open: no cloud is read."""
        return list(self._gps)

    def __getitem__(self, index: int) -> Frame:
        index = frame_index(index, len(self), self._bag_path)
        return self._frame(index, self._message(index))

    def _ensure_layout(self, index: int, msg) -> CloudLayout:
        """Scaling and ring order, fixed on the first non-empty cloud of the topic (whatever is read
        first, so that random access and iteration decode alike)."""
        if self._layout is None:
            nonempty = np.flatnonzero(self._counts > 0)
            first = int(nonempty[0]) if len(nonempty) else 0
            ref = msg if first == index else self._message(first)
            self._layout = _layout(_structured(ref, self._source(first)), self._source(first))
        return self._layout

    def _frame(self, index: int, msg) -> Frame:
        source = self._source(index)
        stamp = float(self.stamps[index])
        points, times, rings = decode_cloud(msg, stamp, self._ensure_layout(index, msg), source,
                                            self.sensor.max_point_range_m)
        return Frame(index=index, stamp=stamp, points=points, times=times, rings=rings,
                     gps=self._gps[index], source=source)

    def info(self) -> DatasetInfo:
        extra = {"cloud topic": self.topic}
        if self.gps_topic is not None:
            extra["gps topic"] = f"{self.gps_topic} ({len(self.gps_fixes)} fixes)"
        return DatasetInfo(
            kind=self.kind, path=self.path, frames=len(self),
            time_span=(float(self.stamps[0]), float(self.stamps[-1])),
            point_range=(int(self._counts.min()), int(self._counts.max())),
            has_gps=bool(self.gps_fixes), has_ground_truth=False, has_labels=False,
            topics=dict(sorted(self.topics.items())), extra=extra,
        )
