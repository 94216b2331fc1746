"""Results over worlds (issue 32): x/y and z errors apart in metrics.json and Table I, and
``experiment table1 --seeds`` / several benchmark folders: one Table I per world and a summary (mean,
min, max over worlds; the targets counted over every run of every world). The map extension likewise."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from slam_movable.config import default_config
from slam_movable.errors import ArgumentError, ConfigError
from slam_movable.eval.experiments import build_table, markdown
from slam_movable.eval.metrics import localization_metrics
from slam_movable.eval.report import TARGET_MAE_AFTER_M
from slam_movable.eval.worlds import (
    World,
    missing_sequences,
    summarise_extension_worlds,
    summarise_worlds,
    summary_markdown,
    worlds_of,
)
from slam_movable.types import Trajectory

FRAMES = 12
TINY = ["--maps", "01", "--sequences", "02", "--methods", "full,filtered", "--frames", str(FRAMES),
        "--map-frames", str(FRAMES), "--quiet"]


def trajectory(xyz: np.ndarray) -> Trajectory:
    poses = np.tile(np.eye(4), (len(xyz), 1, 1))
    poses[:, :3, 3] = xyz
    return Trajectory(np.arange(len(xyz)) * 0.1, poses)


def cli(*args: str):
    from slam_movable.cli import _load_commands
    from slam_movable.cli.app import app

    _load_commands()
    return CliRunner().invoke(app, list(args))


# ======================================================================================== x/y and z apart
def test_a_constant_height_offset_is_all_z_error():
    gt_xyz = np.column_stack([np.linspace(0, 10, 20), np.linspace(0, 3, 20), np.zeros(20)])
    est = trajectory(gt_xyz + np.array([0.0, 0.0, 0.5]))
    gt = trajectory(gt_xyz)
    m = localization_metrics(est, est, gt, np.zeros(20, dtype=bool))
    assert m["mae_online"] == pytest.approx(0.5)  # the 3D MAE keeps its meaning
    assert m["mae_online_z"] == pytest.approx(0.5) and m["z_error_max_online"] == pytest.approx(0.5)
    assert m["mae_online_xy"] == pytest.approx(0.0, abs=1e-12)
    assert "mae_online_z_after_first_reloc" not in m  # never localized


def test_errors_apart_after_the_first_reloc_and_at_the_accepted_frames():
    n = 10
    gt_xyz = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)])
    off = np.zeros((n, 3))
    off[:4] = [3.0, 0.0, 4.0]  # 5 m off before the initial pose (GPS dead reckoning)
    off[4:] = [0.3, 0.0, 0.4]  # 0.5 m off from the initial pose at frame 4 on
    off[7] = [0.0, 0.0, 1.5]  # an accepted pose right in x/y, 1.5 m off in z
    off[8, 2] = np.nan  # a frame without a (whole) pose is left out of x/y and z alike, as of the MAE
    accepted = np.zeros(n, dtype=bool)
    accepted[[4, 7]] = True
    est, gt = trajectory(gt_xyz + off), trajectory(gt_xyz)
    m = localization_metrics(est, est, gt, accepted)
    assert m["first_reloc"] == 4
    assert m["mae_online_xy"] == pytest.approx((4 * 3.0 + 4 * 0.3) / 9)
    assert m["mae_online_z"] == pytest.approx((4 * 4.0 + 4 * 0.4 + 1.5) / 9)
    assert m["z_error_max_online"] == pytest.approx(4.0)
    assert m["mae_online_xy_after_first_reloc"] == pytest.approx(4 * 0.3 / 5)
    assert m["mae_online_z_after_first_reloc"] == pytest.approx((4 * 0.4 + 1.5) / 5)
    assert m["z_error_max_online_after_first_reloc"] == pytest.approx(1.5)
    assert m["accepted_error_xy_max_m"] == pytest.approx(0.3)
    assert m["accepted_error_z_max_m"] == pytest.approx(1.5)


def test_an_accepted_pose_wrong_only_in_z_counts_as_wrong():
    """accepted_over_1m / accepted_error_max_m are 3D: x/y right, z 1.5 m off is more than 1 m off."""
    from slam_movable.eval.run_folder import accepted_errors

    gt_xyz = np.column_stack([np.arange(5, dtype=float), np.zeros(5), np.zeros(5)])
    est = trajectory(gt_xyz + np.array([0.0, 0.0, 1.5]))
    res = SimpleNamespace(online=est, groundtruth=trajectory(gt_xyz),
                          records=[SimpleNamespace(accepted=a) for a in (False, True, True, False, True)],
                          overlap=None)
    out = accepted_errors(res)
    assert out["accepted_over_1m"] == 3 and out["accepted_error_max_m"] == pytest.approx(1.5)


def test_table_rows_and_markdown_carry_the_z_figures():
    res = {("01", "02", "full"): {"mae_online": 1.0, "mae_online_z": 0.8, "mae_online_xy": 0.5,
                                  "z_error_max_online": 1.7, "mae_online_z_after_first_reloc": 0.6,
                                  "first_reloc": 2, "n_reloc": 5},
           ("01", "04", "full"): {"mae_online": 2.0, "mae_online_z": 0.4, "first_reloc": 2, "n_reloc": 5}}
    t = build_table([("01", "02"), ("01", "04")], ["full"], res)
    c = t["rows"][0]["full"]
    assert (c["mae_z"], c["mae_xy"], c["z_error_max"], c["mae_z_after_first_reloc"]) == (0.8, 0.5, 1.7, 0.6)
    assert t["rows"][1]["full"]["mae_xy"] is None  # not measured: None, shown as "–"
    assert t["means"][0]["full"]["mae_z"] == pytest.approx(0.6) and t["means"][0]["full"]["mae"] == 1.5
    md = markdown(t)
    assert "Reloc. Full: MAE after 1st_r | Reloc. Full: z MAE |" in md
    assert "| 01 | 02 | 5 | 2 | 1.000 | – | 0.800 |" in md
    assert "| 01 | **mean** |  |  | 1.500 |  | 0.600 |" in md


# ======================================================================================== the summary
def run(mae: float, after: float | None, z: float | None = 0.05, off: int = 0, n_reloc: int = 100) -> dict:
    return {"mae_online": mae, "mae_online_after_first_reloc": after, "mae_online_z": z, "first_reloc": 0,
            "n_reloc": n_reloc, "accepted_over_1m": off, "accepted_error_max_m": 0.1 + off}


def hand_tables() -> dict[str, dict]:
    pairs = [("01", "02"), ("01", "06"), ("03", "05")]
    a = {("01", "02", "full"): run(0.4, 0.3), ("01", "02", "filtered"): run(0.1, 0.08, z=0.02),
         ("01", "06", "full"): run(0.3, 0.3), ("01", "06", "filtered"): run(1.3, 0.48, z=1.1, off=28),
         ("03", "05", "full"): run(2.1, 0.7), ("03", "05", "filtered"): run(0.6, 0.1)}
    b = {("01", "02", "full"): run(0.5, 0.4), ("01", "02", "filtered"): run(0.2, 0.15, z=0.06),
         ("01", "06", "full"): run(0.9, 0.9), ("01", "06", "filtered"): run(0.5, 0.12, z=0.3),
         ("03", "05", "full"): run(2.0, 0.5),
         ("03", "05", "filtered"): run(3.0, None, z=None, n_reloc=0) | {"accepted_over_1m": None}}
    return {"seed11": build_table(pairs, ["full", "filtered"], a),
            "seed12": build_table(pairs, ["full", "filtered"], b)}


WORLDS = [World("seed11", Path("W/worlds/seed11"), 11, True),
          World("seed12", Path("W/worlds/seed12"), 12, True)]


def test_summary_over_hand_made_worlds():
    s = summarise_worlds(hand_tables(), WORLDS)
    p = {(q["map"], q["sequence"]): q for q in s["pairs"]}
    f = p[("01", "06")]["filtered"]
    assert f["mae"] == {"mean": pytest.approx(0.9), "min": 0.5, "max": 1.3, "n": 2,
                        "values": {"seed11": 1.3, "seed12": 0.5}}
    assert f["mae_after_first_reloc"]["mean"] == pytest.approx(0.30)
    assert f["mae_z"]["min"] == 0.3 and f["mae_z"]["max"] == 1.1
    # a world without the figure is left out of its stats
    assert p[("03", "05")]["filtered"]["mae_after_first_reloc"]["n"] == 1
    assert p[("03", "05")]["filtered"]["mae_z"]["values"] == {"seed11": 0.05}
    assert [w["seed"] for w in s["worlds"]] == [11, 12] and s["worlds"][0]["table"] == "seed11/table1.json"
    tg = s["targets"]
    pw = {w["world"]: w for w in tg["beats_full_per_world"]["worlds"]}
    assert (pw["seed11"]["beats"], pw["seed11"]["pairs"], pw["seed11"]["lost_on"]) == (2, 3, ["01/06"])
    assert (pw["seed12"]["beats"], pw["seed12"]["lost_on"]) == (2, ["03/05"])
    assert not pw["seed11"]["met"] and not tg["beats_full_per_world"]["met"]  # 2/3 < 10/11
    # on the mean: 01/02 0.15 < 0.45; 01/06 0.9 > 0.6; 03/05 1.8 < 2.05
    assert tg["beats_full_on_mean"] == {"beats": 2, "pairs": 3, "lost_on": ["01/06"], "met": False}
    after = tg["mae_after_first_reloc"]
    assert after["threshold_m"] == TARGET_MAE_AFTER_M and (after["ok"], after["runs"]) == (4, 6)
    assert [(m["world"], m["pair"], m["value"]) for m in after["missed"]] == \
        [("seed11", "01/06", 0.48), ("seed12", "03/05", None)]  # no initial pose: a miss
    acc = tg["accepted_over_1m"]
    assert (acc["clean"], acc["runs"]) == (5, 6)  # the run that never localized is clean
    assert acc["off"] == [{"world": "seed11", "pair": "01/06", "frames": 28, "max_m": 28.1}]
    md = summary_markdown(s | {"command": "slam-movable experiment table1 --seeds 11,12 --out W"})
    assert "- **seed11** (seed 11, data `W/worlds/seed11`): `seed11/table1.json`" in md
    assert "**1 / 2** worlds" not in md and "**0 / 2** worlds (seed11 2/3 (lost on 01/06); seed12 2/3" in md
    assert "**2 / 3** pairs; not on 01/06: **missed**" in md
    assert "**4 / 6** runs; missed on seed11 01/06 (0.480 m), seed12 03/05 (no initial pose)" in md
    assert "**5 / 6** runs clean; off in seed11 01/06 (28 frames, max 28.10 m): **missed**" in md
    assert "| 01 | 06 | 2 | 0.600 [0.300, 0.900] | 0.600 [0.300, 0.900] | 0.050 [0.050, 0.050] | " \
           "0.900 [0.500, 1.300] | 0.300 [0.120, 0.480] | 0.700 [0.300, 1.100] |" in md


def test_all_targets_met_when_filtered_wins_everywhere():
    pairs = [("01", "02"), ("01", "03")]
    good = {(m, s, k): run(0.3 if k == "full" else 0.1, 0.1 if k == "filtered" else 0.3)
            for m, s in pairs for k in ("full", "filtered")}
    s = summarise_worlds({"a": build_table(pairs, ["full", "filtered"], good),
                          "b": build_table(pairs, ["full", "filtered"], good)},
                         [World("a", Path("a"), None), World("b", Path("b"), 7)])
    assert all(s["targets"][k]["met"] for k in s["targets"])
    assert "seed unknown" in summary_markdown(s) and summarise_worlds({}, [])["targets"] == {}


def test_extension_summary_per_world():
    def ext(fit_none: float, fit_learned: float, maes: list[float]) -> dict:
        return {"results": {"none": {"fitness": fit_none, "sessions": []},
                            "learned": {"fitness": fit_learned,
                                        "sessions": [{"sequence": f"0{i + 1}", "mae": m}
                                                     for i, m in enumerate(maes)]}},
                "improvement_pct": 100 * (fit_none - fit_learned) / fit_none, "missing": []}

    tables = {"seed11": ext(0.10, 0.02, [0.0, 0.05, 0.10]), "seed12": ext(0.30, 0.10, [0.0, 0.48])}
    s = summarise_extension_worlds(tables, WORLDS)
    w11, w12 = s["worlds"]
    assert w11["met"] and w11["session_mae_max"] == 0.10
    assert w12["targets"] == {"fitness": False, "improvement": True, "session_mae": False}
    assert s["targets"]["worlds_met"] == 1 and not s["targets"]["met"]
    assert s["over_worlds"]["fitness"]["learned"]["mean"] == pytest.approx(0.06)
    assert s["over_worlds"]["fitness"]["none"]["max"] == 0.30


# ======================================================================================== worlds and errors
def test_worlds_of_the_arguments(tmp_path):
    ws = worlds_of(tmp_path, None, "11,12")
    assert [(w.name, w.seed, w.simulated) for w in ws] == [("seed11", 11, True), ("seed12", 12, True)]
    assert ws[0].data == tmp_path / "worlds" / "seed11"
    assert worlds_of(tmp_path, [tmp_path / "bench"], None) is None  # one folder: the table as before
    (tmp_path / "b2020").mkdir()
    (tmp_path / "b2020" / "manifest.json").write_text(json.dumps({"seed": 2020}))
    ws = worlds_of(tmp_path, [tmp_path / "bench", tmp_path / "b2020"], None)
    assert [(w.name, w.seed) for w in ws] == [("bench", None), ("b2020", 2020)]
    with pytest.raises(ArgumentError, match="not both"):
        worlds_of(tmp_path, [tmp_path / "bench"], "11")
    with pytest.raises(ArgumentError, match="or --seeds"):
        worlds_of(tmp_path, None, None)
    with pytest.raises(ArgumentError, match="named 'bench'"):
        worlds_of(tmp_path, [tmp_path / "x" / "bench", tmp_path / "y" / "bench"], None)
    for bad, what in (("11,x", "whole numbers"), ("11,11", "given twice"), (",", "at least one")):
        with pytest.raises(ArgumentError, match=what):
            worlds_of(tmp_path, None, bad)


def test_cli_errors(tmp_path):
    r = cli("experiment", "table1", "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "give DATA" in r.output and "--seeds" in r.output
    r = cli("experiment", "table1", str(tmp_path), "--seeds", "1,2", "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "not both" in r.output
    r = cli("experiment", "table1", "--seeds", "1,one", "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "whole numbers" in r.output
    r = cli("experiment", "table1", "--seeds", "1", "--out", str(tmp_path / "o"), "--methods", "magic")
    assert r.exit_code == 2 and "unknown method magic" in r.output
    r = cli("experiment", "map-extension", "--out", str(tmp_path / "e"))
    assert r.exit_code == 2 and "give DATA" in r.output
    assert not (tmp_path / "o" / "worlds").exists()  # nothing simulated for a bad command


# ======================================================================================== whole runs
@pytest.fixture(scope="module")
def over_worlds(tmp_path_factory):
    out = tmp_path_factory.mktemp("worlds")
    r = cli("experiment", "table1", "--seeds", "11,12", "--out", str(out), *TINY)
    assert r.exit_code == 0, r.output
    return out


def test_summary_equals_the_per_world_tables(over_worlds):
    out = over_worlds
    s = json.loads((out / "summary.json").read_text())
    assert [(w["name"], w["seed"]) for w in s["worlds"]] == [("seed11", 11), ("seed12", 12)]
    for seed in (11, 12):
        man = json.loads((out / "worlds" / f"seed{seed}" / "manifest.json").read_text())
        assert man["seed"] == seed and [q["frames"] for q in man["sequences"]] == [FRAMES, FRAMES]
    tables = {n: json.loads((out / n / "table1.json").read_text()) for n in ("seed11", "seed12")}
    assert all(t["data"] == str(out / "worlds" / n) for n, t in tables.items())
    (pair,) = s["pairs"]
    assert (pair["map"], pair["sequence"], pair["worlds"]) == ("01", "02", ["seed11", "seed12"])
    for k in ("full", "filtered"):
        for key in ("mae", "mae_after_first_reloc", "mae_z"):
            v = [t["rows"][0][k][key] for t in tables.values() if t["rows"][0][k][key] is not None]
            got = pair[k][key]
            assert got["n"] == len(v)
            if v:
                assert got["mean"] == pytest.approx(np.mean(v))
                assert (got["min"], got["max"]) == (min(v), max(v))
        assert pair[k]["mae_z"]["n"] == 2  # the z error is measured on every run
        for t in tables.values():  # the x/y and z figures reach the tables, consistent with the 3D MAE
            c = t["rows"][0][k]
            assert c["mae_xy"] <= c["mae"] + 1e-9 and c["mae_z"] <= c["mae"] + 1e-9
            assert c["mae"] <= c["mae_xy"] + c["mae_z"] + 1e-9
    tg = s["targets"]
    assert tg["accepted_over_1m"]["runs"] == 2 and tg["mae_after_first_reloc"]["runs"] == 2
    beats = [t["rows"][0]["filtered"]["mae"] < t["rows"][0]["full"]["mae"] for t in tables.values()]
    assert [w["beats"] for w in tg["beats_full_per_world"]["worlds"]] == [int(b) for b in beats]
    md = (out / "summary.md").read_text()
    assert "- **seed12** (seed 12" in md and "| 01 | 02 | 2 |" in md and "z MAE" in md
    assert "Reloc. Full: z MAE" in (out / "seed11" / "table1.md").read_text()


def test_a_world_table_is_the_single_world_command(over_worlds, tmp_path):
    out = over_worlds
    direct = tmp_path / "direct"
    r = cli("experiment", "table1", str(out / "worlds" / "seed12"), "--out", str(direct), *TINY)
    assert r.exit_code == 0, r.output
    a = json.loads((out / "seed12" / "table1.json").read_text())
    b = json.loads((direct / "table1.json").read_text())
    for k in ("full", "filtered"):
        assert {x: v for x, v in a["rows"][0][k].items() if x != "fps"} == \
               {x: v for x, v in b["rows"][0][k].items() if x != "fps"}


def test_rerun_reuses_worlds_and_runs(over_worlds):
    out = over_worlds
    marks = [out / "worlds" / "seed11" / "manifest.json",
             out / "seed11" / "runs" / "map01" / "seq02" / "filtered" / "metrics.json"]
    before = [p.stat().st_mtime_ns for p in marks]
    r = cli("experiment", "table1", "--seeds", "11,12", "--out", str(out), *TINY)
    assert r.exit_code == 0, r.output
    assert [p.stat().st_mtime_ns for p in marks] == before
    # another frame cap would need another simulation of these worlds: refused, naming the cap
    cfg = default_config()
    with pytest.raises(ConfigError, match="simulated with 12 frames"):
        missing_sequences(World("seed11", out / "worlds" / "seed11", 11, True), cfg, ["01"], 20)
    with pytest.raises(ConfigError, match="seed 11"):
        missing_sequences(World("seed13", out / "worlds" / "seed11", 13, True), cfg, ["01"], 12)
    assert missing_sequences(World("seed11", out / "worlds" / "seed11", 11, True), cfg, ["01", "03"], 12) \
        == ["03"]


def test_folders_as_worlds_and_the_map_extension(over_worlds, tmp_path):
    out = over_worlds
    folders = [str(out / "worlds" / "seed11"), str(out / "worlds" / "seed12")]
    r = cli("experiment", "map-extension", *folders, "--out", str(tmp_path / "E"), "--sequences", "01,02",
            "--frames", str(FRAMES), "--filters", "none", "--quiet")
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "E" / "summary.json").read_text())
    assert [(w["name"], w["seed"]) for w in s["worlds"]] == [("seed11", 11), ("seed12", 12)]
    for w in s["worlds"]:
        t = json.loads((tmp_path / "E" / w["name"] / "map_extension.json").read_text())
        assert w["fitness"] == {"none": t["results"]["none"]["fitness"]}
    assert "| seed11 | 11 |" in (tmp_path / "E" / "summary.md").read_text()
    # --report-only runs nothing: the filter that never ran is left out, the finished one tabulated
    r = cli("experiment", "map-extension", *folders, "--out", str(tmp_path / "E"), "--sequences", "01,02",
            "--frames", str(FRAMES), "--filters", "none,learned", "--report-only", "--quiet")
    assert r.exit_code == 0, r.output
    again = json.loads((tmp_path / "E" / "summary.json").read_text())
    assert [w["fitness"] for w in again["worlds"]] == [w["fitness"] for w in s["worlds"]]
    assert not (tmp_path / "E" / "seed11" / "learned").exists()
