"""Benchmark the parking-lot simulator: scans per second including writing, and the full 7-sequence set.

    .venv/bin/python tools/bench_sim.py [--frames N] [--sequence 04] [--full] [--probe DATASET] [--json PATH]

``--probe DATASET`` adds the issue's ICP probe (see :func:`icp_probe`).

``scans_per_s``: frames of one day-3 sequence (the most crowded) cast and written per second, after
the one-time set-up (world, plans, scene). ``full_set_s``: wall time of ``simulate`` for all seven
sequences (measured with ``--full``, else estimated from the set-up times and ``scans_per_s``).
The machine may be shared: the figures say what this run saw (``load_avg_1min``); ``cpu_ms_per_scan``
(process CPU time over all threads) is less sensitive to other users than the wall-clock figures.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from slam_movable.config import default_config
from slam_movable.jsonio import write_json
from slam_movable.sim import simulate
from slam_movable.sim.scenario import plan
from slam_movable.sim.sequence import SequenceSim
from slam_movable.sim.world import build_world
from slam_movable.sim.writer import SequenceWriter


def _deskew(ds, f) -> np.ndarray:
    """Points of frame ``f`` in the sensor frame at its stamp, with the poses of it and the next frame."""
    from scipy.spatial.transform import Rotation, Slerp

    j = min(f.index + 1, len(ds) - 1)
    if j == f.index or f.times is None:
        return f.points[:, :3].astype(np.float64)
    Ta, Tb = f.gt_pose, ds[j].gt_pose
    a = f.times.astype(np.float64) / (ds[j].stamp - f.stamp)
    R = Slerp([0, 1], Rotation.from_matrix([Ta[:3, :3], Tb[:3, :3]]))(a).as_matrix()
    t = Ta[:3, 3] + a[:, None] * (Tb[:3, 3] - Ta[:3, 3])
    w = np.einsum("nij,nj->ni", R, f.points[:, :3].astype(np.float64)) + t
    return (w - Ta[:3, 3]) @ Ta[:3, :3]


def icp_probe(root: Path, step: int = 25, seed: int = 0) -> dict:
    """The issue's quick probe on a data set: a map of 01 (every 5th scan at its DGPS pose), then
    Open3D point-to-plane ICP of every ``step``-th scan of 04-07 near 01's route from 1 m / 2 deg
    initial error; the share of scans ending more than 0.5 m off and the median error, with all points
    ("full") and with movable points removed from map and scans ("filtered"), on raw and on de-skewed
    scans."""
    import open3d as o3d
    from scipy.spatial.transform import Rotation

    from slam_movable import labels as sk
    from slam_movable.io import open_dataset

    out = {}
    reg = o3d.pipelines.registration
    for skew in ("raw", "deskewed"):
        for filt in (False, True):
            rng = np.random.default_rng(seed)

            def cloud(ds, f, filt=filt, skew=skew):
                p = _deskew(ds, f) if skew == "deskewed" else f.points[:, :3].astype(np.float64)
                return p[~sk.is_movable(f.labels)] if filt else p

            ds1 = open_dataset(Path(root) / "sequences" / "01")
            frames = [ds1[i] for i in range(0, len(ds1), 5)]
            pts = np.vstack([cloud(ds1, f) @ f.gt_pose[:3, :3].T + f.gt_pose[:3, 3] for f in frames])
            target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(0.2)
            target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
            route = np.array([f.gt_pose[:2, 3] for f in frames])
            errs = []
            for seq in ("04", "05", "06", "07"):
                ds = open_dataset(Path(root) / "sequences" / seq)
                for i in range(0, len(ds), step):
                    f = ds[i]
                    if np.min(np.linalg.norm(route - f.gt_pose[:2, 3], axis=1)) > 8.0:
                        continue
                    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud(ds, f))).voxel_down_sample(
                        0.3
                    )
                    d = rng.normal(0, 1, 3)
                    d[2] = 0.0
                    T0 = f.gt_pose.copy()
                    T0[:3, 3] += d / np.linalg.norm(d)
                    T0[:3, :3] = (
                        Rotation.from_euler("z", rng.normal(0, 2), degrees=True).as_matrix() @ T0[:3, :3]
                    )
                    r = reg.registration_icp(
                        src,
                        target,
                        1.0,
                        T0,
                        reg.TransformationEstimationPointToPlane(),
                        reg.ICPConvergenceCriteria(max_iteration=50),
                    )
                    errs.append(float(np.linalg.norm(r.transformation[:3, 3] - f.gt_pose[:3, 3])))
            e = np.array(errs)
            key = f"probe_{skew}_{'filtered' if filt else 'full'}"
            out[key + "_scans"] = len(e)
            out[key + "_frac_over_0p5m"] = round(float((e > 0.5).mean()), 3) if len(e) else None
            out[key + "_median_m"] = round(float(np.median(e)), 3) if len(e) else None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=None, help="frames to time (default: sim.bench.frames)")
    ap.add_argument("--sequence", default="04", help="sequence to time (default 04, day 3)")
    ap.add_argument("--full", action="store_true", help="also time the full 7-sequence set")
    ap.add_argument(
        "--probe",
        type=Path,
        default=None,
        metavar="DATASET",
        help="also run the ICP probe on a simulated data set (e.g. bench)",
    )
    ap.add_argument("--out", type=Path, default=None, help="scratch folder (default: a temp folder, removed)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    cfg = default_config()
    sc = cfg.sim
    frames = args.frames or sc.bench.frames
    scratch = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_sim_", dir="/tmp"))
    try:
        t0 = time.perf_counter()
        world = build_world(sc.seed, cfg)
        t_world = time.perf_counter() - t0
        t0 = time.perf_counter()
        plans = plan(world, cfg, sc.seed)
        t_plan = time.perf_counter() - t0
        p = next(q for q in plans if q.name == args.sequence)
        frames = min(frames, p.frames)
        t0 = time.perf_counter()
        sim = SequenceSim(world, p, cfg, sc.seed)
        sim.frame(0)  # first cast builds the BVH
        t_scene = time.perf_counter() - t0
        writer = SequenceWriter(scratch / "timed", p.name)
        n_points = []
        t_frame = 0.0
        c0 = time.process_time()
        t0 = time.perf_counter()
        for i in range(frames):
            a = time.perf_counter()
            stamp, T0, scan, boxes, _ = sim.frame_arrays(i)
            t_frame += time.perf_counter() - a
            writer.stamps.append(stamp)
            writer.poses.append(T0)
            writer.frame_files(i, scan.points, scan.labels, scan.times, scan.rings, boxes)
            n_points.append(len(scan.points))
        writer.close([], (sc.origin.lat0, sc.origin.lon0, sc.origin.alt0))
        loop = time.perf_counter() - t0
        cpu = time.process_time() - c0
        scans_per_s = frames / loop
        total_frames = sum(q.frames for q in plans)
        estimate = t_world + t_plan + len(plans) * t_scene + total_frames / scans_per_s
        figures = {
            "scans_per_s": round(scans_per_s, 2),
            "frame_ms_per_scan": round(1000 * t_frame / frames, 2),
            "ms_per_scan": round(1000 * loop / frames, 2),
            "cpu_ms_per_scan": round(1000 * cpu / frames, 2),  # all threads of this process
            "frames_timed": frames,
            "sequence": p.name,
            "points_per_scan_mean": int(np.mean(n_points)),
            "points_per_scan_min": int(np.min(n_points)),
            "points_per_scan_max": int(np.max(n_points)),
            "world_s": round(t_world, 3),
            "plan_s": round(t_plan, 3),
            "scene_s": round(t_scene, 3),
            "full_set_frames": total_frames,
            "full_set_s": round(estimate, 1),
            "full_set_measured": False,
            "cpus": os.cpu_count(),
            "load_avg_1min": round(os.getloadavg()[0], 2),
        }
        if args.full:
            t0 = time.perf_counter()
            simulate(scratch / "full", cfg=cfg, progress=False)
            figures["full_set_s"] = round(time.perf_counter() - t0, 1)
            figures["full_set_measured"] = True
    finally:
        if args.out is None:
            shutil.rmtree(scratch, ignore_errors=True)
    if args.probe is not None:
        figures.update(icp_probe(args.probe))
    for k, v in figures.items():
        print(f"{k:24s} {v}")
    if args.json:
        write_json(args.json, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
