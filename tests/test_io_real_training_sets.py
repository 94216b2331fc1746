"""The readers of the real training sets, on tiny folders written here: View-of-Delft in the KITTI
object layout (its class names, 0-255 reflectivity, calib without an IMU transform), KITTI full scans
whose points outside the camera image are unlabelled, SqueezeSeg ``.npy`` range images, and Argoverse 2
in the SemanticKITTI layout (label 99 static); the labelled share ``eval-seg`` reports, and the
training targets that leave unlabelled points out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.cli import main
from slam_movable.config import default_config
from slam_movable.errors import DataError
from slam_movable.io.detect import detect_kind, open_dataset
from slam_movable.io.kitti_object import KITTI_PROFILE, VOD_PROFILE, KittiObject
from slam_movable.io.kitti_odometry import KittiOdometry
from slam_movable.io.semantickitti import write_label
from slam_movable.io.squeezeseg import SqueezeSegFolder
from slam_movable.segmentation.data import cache_frames
from slam_movable.segmentation.masks import ground_truth, scored
from slam_movable.segmentation.pointdata import object_ids
from slam_movable.segmentation.projection import FrontViewGrid

# Velodyne -> camera: x forward -> cam z, y left -> cam -x, z up -> cam -y, the camera 0.27 m behind and
# 0.08 m below the LiDAR; no rectifying rotation (VoD's R0_rect is the identity).
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
P2_VOD = np.array([[1495.47, 0.0, 961.27, 0.0], [0.0, 1495.47, 624.90, 0.0], [0.0, 0.0, 1.0, 0.0]])
P2_KITTI = np.array([[721.54, 0.0, 609.56, 44.857], [0.0, 721.54, 172.85, 0.2164], [0.0, 0.0, 1.0, 0.00275]])


def fmt(a: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in np.asarray(a).reshape(-1))


def box_line(kind: str, h: float, w: float, length: float, centre: np.ndarray, yaw: float = 0.0) -> str:
    """A label_2 line for a box whose geometric centre (LiDAR frame) and yaw about the LiDAR z are given
    (R0_rect = I)."""
    bottom = TR[:, :3] @ (centre - np.array([0.0, 0.0, h / 2.0])) + TR[:, 3]
    heading = TR[:, :3] @ np.array([np.cos(yaw), np.sin(yaw), 0.0])
    ry = float(np.arctan2(-heading[2], heading[0]))
    x, y, z = bottom
    return f"{kind} 0 0 0.0 0 0 10 10 {h:.4f} {w:.4f} {length:.4f} {x:.6f} {y:.6f} {z:.6f} {ry:.6f} 1"


def blob(rng: np.random.Generator, centre: tuple[float, float, float], half: tuple[float, float, float],
         n: int) -> np.ndarray:
    return rng.uniform(-np.asarray(half), np.asarray(half), (n, 3)) + np.asarray(centre)


def vod_scene(seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """Points (reflectivity 0-255), their groups and the VoD label lines: in the camera's view a bicycle,
    its rider, a pedestrian, a bicycle rack and ground; outside it a car behind the vehicle (no box:
    VoD labels only the camera view) and points far to the side."""
    rng = np.random.default_rng(seed)
    groups = {
        "bicycle": blob(rng, (10.0, 1.0, -1.2), (0.8, 0.25, 0.4), 60),
        "rider": blob(rng, (10.0, 1.0, -0.2), (0.25, 0.2, 0.5), 40),
        "pedestrian": blob(rng, (8.0, -2.0, -0.8), (0.2, 0.2, 0.8), 50),
        "rack": blob(rng, (12.0, -3.0, -1.2), (1.0, 0.3, 0.3), 40),
        "ground": np.c_[rng.uniform(5, 25, 300), rng.uniform(-3, 3, 300), np.full(300, -1.7)],
        "behind": blob(rng, (-10.0, 0.0, -0.9), (2.0, 0.8, 0.7), 120),
        "side": np.c_[rng.uniform(-3, 3, 80), rng.uniform(15, 20, 80), rng.uniform(-1.7, 1.0, 80)],
    }
    lines = [box_line("bicycle", 1.0, 0.6, 1.8, np.array([10.0, 1.0, -1.2])),
             box_line("rider", 1.2, 0.5, 0.6, np.array([10.0, 1.0, -0.2])),
             box_line("Pedestrian", 1.8, 0.6, 0.6, np.array([8.0, -2.0, -0.8])),
             box_line("bicycle_rack", 0.8, 0.8, 2.2, np.array([12.0, -3.0, -1.2]))]
    pts = np.concatenate(list(groups.values()))
    refl = rng.uniform(1.0, 255.0, (len(pts), 1))
    idx, s = {}, 0
    for k, v in groups.items():
        idx[k] = np.arange(s, s + len(v))
        s += len(v)
    return np.c_[pts, refl].astype(np.float32), idx, lines


def write_object_folder(root: Path, frames: dict[str, tuple[np.ndarray, list[str]]], P2: np.ndarray,
                        vod_calib: bool = True) -> Path:
    base = root / "training"
    for sub in ("velodyne", "label_2", "calib"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    for name, (pts, lines) in frames.items():
        pts.astype(np.float32).tofile(base / "velodyne" / f"{name}.bin")
        (base / "label_2" / f"{name}.txt").write_text("\n".join(lines) + "\n")
        text = "".join(f"P{k}: {fmt(P2)}\n" for k in range(4)) + f"R0_rect: {fmt(np.eye(3))}\n" \
            + f"Tr_velo_to_cam: {fmt(TR)}\n"
        # VoD's files end in an empty IMU entry without a newline; KITTI's hold one
        text += "Tr_imu_to_velo:" if vod_calib else f"Tr_imu_to_velo: {fmt(np.eye(4)[:3])}\n"
        (base / "calib" / f"{name}.txt").write_text(text)
    return base


def test_vod_classes_reflectivity_and_camera_view(tmp_path: Path) -> None:
    pts, g, lines = vod_scene()
    write_object_folder(tmp_path / "vod", {"00549": (pts, lines), "01047": (pts, lines[2:])}, P2_VOD)
    assert detect_kind(tmp_path / "vod") == "kitti-object"
    ds = open_dataset(tmp_path / "vod")
    assert isinstance(ds, KittiObject) and ds.profile is VOD_PROFILE and len(ds) == 2
    frame = ds[0]
    assert frame.points[:, 3].min() >= 0.0 and frame.points[:, 3].max() <= 1.0
    assert np.allclose(frame.points[:, 3], pts[:, 3] / 255.0, atol=1e-6)
    assert set(np.unique(frame.labels[g["bicycle"]])) == {sk.BICYCLE}
    assert set(np.unique(frame.labels[g["rider"]])) == {sk.BICYCLIST}
    assert set(np.unique(frame.labels[g["pedestrian"]])) == {sk.PERSON}
    gt, keep = ground_truth(frame), scored(frame)
    for k in ("bicycle", "rider", "pedestrian"):
        assert gt[g[k]].all() and keep[g[k]].all()
    for k in ("rack", "ground"):  # static, and labelled: in the camera's view
        assert not gt[g[k]].any() and keep[g[k]].all()
    for k in ("behind", "side"):  # outside the image: unlabelled, not static
        assert frame.ignore[g[k]].all() and not gt[g[k]].any()
    info = ds.info()
    assert info.extra["classes"].startswith("View-of-Delft")
    assert "255" in info.extra["reflectivity"] and "1936 x 1216" in info.extra["labelled view"]
    assert "bicycle_rack 2" in info.extra["objects"]  # one per frame
    # the second frame holds only names both tables know; the folder's profile is VoD's all the same
    assert ds[1].labels[g["bicycle"]].max() == 0


def test_profile_from_names_else_reflectivity(tmp_path: Path) -> None:
    pts, _, lines = vod_scene()
    shared = [lines[2]]  # "Pedestrian": both KITTI and VoD
    write_object_folder(tmp_path / "bright", {"000000": (pts, shared)}, P2_VOD)
    assert KittiObject(tmp_path / "bright").profile is VOD_PROFILE  # reflectivity above 1
    dim = pts.copy()
    dim[:, 3] /= 255.0
    write_object_folder(tmp_path / "dim", {"000000": (dim, shared)}, P2_KITTI, vod_calib=False)
    ds = KittiObject(tmp_path / "dim")
    assert ds.profile is KITTI_PROFILE
    assert np.allclose(ds[0].points[:, 3], dim[:, 3])  # KITTI's [0, 1] kept as it is
    write_object_folder(tmp_path / "kitti", {"000000": (pts, [*shared, "Van" + lines[0][7:]])}, P2_KITTI)
    assert KittiObject(tmp_path / "kitti").profile is KITTI_PROFILE  # a KITTI-only name decides
    assert KittiObject(tmp_path / "kitti", profile="vod").profile is VOD_PROFILE
    with pytest.raises(DataError, match="profile"):
        KittiObject(tmp_path / "kitti", profile="nuscenes")


def kitti_full_scan(seed: int = 1) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """A 360-degree KITTI-like scan: a car in front, a car straddling the image's left edge (azimuth 40
    deg, the edge at about 40.2), a DontCare region, ground around the vehicle, an unboxed car behind."""
    rng = np.random.default_rng(seed)
    az = np.radians(40.0)
    edge_c = (10.0 * np.cos(az), 10.0 * np.sin(az), -0.9)
    groups = {
        "car": blob(rng, (12.0, 0.5, -0.9), (1.8, 0.75, 0.65), 200),
        "edge_car": blob(rng, edge_c, (1.8, 0.75, 0.65), 300),
        "dontcare": blob(rng, (20.0, -4.0, -1.0), (0.4, 0.4, 0.4), 30),
        "ground": np.c_[rng.uniform(-30, 30, 2000), rng.uniform(-30, 30, 2000), np.full(2000, -1.73)],
        "behind": blob(rng, (-12.0, 0.0, -0.9), (1.8, 0.75, 0.65), 150),
    }
    lines = [box_line("Car", 1.5, 1.7, 4.0, np.array([12.0, 0.5, -0.9])),
             box_line("Car", 1.5, 1.7, 4.0, np.array(edge_c)),
             box_line("Misc", 1.0, 1.0, 1.0, np.array([20.0, -4.0, -1.0]))]
    pts = np.concatenate(list(groups.values()))
    idx, s = {}, 0
    for k, v in groups.items():
        idx[k] = np.arange(s, s + len(v))
        s += len(v)
    return np.c_[pts, rng.uniform(0, 0.99, len(pts))].astype(np.float32), idx, lines


def in_image(xyz: np.ndarray, P: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h = np.c_[xyz, np.ones(len(xyz))] @ (P @ np.vstack([TR, [0, 0, 0, 1]])).T
    u, v = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
    return (h[:, 2] > 0) & (u >= 0) & (u < size[0]) & (v >= 0) & (v < size[1])


def test_kitti_full_scan_outside_the_image_is_unlabelled(tmp_path: Path) -> None:
    pts, g, lines = kitti_full_scan()
    view = in_image(pts[:, :3].astype(np.float64), P2_KITTI, (1242, 375))
    crop = view.copy()
    write_object_folder(tmp_path / "full", {"000004": (pts, lines), "000134": (pts[crop], lines)}, P2_KITTI,
                        vod_calib=False)
    ds = KittiObject(tmp_path / "full")
    assert ds.profile is KITTI_PROFILE
    frame = ds[0]
    gt, keep = ground_truth(frame), scored(frame)
    assert gt[g["car"]].all() and keep[g["car"]].all()
    # a labelled box is labelled where it reaches past the image's edge: movable and scored throughout
    edge_out = g["edge_car"][~view[g["edge_car"]]]
    assert len(edge_out) > 20 and gt[g["edge_car"]].all() and keep[g["edge_car"]].all()
    assert not keep[g["dontcare"]].any()
    assert not keep[g["behind"]].any() and not gt[g["behind"]].any()
    ground = g["ground"]
    assert np.array_equal(keep[ground], view[ground])  # ground: labelled exactly where the camera sees
    assert 0.05 < keep.mean() < 0.5
    cropped = ds[1]  # the camera-crop scan: everything labelled but the DontCare box
    assert scored(cropped).sum() == crop.sum() - len(g["dontcare"])


def test_calib_without_p2_gives_no_crop(tmp_path: Path) -> None:
    pts, g, lines = kitti_full_scan()
    write_object_folder(tmp_path / "nop2", {"000000": (pts, lines)}, np.zeros((3, 4)), vod_calib=False)
    frame = KittiObject(tmp_path / "nop2")[0]
    assert scored(frame)[g["behind"]].all() and not scored(frame)[g["dontcare"]].any()


def test_eval_seg_scores_labelled_points_only(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pts, g, lines = vod_scene()
    write_object_folder(tmp_path / "vod", {"00549": (pts, lines)}, P2_VOD)
    out = tmp_path / "seg.json"
    assert main(["eval-seg", str(tmp_path / "vod"), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "labelled" in printed
    res = json.loads(out.read_text())
    n_out = len(g["behind"]) + len(g["side"])
    assert res["points"] == len(pts) and res["labelled_points"] == len(pts) - n_out
    assert res["labelled_share"] == pytest.approx((len(pts) - n_out) / len(pts))
    assert res["movable_points"] == len(g["bicycle"]) + len(g["rider"]) + len(g["pedestrian"])


def test_training_targets_leave_unlabelled_points_out(tmp_path: Path) -> None:
    pts, _, lines = kitti_full_scan()
    write_object_folder(tmp_path / "full", {"000004": (pts, lines)}, P2_KITTI, vod_calib=False)
    frame = KittiObject(tmp_path / "full")[0]
    cfg = default_config()
    cache = cache_frames([(frame, {"name": "000004"}, "train")], 1, cfg, tmp_path / "cache", progress=False)
    target = np.load(cache / "fv_y.npy")[0].reshape(-1)
    proj = FrontViewGrid.from_config(cfg).project(frame)
    keep = scored(frame)
    seen = proj.index >= 0
    labelled_px = np.zeros(target.size, dtype=bool)
    labelled_px[proj.index[seen & keep]] = True
    only_unlabelled = np.unique(proj.index[seen & ~keep])
    only_unlabelled = only_unlabelled[~labelled_px[only_unlabelled]]
    assert len(only_unlabelled) > 50 and (target[only_unlabelled] == -1).all()
    assert (target[labelled_px] >= 0).all()
    index = json.loads((cache / "index.json").read_text())
    assert sum(index["counts"]["points"]) == int(keep.sum())
    obj = object_ids(frame)  # the point cache's path: unlabelled points -2, out of every target
    assert (obj[~keep] == -2).all() and (obj[keep] != -2).all()


def squeezeseg_array(seed: int, rows: int = 6, cols: int = 10) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = np.zeros((rows, cols, 6), dtype=np.float32)
    el = np.radians(np.linspace(2.0, -24.0, rows))[:, None]
    az = np.radians(np.linspace(45.0, -45.0, cols))[None, :]
    r = rng.uniform(5, 40, (rows, cols))
    a[..., 0] = r * np.cos(el) * np.cos(az)
    a[..., 1] = r * np.cos(el) * np.sin(az)
    a[..., 2] = r * np.sin(el)
    a[..., 3] = rng.uniform(0, 0.99, (rows, cols))
    a[..., 4] = r
    a[..., 5] = rng.integers(0, 4, (rows, cols))
    a[rng.random((rows, cols)) < 0.3, :] = 0.0  # no return: every channel 0, range 0 included
    return a


def test_squeezeseg_reader(tmp_path: Path) -> None:
    folder = tmp_path / "sq"
    folder.mkdir()
    arrays = {f"2011_09_26_0001_{k:010d}": squeezeseg_array(k) for k in (10, 20)}
    for name, a in arrays.items():
        np.save(folder / f"{name}.npy", a)
    assert detect_kind(folder) == "squeezeseg"
    ds = open_dataset(folder)
    assert isinstance(ds, SqueezeSegFolder) and len(ds) == 2
    assert isinstance(open_dataset(folder, kind="squeezeseg"), SqueezeSegFolder)
    a = arrays["2011_09_26_0001_0000000010"]
    frame = ds[0]
    ret = a[..., 4] > 0
    rows, cols = np.nonzero(ret)
    assert len(frame) == int(ret.sum()) and frame.stamp == pytest.approx(1.0)
    assert frame.rings is not None and frame.rings.dtype == np.int16
    assert np.array_equal(frame.rings, rows) and frame.rings[0] == rows.min()
    assert np.allclose(frame.points, a[rows, cols, :4])
    expect = np.array([0, sk.CAR, sk.PERSON, sk.BICYCLIST])[a[rows, cols, 5].astype(int)]
    assert np.array_equal(frame.labels, expect)
    assert np.array_equal(ground_truth(frame), a[rows, cols, 5] > 0)
    assert frame.ignore is not None and not frame.ignore.any()
    info = ds.info()
    assert info.kind == "squeezeseg" and info.has_labels and info.frames == 2
    assert info.point_range == (min(int((v[..., 4] > 0).sum()) for v in arrays.values()),
                                max(int((v[..., 4] > 0).sum()) for v in arrays.values()))
    with pytest.raises(DataError, match="sequences"):
        open_dataset(folder, sequence="00")


def test_squeezeseg_bad_arrays(tmp_path: Path) -> None:
    folder = tmp_path / "sq"
    folder.mkdir()
    bad = squeezeseg_array(3)
    bad[bad[..., 4] > 0, 5] = 7
    np.save(folder / "a.npy", bad)
    with pytest.raises(DataError, match=r"a\.npy.*label"):
        SqueezeSegFolder(folder)[0]
    other = tmp_path / "other"
    other.mkdir()
    np.save(other / "x.npy", np.zeros((4, 5), np.float32))  # not a range image: not detected
    with pytest.raises(DataError, match="not a dataset"):
        detect_kind(other)
    with pytest.raises(DataError, match=r"x\.npy.*shape"):
        SqueezeSegFolder(other)[0]


def write_av2(root: Path) -> dict[str, np.ndarray]:
    """Two AV2 logs in the SemanticKITTI layout: movable classes as SemanticKITTI ids, the rest 99."""
    rng = np.random.default_rng(5)
    labels = {}
    for log, classes in (("7fab2350", [sk.CAR, sk.PERSON, sk.BICYCLE]), ("adcf7d18", [sk.BUS, sk.TRUCK])):
        seq = root / "sequences" / log
        (seq / "velodyne").mkdir(parents=True)
        n = 400
        pts = np.c_[rng.uniform(-40, 40, (n, 2)), rng.uniform(-2, 2, n), rng.uniform(0, 1, n)]
        lab = np.full(n, sk.OTHER_OBJECT, dtype=np.uint32)
        lab[:150] = np.array(classes, dtype=np.uint32)[rng.integers(0, len(classes), 150)]
        pts.astype(np.float32).tofile(seq / "velodyne" / "000000.bin")
        write_label(seq / "labels" / "000000.label", lab)
        labels[log] = lab
    return labels


def test_av2_other_object_is_static_and_labelled(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    labels = write_av2(tmp_path / "av2")
    assert detect_kind(tmp_path / "av2") == "kitti-odometry"
    for log, lab in labels.items():
        frame = open_dataset(tmp_path / "av2", sequence=log)[0]
        assert isinstance(open_dataset(tmp_path / "av2", sequence=log), KittiOdometry)
        gt = ground_truth(frame)
        assert scored(frame).all()  # 99 is a label (static), not "unlabelled"
        assert not gt[lab == sk.OTHER_OBJECT].any() and gt[lab != sk.OTHER_OBJECT].all()
    assert main(["info", str(tmp_path / "av2")]) == 0
    printed = capsys.readouterr().out
    assert "7fab2350" in printed and "adcf7d18" in printed
    out = tmp_path / "av2.json"
    assert main(["eval-seg", str(tmp_path / "av2"), "--sequence", "adcf7d18", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["labelled_share"] == 1.0 and res["movable_points"] == 150


def test_semantickitti_unlabelled_and_outlier_points_count_nowhere(tmp_path: Path) -> None:
    """SemanticKITTI's class 0 (unlabeled) and 1 (outlier) are no ground truth: left out of every score
    and training target, as its own benchmark leaves them; every other class is scored."""
    seq = tmp_path / "sk" / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-20, 20, (400, 3)), rng.uniform(0, 1, 400)].astype(np.float32)
    pts.tofile(seq / "velodyne" / "000000.bin")
    lab = np.array([sk.UNLABELED, sk.OUTLIER, sk.CAR, sk.BUILDING] * 100, dtype=np.uint32)
    lab[2] |= np.uint32(7 << 16)  # an instance id in the high bits: still a car
    write_label(seq / "labels" / "000000.label", lab)
    frame = open_dataset(tmp_path / "sk", sequence="00")[0]
    keep = scored(frame)
    assert not keep[lab & 0xFFFF <= 1].any() and keep[lab & 0xFFFF > 1].all()
    assert (object_ids(frame)[~keep] == -2).all()
