"""Bad input, second tour (issue 34): inputs checked where they are read, before any work. Poses and
calibration that are not rigid transforms, points of 1e18 or a scan shifted by 1e6 m, a config file of
binary garbage, GPS that cannot be on this planet or lies a degree of latitude from the map. Every
refusal exits with status 2 and one message naming the input, no traceback, and changes nothing (no
map, run folder or file left behind). Through the real entry point ``slam_movable.cli.main``, on KITTI
folders, bags and maps written here."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_bad_input import refused, snapshot

from slam_movable.config import default_config, load_config
from slam_movable.errors import ConfigError, DataError
from slam_movable.geodesy import LocalENU
from slam_movable.mapping.store import MapStore, PriorRecord
from slam_movable.types import make_pose

ORIGIN = (48.1372, 11.5756, 519.0)
POINTS = 40


# ---------------------------------------------------------------------------------------------- helpers
def _line(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in T[:3, :4].reshape(-1))


def kitti_sequence(root: Path, seq: str = "00", n: int = 4, gps_shift_deg: float = 0.0) -> Path:
    """A KITTI-odometry sequence under ``root/sequences/seq``: ``n`` scans of 40 points within 20 m,
    times, calib (Tr = I), poses 1 m apart along x, origin.txt and one GPS fix per frame (at the pose,
    ``gps_shift_deg`` of latitude north of it)."""
    sd = root / "sequences" / seq
    (sd / "velodyne").mkdir(parents=True)
    rng = np.random.default_rng(int(seq))
    for i in range(n):
        pts = rng.uniform(-20, 20, (POINTS, 4)).astype(np.float32)
        pts[:, 3] = rng.uniform(0, 1, POINTS)
        pts.tofile(sd / "velodyne" / f"{i:06d}.bin")
    poses = [make_pose(np.eye(3), [float(i), 0.0, 0.0]) for i in range(n)]
    (sd / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + _line(np.eye(4)) + "\n")
    (sd / "poses.txt").write_text("".join(_line(T) + "\n" for T in poses))
    (sd / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(n)))
    (sd / "origin.txt").write_text(" ".join(map(str, ORIGIN)) + "\n")
    enu = LocalENU(*ORIGIN)
    lines = []
    for i, T in enumerate(poses):
        lat, lon, alt = enu.to_geodetic(T[:3, 3])
        lines.append(f"{0.1 * i + 0.01:.6f} {float(lat) + gps_shift_deg:.10f} {float(lon):.10f} "
                     f"{float(alt):.4f} 4 0 0 0 4 0 0 0 9\n")
    (sd / "gps.txt").write_text("".join(lines))
    return sd


def write_map(path: Path, y: float = 0.0) -> Path:
    """A small map in the ENU frame of ORIGIN: 4 keyframes on a line at y (with DGPS and clouds)."""
    rng = np.random.default_rng(1)
    with MapStore(path, create=True) as store, store.session_writer("d1", pose_source="dgps") as w:
        for i in range(4):
            p = make_pose(np.eye(3), np.array([float(i), y, 1.7]))
            w.add_keyframe(i, 0.1 * i, p, {"edge": rng.normal(size=(30, 3)).astype(np.float32),
                                           "surface": rng.normal(size=(30, 3)).astype(np.float32)}, dgps=p)
            w.add_factor(PriorRecord(p, np.full(6, 0.01)), i)
    return path


def edit_line(path: Path, lineno: int, change) -> None:
    """Replace line ``lineno`` (1-based) of a text file by ``change(values)`` of its numbers."""
    lines = path.read_text().splitlines()
    values = np.array([float(v) for v in lines[lineno - 1].split()])
    lines[lineno - 1] = " ".join(repr(float(v)) for v in change(values))
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------- case 1
def _scaled_row(v: np.ndarray) -> np.ndarray:
    v[0:4] *= 3.0  # the rotation's first row (and x) scaled by 3
    return v


def _nan(v: np.ndarray) -> np.ndarray:
    v[5] = np.nan
    return v


def _reflection(v: np.ndarray) -> np.ndarray:
    v[[2, 6, 10]] *= -1.0  # R's third column negated: det -1
    return v


BAD_POSES = {"one row scaled by 3": (_scaled_row, "not orthonormal"), "a NaN pose": (_nan, "NaN"),
             "a reflection": (_reflection, "det -1")}


@pytest.mark.parametrize("case", list(BAD_POSES))
def test_a_pose_that_is_not_rigid_is_refused_before_any_work(case, tmp_path, run):
    change, why = BAD_POSES[case]
    data = tmp_path / "data"
    sd = kitti_sequence(data)
    edit_line(sd / "poses.txt", 3, change)
    m = write_map(tmp_path / "map.db")
    before = snapshot(tmp_path)
    for cmd in (["info", data], ["info", data, "--verify", 4],
                ["build-map", data, "-s", "00", "--map", tmp_path / "new.db", "--filter", "oracle", "-q"],
                ["odometry", data, "-s", "00", "--out", tmp_path / "odo", "-q"],
                ["localize", data, "-s", "00", "--map", m, "--out", tmp_path / "run", "--filter", "oracle",
                 "-q"]):
        code, text = run(*cmd)
        refused(code, text, sd / "poses.txt", "line 3", "frame 2", why)
        assert snapshot(tmp_path) == before, cmd  # no map, run folder or odometry folder made
    with pytest.raises(DataError, match=r"poses\.txt: line 3 \(frame 2"):
        from slam_movable.io import open_dataset

        open_dataset(data)


@pytest.mark.parametrize(("tr", "why"), [("0 0 0 0 0 0 0 0 0 0 0 0", "all-zero rotation"),
                                         ("1 0 0 0 0 1 0 0 0 0 1 nan", "NaN"),
                                         ("2 0 0 0 0 1 0 0 0 0 1 0", "not orthonormal")],
                         ids=["zeros", "nan", "scaled"])
def test_a_calibration_that_is_not_rigid_is_refused(tr, why, tmp_path, run):
    data = tmp_path / "data"
    sd = kitti_sequence(data)
    (sd / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + f"\nTr: {tr}\n")
    before = snapshot(tmp_path)
    for cmd in (["info", data], ["build-map", data, "-s", "00", "--map", tmp_path / "new.db", "-q",
                                 "--filter", "oracle"]):
        code, text = run(*cmd)
        refused(code, text, sd / "calib.txt", "'Tr'", why)
        assert snapshot(tmp_path) == before


def test_good_poses_within_text_precision_are_accepted(tmp_path, run):
    """Rotations printed with 6 significant digits (as KITTI's) are orthonormal within the tolerance."""
    data = tmp_path / "data"
    sd = kitti_sequence(data)
    c, s = np.cos(0.3), np.sin(0.3)
    T = make_pose(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), [1.0, 2.0, 3.0])
    rows = (sd / "poses.txt").read_text().splitlines()
    rows[1] = " ".join(f"{v:.6e}" for v in T[:3].reshape(-1))
    (sd / "poses.txt").write_text("\n".join(rows) + "\n")
    code, text = run("info", data, "--verify", 4)
    assert code == 0, text
    assert "4 of 4 frames read in full" in text


