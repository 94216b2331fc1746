#!/usr/bin/env python
"""Is a candidate filter's multi-day map extension worse than the shipped filter's, beyond the noise?
(docs/segmentation.md, "Phase 3": the rule written before the runs; not a test, the verdict is printed.)

    .venv/bin/python tools/extension_noise.py --shipped E1 E2 E3 --candidate L1 L2 [--learned-key learned]

Each folder is the ``--out`` of one ``slam-movable experiment map-extension W1 W2 ... --filters learned``
run (one ``<world>/map_extension.json`` per world): the shipped runs differ by a harmless perturbation
(e.g. ``paper.fusion.removal_radius_m`` 0.1, 0.1001, 0.0999 m), the candidate runs are the new filter
(perturbed the same way). For every world and each figure F -- the learned fitness (m^2) and the
largest session keyframe MAE (m, the mapped first session left out) -- the candidate passes when

* mean(candidate F) <= max(shipped F), and
* max(candidate F) <= max(shipped F) + (max(shipped F) - min(shipped F)),

and every candidate run meets docs/RESULTS.md's targets (``slam_movable.eval.report``: fitness <= 0.05
m^2, at least 50 % under the unfiltered fitness of any folder that ran ``--filters none``, every
session <= 0.20 m). Exit code 0 when every clause holds, 1 otherwise; ``--json`` writes the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.eval.report import (  # noqa: E402  (docs/RESULTS.md's map-extension targets)
    TARGET_EXTENSION_FITNESS,
    TARGET_EXTENSION_IMPROVEMENT_PCT,
    TARGET_EXTENSION_SESSION_MAE_M,
)
from slam_movable.jsonio import write_json  # noqa: E402


def figures(folder: Path, world: str, key: str) -> tuple[float, float, float | None]:
    """(learned fitness, largest session keyframe MAE, unfiltered fitness or None) of one world."""
    path = folder / world / "map_extension.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no map_extension.json (is {folder} an experiment map-extension --out?)")
    results = json.loads(path.read_text())["results"]
    if key not in results:
        raise SystemExit(f"{path}: no '{key}' results (filters run: {', '.join(results)})")
    r = results[key]
    sessions = [s["mae"] for s in r["sessions"] if s["mode"] != "mapped" and s["mae"] is not None]
    if not sessions:
        raise SystemExit(f"{path}: no extended session with a keyframe MAE")
    unfiltered = results["none"]["fitness"] if "none" in results else None
    return float(r["fitness"]), float(max(sessions)), unfiltered


def judge(shipped: list[float], candidate: list[float]) -> tuple[bool, bool, float, float]:
    """(mean clause, max clause, mean bound, max bound) of one figure."""
    hi, lo = max(shipped), min(shipped)
    mean = sum(candidate) / len(candidate)
    return mean <= hi, max(candidate) <= 2 * hi - lo, hi, 2 * hi - lo


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shipped", type=Path, nargs="+", required=True,
                    help="map-extension --out folders of the shipped filter (at least two perturbations)")
    ap.add_argument("--candidate", type=Path, nargs="+", required=True,
                    help="map-extension --out folders of the candidate filter")
    ap.add_argument("--learned-key", default="learned", help="the filter's name in map_extension.json")
    ap.add_argument("--json", type=Path, help="write the table here")
    args = ap.parse_args(argv)
    if len(args.shipped) < 2:
        ap.error("--shipped needs at least two runs: their spread is the noise")
    worlds = sorted(p.name for p in args.shipped[0].iterdir() if (p / "map_extension.json").is_file())
    if not worlds:
        ap.error(f"{args.shipped[0]}: no <world>/map_extension.json")
    rows, ok_all = [], True
    for w in worlds:
        s = [figures(f, w, args.learned_key) for f in args.shipped]
        c = [figures(f, w, args.learned_key) for f in args.candidate]
        unfiltered = next((u for *_, u in s + c if u is not None), None)
        for k, name in ((0, "fitness m^2"), (1, "largest session MAE m")):
            sv, cv = [x[k] for x in s], [x[k] for x in c]
            mean_ok, max_ok, mean_bound, max_bound = judge(sv, cv)
            ok_all &= mean_ok and max_ok
            rows.append({"world": w, "figure": name, "shipped": sv, "candidate": cv, "mean_ok": mean_ok,
                         "max_ok": max_ok, "mean_bound": mean_bound, "max_bound": max_bound})
            print(f"{w} {name}: shipped {' / '.join(f'{v:.5f}' for v in sv)} | candidate "
                  f"{' / '.join(f'{v:.5f}' for v in cv)} | mean {sum(cv) / len(cv):.5f} <= "
                  f"{mean_bound:.5f}: {'yes' if mean_ok else 'NO'}; max {max(cv):.5f} <= {max_bound:.5f}: "
                  f"{'yes' if max_ok else 'NO'}")
        for folder, (fit, session, _) in zip(args.candidate, c, strict=True):
            improvement = 1.0 - TARGET_EXTENSION_IMPROVEMENT_PCT / 100.0
            targets = (fit <= TARGET_EXTENSION_FITNESS and session <= TARGET_EXTENSION_SESSION_MAE_M
                       and (unfiltered is None or fit <= improvement * unfiltered))
            ok_all &= targets
            base = "no unfiltered run given" if unfiltered is None else f"unfiltered {unfiltered:.5f}"
            print(f"  {folder}: targets {'met' if targets else 'MISSED'} (fitness {fit:.5f}, {base}, "
                  f"largest session {session:.3f} m)")
            rows.append({"world": w, "candidate_run": str(folder), "targets_met": targets})
    print("the candidate is no worse beyond the noise" if ok_all else "the candidate FAILS the rule")
    if args.json:
        write_json(args.json, {"shipped": [str(p) for p in args.shipped],
                               "candidate": [str(p) for p in args.candidate], "passes": ok_all, "rows": rows})
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
