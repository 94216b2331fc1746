"""Benchmark the registration backends (small_gicp vs Open3D, ICP / point-to-plane / GICP) on the job
they do in re-localization: a filtered scan's features against the map submap, from the DGPS pose
perturbed by a drift-sized error. Prints time per match and the remaining error; ``--json`` saves them.

    .venv/bin/python tools/bench_registration.py bench --map MAP.db --sequence 03 --frames 40

The machine is shared: read the times as relative (same run, same load).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from slam_movable.config import default_config
from slam_movable.io import open_dataset
from slam_movable.jsonio import write_json
from slam_movable.localization.relocalize import crop_range
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.registration.icp import register
from slam_movable.types import invert, make_pose, rotation_angle

VARIANTS = [("small_gicp", "gicp"), ("small_gicp", "icp"), ("small_gicp", "plane_icp"),
            ("open3d", "gicp"), ("open3d", "icp"), ("open3d", "plane_icp")]


def perturbation(rng: np.random.Generator, trans_m: float, yaw_deg: float) -> np.ndarray:
    a = np.radians(rng.uniform(-yaw_deg, yaw_deg))
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    t = rng.normal(size=3) * [1, 1, 0.2]
    return make_pose(R, t / np.linalg.norm(t) * trans_m)


def deskew_with_truth(frame, next_frame, period: float) -> np.ndarray:
    """The frame's points moved to the sensor frame at its stamp with the DGPS motion to the next frame
    (constant velocity over the sweep): the benchmark compares registration, not deskewing."""
    from scipy.spatial.transform import Rotation

    xyz = frame.xyz.astype(np.float64)
    if frame.times is None or next_frame is None:
        return xyz
    d = invert(frame.gt_pose) @ next_frame.gt_pose
    w = Rotation.from_matrix(d[:3, :3]).as_rotvec()
    s = (frame.times.astype(np.float64) / period)[:, None]
    return Rotation.from_rotvec(s * w).apply(xyz) + s * d[:3, 3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--map", type=Path, required=True)
    ap.add_argument("--sequence", default="03")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--filter", default="oracle")
    ap.add_argument("--offset-m", type=float, default=0.5)
    ap.add_argument("--yaw-deg", type=float, default=3.0)
    ap.add_argument("--no-deskew", action="store_true", help="match the raw (skewed) sweeps")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from slam_movable.loops.frontend import FrontEnd, match_source

    cfg = default_config()
    ds = open_dataset(args.data, sequence=args.sequence)
    with MapStore(args.map) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    fe = FrontEnd.build(cfg, args.filter)
    step = max(1, len(ds) // args.frames)
    rng = np.random.default_rng(0)
    jobs = []
    for i in range(0, len(ds) - 1, step)[: args.frames]:
        f = ds[i]
        if prior.distance_to_map(f.gt_pose[:2, 3])[0] > cfg.localization.overlap_m:
            continue
        static = fe.movable_filter(f).static
        if not args.no_deskew:
            static.points[:, :3] = deskew_with_truth(static, ds[i + 1], cfg.sensor.period_s)
        src = crop_range(match_source(fe.extractor(static), cfg), cfg.localization.fitness.source_range_m)
        jobs.append((f.gt_pose, src, f.gt_pose @ perturbation(rng, args.offset_m, args.yaw_deg)))
    results = {}
    for backend, method in VARIANTS:
        vcfg = cfg.replace("localization", icp={"backend": backend, "method": method})
        p = vcfg.localization.icp
        errs, errs_xy, rots, ms, fits, prep = [], [], [], [], [], []
        for gt, src, init in jobs:
            t0 = time.perf_counter()
            target = prior.submap(gt[:2, 3], vcfg.localization.reloc.submap_radius_m, p).target
            prep.append((time.perf_counter() - t0) * 1e3)
            r = register(src, target, init, vcfg.localization.fitness.max_range_m)
            e = invert(gt) @ r.T
            errs.append(float(np.linalg.norm(e[:3, 3])))
            errs_xy.append(float(np.linalg.norm(r.T[:2, 3] - gt[:2, 3])))
            rots.append(float(np.degrees(rotation_angle(e))))
            ms.append(r.time_ms)
            fits.append(r.fitness)
        name = f"{backend}/{method}"
        results[name] = {"matches": len(jobs), "ms_mean": float(np.mean(ms)),
                         "ms_median": float(np.median(ms)), "target_build_ms_mean": float(np.mean(prep)),
                         "trans_err_m_mean": float(np.mean(errs)),
                         "trans_err_m_p90": float(np.percentile(errs, 90)),
                         "xy_err_m_mean": float(np.mean(errs_xy)),
                         "rot_err_deg_mean": float(np.mean(rots)), "fitness_mean": float(np.mean(fits)),
                         "accepted": int(np.sum(np.array(fits) < cfg.paper.localization.reloc_fitness_max))}
        r = results[name]
        print(f"{name:22s} {r['ms_mean']:7.1f} ms/match (target {r['target_build_ms_mean']:6.1f} ms)  "
              f"err {r['trans_err_m_mean']:.3f} m (p90 {r['trans_err_m_p90']:.3f}, "
              f"x/y {r['xy_err_m_mean']:.3f}) "
              f"{r['rot_err_deg_mean']:.3f} deg"
              f"  fitness {r['fitness_mean']:.3f}  accepted {r['accepted']}/{len(jobs)}")
    if args.json:
        write_json(args.json, {"args": {k: str(v) for k, v in vars(args).items()}, "results": results})


if __name__ == "__main__":
    main()
