"""The map store: one SQLite file (embedded, ACID) holding sessions, keyframes, clouds and factors.

Schema (``SCHEMA_VERSION``)::

    meta(key, value)                      schema_version, created_by
    sessions(id, name, letter, day, sensor, config_hash, pose_source, source, created)
    keyframes(id, session_id, idx, frame, stamp, pose, x, y, z, dgps, gps)
        pose / dgps: 16 float64 (row-major 4x4 T_world_sensor, ENU metres); gps: 3 float64 ENU + 9 cov
    clouds(keyframe_id, kind, n, codec, data)     kind: edge | surface | static; sensor frame, float32
    factors(id, session_id, type, key1, key2, measurement, noise)   gtsam keys, float64 blobs
        (one typed record per type, :data:`RECORDS`: prior, odometry, map_match)
    keyframe_xy  R*Tree(id = keyframe id, min_x, max_x, min_y, max_y)
    descriptors(keyframe_id, kind, shape, data)   place recognition (kind: scancontext), float32;
        optional: a map written before it has none (they are computed on load)

Every blob is written and read through a typed record here (:class:`KeyframeGps`, :class:`PriorRecord`,
:class:`OdometryRecord`, :class:`MapMatchRecord`): its ``encode`` is the on-disk layout, its ``decode``
reads it back (also from maps written before the records existed: the layout is the same). No caller
packs or slices a blob.

A session is written inside ONE transaction (:meth:`MapStore.session_writer`): a crash (even SIGKILL)
rolls it back on the next open and leaves every earlier session intact. A file of another schema
version, or one that is not a map (a 0-byte file included), fails with :class:`MapStoreError` before
anything is written.

Writing is exclusive: a session writer holds the map's OS lock (``.NAME.lock`` beside it,
:func:`slam_movable.outputs.acquire_lock`; the CLI holds it for the whole of ``build-map`` /
``extend-map``), so a second process writing the map fails at once with
:class:`~slam_movable.errors.InUseError` naming the map and the holder. A full disk (SQLite's "database
or disk is full", ENOSPC) is a :class:`~slam_movable.errors.DiskFullError` naming the map: the
transaction rolled back once, the map as it was, no journal left; a new map file that could not be
created is removed.
"""

from __future__ import annotations

import contextlib
import sqlite3
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam_movable.errors import MapStoreError, SlamMovableError
from slam_movable.mapping.records import (  # noqa: F401  (re-exported: the store's record types)
    RECORDS,
    FactorRecord,
    KeyframeGps,
    MapMatchRecord,
    OdometryRecord,
    PriorRecord,
)
from slam_movable.outputs import (
    acquire_lock,
    disk_full,
    is_disk_full,
    make_parents,
    release_lock,
    remove_empty,
)

SCHEMA_VERSION = 1
CLOUD_KINDS = ("edge", "surface", "static")
CODEC = "zlib-shuffle-f32"
LETTERS = "abcdefghijklmnopqrstuvwyz"  # 'x' is left for scratch keys


def next_letter(used: Iterable[str]) -> str | None:
    """The letter the next session of a map whose sessions hold ``used`` gets (None: none left): the
    one rule, for the map store and for the graph of a run that becomes a session."""
    taken = set(used)
    return next((c for c in LETTERS if c not in taken), None)

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sessions (
    id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, letter TEXT NOT NULL UNIQUE, day TEXT,
    sensor TEXT, config_hash TEXT, pose_source TEXT, source TEXT, created REAL);
CREATE TABLE keyframes (
    id INTEGER PRIMARY KEY, session_id INTEGER NOT NULL REFERENCES sessions(id), idx INTEGER NOT NULL,
    frame INTEGER NOT NULL, stamp REAL NOT NULL, pose BLOB NOT NULL, x REAL, y REAL, z REAL,
    dgps BLOB, gps BLOB, UNIQUE (session_id, idx));
CREATE TABLE clouds (
    keyframe_id INTEGER NOT NULL REFERENCES keyframes(id), kind TEXT NOT NULL, n INTEGER NOT NULL,
    codec TEXT NOT NULL, data BLOB NOT NULL, PRIMARY KEY (keyframe_id, kind));
