"""Merging two map files session by session: ``merge_maps(A, B, C)`` writes every session of A, then
every session of B, into the new file C.

Sessions get the next free letter of C (A's keep theirs when C is new; B's are re-lettered after them)
and the gtsam keys of stored map-match factors are rewritten with the new letters. A session name of B
already used by A gets the suffix ``@<B's file stem>``. C is written to a temporary file beside it, one
transaction per session, and renamed into place at the end: C never exists half written (a full disk is
an error naming C, with nothing of it left), and never replaces a file that was not there at the start
or without ``overwrite``; C is locked for writing meanwhile (a second writer fails at once). Both inputs
are opened (and checked: schema version, tables, integrity) before anything is written, so a schema
mismatch fails with the store's message naming both versions. A map is never merged with itself: A and
B may not be one file (path, symlink or hard link), nor hold the same session (same keyframes).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import gtsam

from slam_movable.errors import DiskFullError, MapStoreError
from slam_movable.mapping.store import CLOUD_KINDS, MapStore, SessionInfo, journal_of
from slam_movable.outputs import disk_full, is_disk_full, locked, make_parents, remove_empty, rename_noreplace


@dataclass
class MergeResult:
    """``renamed``: (source file, old session name -> new name); ``letters``: new name -> letter."""

    out: Path
    sessions: int
    keyframes: int
    factors: int
    letters: dict[str, str] = field(default_factory=dict)
    renamed: dict[str, str] = field(default_factory=dict)


def relettered(key: int, letters: dict[str, str]) -> int:
    """gtsam key ``key`` with its letter replaced by ``letters[old]`` (keys of unknown letters unchanged)."""
    s = gtsam.Symbol(key)
    c = chr(s.chr())
    return gtsam.symbol(letters[c], s.index()) if c in letters else key


def copy_sessions(src: MapStore, dst: MapStore, suffix: str, renamed: dict[str, str],
                  letters_out: dict[str, str]) -> tuple[int, int]:
    """Copy every session of ``src`` into ``dst`` (one transaction each); returns (keyframes, factors)."""
    used = {s.name for s in dst.sessions()}
    sessions = src.sessions()
    mapping: dict[str, str] = {}
    n_kf = n_f = 0
    # letters are assigned in order by the writer: predict them so that factors can be rewritten
    free = [c for c in "abcdefghijklmnopqrstuvwyz" if c not in {s.letter for s in dst.sessions()}]
    if len(free) < len(sessions):
        raise MapStoreError(f"{dst.path}: {len(sessions)} sessions of {src.path} do not fit, only "
                            f"{len(free)} letters left")
    for s, c in zip(sessions, free, strict=False):
        mapping[s.letter] = c
    for s in sessions:
        name = s.name
        if name in used:
            name = f"{s.name}@{suffix}"
            n = 2
            while name in used:
                name, n = f"{s.name}@{suffix}{n}", n + 1
            renamed[f"{src.path}:{s.name}"] = name
        kfs = src.keyframes(s.id)
        clouds = src.clouds([k.id for k in kfs], CLOUD_KINDS)
        with dst.session_writer(name, day=s.day, sensor=s.sensor, config_hash=s.config_hash,
                                pose_source=s.pose_source, source=s.source) as w:
            if w.letter != mapping[s.letter]:
                raise MapStoreError(f"{dst.path}: letter {w.letter} assigned, {mapping[s.letter]} expected")
            for k in kfs:
                w.add_keyframe(k.frame, k.stamp, k.pose, clouds[k.id], dgps=k.dgps, gps=k.gps)
            for f in src.factors(s.id):
                if f.type == "map_match":
                    k2 = None if f.key2 is None else relettered(f.key2, mapping)
                    w.copy_factor(f, relettered(f.key1, mapping), k2)
                else:
                    w.copy_factor(f, f.key1, f.key2)
                n_f += 1
        used.add(name)
        letters_out[name] = w.letter
        n_kf += len(kfs)
    return n_kf, n_f


def same_file(a: Path, b: Path) -> bool:
    """True when ``a`` and ``b`` are one file: the same path resolved (symlinks), or hard links."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def session_fingerprint(store: MapStore, s: SessionInfo) -> str:
    """A digest of a session's keyframes (frame, stamp, pose, in order): copies of one map agree."""
    h = hashlib.sha1()
    for k in store.keyframes(s.id):
        h.update(f"{k.frame}:{k.stamp!r}:".encode())
        h.update(k.pose.tobytes())
    return h.hexdigest()


