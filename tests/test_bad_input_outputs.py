"""Outputs nobody else can clobber, a full disk, and the small output cases of issue 34 (second tour):
every case through the real entry point ``slam_movable.cli.main``, exit status 2 and one message naming
the path, no traceback, and nothing changed or left behind (no temporary file, journal or lock file).

Concurrency is made deterministic: the other writer is a second process that takes the lock the way the
commands do (:func:`slam_movable.outputs.claiming` + ``check_folder`` / ``check_map``) and says so on its
stdout before the command under test starts; a change "while the command runs" is made from inside the
command (a wrapped step). A full disk is real errors on the real write paths: SQLite's SQLITE_FULL
(``PRAGMA max_page_count`` = the map's current size) and the kernel's ENOSPC (writes of the output
redirected to ``/dev/full``)."""

from __future__ import annotations

import builtins
import io
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import FRAMES, leftovers, refused, session_names, snapshot, write_map

from slam_movable.errors import DiskFullError, InUseError, OutputError
from slam_movable.mapping.store import MapStore, PriorRecord
from slam_movable.outputs import atomic_folder, check_folder, claiming, lock_path
from slam_movable.types import make_pose

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(simulated) -> Path:
    return simulated(["01", "03"], FRAMES)


@pytest.fixture(scope="module")
def sim_map(data, tmp_path_factory) -> Path:
    """The GT-Map of sequence 03 (keyframes every 0.3 m: the simulated car starts slowly), by build-map."""
    from slam_movable.cli import main

    base = tmp_path_factory.mktemp("outmap")
    (base / "slow.yaml").write_text("mapping:\n  keyframe_distance_m: 0.3\n")
    path = base / "map03.db"
    assert main(["build-map", str(data), "-s", "03", "--map", str(path), "--filter", "oracle", "-q",
                 "--config", str(base / "slow.yaml")]) == 0
    return path


# a second process holding an output the way a command does, until its stdin closes
HOLDER = """
import sys
from pathlib import Path
from slam_movable.outputs import check_folder, check_map, claiming
kind, path = sys.argv[1], Path(sys.argv[2])
with claiming("slam-movable " + sys.argv[3]):
    check_folder(path, "--out") if kind == "folder" else check_map(path, "--map")
    print("held", flush=True)
    sys.stdin.read()
"""


