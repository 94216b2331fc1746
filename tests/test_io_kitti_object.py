"""KITTI 3D object folders built here: per-point movable ground truth from label_2 boxes through the
calibration, DontCare / Misc left out of scores, detection, errors, and the CLI on that layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.cli import main
from slam_movable.errors import DataError
from slam_movable.io.detect import detect_kind, open_dataset
from slam_movable.io.kitti_object import KittiObject
from slam_movable.segmentation.masks import ground_truth, scored

# Velodyne -> camera: x forward -> cam z, y left -> cam -x, z up -> cam -y, the camera 0.27 m behind and
# 0.08 m below the LiDAR (KITTI's layout), and a rectifying rotation of 1 deg about the camera y axis.
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
A = np.radians(1.0)
R0 = np.array([[np.cos(A), 0.0, np.sin(A)], [0.0, 1.0, 0.0], [-np.sin(A), 0.0, np.cos(A)]])


def rect_from_velo() -> np.ndarray:
    R = np.eye(4)
    R[:3, :3] = R0
    T = np.eye(4)
    T[:3, :4] = TR
    return R @ T


def box_line(kind: str, h: float, w: float, length: float, centre_velo: np.ndarray, yaw_velo: float) -> str:
    """A label_2 line for a box whose geometric centre (LiDAR frame) and yaw about the LiDAR z are given."""
    T = rect_from_velo()
    bottom = centre_velo - np.array([0.0, 0.0, h / 2.0])
    x, y, z = T[:3, :3] @ bottom + T[:3, 3]
    heading = T[:3, :3] @ np.array([np.cos(yaw_velo), np.sin(yaw_velo), 0.0])  # in the rect frame
    ry = float(np.arctan2(-heading[2], heading[0]))
    return f"{kind} 0.00 0 0.0 0 0 10 10 {h:.4f} {w:.4f} {length:.4f} {x:.6f} {y:.6f} {z:.6f} {ry:.6f}"


def write_calib(path: Path) -> None:
    p = " ".join(["0"] * 12)
    path.write_text(f"P0: {p}\nP1: {p}\nP2: {p}\nP3: {p}\n"
                    f"R0_rect: {' '.join(f'{v:.9e}' for v in R0.reshape(-1))}\n"
                    f"Tr_velo_to_cam: {' '.join(f'{v:.9e}' for v in TR.reshape(-1))}\n"
                    f"Tr_imu_to_velo: {' '.join(f'{v:.9e}' for v in np.eye(4)[:3].reshape(-1))}\n")


def scene() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Points of one frame and which group each belongs to: a car rotated by 30 deg, a person, a Misc
    object, and static ground / wall points (one just outside the car's rotated box but inside its
    axis-aligned one)."""
    rng = np.random.default_rng(0)
    yaw = np.radians(30.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    car_local = rng.uniform([-1.9, -0.8, -0.7], [1.9, 0.8, 0.7], (300, 3))
    car = np.c_[car_local[:, :2] @ R.T + np.array([12.0, 3.0]), car_local[:, 2] - 0.9]
    person = rng.uniform([-0.2, -0.2, -0.85], [0.2, 0.2, 0.85], (80, 3)) + np.array([8.0, -2.0, -0.8])
    misc = rng.uniform([-0.4, -0.4, -0.4], [0.4, 0.4, 0.4], (50, 3)) + np.array([15.0, -4.0, -1.2])
    ground = np.c_[rng.uniform(4, 30, 400), rng.uniform(-8, 8, 400), np.full(400, -1.73)]
    wall = np.c_[np.full(200, 25.0), rng.uniform(-8, 8, 200), rng.uniform(-1.7, 0.5, 200)]
    corner = np.array([[12.0 + 1.95, 3.0 + 0.84, -0.9]])  # inside the unrotated box only
    groups = {"car": car, "person": person, "misc": misc, "ground": ground, "wall": wall, "corner": corner}
    pts = np.concatenate(list(groups.values()))
    refl = rng.uniform(0, 1, (len(pts), 1))
    sizes = {k: len(v) for k, v in groups.items()}
    ranges, s = {}, 0
    for k, n in sizes.items():
        ranges[k] = np.arange(s, s + n)
        s += n
    return np.c_[pts, refl].astype(np.float32), ranges


def build_object(root: Path, n: int = 2) -> Path:
    base = root / "training"
    for sub in ("velodyne", "label_2", "calib"):
        (base / sub).mkdir(parents=True)
    pts, _ = scene()
    lines = [box_line("Car", 1.5, 1.7, 4.0, np.array([12.0, 3.0, -0.9]), np.radians(30.0)),
             box_line("Pedestrian", 1.8, 0.6, 0.6, np.array([8.0, -2.0, -0.8]), 0.0),
             box_line("Misc", 1.0, 1.0, 1.0, np.array([15.0, -4.0, -1.2]), 0.0),
             "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10"]
    for i in range(n):
        pts.tofile(base / "velodyne" / f"{i:06d}.bin")
        (base / "label_2" / f"{i:06d}.txt").write_text("\n".join(lines) + "\n")
        write_calib(base / "calib" / f"{i:06d}.txt")
    return base


def test_per_point_truth_through_the_calibration(tmp_path: Path) -> None:
    build_object(tmp_path)
    assert detect_kind(tmp_path) == "kitti-object"
    assert detect_kind(tmp_path / "training") == "kitti-object"
    ds = open_dataset(tmp_path)
    assert isinstance(ds, KittiObject) and len(ds) == 2
    frame = ds[1]
    _, g = scene()
    gt = ground_truth(frame)
    assert gt[g["car"]].all() and gt[g["person"]].all()
    assert not gt[g["ground"]].any() and not gt[g["wall"]].any() and not gt[g["corner"]].any()
    assert set(np.unique(frame.labels[g["car"]])) == {sk.CAR}
    assert set(np.unique(frame.labels[g["person"]])) == {sk.PERSON}
    keep = scored(frame)
    assert not keep[g["misc"]].any() and keep[g["car"]].all() and keep[g["ground"]].all()
    assert len(frame.boxes) == 2 and all(b.movable for b in frame.boxes)
    car_box = next(b for b in frame.boxes if b.label == sk.CAR)
    assert np.allclose(car_box.center, [12.0, 3.0, -0.9], atol=1e-6)
    assert np.isclose(car_box.yaw, np.radians(30.0), atol=1e-6)
    info = ds.info()
    assert info.kind == "kitti-object" and info.frames == 2 and info.has_labels
    assert "Car 2" in info.extra["objects"] and "DontCare 2" in info.extra["objects"]


def test_missing_label_or_calib_names_the_frame(tmp_path: Path) -> None:
    base = build_object(tmp_path)
    (base / "label_2" / "000001.txt").unlink()
    with pytest.raises(DataError, match="000001"):
        KittiObject(tmp_path)
    (base / "label_2" / "000001.txt").write_text("Car 0 0 0 0 0 1 1 1.5 1.7 4.0 0 1 10 0\n")
    (base / "calib" / "000000.txt").unlink()
    with pytest.raises(DataError, match="000000"):
        KittiObject(tmp_path)
    write_calib(base / "calib" / "000000.txt")
    (base / "label_2" / "000000.txt").write_text("Car 0 0 0 0 0 1 1 1.5 1.7\n")
    ds = KittiObject(tmp_path)
    with pytest.raises(DataError, match=r"000000.*line 1 has 10 values"):
        ds[0]
    with pytest.raises(DataError, match="sequences"):
        open_dataset(tmp_path, sequence="01")


def test_cli_info_eval_seg_and_segment(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    build_object(tmp_path / "obj")
    assert main(["info", str(tmp_path / "obj")]) == 0
    printed = capsys.readouterr().out
    assert "kitti-object" in printed and "Pedestrian 2" in printed
    out = tmp_path / "seg.json"
    assert main(["eval-seg", str(tmp_path / "obj"), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    for key in ("fv_iou", "bev_iou", "fused_iou", "precision", "recall", "ms_per_frame", "frames"):
        assert key in res
    _, g = scene()
    assert res["movable_points"] == 2 * (len(g["car"]) + len(g["person"]))
    assert res["frames"] == 2
    labels_dir = tmp_path / "labels"
    assert main(["segment", str(tmp_path / "obj"), "--out", str(labels_dir), "--mode", "oracle"]) == 0
    lab = np.fromfile(labels_dir / "000000.label", dtype=np.uint32)
    assert sk.is_movable(lab)[g["car"]].all() and not sk.is_movable(lab)[g["wall"]].any()
