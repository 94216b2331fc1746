"""The one protocol every dataset reader implements, and the summary ``slam-movable info`` prints."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from slam_movable.geodesy import LocalENU
from slam_movable.types import Frame


@dataclass
class DatasetInfo:
    """What ``slam-movable info`` reports about a dataset."""

    kind: str  # "kitti-odometry", "kitti-raw", "kitti-tracking", "kitti-object", "squeezeseg", "rosbag1", ...
    path: str
    frames: int
    time_span: tuple[float, float]
    point_range: tuple[int, int]  # fewest and most points per scan (over the frames inspected)
    has_gps: bool
    has_ground_truth: bool
    has_labels: bool
    topics: dict[str, str] = field(default_factory=dict)  # topic -> message type (bags only)
    sequences: list[str] = field(default_factory=list)
    extra: dict[str, str] = field(default_factory=dict)
    #: "counted from": how ``point_range`` was found (file sizes of every scan, or scans read)
    counted: str = ""
    #: one line per scan that cannot be read (0 bytes, not whole points, ...), naming its file
    problems: list[str] = field(default_factory=list)


@runtime_checkable
class Dataset(Protocol):
    """A sequence of LiDAR frames in time order.

    ``len(ds)`` frames, ``ds[i]`` reads frame ``i`` (random access; a bag reader may index its
    messages once on open), iteration yields frames in order. Every reader names the file and the
    frame in the :class:`~slam_movable.errors.DataError` it raises on bad input.
    """

    kind: str
    path: str
    #: The local ENU frame in which ``Frame.gt_pose`` is expressed (None when unknown); GPS fixes are
    #: converted into it, so GPS, ground truth and maps share one world frame.
    origin: LocalENU | None

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Frame: ...

    def __iter__(self) -> Iterator[Frame]: ...

    def info(self) -> DatasetInfo: ...
