"""A Rerun recording of a tiny localization run (GT-Map from simulated seq 01, seq 02 localized with the
oracle filter): the file verifies, holds every entity of the recorder's list on the frame timeline, and
its contents agree with the run (one scan per frame, the removed points, every match with its fitness).
Without --rerun nothing of Rerun is imported."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from slam_movable.eval.rows import match_rows

rr = pytest.importorskip("rerun")

FRAMES = 25


@pytest.fixture(scope="module")
def data(simulated):
    return simulated(["01", "02"], FRAMES)


@pytest.fixture(scope="module")
def run(data, slow_start_cfg, tmp_path_factory):
    from slam_movable.eval.batch import build_map_file
    from slam_movable.io import open_dataset
    from slam_movable.loops.localization import localize
    from slam_movable.mapping.prior_map import PriorMap
    from slam_movable.mapping.store import MapStore
    from slam_movable.viz.recorder import recording

    cfg = slow_start_cfg
    tmp = tmp_path_factory.mktemp("rerun")
    map_path = tmp / "map01_oracle.db"
    build_map_file(data, "01", "oracle", map_path, cfg)
    with MapStore(map_path) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    path = tmp / "run.rrd"
    with recording(path, False, cfg, "test run") as rec:
        res = localize(open_dataset(data, sequence="02"), prior, cfg, "oracle", show_progress=False,
                       recorder=rec)
    return path, res, data


def chunks(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for c in RrdReader(path).stream().to_chunks():
        out.setdefault(c.entity_path, []).append(c)
    return out


def rows(cs: dict, entity: str) -> int:
    return sum(c.num_rows for c in cs.get(entity, []))


def column(cs: dict, entity: str, name: str) -> list:
    vals = []
    for c in cs.get(entity, []):
        rb = c.to_record_batch()
        col = next(n for n in rb.schema.names if n.endswith(name))
        vals += rb.column(col).to_pylist()
    return vals


def test_the_recording_verifies_and_holds_every_entity(run):
    from slam_movable.viz.rerun_recorder import ENTITIES

    path, res, _ = run
    assert path.exists() and not path.with_name(path.name + ".part").exists()
    rerun_cli = Path(sys.executable).with_name("rerun")
    if rerun_cli.exists():
        r = subprocess.run([str(rerun_cli), "rrd", "verify", str(path)], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0, r.stderr
    cs = chunks(path)
    have = set(cs)
    for name in ENTITIES:
        if name == "matches/rejected" and all(m["accepted"] for m in match_rows(res.attempts)):
            continue  # no rejected match in this run: nothing to draw
        assert f"/world/{name}" in have, name
    for stage in ("filter", "features", "odometry", "matching", "graph"):
        assert f"/plots/timing_ms/{stage}" in have
    assert "/plots/fitness/accepted" in have and "/plots/error_m/online" in have
    for entity in ("/world/vehicle/scan/kept", "/world/trajectory/online"):
        assert all("frame" in c.timeline_names for c in cs[entity])


def test_the_recording_agrees_with_the_run(run):
    from slam_movable.io import open_dataset

    path, res, data = run
    cs = chunks(path)
    frames = [r for r in res.records if not r.skipped]
    assert rows(cs, "/world/vehicle/scan/kept") == len(frames)
    assert rows(cs, "/world/vehicle") == len(frames)
    assert rows(cs, "/world/trajectory/final") == 1
    # the removed points of a frame: the oracle's ground-truth movable points, all of them
    ds = open_dataset(data, sequence="02")
    n_removed = [len(p) // 3 if isinstance(p[0], float) else len(p)
                 for p in column(cs, "/world/vehicle/scan/removed", "positions")]
    expected = [int(ds[r.index].movable_mask().sum()) for r in frames]
    assert n_removed == expected and sum(expected) > 0
    # every match attempt with a finite fitness, accepted and rejected apart, with its value
    finite = [m for m in match_rows(res.attempts) if np.isfinite(m["fitness"])]
    acc = [m["fitness"] for m in finite if m["accepted"]]
    rej = [m["fitness"] for m in finite if not m["accepted"]]
    got_acc = [v[0] if isinstance(v, list) else v for v in column(cs, "/plots/fitness/accepted", "scalars")]
    assert got_acc == pytest.approx(acc) and len(acc) > 0
    assert rows(cs, "/plots/fitness/rejected") == len(rej)
    # GPS: one track update and one ellipsoid per fix
    assert rows(cs, "/world/gps/track") == rows(cs, "/world/gps/fix") > 0


def test_without_rerun_nothing_is_imported():
    code = ("import sys; import slam_movable.loops.localization, slam_movable.loops.api, "
            "slam_movable.eval.experiments, "
            "slam_movable.eval.extension, slam_movable.eval.batch; "
            "from slam_movable.cli import _load_commands; _load_commands(); "
            "print(sorted(m for m in ('rerun', 'ray') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_cli_rerun_options_fail_clearly(run, tmp_path, monkeypatch):
    from slam_movable.cli import _load_commands
    from slam_movable.cli.app import app

    _, _, data = run
    _load_commands()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    base = ["localize", str(data), "--sequence", "02", "--map", str(tmp_path / "none.db"), "--out",
            str(tmp_path / "run"), "--filter", "none", "-q"]
    r = CliRunner().invoke(app, [*base, "--rerun-spawn"])
    assert r.exit_code == 2 and "no display here" in r.output and "rerun FILE.rrd" in r.output
    r = CliRunner().invoke(app, [*base, "--rerun", str(tmp_path / "run.txt")])
    assert r.exit_code == 2 and "is a .rrd file" in r.output
    assert not (tmp_path / "run").exists()


def test_odometry_command_records_each_scan_and_its_pose(data, tmp_path):
    """``slam-movable odometry --rerun``: one pose and one kept scan per frame, the removed points of the
    oracle filter, the ground truth; the run folder is written as without the recording."""
    from slam_movable.cli import _load_commands, app

    _load_commands()
    rrd, out = tmp_path / "odo.rrd", tmp_path / "odo"
    r = CliRunner().invoke(app, ["odometry", str(data), "--sequence", "02", "--out", str(out),
                                 "--frames", "8", "--filter", "oracle", "--rerun", str(rrd), "-q"])
    assert r.exit_code == 0, r.output
    assert (out / "odometry.tum").exists() and rrd.exists() and not Path(f"{rrd}.part").exists()
    cs = chunks(rrd)
    assert rows(cs, "/world/vehicle") == 8
    assert rows(cs, "/world/vehicle/scan/kept") == 8
    assert rows(cs, "/world/vehicle/scan/removed") > 0
    assert rows(cs, "/world/trajectory/groundtruth") == 8
    tum = np.loadtxt(out / "odometry.tum")
    last = column(cs, "/world/trajectory/online", "strips")[-1]
    assert np.allclose(np.asarray(last[-1])[-1], tum[-1, 1:4], atol=1e-4)  # the last pose of the strip
