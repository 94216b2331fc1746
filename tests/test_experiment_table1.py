"""``slam-movable experiment table1`` on a tiny simulated lot (GT-Map from seq 01, localize seq 02):
the odometry-only baseline and Reloc. Full, the table files, the cached map and the resume."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from slam_movable.eval.experiments import build_table, improvement, markdown, table1

FRAMES = 25


@pytest.fixture(scope="module")
def data(simulated):
    return simulated(["01", "02"], FRAMES)


@pytest.fixture(scope="module")
def cfg(slow_start_cfg):
    return slow_start_cfg


@pytest.fixture(scope="module")
def result(data, cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    table = table1(data, out, cfg, maps=["01"], sequences=["02"], methods=["odometry", "full"],
                   command="slam-movable experiment table1 test", progress=False)
    return out, table


def test_table_files_and_run_folders(result):
    out, table = result
    for name in ("table1.md", "table1.json", "table1.csv", "table1_mae.png"):
        assert (out / name).stat().st_size > 0
    assert [p.name for p in (out / "maps").iterdir()] == ["map01_none.db"]  # one map for both methods
    for method in ("odometry", "full"):
        run = out / "runs" / "map01" / "seq02" / method
        assert (run / "trajectory_online.tum").exists() and (run / "relocalization.csv").exists()
        assert json.loads((run / "metrics.json").read_text())["method"] == method
    md = (out / "table1.md").read_text()
    assert "slam-movable experiment table1 test" in md and "| 01 | 02 |" in md
    assert "LeGO-LOAM (odometry only): 1st_r" in md and "Reloc. Full: #_r" in md
    rows = list(csv.DictReader((out / "table1.csv").open()))
    assert len(rows) == 1 and rows[0]["sequence"] == "02"
    assert float(rows[0]["full_mae"]) == pytest.approx(table["rows"][0]["full"]["mae"])


def test_odometry_baseline_stops_after_the_initial_pose(result):
    out, table = result
    odo, full = table["rows"][0]["odometry"], table["rows"][0]["full"]
    assert odo["first_reloc"] is not None and odo["n_reloc"] == 1  # the initial pose, nothing after
    assert full["first_reloc"] == odo["first_reloc"]  # same map, same scans, same initial pose
    assert full["n_reloc"] > 5
    m = json.loads((out / "runs" / "map01" / "seq02" / "odometry" / "metrics.json").read_text())
    assert m["graph"]["factors"].get("map_match") == 1 and m["graph"]["factors"].get("gps", 0) == 0
    assert m["graph"]["factors"].get("height", 0) == 0
    assert np.isfinite(odo["mae"]) and np.isfinite(full["mae"])


def test_rerun_resumes_without_redoing_runs(result, data, cfg):
    out, table = result
    metrics = out / "runs" / "map01" / "seq02" / "full" / "metrics.json"
    before = metrics.stat().st_mtime_ns
    again = table1(data, out, cfg, maps=["01"], sequences=["02"], methods=["odometry", "full"],
                   progress=False)
    assert metrics.stat().st_mtime_ns == before
    assert again["rows"] == table["rows"]
    # --report-only runs nothing: the learned runs are listed as missing, no learned map is built
    partial = table1(data, out, cfg, maps=["01"], sequences=["02"], methods=["full", "filtered"],
                     progress=False, report_only=True)
    assert partial["missing"] == [["01", "02", "filtered"]]
    assert not (out / "maps" / "map01_learned.db").exists()
    assert "Not run (yet): map 01 seq 02 filtered" in (out / "table1.md").read_text()


def test_improvements_and_markdown_columns():
    assert improvement(2.0, 1.5) == pytest.approx(25.0)
    assert improvement(1.0, 1.2) == pytest.approx(-20.0)
    assert improvement(None, 1.0) is None and improvement(0.0, 1.0) is None
    res = {("01", "02", "odometry"): {"first_reloc": 3, "n_reloc": 1, "mae_online": 2.0},
           ("01", "02", "full"): {"first_reloc": 3, "n_reloc": 7, "mae_online": 1.0},
           ("01", "02", "filtered"): {"first_reloc": None, "n_reloc": 0, "mae_online": 0.5}}
    t = build_table([("01", "02")], ["odometry", "full", "filtered"], res)
    r = t["rows"][0]
    assert r["improvement_vs_full_pct"] == pytest.approx(50.0)
    assert r["improvement_vs_odometry_pct"] == pytest.approx(75.0)
    md = markdown(t)
    # z MAE after each localizing method's MAE after 1st_r: "–" where the run did not measure it
    assert "| 01 | 02 | 3 | 2.000 | 7 | 3 | 1.000 | – | – | 0 | – | 0.500 | – | – | 50.0 % | 75.0 % |" in md
    assert "Ours (Reloc. Filtered): MAE after 1st_r" in md and "LeGO-LOAM (odometry only): 1st_r" in md


def test_cli_rejects_a_map_the_paper_does_not_have(data, tmp_path):
    from slam_movable.cli import _load_commands
    from slam_movable.cli.app import app

    _load_commands()
    r = CliRunner().invoke(app, ["experiment", "table1", str(data), "--out", str(tmp_path), "--maps", "02"])
    assert r.exit_code == 2 and "unknown map 02" in r.output
    r = CliRunner().invoke(app, ["experiment", "table1", str(data), "--out", str(tmp_path), "--methods",
                                 "full,magic"])
    assert r.exit_code == 2 and "unknown method magic" in r.output


def test_map_extension_writes_the_fitness_comparison(data, cfg, tmp_path):
    from slam_movable.eval.experiments import map_extension

    t = map_extension(data, tmp_path, cfg, ["01", "02"], frames=15, filters=["none"], progress=False)
    fit = t["results"]["none"]["fitness"]
    assert fit is not None and 0.0 <= fit < 1.0  # DGPS map + localized day: trajectories fit closely
    assert [s["sequence"] for s in t["results"]["none"]["sessions"]] == ["01", "02"]
    assert t["improvement_pct"] is None  # no filtered run to compare with
    md = (tmp_path / "map_extension.md").read_text()
    assert "| Reloc. Full (unfiltered) |" in md and (tmp_path / "none" / "extension.json").exists()
