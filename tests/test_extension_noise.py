"""tools/extension_noise.py: a candidate filter's map extension against the spread of the shipped
filter's perturbed runs, on map_extension.json folders written here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _run(root: Path, name: str, fitness: float, session: float, unfiltered: float | None = None) -> Path:
    """One experiment --out folder with one world whose learned run has ``fitness`` and a largest
    extended session of ``session`` m (the mapped first session's MAE is never counted)."""
    out = root / name
    sessions = [{"mode": "mapped", "mae": 9.0}, {"mode": "extended", "mae": session / 2},
                {"mode": "extended", "mae": session}]
    results = {"learned": {"fitness": fitness, "sessions": sessions}}
    if unfiltered is not None:
        results["none"] = {"fitness": unfiltered, "sessions": sessions}
    (out / "w1").mkdir(parents=True)
    (out / "w1" / "map_extension.json").write_text(json.dumps({"results": results}))
    return out


def test_within_the_spread_passes_and_beyond_it_fails(tool, tmp_path: Path, capsys) -> None:
    mod = tool("extension_noise")
    shipped = [_run(tmp_path, "s1", 0.0020, 0.070, unfiltered=0.0050), _run(tmp_path, "s2", 0.0030, 0.080),
               _run(tmp_path, "s3", 0.0025, 0.060)]
    same = [_run(tmp_path, "c1", 0.0024, 0.075), _run(tmp_path, "c2", 0.0022, 0.079)]
    args = ["--shipped", *map(str, shipped), "--candidate"]
    assert mod.main([*args, *map(str, same), "--json", str(tmp_path / "v.json")]) == 0
    assert json.loads((tmp_path / "v.json").read_text())["passes"] is True
    # the mean over the candidate's runs above the shipped runs' largest: fails
    worse = [_run(tmp_path, "w1", 0.0031, 0.07), _run(tmp_path, "w2", 0.0030, 0.07)]
    assert mod.main([*args, *map(str, worse)]) == 1
    assert "fitness m^2" in capsys.readouterr().out
    # one run beyond the largest plus the spread (0.080 + 0.020): fails, though the mean would pass
    wild = [_run(tmp_path, "x1", 0.0020, 0.101), _run(tmp_path, "x2", 0.0020, 0.050)]
    assert mod.main([*args, *map(str, wild)]) == 1
    # within the noise (mean 0.0029 <= 0.0030) but over half the unfiltered fitness: a missed target
    assert mod.main([*args, str(_run(tmp_path, "u1", 0.0029, 0.07))]) == 1


def test_one_shipped_run_has_no_noise_and_a_missing_file_is_named(tool, tmp_path: Path) -> None:
    mod = tool("extension_noise")
    one = _run(tmp_path, "s1", 0.002, 0.07)
    with pytest.raises(SystemExit):
        mod.main(["--shipped", str(one), "--candidate", str(one)])
    (tmp_path / "empty" / "w1").mkdir(parents=True)
    with pytest.raises(SystemExit, match=r"no map_extension\.json"):
        mod.main(["--shipped", str(one), str(_run(tmp_path, "s2", 0.002, 0.07)), "--candidate",
                   str(tmp_path / "empty")])