# ---------------------------------------------------------------------------------------------- cases 2, 3
def test_far_points_are_dropped_where_scans_are_read_and_verify_reports_them(tmp_path, run, caplog):
    from slam_movable.io import open_dataset

    data = tmp_path / "data"
    sd = kitti_sequence(data)
    scan = sd / "velodyne" / "000002.bin"
    pts = np.fromfile(scan, np.float32).reshape(-1, 4)
    pts[:3, :3] = 1e18
    pts[3, 0] += 1e6
    pts.tofile(scan)
    before = snapshot(tmp_path)
    ds = open_dataset(data)
    with caplog.at_level(logging.WARNING, logger="slam_movable.io"):
        f = ds[2]
        ds[2]  # read again: the warning is not repeated
    said = [r.getMessage() for r in caplog.records if "farther than" in r.getMessage()]
    assert len(said) == 1 and str(scan) in said[0] and "frame 2" in said[0], said
    assert "dropped 4 of 40 points farther than 1000 m" in said[0]
    assert len(f.points) == POINTS - 4 and np.abs(f.points[:, :3]).max() <= 20.0
    assert len(ds[1].points) == POINTS
    # info --verify names the scan and the count; a larger configured bound keeps them
    code, text = run("info", data, "--verify", 4)
    refused(code, text, scan, "dropped 4 of 40 points farther than 1000 m", "sensor.max_point_range_m")
    user = tmp_path / "far.yaml"
    user.write_text("sensor:\n  max_point_range_m: 1.0e+20\n")
    code, text = run("info", data, "--verify", 4, "--config", user)
    assert code == 0 and "farther" not in text, text
    user.unlink()
    assert snapshot(tmp_path) == before


