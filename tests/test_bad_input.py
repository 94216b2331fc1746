"""Bad input and bad output paths, as a new user meets them: every case exits with status 2 and one
message naming the input, no traceback, and changes nothing (outputs checked before any work; maps,
files and folders left as they were; no temporary file left behind). Through the real entry point
``slam_movable.cli.main``, on map files written here and on the small simulated data set."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from slam_movable.errors import MapStoreError
from slam_movable.eval.rows import match_rows
from slam_movable.mapping.store import MapStore, PriorRecord
from slam_movable.types import GpsFix, make_pose

FRAMES = 20  # the session fixture's data set of test_extend_multiday: simulated once per session


# ---------------------------------------------------------------------------------------------- helpers
def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too) with its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def leftovers(root: Path) -> list[str]:
    return [p.name for p in Path(root).rglob(".*") if any(t in p.name for t in (".tmp-", ".old-", "merging"))]


def refused(code: int, text: str, *names: object) -> None:
    assert code == 2, text
    assert "Traceback" not in text, text
    for n in names:
        assert str(n) in text, (n, text)


def strict_json(path: Path):
    def bad(c: str):
        raise AssertionError(f"{path}: bare {c} in JSON")

    return json.loads(Path(path).read_text(), parse_constant=bad)


def write_map(path: Path, sessions: dict[str, float]) -> Path:
    """A small map: one session per name, 4 keyframes on a line at y (with DGPS and clouds)."""
    rng = np.random.default_rng(1)
    with MapStore(path, create=True) as store:
        for name, y in sessions.items():
            with store.session_writer(name, pose_source="dgps") as w:
                for i in range(4):
                    p = make_pose(np.eye(3), np.array([float(i), y, 1.7]))
                    w.add_keyframe(i, 0.1 * i, p, {"edge": rng.normal(size=(30, 3)).astype(np.float32),
                                                   "surface": rng.normal(size=(30, 3)).astype(np.float32)},
                                   dgps=p)
                    w.add_factor(PriorRecord(p, np.full(6, 0.01)), i)
    return path


def session_names(path: Path) -> list[str]:
    with MapStore(path) as store:
        return [s.name for s in store.sessions()]


@pytest.fixture(scope="module")
def data(simulated):
    return simulated(["01", "03"], FRAMES)


@pytest.fixture(scope="module")
def sim_map(data, tmp_path_factory, slow_start_cfg) -> Path:
    from slam_movable.io import open_dataset
    from slam_movable.loops.mapping import build_map

    path = tmp_path_factory.mktemp("badmap") / "map03.db"
    with MapStore(path, create=True) as store:
        build_map(open_dataset(data, sequence="03"), store, slow_start_cfg, "oracle", "seq03",
                  show_progress=False)
    return path


# ---------------------------------------------------------------------------------------------- outputs
BAD_OUTPUTS = {
    # command line (OUT = the bad output, MAP = a good map file, NODATA = no such dataset), what OUT is
    "localize --out file": ("localize NODATA -s 01 --map NOMAP --out OUT", "file"),
    "localize --out non-empty folder": ("localize NODATA -s 01 --map NOMAP --out OUT", "full"),
    "export --out file": ("export MAP --out OUT", "file"),
    "export --cloud folder": ("export MAP --out NEW --cloud OUT", "dir"),
    "graph-info --json folder": ("graph-info MAP --json OUT", "dir"),
    "graph-info --json existing": ("graph-info MAP --json OUT", "file"),
    "graph-info --g2o folder": ("graph-info MAP --g2o OUT", "dir"),
    "extend-map --out file": ("extend-map NODATA -s 01,03 --map MAP --out OUT", "file"),
    "extend-map --map folder": ("extend-map NODATA -s 01,03 --map OUT", "dir"),
    "build-map --map folder": ("build-map NODATA -s 01 --map OUT", "dir"),
    "build-map --map 0 bytes": ("build-map NODATA -s 01 --map OUT", "empty"),
    "merge-maps --out folder": ("merge-maps MAP NOMAP --out OUT", "dir"),
    "merge-maps --out existing": ("merge-maps MAP NOMAP --out OUT", "file"),
    "segment --out file": ("segment NODATA --out OUT --mode none", "file"),
    "eval-seg --json folder": ("eval-seg NODATA --json OUT", "dir"),
    "train --out folder": ("train --data NODATA --view fv --out OUT", "dir"),
    "train --out existing": ("train --data NODATA --view fv --out OUT", "file"),
    "simulate --out file": ("simulate --out OUT -n 2", "file"),
    "simulate --out non-empty folder": ("simulate --out OUT -n 2", "full"),
    "experiment table1 --out file": ("experiment table1 NODATA --out OUT", "file"),
    "experiment map-extension --out file": ("experiment map-extension NODATA --out OUT", "file"),
    "demo --out file": ("demo --out OUT", "file"),
}


@pytest.mark.parametrize("case", list(BAD_OUTPUTS))
def test_bad_output_path_fails_before_any_work(case, tmp_path, run):
    line, what = BAD_OUTPUTS[case]
    map_path = write_map(tmp_path / "map.db", {"d1": 0.0})
    out = tmp_path / "out"
    if what == "file":
        out.write_text("keep me\n")
    elif what == "empty":
        out.write_bytes(b"")
    else:
        out.mkdir()
        if what == "full":
            (out / "old.txt").write_text("keep me\n")
    before = snapshot(tmp_path)
    subs = {"OUT": out, "MAP": map_path, "NOMAP": tmp_path / "nomap.db", "NODATA": tmp_path / "nodata",
            "NEW": tmp_path / "new"}
    args = [str(subs.get(a, a)) for a in line.split()]
    code, text = run(*args)
    # the output is named, not the missing data or map: it was checked first
    refused(code, text, out)
    assert "nodata" not in text and "nomap" not in text, text
    assert snapshot(tmp_path) == before and not leftovers(tmp_path)
    assert not (tmp_path / "new").exists()


def test_existing_output_names_overwrite(tmp_path, run):
    map_path = write_map(tmp_path / "map.db", {"d1": 0.0})
    (tmp_path / "g.json").write_text("{}")
    code, text = run("graph-info", map_path, "--json", tmp_path / "g.json")
    refused(code, text, tmp_path / "g.json", "--json", "--overwrite")
    code, text = run("graph-info", map_path, "--json", tmp_path / "g.json", "--overwrite")
    assert code == 0, text
    assert strict_json(tmp_path / "g.json")["keyframes"] == 4
    code, text = run("graph-info", map_path, "--g2o", tmp_path / "g.g2o")
    assert code == 0 and (tmp_path / "g.g2o.keys.csv").is_file(), text
    refused(*run("graph-info", map_path, "--g2o", tmp_path / "g.g2o"), tmp_path / "g.g2o", "--overwrite")
    assert not leftovers(tmp_path)


def test_export_replaces_only_with_overwrite(tmp_path, run):
    map_path = write_map(tmp_path / "map.db", {"d1": 0.0, "d2": 5.0})
    out = tmp_path / "exp"
    code, text = run("export", map_path, "--out", out, "--cloud", "map.ply")
    assert code == 0, text
    assert sorted(p.name for p in out.iterdir()) == ["d1.tum", "d1_dgps.tum", "d2.tum", "d2_dgps.tum",
                                                      "map.ply"]
    (out / "stale.txt").write_text("x")
    before = snapshot(tmp_path)
    refused(*run("export", map_path, "--out", out), out, "--overwrite")
    assert snapshot(tmp_path) == before
    code, text = run("export", map_path, "--out", out, "--session", "d1", "--overwrite")
    assert code == 0, text
    assert sorted(p.name for p in out.iterdir()) == ["d1.tum", "d1_dgps.tum"]  # replaced whole
    cloud = tmp_path / "abs.ply"
    assert run("export", map_path, "--out", tmp_path / "exp2", "--cloud", cloud)[0] == 0
    assert cloud.stat().st_size > 0 and not (tmp_path / "exp2" / "abs.ply").exists()
    refused(*run("export", map_path, "--out", tmp_path / "exp3", "--cloud", cloud), cloud, "--cloud")
    assert not (tmp_path / "exp3").exists() and not leftovers(tmp_path)


def test_a_failed_export_leaves_no_half_folder(tmp_path, run):
    map_path = write_map(tmp_path / "map.db", {"d1": 0.0})
    code, text = run("export", map_path, "--out", tmp_path / "exp", "--session", "nope")
    refused(code, text, "nope")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.db"]


# ---------------------------------------------------------------------------------------------- maps
def test_zero_byte_map_is_empty_not_missing(tmp_path, run):
    z = tmp_path / "z.db"
    z.write_bytes(b"")
    with pytest.raises(MapStoreError, match="empty or not a map file"):
        MapStore(z)
    with pytest.raises(MapStoreError, match="empty or not a map file"):
        MapStore(z, create=True)  # never quietly turned into a new map
    for cmd in (["graph-info", z], ["export", z, "--out", tmp_path / "e"], ["localize", tmp_path, "--map", z,
                                                                          "--out", tmp_path / "r"]):
        code, text = run(*cmd)
        refused(code, text, z, "empty or not a map file")
        assert "not found" not in text
    assert z.stat().st_size == 0 and sorted(p.name for p in tmp_path.iterdir()) == ["z.db"]


def test_build_map_replaces_a_zero_byte_map_only_with_overwrite(data, tmp_path, run):
    z = tmp_path / "z.db"
    z.write_bytes(b"")
    refused(*run("build-map", data, "-s", "03", "--map", z, "--filter", "oracle", "-q"), z, "--overwrite",
            "empty or not a map file")
    assert z.stat().st_size == 0
    code, text = run("build-map", data, "-s", "03", "--map", z, "--filter", "oracle", "-q", "--overwrite")
    assert code == 0, text
    assert session_names(z) == ["seq03"]
    # a map file is extended, never replaced, --overwrite or not
    code, text = run("build-map", data, "-s", "01", "--map", z, "--filter", "oracle", "-q", "--overwrite")
    assert code == 0, text
    assert session_names(z) == ["seq03", "seq01"] and not leftovers(tmp_path)


def test_extend_map_out_is_a_file_fails_before_the_map_changes(data, sim_map, tmp_path, run):
    m = tmp_path / "map.db"
    shutil.copy(sim_map, m)
    bad = tmp_path / "run"
    bad.write_text("a file\n")
    before = snapshot(tmp_path)
    code, text = run("extend-map", data, "-s", "03,01", "--map", m, "--out", bad, "--filter", "oracle",
                     "-n", FRAMES, "-q")
    refused(code, text, bad, "--out")
    assert snapshot(tmp_path) == before and session_names(m) == ["seq03"]


def test_single_sequence_extend_map_has_nothing_to_extend(data, sim_map, tmp_path, run):
    new = tmp_path / "new.db"
    refused(*run("extend-map", data, "-s", "03", "--map", new, "--filter", "oracle", "-q"), new,
            "nothing to extend")
    assert not new.exists()
    m = tmp_path / "map.db"
    shutil.copy(sim_map, m)
    before = m.read_bytes()
    refused(*run("extend-map", data, "-s", "03", "--map", m, "--filter", "oracle", "-q"), m,
            "nothing to extend", "seq03")
    assert m.read_bytes() == before
    assert "nan" not in run("extend-map", data, "-s", "03", "--map", m, "-q")[1].lower()


def test_merge_refuses_a_map_with_itself(tmp_path, run):
    a = write_map(tmp_path / "a.db", {"d1": 0.0, "d2": 5.0})
    link = tmp_path / "link.db"
    link.symlink_to(a)
    hard = tmp_path / "hard.db"
    os.link(a, hard)
    copy = tmp_path / "copy.db"
    shutil.copy(a, copy)
    grown = tmp_path / "grown.db"  # a copy with one more session: still holds A's sessions
    shutil.copy(a, grown)
    with MapStore(grown) as store, store.session_writer("d3") as w:
        w.add_keyframe(0, 0.0, make_pose(np.eye(3), np.array([0.0, 9.0, 1.7])), {})
    before = snapshot(tmp_path)
    for b, why in ((a, "same file"), (link, "same file"), (hard, "same file"), (copy, "same keyframes"),
                   (grown, "same keyframes")):
        code, text = run("merge-maps", a, b, "--out", tmp_path / "c.db")
        refused(code, text, b, why)
        assert snapshot(tmp_path) == before and not (tmp_path / "c.db").exists() and not leftovers(tmp_path)
    other = write_map(tmp_path / "other.db", {"d1": 20.0})  # same name, other keyframes: merged
    code, text = run("merge-maps", a, other, "--out", tmp_path / "c.db")
    assert code == 0, text
    assert session_names(tmp_path / "c.db") == ["d1", "d2", "d1@other"]


# ---------------------------------------------------------------------------------------------- localize
class GpsOff:
    """The first ``n`` frames of a sequence with every GPS fix 50 m east of the truth (GPS and map never
    agree)."""

    def __init__(self, ds, n: int):
        self.ds, self.n, self.kind, self.path, self.origin = ds, n, ds.kind, ds.path, ds.origin

    def __len__(self) -> int:
        return min(self.n, len(self.ds))

    def __getitem__(self, i: int):
        f = self.ds[i]
        if f.gps is not None:
            enu = self.origin.to_enu(f.gps.lat, f.gps.lon, f.gps.alt) + np.array([50.0, 0.0, 0.0])
            lat, lon, alt = self.origin.to_geodetic(enu)
            f = dataclasses.replace(f, gps=GpsFix(f.gps.stamp, float(lat), float(lon), float(alt),
                                                  f.gps.covariance))
        return f

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def info(self):
        return self.ds.info()


def test_gps_never_agreeing_with_the_map_is_warned_once_and_recorded(data, sim_map, tmp_path, caplog,
                                                                     slow_start_cfg):
    from slam_movable.eval.run_folder import write_run
    from slam_movable.io import open_dataset
    from slam_movable.loops.localization import localize
    from slam_movable.mapping.prior_map import PriorMap

    cfg = slow_start_cfg
    with MapStore(sim_map) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    res = localize(GpsOff(open_dataset(data, sequence="01"), 6), prior, cfg, "oracle", show_progress=False)
    attempts = [m for m in match_rows(res.attempts) if m["kind"] == "initial"]
    assert len(attempts) >= 2 and not any(m["fitness_ok"] for m in attempts)
    with caplog.at_level(logging.WARNING):
        m = write_run(tmp_path / "run", res, cfg, prior, {"run": "gps off"})
    said = [r.getMessage() for r in caplog.records if "never agreed" in r.getMessage()]
    assert len(said) == 1 and f"all {len(attempts)} initial-pose attempts" in said[0]
    assert m["warnings"] == strict_json(tmp_path / "run" / "metrics.json")["warnings"]
    assert len(m["warnings"]) == 1 and "never agreed" in m["warnings"][0]


def test_localize_replaces_a_run_folder_only_with_overwrite(data, sim_map, tmp_path, run):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("x")
    args = ["localize", data, "-s", "01", "--map", sim_map, "--out", out, "--filter", "oracle", "-q"]
    refused(*run(*args), out, "--out", "--overwrite")
    assert (out / "old.txt").is_file()
    code, text = run(*args, "--overwrite")
    assert code == 0, text
    assert not (out / "old.txt").exists() and (out / "trajectory_final.tum").is_file()
    m = strict_json(out / "metrics.json")
    assert m["warnings"] == [] and m["frames"] == FRAMES and not leftovers(tmp_path)


# ---------------------------------------------------------------------------------------------- info
def _scans(folder: Path, n: int = 3, points: int = 40) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        p = folder / f"{i:06d}.bin"
        (rng.normal(size=(points, 4)) * 5).astype(np.float32).tofile(p)
        out.append(p)
    return out


def test_info_reports_truncated_and_empty_scans(tmp_path, run):
    _scans(tmp_path)
    (tmp_path / "000003.bin").write_bytes(b"\0" * 1000)
    (tmp_path / "000004.bin").write_bytes(b"")
    before = snapshot(tmp_path)
    code, text = run("info", tmp_path)
    refused(code, text, tmp_path / "000003.bin", tmp_path / "000004.bin", "1000 bytes", "0 bytes",
            "2 bad scans")
    assert "40 .. 40 per scan (file sizes of the 3 good scans of 5)" in text
    assert snapshot(tmp_path) == before


def test_info_wording_and_verify(tmp_path, run):
    _scans(tmp_path)
    code, text = run("info", tmp_path, "--verify", 2)
    assert code == 0, text
    assert "point range over" not in text
    assert "(file sizes of all 3 scans)" in text and "2 of 2 frames read in full" in text
    for line in text.splitlines():
        if ":" in line and not line.startswith(" "):
            _, _, value = line.partition(":")
            assert value.startswith(" "), line  # never "key:value"


def test_info_verify_reports_a_scan_its_size_cannot_tell(tmp_path, run):
    from slam_movable.io.writers import write_pcd

    for i in range(3):
        write_pcd(tmp_path / f"{i:06d}.pcd", np.random.default_rng(i).normal(size=(30, 4)).astype(np.float32))
    (tmp_path / "000001.pcd").write_text("not a pcd\n")
    code, text = run("info", tmp_path, "--verify", 3)
    refused(code, text, tmp_path / "000001.pcd")


# ---------------------------------------------------------------------------------------------- warnings
def test_pcd_without_reflectivity_warns_once_per_folder(tmp_path, caplog):
    from slam_movable.io.folder import ScanFolder
    from slam_movable.io.writers import write_pcd

    for i in range(3):
        write_pcd(tmp_path / f"{i:06d}.pcd", np.random.default_rng(i).normal(size=(30, 3)))
    with caplog.at_level(logging.WARNING):
        frames = list(ScanFolder(tmp_path))
    said = [r.getMessage() for r in caplog.records if "reflectivity" in r.getMessage()]
    assert len(said) == 1 and str(tmp_path / "000000.pcd") in said[0] and "set to 0" in said[0]
    assert all(np.all(f.points[:, 3] == 0) for f in frames)


def test_nan_reflectivity_is_not_called_nan_coordinates(tmp_path, caplog):
    from slam_movable.io.folder import ScanFolder

    pts = np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32)
    pts[:3, 3] = np.nan
    pts.tofile(tmp_path / "000000.bin")
    pts2 = pts.copy()
    pts2[:3, 3] = 0.5
    pts2[5, 0] = np.inf
    pts2.tofile(tmp_path / "000001.bin")
    ds = ScanFolder(tmp_path)
    with caplog.at_level(logging.WARNING):
        f0 = ds[0]
    said = [r.getMessage() for r in caplog.records]
    assert len(f0) == 20 and np.all(f0.points[:3, 3] == 0) and np.all(np.isfinite(f0.points))
    assert len(said) == 1 and "3 of 20 points had a NaN/inf reflectivity" in said[0]
    assert "coordinates finite" in said[0] and "(frame 0)" in said[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        f1 = ds[1]
    said = [r.getMessage() for r in caplog.records]
    assert len(f1) == 19 and len(said) == 1 and "dropped 1 of 20 points with NaN/inf coordinates" in said[0]


def test_skip_warning_names_the_frame_once(caplog):
    from slam_movable.loops.frontend import warn_empty
    from slam_movable.types import Frame

    with caplog.at_level(logging.WARNING):
        warn_empty(Frame(7, 0.7, np.zeros((0, 4)), source="/d/000007.bin (frame 7)"))
        warn_empty(Frame(8, 0.8, np.zeros((0, 4)), source="bag.db3"))
    a, b = (r.getMessage() for r in caplog.records)
    assert a.count("frame 7") == 1 and a.startswith("/d/000007.bin (frame 7): no points left")
    assert b.startswith("bag.db3 frame 8: no points left")


def test_map_fitness_of_too_few_keyframes_is_none_not_nan(tmp_path):
    from slam_movable.eval.extension import map_fitness
    from slam_movable.jsonio import dumps

    path = tmp_path / "m.db"
    with MapStore(path, create=True) as store, store.session_writer("d1", pose_source="extension") as w:
        for i in range(2):
            p = make_pose(np.eye(3), np.array([float(i), 0.0, 1.7]))
            w.add_keyframe(i, 0.1 * i, p, {}, dgps=p)
    with MapStore(path) as store:
        fit = map_fitness(store)
    assert fit["fitness"] is None and "NaN" not in dumps(fit)


def test_info_checks_every_scan_of_a_kitti_sequence(tmp_path, run):
    seq = tmp_path / "sequences" / "00"
    _scans(seq / "velodyne")
    (seq / "velodyne" / "000003.bin").write_bytes(b"\0" * 20)
    (seq / "times.txt").write_text("0\n0.1\n0.2\n0.3\n")
    code, text = run("info", tmp_path)
    refused(code, text, seq / "velodyne" / "000003.bin", "20 bytes", "1 bad scan")
    assert "kitti-odometry" in text and "(file sizes of the 3 good scans of 4)" in text
