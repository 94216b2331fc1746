"""Benchmark of the issue's target: map from one sequence, localize another, report MAE (online / final),
first_reloc, n_reloc against the frames that overlap the map, fps per stage and iSAM2 update times.

    .venv/bin/python tools/bench_localize.py bench --map-seq 01 --seq 03 --filter oracle \
        --out /tmp/bench_loc --json /tmp/bench_loc.json

Builds ``OUT/map.db`` (unless ``--map`` names an existing one), writes the run folder ``OUT/run`` as
``slam-movable localize`` does, and prints one summary. The machine is shared: times are indicative.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from slam_movable.config import load_config
from slam_movable.eval.run_folder import write_run
from slam_movable.io import open_dataset
from slam_movable.jsonio import write_json
from slam_movable.loops.localization import localize
from slam_movable.loops.mapping import build_map
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore

TARGETS = {"mae_online_max_m": 0.30, "first_reloc_max": 10, "reloc_ratio_overlap_min": 0.80}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--map-seq", default="01")
    ap.add_argument("--seq", default="03")
    ap.add_argument("--filter", default="oracle", choices=["learned", "oracle", "none"])
    ap.add_argument("--map", type=Path, help="existing map file (else OUT/map.db is built)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--config", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")

    cfg = load_config(args.config)
    args.out.mkdir(parents=True, exist_ok=True)
    map_path = args.map or args.out / "map.db"
    build = None
    if args.map is None:
        map_path.unlink(missing_ok=True)
        with MapStore(map_path, create=True) as store:
            b = build_map(open_dataset(args.data, sequence=args.map_seq), store, cfg, args.filter,
                          f"seq{args.map_seq}", show_progress=not args.quiet)
        build = {"keyframes": b.keyframes, "frames": b.frames, "seconds": b.seconds,
                 "fps": b.frames / b.seconds, "stage_ms": b.stage_ms}
    with MapStore(map_path) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    res = localize(open_dataset(args.data, sequence=args.seq), prior, cfg, args.filter,
                   show_progress=not args.quiet)
    m = write_run(args.out / "run", res, cfg, prior, {"run": f"seq {args.seq} in map of seq {args.map_seq}",
                                                       "filter": args.filter, "map": str(map_path)})
    upd = np.asarray(res.update_ms) if res.update_ms else np.zeros(1)
    summary = {
        "map_seq": args.map_seq, "seq": args.seq, "filter": args.filter, "frames": m["frames"],
        "first_reloc": m["first_reloc"], "n_reloc": m["n_reloc"], "n_overlap": m.get("n_overlap"),
        "reloc_ratio_overlap": m.get("reloc_ratio_overlap"), "mae_online": m["mae_online"],
        "mae_final": m["mae_final"], "fps": m["fps"], "stage_ms_per_frame": m["stage_ms_per_frame"],
        "isam2_update_ms": {"mean": float(upd.mean()), "median": float(np.median(upd)),
                            "p95": float(np.percentile(upd, 95)), "max": float(upd.max())},
        "graph": m["graph"], "build": build, "targets": TARGETS,
    }
    summary["meets"] = {
        "mae_online": m["mae_online"] is not None and m["mae_online"] <= TARGETS["mae_online_max_m"],
        "first_reloc": m["first_reloc"] is not None and m["first_reloc"] <= TARGETS["first_reloc_max"],
        "n_reloc": (m.get("reloc_ratio_overlap") or 0.0) >= TARGETS["reloc_ratio_overlap_min"],
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        write_json(args.json, summary)


if __name__ == "__main__":
    main()
