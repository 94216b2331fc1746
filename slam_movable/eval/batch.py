"""Map files built one per (sequence, filter), each an independent task: the batch ``build-map`` and the
map cache of ``experiment table1``. A map is written to ``<file>.part`` and renamed when complete, so
that an interrupted build never leaves a half map under the final name; an existing map is kept."""

from __future__ import annotations

import fcntl
import os
from dataclasses import asdict
from pathlib import Path

from slam_movable.config import Config
from slam_movable.eval.executor import Executor, Outcome, Task


def map_file(map_dir: Path, sequence: str, filter_mode: str, frames: int | None = None) -> Path:
    """``<map_dir>/map<NN>_<filter>[_f<frames>].db``: the names ``experiment table1`` caches maps under."""
    tag = "" if frames is None else f"_f{frames}"
    return Path(map_dir) / f"map{sequence}_{filter_mode}{tag}.db"


def build_map_file(data: Path, sequence: str, filter_mode: str, path: Path, cfg: Config,
                   frames: int | None = None) -> dict:
    """Build the GT-Map of ``sequence`` (its first ``frames`` frames) with ``filter_mode`` into ``path``
    as session ``seq<NN>``, unless ``path`` exists. Returns what was built (``built`` False: kept)."""
    from slam_movable.io import open_sequence
    from slam_movable.loops.frontend import FrontEnd
    from slam_movable.loops.mapping import build_map
    from slam_movable.mapping.store import MapStore

    path = Path(path)
    if path.exists():
        return {"path": str(path), "built": False}
    ds = open_sequence(Path(data), sequence, frames, cfg.sensor)
    fe = FrontEnd.build(cfg, filter_mode)  # a missing learned filter fails before a file is made
    path.parent.mkdir(parents=True, exist_ok=True)
    lock_path = path.with_name(path.name + ".lock")
    with open(lock_path, "w") as lock:  # another process building the same map: wait for it, then keep it
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return {"path": str(path), "built": False}
        tmp = path.with_name(path.name + ".part")
        for p in (tmp, Path(f"{tmp}-journal")):
            p.unlink(missing_ok=True)
        try:
            with MapStore(tmp, create=True, zlib_level=cfg.mapping.zlib_level) as store:
                res = build_map(ds, store, cfg, filter_mode, f"seq{sequence}", show_progress=False,
                                front_end=fe)
        except BaseException:
            for p in (tmp, Path(f"{tmp}-journal")):
                p.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)
        lock_path.unlink(missing_ok=True)  # later callers see the map and never lock
    return {"path": str(path), "built": True, **asdict(res)}


def build_maps(data: Path, sequences: list[str], filters: list[str], map_dir: Path, cfg: Config,
               executor: Executor, frames: int | None = None, on_done=None) -> dict[tuple[str, str], Outcome]:
    """One map per sequence and filter under ``map_dir`` (:func:`map_file` names), each one task of
    ``executor``; existing maps are kept. Returns the outcome per (sequence, filter), in that order."""
    cpus = cfg.execution.cpus_per_task.build_map
    tasks = [Task(f"map {s} {f}", build_map_file, (data, s, f, map_file(map_dir, s, f, frames), cfg, frames),
                  cpus) for s in sequences for f in filters]
    outcomes = executor.run(tasks, on_done)
    return {(s, f): outcomes[f"map {s} {f}"] for s in sequences for f in filters}
