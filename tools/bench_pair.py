#!/usr/bin/env python
"""A pair registration from ONE real scan moved by a known transform: ours vs KISS-ICP (not a test).

    .venv/bin/python tools/bench_pair.py ../shared/real/kitti-object-dev/training/velodyne/*.bin \\
        [--thin 0.15] [--move 1.0 0.2 2.0] [--json OUT]

The KITTI object frames are single scans, not sequences: there is no real second scan to register. So
the second scan is the first one moved by a known transform (``--move`` forward m, left m, yaw deg: the
sensor moved, the points are expressed in the new sensor frame), both copies thinned independently
(``--thin``: one point per voxel, the second grid shifted by half a voxel, so no point is in both
copies) and shuffled, 1 cm noise added to the second. Each method runs two frames from rest; the
error of its second pose against the known transform is printed. This checks registration on real
geometry, not drift over a drive.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.config import default_config  # noqa: E402
from slam_movable.features.extractor import FeatureExtractor  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.odometry.odometry import Odometry, exp_so3_r3, log_so3_r3  # noqa: E402
from slam_movable.types import Frame, invert  # noqa: E402


def thin(xyz: np.ndarray, voxel: float, offset: float, rng: np.random.Generator) -> np.ndarray:
    if voxel <= 0:
        return xyz[rng.permutation(len(xyz))]
    key = np.floor((xyz + offset) / voxel).astype(np.int64)
    key -= key.min(axis=0)
    dims = key.max(axis=0) + 1
    _, first = np.unique((key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2], return_index=True)
    return xyz[first[rng.permutation(len(first))]]


def errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    e = log_so3_r3(invert(T_true) @ T_est)
    return float(np.linalg.norm(e[3:])), float(np.degrees(np.linalg.norm(e[:3])))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scans", nargs="+", type=Path)
    ap.add_argument("--thin", type=float, default=0.15)
    ap.add_argument("--move", type=float, nargs=3, default=(1.0, 0.2, 2.0), metavar=("FWD", "LEFT", "YAW"))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    from kiss_icp.config import load_config as kiss_load_config
    from kiss_icp.kiss_icp import KissICP

    cfg = default_config()
    fwd, left, yaw = args.move
    T = exp_so3_r3(np.array([0.0, 0.0, np.radians(yaw), fwd, left, 0.0]))  # T_first_second
    rows = []
    for path in args.scans:
        rng = np.random.default_rng(0)
        pts = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        a = thin(pts, args.thin, 0.0, rng)
        b = thin(pts, args.thin, 0.5 * args.thin, rng)
        b = (b - T[:3, 3]) @ T[:3, :3] + rng.normal(0, 0.01, b.shape)  # in the second sensor frame
        row = {"scan": path.name, "points": [len(a), len(b)]}
        for mode in ("auto", "features"):  # features: the LeGO-LOAM path forced (no GICP, no rescue)
            c = cfg.replace("odometry", cloud={**cfg.odometry.cloud.model_dump(), "mode": mode,
                                               "rescue_failed_frames": mode == "auto"})
            ex, odo = FeatureExtractor(c), Odometry(c)
            edges = []
            for i, xyz in enumerate((a, b)):
                f = Frame(i, 0.1 * i, np.column_stack([xyz, np.zeros(len(xyz))]).astype(np.float32))
                feats = ex(odo.deskew(f))
                edges.append(len(feats.edges))
                odo.register(feats)
            t, r = errors(odo.pose, T)
            row[f"ours_{mode}"] = {"mode": odo.mode, "switch": odo.switch, "edges": edges, "m": t, "deg": r}
        kiss = KissICP(kiss_load_config(None))
        kiss.register_frame(a, np.zeros(0))
        kiss.register_frame(b, np.zeros(0))
        kiss_t, kiss_r = errors(kiss.last_pose, T)
        row.update(kiss_m=kiss_t, kiss_deg=kiss_r)
        rows.append(row)
        o, f = row["ours_auto"], row["ours_features"]
        print(f"{path.name}: {len(a)}/{len(b)} points | ours ({o['mode']}) {o['m']:.3f} m "
              f"{o['deg']:.3f} deg | "
              f"features forced ({f['edges'][1]} edges) {f['m']:.3f} m {f['deg']:.3f} deg | "
              f"KISS-ICP {kiss_t:.3f} m {kiss_r:.3f} deg")
    if args.json:
        write_json(args.json, {"move": args.move, "thin": args.thin, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
