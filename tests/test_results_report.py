"""docs/RESULTS.md is generated from docs/results/*.json by `slam-movable experiment report` and matches
them; the targets it states are computed from the data."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from slam_movable.eval.experiments import build_table
from slam_movable.eval.report import render

DOCS = Path(__file__).resolve().parent.parent / "docs"


def run(mae, after, first=0, n=100, off=0, lost=0) -> dict:
    return {"mae_online": mae, "mae_online_after_first_reloc": after, "first_reloc": first, "n_reloc": n,
            "frames": 300, "first_overlap": 0, "accepted_over_1m": off, "accepted_error_max_m": 0.1 + off,
            "integrity": {"integrity_lost": lost, "reinitialised": lost, "ambiguous": 0}}


def write_results(folder: Path) -> None:
    results = {("01", "02", "full"): run(0.4, 0.3), ("01", "02", "filtered"): run(0.1, 0.08, lost=1),
               ("01", "06", "full"): run(0.3, 0.3), ("01", "06", "filtered"): run(4.1, 0.5, first=30, off=12)}
    table = build_table([("01", "02"), ("01", "06")], ["full", "filtered"], results)
    table.update(command="slam-movable experiment table1 BENCH --out T", date_utc="2026-12-16 18:00 UTC",
                 data="BENCH", frames=None, map_frames=None, missing=[])
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "table1.json").write_text(json.dumps(table))
    (folder / "map_extension.json").write_text(json.dumps({
        "command": "slam-movable experiment map-extension BENCH --out E", "date_utc": "2026-12-16 18:30 UTC",
        "sequences": ["01", "02"], "frames": None, "improvement_pct": 60.0,
        "results": {"none": {"fitness": 0.1, "sessions": [{"sequence": "02", "mae": 0.3}]},
                    "learned": {"fitness": 0.04, "sessions": [{"sequence": "02", "mae": 0.1}]}}}))
    (folder / "notes.json").write_text(json.dumps({"01/06": "the initial pose was 11 m off"}))


def test_report_states_the_targets_from_the_data(tmp_path):
    write_results(tmp_path / "results")
    md = render(tmp_path / "results")
    assert "- Table I: `slam-movable experiment table1 BENCH --out T`" in md
    # the summary and the tables come first, the provenance after them
    assert md.index("Filtered beats Full") < md.index("## Table I") < md.index("## Provenance")
    assert "Filtered beats Full: **1 / 2** pairs with both runs (target 11 / 11); not on 01/06" in md
    assert "**1 / 2** pairs; missed on 01/06 (0.500 m)" in md
    assert "off in 01/06 filtered (12 frames, max 12.10 m)" in md
    assert "late in 01/06 filtered (1st_r 30)" in md
    assert "filtered 0.0400, unfiltered 0.1000, improvement 60.0 %: **met**" in md
    assert "- **01/06** (`runs/map01/seq06/<method>/`)" in md and "the initial pose was 11 m off" in md
    assert "1 integrity lost, 1 reinitialised" in md
    assert md == render(tmp_path / "results")  # deterministic


def test_report_adds_the_worlds_of_other_seeds(tmp_path):
    write_results(tmp_path / "results")
    results = {("01", "02", "full"): run(0.5, 0.4), ("01", "02", "filtered"): run(0.6, 0.3, off=2)}
    table = build_table([("01", "02")], ["full", "filtered"], results)
    table.update(command="slam-movable experiment table1 BENCH7 --out T7", date_utc="2026-12-17 17:00 UTC",
                 data="BENCH7", frames=None, map_frames=None, missing=[])
    (tmp_path / "results" / "table1_seed7.json").write_text(json.dumps(table))
    notes = json.loads((tmp_path / "results" / "notes.json").read_text()) | {"_seed7": "A world never seen."}
    (tmp_path / "results" / "notes.json").write_text(json.dumps(notes))
    md = render(tmp_path / "results")
    sec = md[md.index("## Table I on the world of seed 7"):md.index("## Per pair")]
    assert "`slam-movable experiment table1 BENCH7 --out T7`" in sec
    assert "**Seed 7.** A world never seen." in md[md.index("## Provenance"):]
    assert "Filtered beats Full: **0 / 1** pairs with both runs (target 11 / 11); not on 01/02" in sec
    assert "off in 01/02 filtered (2 frames, max 2.10 m)" in sec and "Map extension" not in sec


def test_report_says_what_happened_to_a_missing_map_extension(tmp_path):
    write_results(tmp_path / "results")
    (tmp_path / "results" / "map_extension.json").unlink()
    notes = {"_map_extension": "The unfiltered run failed after 100 min."}
    (tmp_path / "results" / "notes.json").write_text(json.dumps(notes))
    md = render(tmp_path / "results")
    ext = md[md.index("## Multi-day map extension"):]
    assert "The unfiltered run failed after 100 min." in ext and "Not run yet (no map_extension.json)." in ext


def test_report_command_writes_and_checks(tmp_path):
    from slam_movable.cli import _load_commands
    from slam_movable.cli.app import app

    _load_commands()
    write_results(tmp_path / "results")
    out = tmp_path / "RESULTS.md"
    args = ["experiment", "report", "--results", str(tmp_path / "results"), "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert CliRunner().invoke(app, [*args, "--check"]).exit_code == 0
    out.write_text(out.read_text() + "edited by hand\n")
    assert CliRunner().invoke(app, [*args, "--check"]).exit_code == 1
    missing = ["experiment", "report", "--results", str(tmp_path / "no"), "--out", str(out)]
    r = CliRunner().invoke(app, missing)
    assert r.exit_code == 2 and "no table1.json" in r.output


def test_committed_results_md_matches_the_committed_data():
    if not (DOCS / "results" / "table1.json").exists():
        pytest.skip("docs/results/table1.json not generated yet")
    assert (DOCS / "RESULTS.md").read_text() == render(DOCS / "results"), \
        "docs/RESULTS.md is stale: run slam-movable experiment report"


def test_report_opens_with_the_claim_over_worlds(tmp_path):
    """worlds_table1.json / worlds_map_extension.json / spread.json (as experiment table1 --seeds,
    map-extension --seeds and tools/table_spread.py write them) give the first section, each world's
    seed and role named."""
    from slam_movable.eval.worlds import World, summarise_extension_worlds, summarise_worlds

    write_results(tmp_path / "results")
    worlds = [World("w5", tmp_path / "w5", 5), World("w6", tmp_path / "w6", 6)]
    tables = {}
    for w, (fil, full) in zip(worlds, ((0.05, 0.10), (0.30, 0.20)), strict=True):
        res = {("01", "02", "full"): run(full, full), ("01", "02", "filtered"): run(fil, fil)}
        tables[w.name] = build_table([("01", "02")], ["full", "filtered"], res)
    summary = summarise_worlds(tables, worlds) | {"command": "slam-movable experiment table1 --seeds 5,6",
                                                  "date_utc": "d"}
    ext = {w.name: {"improvement_pct": 70.0, "results": {
        "none": {"fitness": 0.2}, "learned": {"fitness": 0.03, "sessions": [{"sequence": "02", "mae": 0.1}]}}}
        for w in worlds}
    esum = summarise_extension_worlds(ext, worlds) | {"command": "slam-movable experiment map-extension"}
    spread = {"command": "tools/table_spread.py ...", "sigma_m": 1e-7, "ref": "T",
              "filtered_beats_full_flips": [],
              "summary": {"filtered": {"d_mae_max": 0.004, "worst_pair": "01/02", "d_mae_median": 0.001,
                                       "d_mae_after_max": 0.003, "d_mae_after_median": 0.001,
                                       "pairs_bit_identical": 0, "pairs": 1}}}
    r = tmp_path / "results"
    for name, obj in (("worlds_table1.json", summary), ("worlds_map_extension.json", esum),
                      ("spread.json", spread)):
        (r / name).write_text(json.dumps(obj))
    notes = json.loads((r / "notes.json").read_text()) | {"_roles": {"6": "tuned on"}}
    (r / "notes.json").write_text(json.dumps(notes))
    md = render(r)
    sec = md[md.index("## The claim over worlds"):md.index("## Table I: re-localization")]
    assert md.index("## The claim over worlds") < md.index("## Table I")
    assert "seed 5: never tuned on; seed 6: tuned on" in sec
    assert "**1 / 2** worlds" in sec and "w6 0/1 (lost on 01/02)" in sec
    assert "Worlds meeting all three: **2 / 2**" in sec
    assert "- filtered: MAE moved by at most 0.0040 m (01/02)" in sec
    assert "'Filtered beats Full' flips on 0 pair(s)" in sec