CREATE TABLE factors (
    id INTEGER PRIMARY KEY, session_id INTEGER NOT NULL REFERENCES sessions(id), type TEXT NOT NULL,
    key1 INTEGER NOT NULL, key2 INTEGER, measurement BLOB, noise BLOB);
CREATE VIRTUAL TABLE keyframe_xy USING rtree (id, min_x, max_x, min_y, max_y);
"""
#: optional table: added to an older map when a session writes descriptors
_DESCRIPTORS = """CREATE TABLE IF NOT EXISTS descriptors (
    keyframe_id INTEGER NOT NULL REFERENCES keyframes(id), kind TEXT NOT NULL, shape TEXT NOT NULL,
    data BLOB NOT NULL, PRIMARY KEY (keyframe_id, kind))"""
_SCHEMA += _DESCRIPTORS + ";\n"
SQLITE_FULL = 13  # "database or disk is full"


def is_sqlite_full(exc: BaseException) -> bool:
    """SQLite's SQLITE_FULL (a full disk, a quota, ``max_page_count``), or an OSError ENOSPC/EDQUOT."""
    if isinstance(exc, sqlite3.Error):
        code = getattr(exc, "sqlite_errorcode", None)
        return (code is not None and code & 0xFF == SQLITE_FULL) or "disk is full" in str(exc)
    return is_disk_full(exc)


def journal_of(path: Path) -> Path:
    """SQLite's rollback journal beside a map file."""
    return path.with_name(path.name + "-journal")


def encode_cloud(xyz: np.ndarray, level: int = 1) -> tuple[int, bytes]:
    """(N, 3) -> (N, zlib of the byte-shuffled float32 array): shuffling the bytes of each float into
    planes makes the exponents compress."""
    arr = np.ascontiguousarray(np.asarray(xyz, dtype=np.float32).reshape(-1, 3))
    planes = arr.view(np.uint8).reshape(-1, 4).T.copy()
    return len(arr), zlib.compress(planes.tobytes(), level)


def decode_cloud(n: int, data: bytes, codec: str = CODEC) -> np.ndarray:
    if codec != CODEC:
        raise MapStoreError(f"cloud codec '{codec}' is unknown (this version reads '{CODEC}')")
    raw = np.frombuffer(zlib.decompress(data), dtype=np.uint8)
    if raw.size != n * 12:
        raise MapStoreError(f"a stored cloud holds {raw.size} bytes for {n} points: the file is corrupt")
    return raw.reshape(4, -1).T.copy().view(np.float32).reshape(n, 3)


def _blob(a: np.ndarray | None) -> bytes | None:
    return None if a is None else np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _unblob(b: bytes | None, shape: tuple[int, ...]) -> np.ndarray | None:
    return None if b is None else np.frombuffer(b, dtype=np.float64).reshape(shape).copy()


def _pose_blob(b: bytes | None, where: str) -> np.ndarray:
    """A stored 4x4 pose that must be there (a NULL pose column is a broken map, named)."""
    T = _unblob(b, (4, 4))
    if T is None:
        raise MapStoreError(f"{where}: a keyframe has no pose")
    return T


@dataclass
class SessionInfo:
    id: int
    name: str
    letter: str
    day: str | None
    sensor: str | None
    config_hash: str | None
    pose_source: str | None
    source: str | None
    keyframes: int


@dataclass
class Keyframe:
    """A stored keyframe: ``pose`` is T_world_sensor (ENU metres) as optimised/DGPS when stored."""

    id: int
    session_id: int
    idx: int
    frame: int
    stamp: float
    pose: np.ndarray
    dgps: np.ndarray | None = None
    gps: KeyframeGps | None = None


@dataclass
class Factor:
    """A stored factor as on disk (``measurement`` / ``noise``: the raw float64 blobs); :attr:`record`
    decodes it."""

    type: str
    key1: int
    key2: int | None
    measurement: np.ndarray | None
    noise: np.ndarray | None

    @property
    def record(self) -> FactorRecord:
        """The typed record of this factor (:data:`RECORDS`); MapStoreError for an unknown type."""
        kind = RECORDS.get(self.type)
        if kind is None:
            raise MapStoreError(f"factor type '{self.type}' is unknown (types: {', '.join(RECORDS)})")
        return kind.decode(self.measurement, self.noise)


