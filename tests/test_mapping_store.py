"""Map store: round trip, R*Tree submap queries, one transaction per session, version/corruption errors,
a writer killed with SIGKILL mid-session leaves the earlier sessions readable."""

from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from slam_movable.errors import MapStoreError
from slam_movable.mapping.store import MapStore, OdometryRecord, decode_cloud, encode_cloud
from slam_movable.types import make_pose


def add_session(store: MapStore, name: str, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    edges = []
    with store.session_writer(name, day="d1", sensor="HDL-64E", pose_source="dgps") as w:
        for i in range(n):
            e = rng.normal(size=(50 + i, 3)).astype(np.float32)
            edges.append(e)
            pose = make_pose(t=[2.0 * i, 0.0, 0.0])
            w.add_keyframe(i, 0.1 * i, pose, {"edge": e, "surface": rng.normal(size=(30, 3))}, dgps=pose)
            if i:
                w.add_factor(OdometryRecord(np.eye(4), np.diag(np.full(6, 1e-4))), i - 1, i)
    return edges


def test_round_trip_and_rtree(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, create=True) as store:
        edges = add_session(store, "day1", 10)
    with MapStore(path) as store:
        (s,) = store.sessions()
        assert (s.name, s.letter, s.keyframes, s.pose_source) == ("day1", "a", 10, "dgps")
        near = store.keyframes_near(6.5, 0.0, 3.0)
        assert [k.idx for k in near] == [3, 4, 2]  # x = 6, 8, 4 within 3 m, nearest first
        clouds = store.clouds([near[0].id], ("edge",))
        np.testing.assert_array_equal(clouds[near[0].id]["edge"], edges[3])
        assert "surface" not in clouds[near[0].id]
        kf = store.keyframes(s.id)[5]
        np.testing.assert_allclose(kf.pose[:3, 3], [10.0, 0, 0])
        np.testing.assert_allclose(kf.dgps, kf.pose)
        assert len(store.factors(s.id)) == 9


def test_replace_poses_moves_keyframes_and_their_rtree_entries(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, create=True) as store:
        add_session(store, "day1", 5)
        kfs = store.keyframes()
        store.replace_poses({kfs[1].id: make_pose(t=[100.0, 50.0, 1.0])})
    with MapStore(path) as store:
        moved = {k.idx: k for k in store.keyframes()}
        np.testing.assert_allclose(moved[1].pose[:3, 3], [100.0, 50.0, 1.0])
        np.testing.assert_allclose(moved[2].pose[:3, 3], [4.0, 0.0, 0.0])  # the others as they were
        assert [k.idx for k in store.keyframes_near(100.0, 50.0, 1.0)] == [1]
        assert 1 not in [k.idx for k in store.keyframes_near(2.0, 0.0, 1.0)]
        # an unknown id or a bad pose changes nothing, not even the poses given before it
        before = [k.pose.copy() for k in store.keyframes()]
        with pytest.raises(MapStoreError, match="no keyframe with id 999"):
            store.replace_poses({kfs[0].id: make_pose(t=[7.0, 7.0, 7.0]), 999: np.eye(4)})
        bad = np.eye(4)
        bad[0, 3] = np.nan
        with pytest.raises(MapStoreError, match="invalid pose"):
            store.replace_poses({kfs[0].id: make_pose(t=[7.0, 7.0, 7.0]), kfs[2].id: bad})
        for k, T in zip(store.keyframes(), before, strict=True):
            np.testing.assert_array_equal(k.pose, T)


def test_cloud_codec_is_lossless_and_compresses():
    xyz = np.round(np.random.default_rng(0).normal(size=(5000, 3)) * 10, 2).astype(np.float32)
    n, blob = encode_cloud(xyz)
    np.testing.assert_array_equal(decode_cloud(n, blob), xyz)
    assert len(blob) < xyz.nbytes


def test_session_rolled_back_on_error_keeps_earlier(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, create=True) as store:
        add_session(store, "day1", 3)
        with pytest.raises(RuntimeError), store.session_writer("day2") as w:
            w.add_keyframe(0, 0.0, np.eye(4), {"edge": np.zeros((5, 3))})
            raise RuntimeError("crash in the middle")
        assert [s.name for s in store.sessions()] == ["day1"]
        assert len(store.keyframes()) == 3
        with pytest.raises(MapStoreError, match="already in the map"), store.session_writer("day1"):
            pass
        add_session(store, "day2", 2)
        assert [s.letter for s in store.sessions()] == ["a", "b"]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_other_schema_version_fails_and_touches_nothing(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, create=True) as store:
        add_session(store, "day1", 2)
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
    con.commit()
    con.close()
    before = digest(path)
    with pytest.raises(MapStoreError, match=r"schema version 99.*version 1"):
        MapStore(path)
    assert digest(path) == before


GARBAGE = [b"this is not a database" * 100, b"SQLite format 3\x00" + b"\xff" * 4000]


@pytest.mark.parametrize("content", GARBAGE)
def test_corrupt_file_fails_and_touches_nothing(tmp_path, content):
    path = tmp_path / "map.db"
    path.write_bytes(content)
    before = digest(path)
    with pytest.raises(MapStoreError, match="map"):
        MapStore(path)
    with pytest.raises(MapStoreError):
        MapStore(path, create=True)
    assert digest(path) == before


def test_missing_file_and_foreign_sqlite(tmp_path):
    with pytest.raises(MapStoreError, match="not found"):
        MapStore(tmp_path / "none.db")
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    with pytest.raises(MapStoreError, match="not a slam-movable map"):
        MapStore(other)


WRITER = """
import sys, time, numpy as np
from slam_movable.mapping.store import MapStore
store = MapStore(sys.argv[1])
with store.session_writer("day2") as w:
    for i in range(100000):
        w.add_keyframe(i, 0.1 * i, np.eye(4), {"edge": np.random.rand(200, 3)})
        if i == 20:
            print("writing", flush=True)
"""


def test_sigkill_mid_session_keeps_earlier_sessions(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, create=True) as store:
        add_session(store, "day1", 4)
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert proc.stdout.readline().strip() == b"writing"
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with MapStore(path) as store:
        assert [s.name for s in store.sessions()] == ["day1"]
        assert len(store.keyframes()) == 4
        assert len(store.keyframes_near(0, 0, 100)) == 4
        add_session(store, "day2", 2)  # and it can be written again
        assert [s.keyframes for s in store.sessions()] == [4, 2]


# ------------------------------------------------------------------------------------------ typed records
def test_records_round_trip_and_read_the_old_layout(tmp_path):
    """Every blob goes through a typed record; a map written before the records (the same layout, packed
    by hand: 12 GPS floats, 16 + 36 odometry floats, 17 + 6 map-match floats) reads back as records."""
    import gtsam

    from slam_movable.mapping.store import KeyframeGps, MapMatchRecord, PriorRecord

    pose = make_pose(t=[1.0, 2.0, 3.0])
    cov6 = np.diag(np.arange(1.0, 7.0) * 1e-4)
    gps = KeyframeGps(np.array([1.0, 2.0, 3.0]), np.diag([4.0, 4.0, 9.0]))
    path = tmp_path / "map.db"
    with MapStore(path, create=True) as store, store.session_writer("d1") as w:
        w.add_keyframe(0, 0.0, pose, {}, gps=gps)
        w.add_keyframe(1, 0.1, pose, {})
        w.add_factor(PriorRecord(pose, np.full(6, 0.01)), 0)
        w.add_factor(OdometryRecord(pose, cov6), 0, 1)
        w.add_factor(MapMatchRecord(pose, 0.05, np.full(6, 0.02)), gtsam.symbol("a", 0), gtsam.symbol("a", 1))
        sid = w.session_id
    con = sqlite3.connect(path)  # the old writers' rows, packed by hand
    old_gps = np.concatenate([[5.0, 6.0, 7.0], np.eye(3).ravel()])
    con.execute("UPDATE keyframes SET gps=? WHERE idx=1", (old_gps.tobytes(),))
    con.execute("INSERT INTO factors (session_id, type, key1, key2, measurement, noise) VALUES (?,?,?,?,?,?)",
                (sid, "map_match", 0, 1, np.append(pose.ravel(), 0.07).tobytes(), np.full(6, 0.03).tobytes()))
    con.commit()
    con.close()
    with MapStore(path) as store:
        k0, k1 = store.keyframes(sid)
        np.testing.assert_array_equal(k0.gps.position, gps.position)
        np.testing.assert_array_equal(k0.gps.covariance, gps.covariance)
        np.testing.assert_array_equal(k1.gps.position, [5.0, 6.0, 7.0])
        np.testing.assert_array_equal(k1.gps.covariance, np.eye(3))
        prior, odo, mm, old = (f.record for f in store.factors(sid))
    np.testing.assert_array_equal(prior.pose, pose)
    np.testing.assert_array_equal(prior.sigmas, np.full(6, 0.01))
    np.testing.assert_array_equal(odo.delta, pose)
    np.testing.assert_array_equal(odo.covariance, cov6)
    assert mm.fitness == 0.05 and old.fitness == 0.07
    np.testing.assert_array_equal(old.T_map_new, pose)
    np.testing.assert_array_equal(old.sigmas, np.full(6, 0.03))


def test_a_record_of_the_wrong_length_is_a_map_store_error():
    from slam_movable.mapping.store import Factor, KeyframeGps

    with pytest.raises(MapStoreError, match="odometry covariance: 6 stored floats, expected 36"):
        _ = Factor("odometry", 0, 1, np.eye(4).ravel(), np.full(6, 0.01)).record
    with pytest.raises(MapStoreError, match="keyframe GPS"):
        KeyframeGps.decode(np.zeros(3))
    with pytest.raises(MapStoreError, match="unknown"):
        _ = Factor("loop", 0, 1, None, None).record
