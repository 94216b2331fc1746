"""Diagnostics of a map file's graph: sessions, keyframes, factors by type, map-match fitness statistics,
extent; and the graph as g2o (``gtsam.writeG2o``).

Map-match factors (written by map extension) store the match's PCL fitness (m^2) after the 16 values
of the relative pose; older ones without it are counted but have no fitness.
"""

from __future__ import annotations

import csv
from pathlib import Path

import gtsam
import numpy as np

from slam_movable.config import Config
from slam_movable.errors import SlamMovableError
from slam_movable.mapping.store import MapMatchRecord, MapStore
from slam_movable.outputs import atomic_file


def _stats(v: np.ndarray) -> dict | None:
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return None
    return {"n": len(v), "mean": float(v.mean()), "median": float(np.median(v)), "min": float(v.min()),
            "max": float(v.max()), "p95": float(np.percentile(v, 95))}


def graph_info(store: MapStore) -> dict:
    """Per session: letter, keyframes, pose source, factors by type, path length (m), map matches (count,
    fitness stats m^2, sessions matched); over the map: extent (x/y/z min/max m) and totals."""
    sessions = []
    allpos = []
    totals: dict[str, int] = {}
    for s in store.sessions():
        kfs = store.keyframes(s.id)
        pos = np.array([k.pose[:3, 3] for k in kfs]) if kfs else np.zeros((0, 3))
        allpos.append(pos)
        facs = store.factors(s.id)
        by_type: dict[str, int] = {}
        for f in facs:
            by_type[f.type] = by_type.get(f.type, 0) + 1
            totals[f.type] = totals.get(f.type, 0) + 1
        mm = [f for f in facs if f.type == "map_match"]
        fit = np.array([r.fitness for r in (f.record for f in mm)
                        if isinstance(r, MapMatchRecord) and r.fitness is not None])
        targets: dict[str, int] = {}
        for f in mm:
            c = chr(gtsam.Symbol(f.key1).chr())
            targets[c] = targets.get(c, 0) + 1
        dgps_err = None
        if kfs and all(k.dgps is not None for k in kfs):
            dgps_err = float(np.mean([np.linalg.norm(k.pose[:3, 3] - k.dgps[:3, 3]) for k in kfs
                                       if k.dgps is not None]))
        sessions.append({
            "name": s.name, "letter": s.letter, "keyframes": len(kfs), "pose_source": s.pose_source,
            "source": s.source, "factors": by_type,
            "path_length_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()) if len(pos) > 1
            else 0.0,
            "map_matches": len(mm), "map_matches_to": targets, "map_match_fitness": _stats(fit),
            "keyframes_with_gps": sum(k.gps is not None for k in kfs),
            "mae_vs_dgps_m": dgps_err,
        })
    P = np.vstack(allpos) if allpos else np.zeros((0, 3))
    extent = None
    if len(P):
        extent = {"min": P.min(0).tolist(), "max": P.max(0).tolist(), "size": (P.max(0) - P.min(0)).tolist()}
    return {"map": str(store.path), "sessions": sessions, "keyframes": len(P), "factors": totals,
            "extent_m": extent}


def format_info(info: dict) -> str:
    """Human-readable table of :func:`graph_info`."""
    lines = [f"{info['map']}: {len(info['sessions'])} sessions, {info['keyframes']} keyframes"]
    for s in info["sessions"]:
        f = s["map_match_fitness"]
        fit = "" if f is None else (f", fitness mean {f['mean']:.3f} median {f['median']:.3f} "
                                    f"max {f['max']:.3f} m^2")
        to = ", ".join(f"{k}:{v}" for k, v in sorted(s["map_matches_to"].items()))
        err = "" if s["mae_vs_dgps_m"] is None else f", vs DGPS {s['mae_vs_dgps_m']:.3f} m"
        facs = ", ".join(f"{k} {v}" for k, v in sorted(s["factors"].items())) or "none"
        lines.append(f"  {s['letter']} {s['name']}: {s['keyframes']} keyframes ({s['pose_source']}), "
                     f"{s['path_length_m']:.1f} m, factors: {facs}; map matches {s['map_matches']}"
                     + (f" (to {to})" if to else "") + fit + err)
    e = info["extent_m"]
    if e is not None:
        lines.append("  extent x {:.1f}..{:.1f}  y {:.1f}..{:.1f}  z {:.1f}..{:.1f} m".format(
            e["min"][0], e["max"][0], e["min"][1], e["max"][1], e["min"][2], e["max"][2]))
    return "\n".join(lines)


def write_g2o(store: MapStore, cfg: Config, path: Path) -> int:
    """Write the map's pose graph as g2o (``gtsam.writeG2o``): every keyframe a VERTEX_SE3:QUAT, every
    odometry and map-match factor an EDGE_SE3:QUAT (robust kernels dropped: g2o has none in gtsam's
    writer; priors and GPS factors are not g2o edges and are left out). g2o ids are integers, so keys
    are renumbered 0..N-1; ``<path>.keys.csv`` maps each id to its gtsam key name (``a12``). Returns the
    number of edges."""
    from slam_movable.graph.map_factors import map_session_factors

    values, factors, _ = map_session_factors(store, cfg, store.sessions()[0] if store.sessions() else None)
    ids = {k: i for i, k in enumerate(sorted(values))}
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k, i in ids.items():
        v.insert(i, gtsam.Pose3(values[k]))
    n = 0
    for j in range(factors.size()):
        f = factors.at(j)
        if not isinstance(f, gtsam.BetweenFactorPose3):
            continue
        k1, k2 = f.keys()
        model = f.noiseModel()
        if isinstance(model, gtsam.noiseModel.Robust):
            model = model.noise()
        if not isinstance(model, gtsam.noiseModel.Gaussian):
            raise TypeError(f"factor {j}: a {type(model).__name__} noise model has no covariance")
        cov = np.asarray(model.covariance())
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        g.add(gtsam.BetweenFactorPose3(ids[k1], ids[k2], f.measured(), noise))
        n += 1
    path = Path(path)
    with atomic_file(path) as tmp, atomic_file(Path(f"{path}.keys.csv")) as tmp_keys:
        try:
            gtsam.writeG2o(g, v, str(tmp))
        except (RuntimeError, ValueError) as exc:
            raise SlamMovableError(f"{path}: gtsam.writeG2o failed ({exc})") from exc
        with open(tmp_keys, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["g2o_id", "key"])
            for k, i in ids.items():
                w.writerow([i, gtsam.Symbol(k).string()])
    return n
