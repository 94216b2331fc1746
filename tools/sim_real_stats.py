"""Real-vs-simulated LiDAR statistics behind the simulator's profile ``kitti`` (docs/simulator.md):

    .venv/bin/python tools/sim_real_stats.py [--real DIR] [--seed 777 --sequence 05 --frames 8]
                                            [--profile default|kitti] [--json PATH]

Every figure is taken in the real scans' crop (the front camera: +-41 deg azimuth, elevation >= -15.5
deg): reflectivity quantiles and zero-return shares per group (ground = static points below -1.45 m,
other static, movable) and per range band; the ground-row occupancy of the front-view image (no-return
beams); the plane-fit residual of near ground points (range noise); the elevation histogram's peaks
(laser table). Real: a KITTI object folder (default ``../shared/real/kitti-object-dev``; the tool
stops with a note when there is none). Sim: ``--frames`` scans of ``--sequence`` of world ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from slam_movable.config import load_config
from slam_movable.jsonio import write_json
from slam_movable.segmentation.masks import ground_truth, scored
from slam_movable.segmentation.projection import FrontViewGrid
from slam_movable.types import Frame

BANDS = ((0, 10), (10, 20), (20, 40), (40, 80))


def crop(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """Points of the camera crop and their movable mask (unscored points left out)."""
    p = frame.points
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    el = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    keep = (np.abs(az) <= 41.0) & (el >= -15.5) & scored(frame)
    return p[keep], ground_truth(frame)[keep]


def describe(r: np.ndarray) -> dict:
    if not len(r):
        return {"n": 0}
    return {"n": len(r), "zero": float(np.mean(r == 0)),
            "q": [round(float(v), 3) for v in np.quantile(r, [0.05, 0.25, 0.5, 0.75, 0.95])]}


def reflectivity_stats(P: np.ndarray, M: np.ndarray) -> dict:
    rng = np.hypot(P[:, 0], P[:, 1])
    ground = P[:, 2] < -1.45
    out = {"all": describe(P[:, 3]), "movable": describe(P[M, 3]), "ground": describe(P[ground & ~M, 3]),
           "other_static": describe(P[~ground & ~M, 3])}
    for a, b in BANDS:
        out[f"static_{a}_{b}m"] = describe(P[(rng >= a) & (rng < b) & ~M, 3])
    return out


def ground_row_occupancy(frame: Frame, grid: FrontViewGrid, table: np.ndarray) -> float:
    rows = np.flatnonzero((table <= -9.5) & (table >= -14.5))
    img = grid.project(Frame(0, 0.0, frame.points, source=frame.source)).image[0] > 0
    phi = 180.0 - (np.arange(grid.width) + 0.5) * 360.0 / grid.width
    return float(img[np.ix_(rows, np.abs(phi) <= 38.0)].mean())


def ground_residual(p: np.ndarray) -> float:
    """Median over 1 m cells of the plane-fit residual of ground points 5-15 m ahead (m)."""
    m = (p[:, 0] > 5) & (p[:, 0] < 15) & (np.abs(p[:, 1]) < 4) & (p[:, 2] < -1.3)
    q = p[m]
    key = (np.floor(q[:, 0]) * 100 + np.floor(q[:, 1])).astype(int)
    res = []
    for k in np.unique(key):
        c = q[key == k]
        if len(c) >= 15:
            A = np.c_[c[:, 0], c[:, 1], np.ones(len(c))]
            sol, *_ = np.linalg.lstsq(A, c[:, 2], rcond=None)
            res.append(float(np.std(c[:, 2] - A @ sol)))
    return float(np.median(res)) if res else float("nan")


def elevation_peaks(frames: list[Frame], min_range: float = 10.0) -> list[float]:
    from scipy.signal import find_peaks

    el = []
    for f in frames:
        p = f.points[np.linalg.norm(f.points[:, :3], axis=1) > min_range]
        el.append(np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))))
    h, b = np.histogram(np.concatenate(el), bins=np.arange(-16, 4.5, 0.025))
    pk, _ = find_peaks(np.convolve(h, [1, 2, 1], "same"), distance=6, prominence=10)
    return [round(float(v), 2) for v in ((b[:-1] + b[1:]) / 2)[pk]]


def stats(frames: list[Frame], grid: FrontViewGrid, table: np.ndarray) -> dict:
    P, M = zip(*(crop(f) for f in frames), strict=True)
    return {"frames": len(frames), "reflectivity": reflectivity_stats(np.concatenate(P), np.concatenate(M)),
            "ground_row_occupancy": [round(ground_row_occupancy(f, grid, table), 3) for f in frames],
            "ground_residual_m": [round(ground_residual(f.points), 4) for f in frames],
            "elevation_peaks_deg": elevation_peaks(frames)}


def main(argv: list[str] | None = None) -> int:
    from slam_movable.segmentation.gap import default_real

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--sequence", default="05")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--profile", default="default")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    cfg = load_config().replace("sim", profile=args.profile)
    grid = FrontViewGrid.from_config(cfg)
    table = np.asarray(cfg.sensor.elevations_deg)
    real = args.real or default_real()
    out: dict = {}
    if real is None or not Path(real).is_dir():
        print("real KITTI frames not found (../shared/real/kitti-object-dev): real statistics skipped")
    else:
        from slam_movable.io.detect import open_dataset

        ds = open_dataset(real)
        out["real"] = stats([ds[i] for i in range(len(ds))], grid, table) | {"path": str(real)}
    from slam_movable.sim.training_frames import plan_sim_frames, sim_frames

    items = plan_sim_frames(cfg, [args.seed], 1, sequences=[args.sequence])
    picks = [items[i] for i in np.linspace(0, len(items) - 1, args.frames).astype(int)]
    out["sim"] = stats(list(sim_frames(cfg, picks)), grid, table) | {
        "seed": args.seed, "sequence": args.sequence, "profile": args.profile}
    print(json.dumps(out, indent=1))
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
