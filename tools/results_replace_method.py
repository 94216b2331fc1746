"""Replace one method's runs in a committed Table I with a newer whole-length run of that method alone.

    .venv/bin/python tools/results_replace_method.py docs/results/table1.json NEW_OUT/table1.json \
        --method filtered --out docs/results [--name table1.json] [--command "..."]

Used when only one method changed: new shipped segmentation weights change the Filtered runs (and the
learned map extension) and nothing else, since the other methods never run the learned filter. The
table's other methods are kept as they are; the rows of ``--method`` come from the new table (same
pairs, same data set, else an error); improvements and the per-map means are recomputed by
``eval.experiments.summarise``, as ``experiment table1`` computes them, and ``table1.{md,json,csv}``
and ``table1_mae.png`` are rewritten under ``--out``. The table records what was replaced and from
where (``replaced``); say it in words in ``docs/results/notes.json``, then run ``slam-movable experiment
report``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from pathlib import Path

from slam_movable.eval.experiments import summarise, write_table


def replace_method(old: dict, new: dict, method: str) -> dict:
    """``old`` with the rows of ``method`` taken from ``new`` (both ``table1.json`` dicts)."""
    if method not in old["method_keys"]:
        raise SystemExit(f"the old table has no method '{method}' (it has {', '.join(old['method_keys'])})")
    if method not in new["method_keys"]:
        raise SystemExit(f"the new table has no method '{method}' (it has {', '.join(new['method_keys'])})")
    if Path(old["data"]).name != Path(new["data"]).name:
        raise SystemExit(f"different data sets: {old['data']} and {new['data']}")
    fresh = {(r["map"], r["sequence"]): r[method] for r in new["rows"]}
    missing = [f"{m}/{s}" for m, s in ((r["map"], r["sequence"]) for r in old["rows"]) if (m, s) not in fresh]
    if missing:
        raise SystemExit(f"the new table lacks the pairs {', '.join(missing)} of method '{method}'")
    out = json.loads(json.dumps(old))
    for r in out["rows"]:
        r[method] = fresh[(r["map"], r["sequence"])]
    out["means"] = summarise(out["rows"], out["method_keys"])
    out["missing"] = [m for m in old.get("missing", []) if m[2] != method] + \
                     [m for m in new.get("missing", []) if m[2] == method]
    out.setdefault("replaced", []).append({
        "method": method, "from_command": new.get("command"), "from_date_utc": new.get("date_utc"),
        "previous_date_utc": old.get("date_utc"),
        "merged_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", type=Path, help="the committed table1.json")
    ap.add_argument("new", type=Path, help="table1.json of the newer run of --method")
    ap.add_argument("--method", required=True)
    ap.add_argument("--out", type=Path, required=True, help="folder for table1.{md,json,csv}, table1_mae.png")
    ap.add_argument("--name", default="table1.json", help="file name of the table under --out")
    ap.add_argument("--command", default=None, help="the table's command line to record (default: the old)")
    args = ap.parse_args(argv)
    table = replace_method(json.loads(args.old.read_text()), json.loads(args.new.read_text()), args.method)
    if args.command:
        table["command"] = args.command
    args.out.mkdir(parents=True, exist_ok=True)
    if args.name == "table1.json":
        write_table(args.out, table)
    else:  # a second world's table (table1_seedNNNN.json): the JSON alone, as the report reads it
        from slam_movable.jsonio import write_json

        write_json(args.out / args.name, table)
    print(f"{args.method} replaced in {args.out / args.name}")
    for r in table["rows"]:
        print(f"  {r['map']}/{r['sequence']}: {args.method} MAE {r[args.method]['mae']:.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
