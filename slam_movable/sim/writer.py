"""Writes the simulated data set in the KITTI-odometry-like layout of docs/simulator.md.

Per frame (binary, little-endian, written with numpy ``tofile`` on a background thread):
``velodyne/NNNNNN.bin`` float32 x y z reflectivity, ``labels/NNNNNN.label`` uint32,
``point_times/NNNNNN.bin`` float32, ``rings/NNNNNN.bin`` uint8. Per sequence (text): ``poses.txt``,
``times.txt``, ``gps.txt``, ``boxes.txt``, ``calib.txt``, ``origin.txt``.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from slam_movable.errors import DataError
from slam_movable.jsonio import write_json
from slam_movable.sim.scenario import BoxArray

CALIB = (
    "P0: 7.188560e+02 0.000000e+00 6.071928e+02 0.000000e+00 0.000000e+00 7.188560e+02 1.852157e+02 "
    "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
    "P1: 7.188560e+02 0.000000e+00 6.071928e+02 -3.861448e+02 0.000000e+00 7.188560e+02 1.852157e+02 "
    "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
    "P2: 7.188560e+02 0.000000e+00 6.071928e+02 4.538225e+01 0.000000e+00 7.188560e+02 1.852157e+02 "
    "-1.130887e-01 0.000000e+00 0.000000e+00 1.000000e+00 3.779761e-03\n"
    "P3: 7.188560e+02 0.000000e+00 6.071928e+02 -3.372877e+02 0.000000e+00 7.188560e+02 1.852157e+02 "
    "2.369057e+00 0.000000e+00 0.000000e+00 1.000000e+00 4.915215e-03\n"
    "Tr: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 "
    "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
)


class SequenceWriter:
    """Writes one sequence folder ``root/sequences/NN``; frame files go out on a worker thread."""

    def __init__(self, root: Path, name: str) -> None:
        self.dir = Path(root) / "sequences" / name
        try:
            for sub in ("velodyne", "labels", "point_times", "rings"):
                (self.dir / sub).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"{self.dir}: cannot create the sequence folder ({exc.strerror})") from exc
        self._pool = ThreadPoolExecutor(max_workers=1)
        self._pending: list[Future] = []
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []
        self.box_lines: list[str] = []

    def frame_files(
        self,
        index: int,
        points: np.ndarray,
        labels: np.ndarray,
        times: np.ndarray,
        rings: np.ndarray,
        boxes: BoxArray,
    ) -> None:
        """Queue the files of frame ``index`` (arrays as the lidar produced them; boxes in the sensor
        frame at the stamp). Stamps and DGPS poses are set on ``stamps`` / ``poses``."""
        c, sz = boxes.center.tolist(), boxes.size.tolist()
        ids, lab, mov, yaw = (
            boxes.track_id.tolist(),
            boxes.label.tolist(),
            boxes.moving.tolist(),
            boxes.yaw.tolist(),
        )
        self.box_lines.extend(
            f"{index} {ids[k]} {lab[k]} {int(mov[k])} {c[k][0]:.4f} {c[k][1]:.4f} {c[k][2]:.4f} "
            f"{sz[k][0]:.4f} {sz[k][1]:.4f} {sz[k][2]:.4f} {yaw[k]:.6f}"
            for k in range(len(ids))
        )
        name = f"{index:06d}"
        if len(self._pending) > 8:
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._write, name, points, labels, times, rings))

    def _write(
        self, name: str, points: np.ndarray, labels: np.ndarray, times: np.ndarray, rings: np.ndarray
    ) -> None:
        np.ascontiguousarray(points, np.float32).tofile(self.dir / "velodyne" / f"{name}.bin")
        np.ascontiguousarray(labels, np.uint32).tofile(self.dir / "labels" / f"{name}.label")
        np.ascontiguousarray(times, np.float32).tofile(self.dir / "point_times" / f"{name}.bin")
        np.ascontiguousarray(rings, np.uint8).tofile(self.dir / "rings" / f"{name}.bin")

    def close(self, gps_lines: list[str], origin: tuple[float, float, float]) -> None:
        """Wait for the frame files and write the per-sequence text files."""
        for f in self._pending:
            f.result()
        self._pending.clear()
        self._pool.shutdown()
        poses = np.asarray(self.poses).reshape(-1, 4, 4)
        with open(self.dir / "poses.txt", "w") as fh:
            for T in poses:
                fh.write(" ".join(f"{v:.9e}" for v in T[:3].ravel()) + "\n")
        with open(self.dir / "times.txt", "w") as fh:
            fh.writelines(f"{s:.6f}\n" for s in self.stamps)
        with open(self.dir / "gps.txt", "w") as fh:
            fh.writelines(line + "\n" for line in gps_lines)
        with open(self.dir / "boxes.txt", "w") as fh:
            fh.write(
                "# frame track_id class_id moving cx cy cz length width height yaw (sensor frame at stamp)\n"
            )
            fh.writelines(line + "\n" for line in self.box_lines)
        (self.dir / "calib.txt").write_text(CALIB)
        (self.dir / "origin.txt").write_text(f"{origin[0]:.9f} {origin[1]:.9f} {origin[2]:.4f}\n")


def write_manifest(root: Path, manifest: dict) -> None:
    write_json(Path(root) / "manifest.json", manifest)