@contextmanager
def held_by_another_process(kind: str, path: Path, command: str) -> Iterator[int]:
    """``with held_by_another_process("folder" | "map", path, "localize") as pid``: ``path`` claimed by a
    second process for the block."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, kind, str(path), command], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == b"held"
        yield proc.pid
    finally:
        assert proc.stdin is not None
        proc.stdin.close()
        assert proc.wait(timeout=30) == 0


def no_lock_files(root: Path) -> bool:
    return not [p for p in Path(root).rglob(".*.lock")]


def localize_args(data: Path, map_path: Path, out: Path) -> list:
    return ["localize", data, "-s", "01", "--map", map_path, "--out", out, "--filter", "oracle", "-q"]


@pytest.fixture
def map_copy(sim_map, tmp_path) -> Path:
    m = tmp_path / "map.db"
    shutil.copy(sim_map, m)
    return m


# ---------------------------------------------------------------------------------------------- a full disk
@pytest.fixture
def full_disk(monkeypatch):
    """``full_disk(root)``: from now on every file opened for writing under ``root`` is created, and its
    bytes go to ``/dev/full`` (the kernel's ENOSPC on write / close), as on a disk that filled up."""
    real_open = builtins.open

    def install(root: Path, suffix: str = "") -> None:
        root = Path(root).absolute()

        def open_(file, mode="r", *args, **kwargs):
            writes = isinstance(file, str | os.PathLike) and any(c in mode for c in "wax+")
            if writes and Path(file).absolute().is_relative_to(root) and str(file).endswith(suffix):
                real_open(file, mode, *args, **kwargs).close()  # the (empty) file appears, as it would
                return real_open("/dev/full", mode.replace("x", "w"), *args, **kwargs)
            return real_open(file, mode, *args, **kwargs)

        monkeypatch.setattr(builtins, "open", open_)
        monkeypatch.setattr(io, "open", open_)

    return install


@pytest.fixture
def full_maps(monkeypatch):
    """``full_maps()``: every map file opened from now on cannot grow: SQLite's ``max_page_count`` set to
    its size (a new map: the size of its empty schema), so the next session fails with SQLITE_FULL."""

    def install() -> None:
        for name in ("_check", "_create"):
            real = getattr(MapStore, name)

            def limited(self, real=real):
                real(self)
                pages = self._con.execute("PRAGMA page_count").fetchone()[0]
                self._con.execute(f"PRAGMA max_page_count = {pages}")

            monkeypatch.setattr(MapStore, name, limited)

    return install


def big_map(path: Path, sessions: dict[str, float], points: int = 3000) -> Path:
    """Like ``write_map``, with clouds of ``points`` random points (a session that fills pages)."""
    rng = np.random.default_rng(2)
    with MapStore(path, create=True) as store:
        for name, y in sessions.items():
            with store.session_writer(name, pose_source="dgps") as w:
                for i in range(4):
                    p = make_pose(np.eye(3), np.array([float(i), y, 1.7]))
                    w.add_keyframe(i, 0.1 * i, p, {"edge": rng.normal(size=(points, 3)).astype(np.float32)},
                                   dgps=p)
                    w.add_factor(PriorRecord(p, np.full(6, 0.01)), i)
    return path


def test_disk_full_building_a_map_is_one_clear_error(data, map_copy, tmp_path, run, full_maps):
    before = snapshot(tmp_path)
    full_maps()
    code, text = run("build-map", data, "-s", "01", "--map", map_copy, "--filter", "oracle", "-q")
    refused(code, text, map_copy, "no space left on the device", "session 'seq01' was not written")
    assert "cannot rollback" not in text
    assert snapshot(tmp_path) == before and not leftovers(tmp_path)  # no journal, no lock file
    new = tmp_path / "new.db"
    code, text = run("build-map", data, "-s", "03", "--map", new, "--filter", "oracle", "-q")
    refused(code, text, new, "no space left on the device")
    assert snapshot(tmp_path) == before  # the new map file is not left half made
    with MapStore(map_copy) as store:
        assert [s.name for s in store.sessions()] == ["seq03"]
        assert store._con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_disk_full_merging_maps_leaves_nothing(tmp_path, run, full_maps):
    a = big_map(tmp_path / "a.db", {"d1": 0.0})
    b = big_map(tmp_path / "b.db", {"d2": 5.0})
    before = snapshot(tmp_path)
    out = tmp_path / "c.db"
    full_maps()
    code, text = run("merge-maps", a, b, "--out", out)
    refused(code, text, out, "no space left on the device", "the merged map was not written")
    assert "cannot rollback" not in text
    assert snapshot(tmp_path) == before and not leftovers(tmp_path)


def test_disk_full_exporting_names_the_output(tmp_path, run, full_disk):
    map_path = write_map(tmp_path / "map.db", {"d1": 0.0, "d2": 5.0})
    before = snapshot(tmp_path)
    out, cloud = tmp_path / "exp", tmp_path / "abs.ply"
    full_disk(tmp_path, suffix=".ply")  # the trajectories fit, the cloud does not
    code, text = run("export", map_path, "--out", out, "--cloud", cloud)
    refused(code, text, cloud, "no space left on the device")
    assert snapshot(tmp_path) == before and not out.exists() and not leftovers(tmp_path)
    code, text = run("export", map_path, "--out", out, "--cloud", "map.ply")
    refused(code, text, out, "no space left on the device", "map.ply")
    full_disk(tmp_path)
    code, text = run("export", map_path, "--out", out)
    refused(code, text, out, "no space left on the device")
    assert snapshot(tmp_path) == before and not out.exists() and not leftovers(tmp_path)


def test_disk_full_writing_a_run_folder(data, sim_map, tmp_path, run, full_disk):
    out = tmp_path / "deep" / "run"
    full_disk(tmp_path)
    code, text = run(*localize_args(data, sim_map, out))
    refused(code, text, out, "no space left on the device")
    assert list(tmp_path.iterdir()) == []  # no run folder, no temporary one, no lock, no parent folder


def test_a_writer_on_a_full_disk_removes_its_half_file(tmp_path, full_disk):
    from slam_movable.io.writers import write_ply, write_tum
    from slam_movable.types import Trajectory

    full_disk(tmp_path)
    with pytest.raises(DiskFullError, match=r"t\.tum: no space left on the device"):
        write_tum(tmp_path / "t.tum", Trajectory.from_list([0.0, 0.1], [np.eye(4), np.eye(4)]))
    with pytest.raises(DiskFullError, match=r"c\.ply: no space left on the device"):
        write_ply(tmp_path / "c.ply", np.zeros((10, 3), dtype=np.float32))
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------- run folders
def test_a_folder_created_at_out_while_localize_runs_is_kept(data, sim_map, tmp_path, run, monkeypatch):
    from slam_movable.eval import run_folder

    out = tmp_path / "run"
    real = run_folder._write_run

    def meanwhile(*args, **kwargs):  # the user makes the folder while the run is writing its own
        out.mkdir()
        (out / "notes.txt").write_text("mine\n")
        return real(*args, **kwargs)

    monkeypatch.setattr(run_folder, "_write_run", meanwhile)
    code, text = run(*localize_args(data, sim_map, out))
    refused(code, text, out, "a folder was created there", "not replaced")
    assert snapshot(out) == {"notes.txt": b"mine\n"}
    side = out.with_name(f"run.new-{os.getpid()}")
    assert f"The new output is in {side}" in text
    assert (side / "trajectory_final.tum").is_file() and (side / "metrics.json").is_file()  # not lost
    assert not leftovers(tmp_path) and no_lock_files(tmp_path)


def test_a_second_localize_into_the_same_out_fails_at_start(data, sim_map, tmp_path, run):
    out = tmp_path / "run"
    with held_by_another_process("folder", out, "localize") as pid:
        assert lock_path(out).is_file()
        code, text = run(*localize_args(data, sim_map, out), "--overwrite")
        refused(code, text, out, "--out is being written by another process",
                f"pid {pid}: slam-movable localize", "choose another --out")
        assert "frames" not in text  # refused before any work
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # the holder's claim is gone with it
    with claiming():
        check_folder(out, "--out")  # free again


def test_output_claims_replace_only_what_was_there(tmp_path):
    """The rule of the final rename, each way the path can change under a claim."""
    out = tmp_path / "out"
    side = out.with_name(f"out.new-{os.getpid()}")
    changes = {"notes.txt was added to it": lambda: (out / "notes.txt").write_text("x"),
               # a new folder (the file system may give it the old inode number: then its file is seen)
               "replaced by another folder|theirs.txt was added": lambda: (
                   out.rmdir(), out.mkdir(), (out / "theirs.txt").write_text("x")),
               "a folder was created there": lambda: out.mkdir()}
    for why, change in changes.items():
        if why != "a folder was created there":
            out.mkdir()  # empty at the claim: used as it is
        with claiming():
            check_folder(out, "--out")
            with pytest.raises(OutputError, match=why), atomic_folder(out) as tmp:
                (tmp / "result.txt").write_text("new")
                change()
        assert (side / "result.txt").read_text() == "new" and not leftovers(tmp_path)
        shutil.rmtree(side)
        shutil.rmtree(out)
    out.mkdir()
    (out / "old.txt").write_text("old")
    with claiming():  # --overwrite: the folder as it was at the claim is replaced, whole
        check_folder(out, "--out", overwrite=True)
        with atomic_folder(out) as tmp:
            (tmp / "result.txt").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and snapshot(out) == {"result.txt": b"new"}


# ---------------------------------------------------------------------------------------------- maps
def test_a_map_being_written_is_locked(data, map_copy, tmp_path, run):
    before = snapshot(tmp_path)
    with held_by_another_process("map", map_copy, "build-map") as pid:
        for args in (["extend-map", data, "-s", "03,01", "--map", map_copy, "--filter", "oracle", "-n",
                      FRAMES, "-q", "--out", tmp_path / "run"],
                     ["build-map", data, "-s", "01", "--map", map_copy, "--filter", "oracle", "-q"]):
            code, text = run(*args)
            refused(code, text, map_copy, "the map is being written by another process",
                    f"pid {pid}: slam-movable build-map")
        with MapStore(map_copy) as store, pytest.raises(InUseError, match=f"pid {pid}"), \
                store.session_writer("day2"):
            pass
        assert session_names(map_copy) == ["seq03"]
    assert snapshot(tmp_path) == before and not leftovers(tmp_path)  # the holder's lock gone with it
    with MapStore(map_copy) as store, store.session_writer("day2") as w:  # free again
        w.add_keyframe(0, 0.0, np.eye(4), {})
    assert session_names(map_copy) == ["seq03", "day2"] and no_lock_files(tmp_path)


def test_map_folders_are_created_like_run_folders(data, tmp_path, run):
    m = tmp_path / "new" / "maps" / "map03.db"
    code, text = run("build-map", data, "-s", "03", "--map", m, "--filter", "oracle", "-q")
    assert code == 0, text
    assert session_names(m) == ["seq03"] and no_lock_files(tmp_path)
    c = tmp_path / "merged" / "deeper" / "c.db"
    other = write_map(tmp_path / "other.db", {"d1": 20.0})
    code, text = run("merge-maps", m, other, "--out", c)
    assert code == 0, text
    assert session_names(c) == ["seq03", "d1"]
    before = snapshot(tmp_path)
    bad = tmp_path / "a" / "b" / "map.db"  # a failed command takes its new folders away again
    code, text = run("extend-map", tmp_path / "nodata", "-s", "01,03", "--map", bad, "-q")
    refused(code, text, "nodata")
    assert snapshot(tmp_path) == before and not (tmp_path / "a").exists() and no_lock_files(tmp_path)


# ---------------------------------------------------------------------------------------------- small ones
def test_a_sequence_given_twice_is_refused_before_any_work(data, map_copy, tmp_path, run):
    before = snapshot(tmp_path)
    code, text = run("extend-map", data, "-s", "03,03", "--map", map_copy, "--filter", "oracle", "-q")
    refused(code, text, "--sequences 03,03", "'03' is given twice")
    code, text = run("extend-map", data, "-s", "01,03,01", "--map", tmp_path / "new.db", "-q")
    refused(code, text, "'01' is given twice")
    code, text = run("build-map", data, "--sequences", "01,01", "--map-dir", tmp_path / "maps", "-q")
    refused(code, text, "'01' is given twice")
    assert snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["map.db"]


@pytest.mark.parametrize("voxel", ["-1", "nan", "inf", "-0.5"])
def test_export_voxel_is_range_checked(voxel, tmp_path, run):
    map_path = write_map(tmp_path / "map.db", {"d1": 0.0})
    before = snapshot(tmp_path)
    code, text = run("export", map_path, "--out", tmp_path / "exp", "--cloud", "map.ply", "--voxel", voxel)
    refused(code, text, "--voxel", f"= {float(voxel):g} must be")
    assert ("finite" in text) == (voxel in ("nan", "inf"))
    assert snapshot(tmp_path) == before and not (tmp_path / "exp").exists()


def test_export_voxel_zero_keeps_every_point(tmp_path, run):
    from slam_movable.io import read_ply

    map_path = write_map(tmp_path / "map.db", {"d1": 0.0})
    code, text = run("export", map_path, "--out", tmp_path / "exp", "--cloud", "map.ply", "--voxel", "0")
    assert code == 0, text
    assert len(read_ply(tmp_path / "exp" / "map.ply")["x"]) == 4 * 60