def _scan_folder(sim: Path, out: Path, n: int = 8) -> Path:
    """The first ``n`` simulated scans of sequence 03 as a plain folder of KITTI .bin scans."""
    out.mkdir()
    for p in sorted((sim / "sequences" / "03" / "velodyne").glob("*.bin"))[:n]:
        shutil.copy(p, out / p.name)
    return out


@pytest.fixture(scope="module")
def sim(simulated) -> Path:
    return simulated(["01", "03"], 20)  # the data set of test_bad_input and test_extend_multiday


@pytest.mark.parametrize("how", ["coordinates of 1e18", "shifted by 1e6 m"])
def test_a_scan_far_off_is_dropped_and_skipped_as_an_empty_scan(how, sim, tmp_path, run, caplog):
    """Before: 1e18 was an OverflowError traceback in voxel_centroids, a 1e6 m shift an iSAM2
    'indeterminate system' naming no scan. Now every point of the scan is dropped where it is read,
    with a warning naming it, and the empty scan is skipped as any empty scan is."""
    folder = _scan_folder(sim, tmp_path / "scans")
    scan = folder / "000004.bin"
    pts = np.fromfile(scan, np.float32).reshape(-1, 4)
    if how == "coordinates of 1e18":
        pts[:, :3] *= 1e18
    else:
        pts[:, 0] += 1e6
    pts.tofile(scan)
    with caplog.at_level(logging.WARNING):
        code, text = run("odometry", folder, "--out", tmp_path / "odo", "-q")
    assert code == 0 and "Traceback" not in text, text
    said = [r.getMessage() for r in caplog.records if "farther than" in r.getMessage()]
    assert len(said) == 1 and str(scan) in said[0] and f"dropped {len(pts)} of {len(pts)} points" in said[0]
    metrics = json.loads((tmp_path / "odo" / "metrics.json").read_text())
    assert metrics["skipped_frames"] == [4] and metrics["frames"] == 8


