"""tools/results_replace_method.py: one method's rows of a committed Table I replaced by a newer run of
that method alone; the other methods kept, improvements and means recomputed as build_table does."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from slam_movable.eval.experiments import build_table

TOOL = Path(__file__).resolve().parent.parent / "tools" / "results_replace_method.py"


def _tool():
    spec = importlib.util.spec_from_file_location("results_replace_method", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(mae: float, first: int = 0) -> dict:
    return {"mae_online": mae, "mae_online_after_first_reloc": mae, "first_reloc": first, "n_reloc": 100,
            "frames": 300, "first_overlap": 0, "accepted_over_1m": 0, "accepted_error_max_m": 0.1,
            "integrity": {"integrity_lost": 0, "reinitialised": 0, "ambiguous": 0}}


def table(results: dict, methods: list[str], data: str = "/x/bench") -> dict:
    t = build_table([("01", "02"), ("01", "06")], methods, results)
    t.update(command="slam-movable experiment table1 BENCH --out T", date_utc="2026-12-16 18:00 UTC",
             data=data, frames=None, map_frames=None, missing=[])
    return json.loads(json.dumps(t))


def test_replaces_one_method_and_recomputes(tmp_path):
    old = table({("01", "02", "full"): run(0.4), ("01", "02", "filtered"): run(0.2),
                 ("01", "06", "full"): run(0.5), ("01", "06", "filtered"): run(0.25)}, ["full", "filtered"])
    new = table({("01", "02", "filtered"): run(0.1), ("01", "06", "filtered"): run(0.45, first=30)},
                ["filtered"], data="/elsewhere/bench")
    tool = _tool()
    assert tool.main([str(_write(tmp_path / "old.json", old)), str(_write(tmp_path / "new.json", new)),
                      "--method", "filtered", "--out", str(tmp_path / "out")]) == 0
    got = json.loads((tmp_path / "out" / "table1.json").read_text())
    rows = {r["sequence"]: r for r in got["rows"]}
    assert rows["02"]["full"]["mae"] == 0.4 and rows["02"]["filtered"]["mae"] == 0.1
    assert rows["06"]["filtered"]["first_reloc"] == 30
    assert rows["02"]["improvement_vs_full_pct"] == pytest.approx(75.0)
    assert rows["06"]["improvement_vs_full_pct"] == pytest.approx(10.0)
    mean = got["means"][0]
    assert mean["filtered"]["mae"] == pytest.approx(0.275) and mean["full"]["mae"] == pytest.approx(0.45)
    assert mean["improvement_vs_full_pct"] == pytest.approx(42.5)
    assert got["replaced"][0]["method"] == "filtered"
    assert (tmp_path / "out" / "table1_mae.png").stat().st_size > 0


def test_refuses_a_table_that_lacks_pairs_or_another_data_set(tmp_path):
    old = table({("01", "02", "filtered"): run(0.2), ("01", "06", "filtered"): run(0.25)}, ["filtered"])
    short = build_table([("01", "02")], ["filtered"], {("01", "02", "filtered"): run(0.1)})
    short.update(data="/x/bench", missing=[])
    tool = _tool()
    with pytest.raises(SystemExit, match="lacks the pairs 01/06"):
        tool.replace_method(old, json.loads(json.dumps(short)), "filtered")
    other = table({("01", "02", "filtered"): run(0.1), ("01", "06", "filtered"): run(0.1)}, ["filtered"],
                  data="/x/bench2020")
    with pytest.raises(SystemExit, match="different data sets"):
        tool.replace_method(old, other, "filtered")
    with pytest.raises(SystemExit, match="no method 'oracle'"):
        tool.replace_method(old, old, "oracle")


def _write(path: Path, obj: dict) -> Path:
    path.write_text(json.dumps(obj))
    return path
