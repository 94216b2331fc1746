"""Dataset readers and writers. Open any supported dataset with :func:`open_dataset`.

Readers implement :class:`~slam_movable.io.base.Dataset`; formats and conventions are in
docs/formats.md.
"""

from slam_movable.io.base import Dataset, DatasetInfo
from slam_movable.io.detect import KINDS, FirstFrames, detect_kind, open_dataset, open_sequence
from slam_movable.io.semantickitti import read_label, write_label
from slam_movable.io.writers import (
    read_kitti_poses,
    read_pcd,
    read_ply,
    read_tum,
    write_kitti_poses,
    write_pcd,
    write_ply,
    write_tum,
)

__all__ = [
    "KINDS",
    "Dataset",
    "DatasetInfo",
    "FirstFrames",
    "detect_kind",
    "open_dataset",
    "open_sequence",
    "read_kitti_poses",
    "read_label",
    "read_pcd",
    "read_ply",
    "read_tum",
    "write_kitti_poses",
    "write_label",
    "write_pcd",
    "write_ply",
    "write_tum",
]