def test_far_points_in_a_bag_are_dropped_and_an_off_planet_fix_skipped(tmp_path, caplog):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from slam_movable.io import open_dataset

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types

    def header(stamp: float, frame: str):
        return T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](
            sec=int(stamp), nanosec=round((stamp % 1) * 1e9)), frame_id=frame)

    rng = np.random.default_rng(0)
    path = tmp_path / "run.bag"
    with Writer(path) as w:
        cc = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        gc = w.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=ts)
        for i in range(3):
            xyz = rng.uniform(-20, 20, (POINTS, 3)).astype(np.float32)
            if i == 1:
                xyz[:2] = 5e6
            pf = [T["sensor_msgs/msg/PointField"](name=k, offset=4 * j, datatype=7, count=1)
                  for j, k in enumerate("xyz")]
            msg = T["sensor_msgs/msg/PointCloud2"](
                header=header(100.0 + 0.1 * i, "velodyne"), height=1, width=POINTS, fields=pf,
                is_bigendian=False, point_step=12, row_step=12 * POINTS,
                data=np.frombuffer(xyz.tobytes(), np.uint8), is_dense=True)
            t = round((100.0 + 0.1 * i) * 1e9)
            w.write(cc, t, ts.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
            fix = T["sensor_msgs/msg/NavSatFix"](
                header=header(100.0 + 0.1 * i + 0.01, "gps"),
                status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                latitude=95.0 if i == 2 else 48.0, longitude=11.0, altitude=500.0,
                position_covariance=np.eye(3).reshape(-1) * 4.0, position_covariance_type=2)
            w.write(gc, t + 1, ts.serialize_ros1(fix, "sensor_msgs/msg/NavSatFix"))
    with caplog.at_level(logging.WARNING, logger="slam_movable.io"):
        ds = open_dataset(path)
        try:
            frames = [ds[i] for i in range(3)]
        finally:
            ds.close()
    said = [r.getMessage() for r in caplog.records]
    assert [len(f.points) for f in frames] == [POINTS, POINTS - 2, POINTS]
    assert any("dropped 2 of 40 points farther than 1000 m" in s and "message 1" in s for s in said), said
    assert any("cannot be on this planet" in s and "latitude 95" in s for s in said), said
    assert frames[2].gps is None and frames[0].gps is not None


# ---------------------------------------------------------------------------------------------- case 7
@pytest.mark.parametrize("content", [bytes(range(256)) * 4, b"\x00\x01\x02 not yaml", b"sensor: [1, 2\n"],
                         ids=["binary garbage", "control characters", "broken YAML"])
def test_a_config_that_is_not_yaml_text_is_one_error_naming_the_file(content, tmp_path, run):
    user = tmp_path / "garbage.yaml"
    user.write_bytes(content)
    with pytest.raises(ConfigError, match=r"garbage\.yaml: not"):
        load_config(user)
    data = tmp_path / "data"
    kitti_sequence(data)
    before = snapshot(tmp_path)
    for cmd in (["dump-config", "--config", user],
                ["build-map", data, "-s", "00", "--map", tmp_path / "new.db", "--config", user, "-q"]):
        refused(*run(*cmd), user)
    assert snapshot(tmp_path) == before


def test_a_default_config_file_of_binary_garbage_is_named(tmp_path):
    cdir = tmp_path / "configs"
    shutil.copytree(Path(default_config().sources["sensor"]).parent, cdir)
    (cdir / "viz.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match=r"viz\.yaml: not a YAML config file: not UTF-8"):
        load_config(None, cdir)


def test_the_new_sensor_keys_are_range_checked(tmp_path):
    for text, why in (("sensor:\n  max_point_range_m: -1.0\n",
                       "'sensor.max_point_range_m' = -1.0 must be > 0"),
                      ("sensor:\n  max_point_range_m: 50.0\n", "'sensor.max_range_m' = 120.0 exceeds "
                                                               "'sensor.max_point_range_m' = 50.0"),
                      ("sensor:\n  gps:\n    altitude_m: [100.0, -100.0]\n", "min exceeds its max"),
                      ("sensor:\n  gps:\n    max_map_distance_m: .nan\n", "finite")):
        user = tmp_path / "my.yaml"
        user.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_config(user)
        assert str(user) in str(err.value) and why in str(err.value), str(err.value)


# ---------------------------------------------------------------------------------------------- case 8
@pytest.mark.parametrize(("column", "value", "why"), [(1, 95.0, "latitude 95 deg is outside [-90, 90]"),
                                                      (2, -181.0, "longitude -181 deg is outside"),
                                                      (1, float("nan"), "latitude nan is not a finite"),
                                                      (3, 1.0e6, "altitude 1e+06 m is outside")],
                         ids=["latitude 95", "longitude -181", "NaN", "altitude 1000 km"])
def test_a_gps_fix_off_the_planet_is_refused_where_it_is_read(column, value, why, tmp_path, run):
    data = tmp_path / "data"
    sd = kitti_sequence(data)

    def change(v: np.ndarray) -> np.ndarray:
        v[column] = value
        return v

    edit_line(sd / "gps.txt", 2, change)
    before = snapshot(tmp_path)
    for cmd in (["info", data, "--verify", 2], ["odometry", data, "--out", tmp_path / "odo", "-q"]):
        refused(*run(*cmd), sd / "gps.txt", "line 2", why)
    assert snapshot(tmp_path) == before


def test_a_geodetic_origin_off_the_planet_is_refused(tmp_path, run):
    data = tmp_path / "data"
    sd = kitti_sequence(data)
    (sd / "origin.txt").write_text("95.0 11.0 500.0\n")
    refused(*run("info", data), sd / "origin.txt", "latitude 95 deg is outside [-90, 90]")


def test_an_oxts_fix_off_the_planet_names_its_file(tmp_path):
    from slam_movable.io.kitti_common import read_oxts_rows

    rows = [[48.0, 11.0, 500.0] + [0.0] * 27, [95.0, 11.0, 500.0] + [0.0] * 27]
    files = []
    for i, r in enumerate(rows):
        files.append(tmp_path / f"{i:010d}.txt")
        files[-1].write_text(" ".join(map(str, r)) + "\n")
    with pytest.raises(DataError, match=r"0000000001\.txt: the OXTS fix's latitude 95"):
        read_oxts_rows(files)
    one = tmp_path / "0003.txt"
    one.write_text("".join(" ".join(map(str, r)) + "\n" for r in rows))
    with pytest.raises(DataError, match=r"0003\.txt: line 2: the OXTS fix's latitude 95"):
        read_oxts_rows(one)


def test_localize_refuses_gps_a_degree_from_the_map(tmp_path, run):
    data = tmp_path / "data"
    kitti_sequence(data, gps_shift_deg=1.0)
    m = write_map(tmp_path / "map.db")
    before = snapshot(tmp_path)
    code, text = run("localize", data, "-s", "00", "--map", m, "--out", tmp_path / "run", "--filter",
                     "oracle", "-q")
    refused(code, text, data, m, "the GPS is 111 km from the map", "sensor.gps.max_map_distance_m")
    assert "no fix came" not in text
    assert snapshot(tmp_path) == before and not (tmp_path / "run").exists()


def test_the_gps_check_accepts_gps_near_the_map_and_a_configured_bound(tmp_path):
    from slam_movable.io import open_dataset
    from slam_movable.localization.checks import check_gps_near_map

    cfg = default_config()
    near, far = tmp_path / "near", tmp_path / "far"
    kitti_sequence(near, gps_shift_deg=50.0 / 111_000)  # 50 m north: GPS and map disagree, but may meet
    kitti_sequence(far, gps_shift_deg=1.0)
    map_xy = np.array([[float(i), 0.0] for i in range(4)])
    check_gps_near_map(open_dataset(near), map_xy, cfg, near, "m.db")
    with pytest.raises(DataError, match=r"the GPS is 111 km from the map m\.db"):
        check_gps_near_map(open_dataset(far), map_xy, cfg, far, "m.db")
    wide = cfg.replace("sensor", gps={"max_map_distance_m": 200_000.0})
    check_gps_near_map(open_dataset(far), map_xy, wide, far, "m.db")
    folder = tmp_path / "scans"  # a reader without GPS: nothing to check
    folder.mkdir()
    np.zeros((5, 4), np.float32).tofile(folder / "000000.bin")
    check_gps_near_map(open_dataset(folder), map_xy, cfg, folder, "m.db")


def test_extend_map_refuses_a_sequence_whose_gps_is_far_from_the_map(tmp_path, run):
    data = tmp_path / "data"
    kitti_sequence(data, "00")
    kitti_sequence(data, "01", gps_shift_deg=1.0)
    new = tmp_path / "new.db"
    before = snapshot(tmp_path)
    code, text = run("extend-map", data, "-s", "00,01", "--map", new, "--filter", "oracle", "-q")
    refused(code, text, "sequence 01", "the GPS is 111 km from the map", new)
    assert snapshot(tmp_path) == before and not new.exists()
    m = write_map(tmp_path / "map.db")  # an existing map: every sequence checked against its keyframes
    before = snapshot(tmp_path)
    code, text = run("extend-map", data, "-s", "00,01", "--map", m, "--out", tmp_path / "run", "--filter",
                     "oracle", "-q")
    refused(code, text, "sequence 01", "the GPS is 111 km from the map", m)
    assert snapshot(tmp_path) == before and not (tmp_path / "run").exists()


def test_the_warning_says_fixes_came_when_they_came_far_from_the_map():
    from slam_movable.localization.checks import gps_came, initial_pose_warning

    cfg = default_config()
    said = initial_pose_warning([], 12, cfg, fixes_came=True)
    assert said is not None and "GPS fixes came" in said and "no GPS fix came" not in said
    assert "submap_radius_m" in said
    assert "no GPS fix came" in (initial_pose_warning([], 12, cfg) or "")
    dead = SimpleNamespace(localized=False, skipped=False, online=np.eye(4))  # GPS dead reckoning
    none = SimpleNamespace(localized=False, skipped=False, online=np.full((4, 4), np.nan))
    assert gps_came([none, dead]) and not gps_came([none, none])