class SessionWriter:
    """Adds keyframes, clouds and factors of one session; everything lands in one transaction."""

    def __init__(self, store: MapStore, session_id: int, letter: str, zlib_level: int):
        self._store, self.session_id, self.letter = store, session_id, letter
        self._level, self.count = zlib_level, 0
        self._has_descriptors = False

    def add_keyframe(self, frame: int, stamp: float, pose: np.ndarray, clouds: dict[str, np.ndarray],
                     dgps: np.ndarray | None = None, gps: KeyframeGps | None = None,
                     descriptors: dict[str, np.ndarray] | None = None) -> int:
        """Store one keyframe (pose T_world_sensor) with its clouds (kind -> (N, 3) sensor frame) and
        place-recognition descriptors (kind -> float32 array); returns its index in the session."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise MapStoreError(f"{self._store.path}: keyframe of frame {frame} has an invalid pose")
        con = self._store._con
        cur = con.execute(
            "INSERT INTO keyframes (session_id, idx, frame, stamp, pose, x, y, z, dgps, gps) "
            "VALUES (?,?,?,?,?,?,?,?,?,?)",
            (self.session_id, self.count, int(frame), float(stamp), _blob(pose), *map(float, pose[:3, 3]),
             _blob(dgps), None if gps is None else _blob(gps.encode())))
        kid = cur.lastrowid
        x, y = float(pose[0, 3]), float(pose[1, 3])
        con.execute("INSERT INTO keyframe_xy VALUES (?,?,?,?,?)", (kid, x, x, y, y))
        for kind, xyz in clouds.items():
            if kind not in CLOUD_KINDS:
                raise MapStoreError(f"cloud kind '{kind}' unknown (kinds: {', '.join(CLOUD_KINDS)})")
            n, data = encode_cloud(xyz, self._level)
            con.execute("INSERT INTO clouds VALUES (?,?,?,?,?)", (kid, kind, n, CODEC, data))
        for kind, arr in (descriptors or {}).items():
            if not self._has_descriptors:
                con.execute(_DESCRIPTORS)
                self._has_descriptors = True
            a = np.ascontiguousarray(arr, dtype=np.float32)
            con.execute("INSERT INTO descriptors VALUES (?,?,?,?)",
                        (kid, kind, ",".join(map(str, a.shape)), a.tobytes()))
        self.count += 1
        return self.count - 1

    def add_factor(self, record: FactorRecord, key1: int, key2: int | None = None) -> None:
        """Store a typed factor: keyframe indices of this session for a prior (``key1``) or odometry,
        gtsam keys for a map match."""
        measurement, noise = record.encode()
        self._insert_factor(record.TYPE, key1, key2, measurement, noise)

    def copy_factor(self, factor: Factor, key1: int, key2: int | None) -> None:
        """Store ``factor`` as it was read (its blobs untouched) under new keys (a merge re-letters)."""
        self._insert_factor(factor.type, key1, key2, factor.measurement, factor.noise)

    def _insert_factor(self, type_: str, key1: int, key2: int | None, measurement: np.ndarray | None,
                       noise: np.ndarray | None) -> None:
        self._store._con.execute(
            "INSERT INTO factors (session_id, type, key1, key2, measurement, noise) VALUES (?,?,?,?,?,?)",
            (self.session_id, type_, int(key1), None if key2 is None else int(key2), _blob(measurement),
             _blob(noise)))

    def update_pose(self, session_id: int, idx: int, pose: np.ndarray) -> None:
        """Replace the pose (T_world_sensor) of keyframe ``idx`` of an EARLIER session ``session_id`` in
        this writer's transaction (map extension re-optimises the map); the R*Tree follows."""
        con = self._store._con
        row = con.execute("SELECT id FROM keyframes WHERE session_id=? AND idx=?",
                          (session_id, idx)).fetchone()
        if row is None:
            raise MapStoreError(f"{self._store.path}: no keyframe {idx} in session {session_id}")
        _set_pose(con, int(row[0]), pose, f"{self._store.path}: keyframe {idx} of session {session_id}")


