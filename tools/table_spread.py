#!/usr/bin/env python
"""The spread of a whole-length Table I between two runs that differ only by numerical noise: how far a
result moves from one machine to another on the same code.

    .venv/bin/python tools/table_spread.py --data bench --ref T --out S [--sigma 1e-7] [--seed 0] \\
        [--methods filtered,full] [--workers 2] [--report-only]

``--ref`` is a finished ``slam-movable experiment table1 DATA --out T`` folder. Its GT-Maps
(``T/maps/*.db``) are copied into ``S/maps`` with every keyframe's position moved by N(0, sigma) per
axis (default 1e-7 m: two machines' first-day maps of the same code differed by that much, as their
floating point differs), and the same table is run into ``S`` on them (``experiment table1 DATA --out
S``, the maps reused). Everything downstream of the maps -- every ICP, every iSAM2 update -- then
runs on inputs as different as two machines make them, so the table moves as much as it would move
between machines. ``S/spread.json`` and ``S/spread.md`` give per pair and method the two MAEs (and
after the initial pose), 1st_r and #_r, their differences, and per method the largest and the median
difference; and for each pair whether "Filtered beats Full" holds in both runs. A difference between
two methods or two versions smaller than this spread is not a result.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.eval.report import spread_lines  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402

FIELDS = ("mae", "mae_after_first_reloc", "mae_z", "first_reloc", "n_reloc", "accepted_over_1m",
          "accepted_error_max_m")


def perturb_maps(ref: Path, out: Path, sigma: float, seed: int) -> list[dict]:
    """``ref/maps/*.db`` copied into ``out/maps``, every keyframe's position moved by N(0, sigma)."""
    from slam_movable.mapping.store import MapStore, journal_of

    rng = np.random.default_rng(seed)
    done = []
    (out / "maps").mkdir(parents=True, exist_ok=True)
    for src in sorted((ref / "maps").glob("*.db")):
        dst = out / "maps" / src.name
        if dst.exists():
            done.append({"map": src.name, "reused": True})
            continue
        if journal_of(src).exists():
            raise SystemExit(f"{src}: has a journal (a write in progress or interrupted); open it once first")
        tmp = dst.with_name(dst.name + ".tmp")
        shutil.copy2(src, tmp)
        with MapStore(tmp) as store:
            kfs = store.keyframes()
            poses = {}
            for kf in kfs:
                T = kf.pose.copy()
                T[:3, 3] += rng.normal(0.0, sigma, 3)
                poses[kf.id] = T
            store.replace_poses(poses)
        tmp.rename(dst)
        done.append({"map": src.name, "keyframes": len(kfs), "sigma_m": sigma})
    return done


def _rows(table: dict) -> dict[tuple[str, str], dict]:
    return {(r["map"], r["sequence"]): r for r in table["rows"]}


def compare(ref: dict, new: dict, methods: list[str]) -> dict:
    a, b = _rows(ref), _rows(new)
    pairs = []
    for key in sorted(set(a) & set(b)):
        row = {"map": key[0], "sequence": key[1]}
        for m in methods:
            ra, rb = a[key].get(m), b[key].get(m)
            if not ra or not rb:
                continue
            row[m] = {f: [ra.get(f), rb.get(f)] for f in FIELDS}
            row[m]["d_mae"] = abs(float(ra["mae"]) - float(rb["mae"]))
            after = "mae_after_first_reloc"
            row[m]["d_mae_after"] = abs(float(ra[after]) - float(rb[after]))
        if "filtered" in row and "full" in row:
            row["filtered_beats_full"] = [row["filtered"]["mae"][i] < row["full"]["mae"][i] for i in (0, 1)]
        pairs.append(row)
    summary = {}
    for m in methods:
        d = [p[m]["d_mae"] for p in pairs if m in p]
        da = [p[m]["d_mae_after"] for p in pairs if m in p]
        if d:
            worst = max((p for p in pairs if m in p), key=lambda p: p[m]["d_mae"])
            summary[m] = {"pairs": len(d), "d_mae_max": max(d), "d_mae_median": statistics.median(d),
                          "d_mae_after_max": max(da), "d_mae_after_median": statistics.median(da),
                          "worst_pair": f"{worst['map']}/{worst['sequence']}",
                          "pairs_bit_identical": sum(1 for x in d if x == 0.0)}
    flips = [f"{p['map']}/{p['sequence']}" for p in pairs
             if "filtered_beats_full" in p and len(set(p["filtered_beats_full"])) > 1]
    return {"pairs": pairs, "summary": summary, "filtered_beats_full_flips": flips}


def markdown(res: dict, cmd: str) -> str:
    lines = [f"# Spread between two runs of one table ({res['sigma_m']:g} m on every map keyframe)", "",
             f"Command: `{cmd}`; {res['date_utc']}; reference `{res['ref']}`.", "",
             "| GT-Map | seq | method | MAE ref | MAE rerun | diff | after 1st_r ref | rerun | 1st_r | #_r |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for p in res["pairs"]:
        for m in res["methods"]:
            if m not in p:
                continue
            r = p[m]
            lines.append(f"| {p['map']} | {p['sequence']} | {m} | {r['mae'][0]:.3f} | {r['mae'][1]:.3f} | "
                         f"{r['d_mae']:.3f} | {r['mae_after_first_reloc'][0]:.3f} | "
                         f"{r['mae_after_first_reloc'][1]:.3f} | "
                         f"{r['first_reloc'][0]} / {r['first_reloc'][1]} | "
                         f"{r['n_reloc'][0]} / {r['n_reloc'][1]} |")
    lines += ["", *spread_lines(res)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--ref", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--sigma", type=float, default=1e-7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default="filtered,full")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    ref_table = json.loads((args.ref / "table1.json").read_text())
    maps = []
    if not args.report_only:
        maps = perturb_maps(args.ref, args.out, args.sigma, args.seed)
        from slam_movable.cli import main as cli

        rc = cli(["experiment", "table1", str(args.data), "--out", str(args.out), "--methods", args.methods,
                  "--workers", str(args.workers), "-q"])
        if rc != 0:
            return rc
    res = compare(ref_table, json.loads((args.out / "table1.json").read_text()), methods)
    cmd = " ".join(["tools/table_spread.py", *(argv if argv is not None else sys.argv[1:])])
    res.update({"sigma_m": args.sigma, "seed": args.seed, "ref": str(args.ref), "methods": methods,
                "maps": maps, "command": cmd, "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())})
    write_json(args.out / "spread.json", res)
    md = markdown(res, cmd)
    (args.out / "spread.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
