"""Merging two map files session by session: ``merge_maps(A, B, C)`` writes every session of A, then
every session of B, into the new file C.

Sessions get the next free letter of C (A's keep theirs when C is new; B's are re-lettered after them)
and the gtsam keys of stored map-match factors are rewritten with the new letters. A session name of B
already used by A gets the suffix ``@<B's file stem>``. C is written to a temporary file beside it, one
transaction per session, and renamed into place at the end: C never exists half written. Both inputs
are opened (and checked: schema version, tables, integrity) before anything is written, so a schema
mismatch fails with the store's message naming both versions.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import gtsam

from slam_movable.errors import MapStoreError
from slam_movable.mapping.store import CLOUD_KINDS, MapStore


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
            k = 2
            while name in used:
                name, k = f"{s.name}@{suffix}{k}", k + 1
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
                    w.add_factor(f.type, relettered(f.key1, mapping), k2, f.measurement, f.noise)
                else:
                    w.add_factor(f.type, f.key1, f.key2, f.measurement, f.noise)
                n_f += 1
        used.add(name)
        letters_out[name] = w.letter
        n_kf += len(kfs)
    return n_kf, n_f


def merge_maps(a: Path, b: Path, out: Path, overwrite: bool = False) -> MergeResult:
    """Write the sessions of map ``a`` then those of map ``b`` into the new map file ``out``."""
    a, b, out = Path(a), Path(b), Path(out)
    if out.exists() and not overwrite:
        raise MapStoreError(f"{out}: exists; merge-maps writes a new file (remove it or pass --overwrite)")
    if out.resolve() in (a.resolve(), b.resolve()):
        raise MapStoreError(f"{out}: the output must differ from the inputs")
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
        os.replace(tmp, out)
    finally:
        for p in (tmp, Path(str(tmp) + "-journal")):
            if p.exists():
                p.unlink()
    return MergeResult(out, n, ka + kb, fa + fb, letters, renamed)