def check_distinct(a: Path, b: Path, sa: MapStore, sb: MapStore) -> None:
    """MapStoreError when B repeats A: the same file, or a session of B with the same id, name and
    keyframes as one of A (a copy of a map, or a map extended from a copy): merging would duplicate it."""
    if same_file(a, b):
        raise MapStoreError(f"{b}: is the same file as {a}; merging a map with itself would duplicate every "
                            f"session")
    prints = {session_fingerprint(sa, s): s for s in sa.sessions()}
    for s in sb.sessions():
        twin = prints.get(session_fingerprint(sb, s))
        if twin is not None and twin.keyframes == s.keyframes:
            same_id = " and id" if twin.id == s.id and twin.name == s.name else ""
            raise MapStoreError(f"{b}: session '{s.name}' has the same keyframes{same_id} as session "
                                f"'{twin.name}' of {a} ({s.keyframes} keyframes): the maps hold the same "
                                f"session, merging would duplicate it")


def merge_maps(a: Path, b: Path, out: Path, overwrite: bool = False) -> MergeResult:
    """Write the sessions of map ``a`` then those of map ``b`` into the new map file ``out`` (its missing
    folders created). ``out`` is locked for writing meanwhile (InUseError when another process writes
    it); it appears when complete, replacing only with ``overwrite`` a file that was there at the start.
    A full disk is a DiskFullError naming ``out``: nothing of it is left."""
    a, b, out = Path(a), Path(b), Path(out)
    if out.is_dir():
        raise MapStoreError(f"{out}: --out is a folder, not a map file")
    if out.exists() and not overwrite:
        raise MapStoreError(f"{out}: exists; merge-maps writes a new file (remove it or pass --overwrite)")
    if any(same_file(out, p) for p in (a, b) if out.exists()) or out.resolve() in (a.resolve(), b.resolve()):
        raise MapStoreError(f"{out}: the output must differ from the inputs")
    with MapStore(a) as sa, MapStore(b) as sb:  # checked before the output is created
        check_distinct(a, b, sa, sb)
    made = make_parents(out)
    try:
        with locked(out, "the map", "wait for it to end, or choose another --out"):
            return _merge_into(a, b, out, overwrite)
    except BaseException:
        remove_empty(made)
        raise


def _merge_into(a: Path, b: Path, out: Path, overwrite: bool) -> MergeResult:
    existed = out.exists()
    tmp = out.with_name(f".{out.name}.merging-{os.getpid()}")
    if tmp.exists():
        tmp.unlink()
    renamed: dict[str, str] = {}
    letters: dict[str, str] = {}
    try:
        # both inputs are opened (checked) before the output is created
        with MapStore(a) as sa, MapStore(b) as sb, MapStore(tmp, create=True) as dst:
            ka, fa = copy_sessions(sa, dst, a.stem, renamed, letters)
            kb, fb = copy_sessions(sb, dst, b.stem, renamed, letters)
            n = len(dst.sessions())
        if overwrite and existed:
            os.replace(tmp, out)
        else:  # never over a file that appeared meanwhile
            try:
                rename_noreplace(tmp, out)
            except FileExistsError:
                side = out.with_name(f"{out.stem}.new-{os.getpid()}{out.suffix}")
                os.replace(tmp, side)
                raise MapStoreError(f"{out}: a file was created there while merge-maps ran; it was left as "
                                    f"it is, not replaced. The merged map is in {side}") from None
    except (DiskFullError, OSError) as exc:
        if not (isinstance(exc, DiskFullError) or is_disk_full(exc)):
            raise
        raise disk_full(out, exc, "the merged map was not written") from exc
    finally:
        for p in (tmp, journal_of(tmp)):
            if p.exists():
                p.unlink()
    return MergeResult(out, n, ka + kb, fa + fb, letters, renamed)
