"""Exporting a map file: the optimised (stored) keyframe trajectory of each session as TUM or KITTI
poses (T_world_sensor, ENU metres; ``<session>_dgps.*`` beside it when the keyframes hold DGPS), and the
map cloud (every keyframe's clouds moved to the world frame, voxelled) as PLY with a ``session`` field.

The voxel size is range-checked as a config voxel size is (finite, >= 0; 0 keeps every point). The
output folder and an absolute cloud file are written whole or not at all
(:func:`slam_movable.outputs.atomic_folder` / :func:`~slam_movable.outputs.atomic_file`): a full disk is a
DiskFullError naming the output, with nothing of it left."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from slam_movable.config_rules import VOXEL
from slam_movable.errors import ArgumentError, ConfigError
from slam_movable.io.writers import write_kitti_poses, write_ply, write_tum
from slam_movable.mapping.store import CLOUD_KINDS, MapStore
from slam_movable.outputs import atomic_file, atomic_folder
from slam_movable.registration.icp import voxel_downsample
from slam_movable.types import Trajectory, transform_points

FORMATS = ("tum", "kitti")


def check_voxel(voxel_m: float, option: str = "voxel_m") -> float:
    """``voxel_m`` (m) checked as a voxel size: finite and >= 0 (0 keeps every point); an
    ArgumentError naming ``option`` and the value otherwise."""
    v = float(voxel_m)
    problem = VOXEL.problem(v)
    if problem is not None:
        raise ArgumentError(f"{option} = {v:g} {problem}")
    return v


@dataclass
class ExportResult:
    files: list[Path] = field(default_factory=list)
    keyframes: int = 0
    cloud_points: int = 0


def map_cloud(store: MapStore, sessions: list[str] | None = None,
              kinds: tuple[str, ...] = ("edge", "surface"),
              voxel_m: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world-frame map cloud (m) of ``sessions`` (None: all), voxelled per session, and (N,)
    session index (order of ``store.sessions()``)."""
    for k in kinds:
        if k not in CLOUD_KINDS:
            raise ConfigError(f"cloud kind '{k}' unknown (kinds: {', '.join(CLOUD_KINDS)})")
    voxel_m = check_voxel(voxel_m)
    pts, ids = [], []
    for n, s in enumerate(store.sessions()):
        if sessions is not None and s.name not in sessions:
            continue
        kfs = store.keyframes(s.id)
        clouds = store.clouds([k.id for k in kfs], kinds)
        chunks = [transform_points(k.pose, np.vstack(list(clouds[k.id].values())).astype(np.float64))
                  for k in kfs if any(len(c) for c in clouds[k.id].values())]
        if chunks:
            c = voxel_downsample(np.vstack(chunks), voxel_m) if voxel_m > 0 else np.vstack(chunks)
            pts.append(c)
            ids.append(np.full(len(c), n, dtype=np.int32))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int32)
    return np.vstack(pts), np.concatenate(ids)


def export_map(store: MapStore, out: Path, sessions: list[str] | None = None, fmt: str = "tum",
               cloud: Path | None = None, kinds: tuple[str, ...] = ("edge", "surface"),
               voxel_m: float = 0.2) -> ExportResult:
    """Write ``out/<session>.<tum|txt>`` per session (and ``<session>_dgps``), plus ``cloud`` (PLY) if
    given (a relative ``cloud`` lands in ``out``). The folder is written under a temporary name and
    renamed to ``out`` when complete (replacing an existing one); an absolute ``cloud`` likewise."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(FORMATS)}, not '{fmt}'")
    voxel_m = check_voxel(voxel_m)
    for k in kinds:
        if k not in CLOUD_KINDS:
            raise ConfigError(f"cloud kind '{k}' unknown (kinds: {', '.join(CLOUD_KINDS)})")
    infos = store.sessions() if sessions is None else [store.session(n) for n in sessions]
    out = Path(out)
    with atomic_folder(out) as tmp:
        res = _export(store, tmp, infos, fmt)
        if cloud is not None:
            xyz, sid = map_cloud(store, [s.name for s in infos], kinds, voxel_m)
            if Path(cloud).is_absolute():
                with atomic_file(cloud) as tmp_cloud:
                    write_ply(tmp_cloud, xyz.astype(np.float32), {"session": sid})
                res.files.append(Path(cloud))
            else:
                write_ply(tmp / cloud, xyz.astype(np.float32), {"session": sid})
                res.files.append(out / cloud)
            res.cloud_points = len(xyz)
    res.files = [out / p.relative_to(tmp) if p.is_relative_to(tmp) else p for p in res.files]
    return res


def _export(store: MapStore, out: Path, infos: list, fmt: str) -> ExportResult:
    res = ExportResult()
    for s in infos:
        kfs = store.keyframes(s.id)
        stamps = [k.stamp for k in kfs]
        trajs = {s.name: Trajectory.from_list(stamps, [k.pose for k in kfs])}
        if kfs and all(k.dgps is not None for k in kfs):
            trajs[f"{s.name}_dgps"] = Trajectory.from_list(
                stamps, [k.dgps for k in kfs if k.dgps is not None])
        for name, tr in trajs.items():
            if fmt == "tum":
                path = out / f"{name}.tum"
                write_tum(path, tr)
            else:
                path = out / f"{name}.txt"
                write_kitti_poses(path, tr)
                np.savetxt(out / f"{name}_times.txt", tr.stamps, fmt="%.9f")
            res.files.append(path)
        res.keyframes += len(kfs)
    return res