def _set_pose(con: sqlite3.Connection, kf_id: int, pose: np.ndarray, where: str) -> None:
    """Keyframe ``kf_id``'s pose and its R*Tree entry, in the caller's transaction."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise MapStoreError(f"{where}: invalid pose")
    con.execute("UPDATE keyframes SET pose=?, x=?, y=?, z=? WHERE id=?",
                (_blob(pose), *map(float, pose[:3, 3]), kf_id))
    x, y = float(pose[0, 3]), float(pose[1, 3])
    con.execute("UPDATE keyframe_xy SET min_x=?, max_x=?, min_y=?, max_y=? WHERE id=?", (x, x, y, y, kf_id))


class MapStore:
    """Open (``create=True``: or create) a map file. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path, create: bool = False, zlib_level: int = 1):
        self.path = Path(path)
        self.zlib_level = zlib_level
        if self.path.is_dir():
            raise MapStoreError(f"{self.path}: is a folder, not a map file")
        exists = self.path.exists()
        if not exists and not create:
            raise MapStoreError(f"{self.path}: map file not found")
        if exists and self.path.stat().st_size == 0:  # never quietly turned into a new map
            raise MapStoreError(f"{self.path}: empty or not a map file (0 bytes)")
        made = [] if exists else make_parents(self.path)  # a new map's folders, as for a run folder
        try:
            self._con = sqlite3.connect(str(self.path), isolation_level=None, timeout=30.0)
        except sqlite3.Error as exc:
            remove_empty(made)
            raise MapStoreError(f"{self.path}: cannot open map file ({exc})") from exc
        try:
            if exists:
                self._check()
            else:
                self._create()
        except BaseException:
            self._con.close()
            if not exists:  # nothing of a half-created file is left
                for p in (self.path, journal_of(self.path)):
                    p.unlink(missing_ok=True)
                remove_empty(made)
            raise

    # ------------------------------------------------------------------ open / create
    def _check(self) -> None:
        try:
            tables = {r[0] for r in self._con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as exc:
            raise MapStoreError(f"{self.path}: not a readable map file, corrupt or not SQLite "
                                f"({exc})") from exc
        if "meta" not in tables:
            raise MapStoreError(f"{self.path}: an SQLite file but not a slam-movable map (no 'meta' table)")
        try:
            row = self._con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        except sqlite3.DatabaseError as exc:
            raise MapStoreError(f"{self.path}: corrupt map file ({exc})") from exc
        if row is None:
            raise MapStoreError(f"{self.path}: map file has no schema_version")
        if str(row[0]) != str(SCHEMA_VERSION):
            raise MapStoreError(f"{self.path}: map schema version {row[0]}, this slam-movable reads version "
                                f"{SCHEMA_VERSION}; convert the map or use the matching release")
        missing = {"sessions", "keyframes", "clouds", "factors", "keyframe_xy"} - tables
        if missing:
            raise MapStoreError(f"{self.path}: corrupt map file, tables missing: "
                                f"{', '.join(sorted(missing))}")
        try:
            ok = self._con.execute("PRAGMA quick_check").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            raise MapStoreError(f"{self.path}: corrupt map file ({exc})") from exc
        if ok != "ok":
            raise MapStoreError(f"{self.path}: corrupt map file (integrity check: {ok})")

    def _create(self) -> None:
        try:
            self._con.execute("BEGIN IMMEDIATE")
            for stmt in _SCHEMA.strip().split(";"):
                if stmt.strip():
                    self._con.execute(stmt)
            self._con.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            self._con.execute("INSERT INTO meta VALUES ('created_by', 'slam-movable')")
            self._con.execute("COMMIT")
        except sqlite3.Error as exc:
            self._rollback()
            if is_sqlite_full(exc):
                raise disk_full(self.path, exc, "the map file was not created") from exc
            raise MapStoreError(f"{self.path}: cannot create map file ({exc})") from exc

    def close(self) -> None:
        self._con.close()

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writing
    @contextmanager
    def session_writer(self, name: str, day: str | None = None, sensor: str | None = None,
                       config_hash: str | None = None, pose_source: str | None = None,
                       source: str | None = None) -> Iterator[SessionWriter]:
        """``with store.session_writer("day1") as w: w.add_keyframe(...)``: one transaction, committed
        when the block ends, rolled back if it raises (or if the process dies). The map's OS lock is
        held meanwhile (InUseError when another process holds it); a full disk or another SQLite error
        is a DiskFullError / MapStoreError naming the map and the session, rolled back once."""
        with self._transaction(name):
            yield self._new_session(name, day, sensor, config_hash, pose_source, source)

    @contextmanager
    def _transaction(self, what: str) -> Iterator[None]:
        """One write transaction under the map's OS lock (InUseError when another process holds it):
        committed when the block ends, rolled back if it raises; a full disk or another SQLite error
        is a DiskFullError / MapStoreError naming the map and ``what``."""
        acquire_lock(self.path, "the map", "wait for it to end")
        try:
            try:
                self._con.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as exc:
                raise self._write_error(exc, what) from exc
            try:
                yield
                self._con.execute("COMMIT")
            except BaseException as exc:
                self._rollback()
                if isinstance(exc, sqlite3.Error) or is_disk_full(exc):
                    raise self._write_error(exc, what) from exc
                raise
        finally:
            release_lock(self.path)

    def _new_session(self, name: str, day: str | None, sensor: str | None, config_hash: str | None,
                     pose_source: str | None, source: str | None) -> SessionWriter:
        if self._con.execute("SELECT 1 FROM sessions WHERE name=?", (name,)).fetchone():
            raise MapStoreError(f"{self.path}: a session named '{name}' is already in the map")
        used = {r[0] for r in self._con.execute("SELECT letter FROM sessions")}
        letter = next_letter(used)
        if letter is None:
            raise MapStoreError(f"{self.path}: no free session letter left ({len(used)} sessions)")
        cur = self._con.execute(
            "INSERT INTO sessions (name, letter, day, sensor, config_hash, pose_source, source, created) "
            "VALUES (?,?,?,?,?,?,?,?)", (name, letter, day, sensor, config_hash, pose_source, source,
                                         time.time()))
        if cur.lastrowid is None:
            raise MapStoreError(f"{self.path}: the new session '{name}' got no id")
        return SessionWriter(self, int(cur.lastrowid), letter, self.zlib_level)

    def _rollback(self) -> None:
        """Roll the open transaction back, once: SQLite may have rolled it back itself (a full disk does)."""
        if self._con.in_transaction:
            with contextlib.suppress(sqlite3.Error):
                self._con.execute("ROLLBACK")
        if journal_of(self.path).exists():  # a read rolls a journal left behind back, and deletes it
            with contextlib.suppress(sqlite3.Error):
                self._con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()

    def _write_error(self, exc: BaseException, session: str) -> SlamMovableError:
        if is_sqlite_full(exc):
            return disk_full(self.path, exc, f"session '{session}' was not written, the map is as it was")
        return MapStoreError(f"{self.path}: cannot write the map ({exc}); session '{session}' was not "
                             f"written, the map is as it was")

    # ------------------------------------------------------------------ reading
    def replace_poses(self, poses: Mapping[int, np.ndarray]) -> None:
        """Give the keyframes of ids ``poses`` (keys: :attr:`Keyframe.id`) these poses (T_world_sensor),
        all in one transaction under the map's lock: a map's poses re-optimised outside (or, for the
        spread between two runs, moved by noise: tools/table_spread.py). An unknown id or a pose that
        is not a finite 4x4 matrix changes nothing and raises a MapStoreError naming it."""
        with self._transaction("(poses replaced)"):
            for kf_id, pose in poses.items():
                if self._con.execute("SELECT 1 FROM keyframes WHERE id=?", (int(kf_id),)).fetchone() is None:
                    raise MapStoreError(f"{self.path}: no keyframe with id {kf_id}")
                _set_pose(self._con, int(kf_id), pose, f"{self.path}: keyframe id {kf_id}")

    def sessions(self) -> list[SessionInfo]:
        rows = self._con.execute(
            "SELECT s.id, s.name, s.letter, s.day, s.sensor, s.config_hash, s.pose_source, s.source, "
            "(SELECT COUNT(*) FROM keyframes k WHERE k.session_id = s.id) FROM sessions s ORDER BY s.id")
        return [SessionInfo(*r) for r in rows]

    def session(self, name: str) -> SessionInfo:
        for s in self.sessions():
            if s.name == name:
                return s
        raise MapStoreError(f"{self.path}: no session named '{name}'")

    def _kf(self, row: Sequence) -> Keyframe:
        pose = _pose_blob(row[5], f"{self.path}: keyframe {row[0]}")
        return Keyframe(row[0], row[1], row[2], row[3], row[4], pose,
                        _unblob(row[6], (4, 4)), None if row[7] is None else KeyframeGps.decode(
                            np.frombuffer(row[7], dtype=np.float64)))

    _KF_COLS = "k.id, k.session_id, k.idx, k.frame, k.stamp, k.pose, k.dgps, k.gps"

    def keyframes(self, session_id: int | None = None) -> list[Keyframe]:
        sql = f"SELECT {self._KF_COLS} FROM keyframes k"
        args: tuple = ()
        if session_id is not None:
            sql, args = sql + " WHERE k.session_id=?", (session_id,)
        return [self._kf(r) for r in self._con.execute(sql + " ORDER BY k.session_id, k.idx", args)]

    def keyframes_near(self, x: float, y: float, radius: float,
                       session_ids: Sequence[int] | None = None) -> list[Keyframe]:
        """Keyframes within ``radius`` metres (x/y, world frame) of (x, y), nearest first (R*Tree)."""
        rows = self._con.execute(
            f"SELECT {self._KF_COLS} FROM keyframe_xy r JOIN keyframes k ON k.id = r.id "
            "WHERE r.max_x >= ? AND r.min_x <= ? AND r.max_y >= ? AND r.min_y <= ?",
            (x - radius, x + radius, y - radius, y + radius)).fetchall()
        kfs = [self._kf(r) for r in rows if session_ids is None or r[1] in session_ids]
        d = [float(np.hypot(k.pose[0, 3] - x, k.pose[1, 3] - y)) for k in kfs]
        return [k for di, k in sorted(zip(d, kfs, strict=True), key=lambda t: t[0]) if di <= radius]

    def clouds(self, keyframe_ids: Sequence[int], kinds: Sequence[str] = ("edge", "surface")
               ) -> dict[int, dict[str, np.ndarray]]:
        """keyframe id -> kind -> (N, 3) float32 cloud in that keyframe's sensor frame."""
        out: dict[int, dict[str, np.ndarray]] = {int(k): {} for k in keyframe_ids}
        if not out:
            return out
        ids = list(out)
        marks, kmarks = ",".join("?" * len(ids)), ",".join("?" * len(kinds))
        try:
            rows = self._con.execute(
                f"SELECT keyframe_id, kind, n, codec, data FROM clouds WHERE keyframe_id IN ({marks}) "
                f"AND kind IN ({kmarks})", (*ids, *kinds))
            for kid, kind, n, codec, data in rows:
                out[kid][kind] = decode_cloud(n, data, codec)
        except (sqlite3.DatabaseError, zlib.error) as exc:
            raise MapStoreError(f"{self.path}: corrupt cloud data ({exc})") from exc
        return out

    def descriptors(self, keyframe_ids: Sequence[int], kind: str) -> dict[int, np.ndarray]:
        """keyframe id -> descriptor (float32) of ``kind`` for those keyframes that have one ({} for a
        map written before descriptors were stored)."""
        ids = [int(k) for k in keyframe_ids]
        if not ids or not self._con.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND "
                                            "name='descriptors'").fetchone():
            return {}
        out = {}
        marks = ",".join("?" * len(ids))
        try:
            for kid, shape, data in self._con.execute(
                    f"SELECT keyframe_id, shape, data FROM descriptors WHERE kind=? AND keyframe_id IN "
                    f"({marks})", (kind, *ids)):
                out[kid] = np.frombuffer(data, dtype=np.float32).reshape(
                    tuple(int(v) for v in shape.split(","))).copy()
        except (sqlite3.DatabaseError, ValueError) as exc:
            raise MapStoreError(f"{self.path}: corrupt descriptor data ({exc})") from exc
        return out

    def factors(self, session_id: int) -> list[Factor]:
        rows = self._con.execute("SELECT type, key1, key2, measurement, noise FROM factors "
                                 "WHERE session_id=? ORDER BY id", (session_id,))
        out = []
        for t, k1, k2, m, nz in rows:
            meas = None if m is None else np.frombuffer(m, dtype=np.float64).copy()
            noise = None if nz is None else np.frombuffer(nz, dtype=np.float64).copy()
            out.append(Factor(t, k1, k2, meas, noise))
        return out
