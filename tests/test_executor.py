"""The execution engines: serial in-process and Ray (one local Ray of 2 CPUs for the whole module).
Dependencies pass results on, a raising task and a killed worker are reported while the others finish,
and a tiny Table I gives the same rows and the same failures serially and on Ray."""

from __future__ import annotations

import json
import operator
import os
import shutil

import pytest

from slam_movable.errors import ConfigError
from slam_movable.eval.executor import SerialExecutor, Task, make_executor


def tasks() -> list[Task]:
    # library functions only: Ray workers import them by name
    return [Task("a", operator.add, (2, 3)),
            Task("b", operator.mul, (10,), after=("a",)),  # mul(result of a, 10)
            Task("bad", int, ("not a number",)),
            Task("after-bad", operator.neg, (), after=("bad",)),
            Task("c", pow, (2, 8), cpus=0.5)]


def check(out: dict) -> None:
    assert sorted(k for k, o in out.items() if o.ok) == ["a", "b", "c"]
    assert out["a"].value == 5 and out["b"].value == 50 and out["c"].value == 256
    assert out["bad"].error.startswith("ValueError: invalid literal for int()")
    assert out["after-bad"].error.startswith("waits for bad, which failed (ValueError")


def test_serial_runs_in_order_and_reports_failures():
    seen = []
    out = SerialExecutor().run(tasks(), lambda t, o: seen.append(t.key))
    assert seen == ["a", "b", "bad", "after-bad", "c"]
    check(out)
    with pytest.raises(ValueError, match="waits for"):
        SerialExecutor().run([Task("x", abs, (1,), after=("y",))])


def test_a_failure_says_where_in_the_project_it_was_raised(tmp_path):
    import numpy as np

    from slam_movable.eval.experiments import keep_traceback
    from slam_movable.odometry.matching import rigid

    nan = np.full((4, 4), np.nan)  # a pose without a value: rigid() refuses it (Kabsch now drops NaN rows)
    out = SerialExecutor().run([Task("run 01 02 full", rigid, (nan,))])
    o = out["run 01 02 full"]
    assert not o.ok and "at slam_movable/odometry/matching.py:" in o.error and "in rigid" in o.error
    path = keep_traceback(tmp_path, Task("run 01 02 full", abs), o)
    assert path == tmp_path / "failed" / "run_01_02_full.txt"
    assert "Traceback (most recent call last)" in path.read_text()


def test_one_worker_is_serial_without_ray(slow_start_cfg):
    ex = make_executor(1, None, slow_start_cfg)
    assert isinstance(ex, SerialExecutor) and ex.engine == "serial" and ex.workers == 1
    with pytest.raises(ConfigError, match="at least 1"):
        make_executor(0, None, slow_start_cfg)


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False,
             object_store_memory=100 * 2 ** 20)
    yield ray
    ray.shutdown()


def test_ray_gives_the_serial_outcomes_and_survives_a_killed_worker(ray_local, slow_start_cfg):
    ex = make_executor(2, None, slow_start_cfg)
    assert ex.engine == "ray" and ex.workers == 2
    check(ex.run(tasks()))
    # a worker that dies mid-task (retried once by the config, then reported) does not stop the others
    out = ex.run([Task("killed", os._exit, (3,)), Task("fine", operator.add, (1, 1))])
    assert out["fine"].value == 2
    assert not out["killed"].ok and "died" in out["killed"].error.lower()
    ex.close()
    assert ray_local.is_initialized()  # it was not ours to shut down


@pytest.fixture(scope="module")
def broken_data(simulated, tmp_path_factory):
    """The tiny lot, with sequence 02 stripped of its labels and boxes: the oracle cannot filter it."""
    src = simulated(["01", "02"], 25)
    dst = tmp_path_factory.mktemp("broken") / "data"
    shutil.copytree(src, dst)
    shutil.rmtree(dst / "sequences" / "02" / "labels")
    (dst / "sequences" / "02" / "boxes.txt").unlink()
    return dst


def strip_timing(rows: list[dict]) -> list[dict]:
    return [{k: ({kk: vv for kk, vv in v.items() if kk != "fps"} if isinstance(v, dict) else v)
             for k, v in r.items()} for r in rows]


def test_table1_on_ray_matches_serial_and_reports_the_failed_run(ray_local, broken_data, slow_start_cfg,
                                                                 tmp_path):
    from slam_movable.eval.executor import RayExecutor
    from slam_movable.eval.experiments import table1

    kw = dict(maps=["01"], sequences=["02"], methods=["full", "oracle"], frames=15, map_frames=15,
              progress=False)
    serial = table1(broken_data, tmp_path / "serial", slow_start_cfg, **kw)
    ex = make_executor(2, None, slow_start_cfg)
    assert isinstance(ex, RayExecutor)
    parallel = table1(broken_data, tmp_path / "ray", slow_start_cfg, executor=ex, **kw)
    assert strip_timing(parallel["rows"]) == strip_timing(serial["rows"])
    assert parallel["rows"][0]["full"]["mae"] is not None  # the good run finished
    for t in (serial, parallel):
        [(m, s, k, err)] = t["missing"]
        assert (m, s, k) == ("01", "02", "oracle")
        assert err.startswith("DataError:") and "oracle movable filter needs per-point labels" in err
    assert serial["execution"]["engine"] == "serial" and serial["execution"]["workers"] == 1
    assert parallel["execution"]["engine"] == "ray" and parallel["execution"]["workers"] == 2
    on_disk = json.loads((tmp_path / "ray" / "table1.json").read_text())
    assert on_disk["execution"]["engine"] == "ray" and on_disk["execution"]["wall_s"] > 0
    assert "Failed (re-run the command to retry): map 01 seq 02 oracle: DataError" in \
        (tmp_path / "ray" / "table1.md").read_text()
    # the same trajectories, byte for byte, from either engine
    for name in ("trajectory_online.tum", "trajectory_final.tum"):
        a = (tmp_path / "serial" / "runs" / "map01" / "seq02" / "full" / name).read_bytes()
        assert a == (tmp_path / "ray" / "runs" / "map01" / "seq02" / "full" / name).read_bytes()


def test_batch_build_map_one_map_per_sequence_and_resumes(simulated, tmp_path):
    from typer.testing import CliRunner

    from slam_movable.cli import _load_commands
    from slam_movable.cli.app import app
    from slam_movable.mapping.store import MapStore

    data = simulated(["01", "02"], 25)
    _load_commands()
    cmd = ["build-map", str(data), "--sequences", "01,02", "--map-dir", str(tmp_path / "maps"), "--filter",
           "none", "--frames", "10", "-q"]
    r = CliRunner().invoke(app, cmd)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == ["map01_none_f10.db", "map02_none_f10.db"]
    for s in ("01", "02"):
        with MapStore(tmp_path / "maps" / f"map{s}_none_f10.db") as store:
            assert [x.name for x in store.sessions()] == [f"seq{s}"]
    before = (tmp_path / "maps" / "map01_none_f10.db").stat().st_mtime_ns
    r = CliRunner().invoke(app, cmd)
    assert r.exit_code == 0 and "exists, kept" in r.output
    assert (tmp_path / "maps" / "map01_none_f10.db").stat().st_mtime_ns == before
    # a wrong sequence fails before any map is built; the single-sequence options do not mix in
    r = CliRunner().invoke(app, [*cmd[:3], "01,99", *cmd[4:5], str(tmp_path / "other"), *cmd[6:]])
    assert r.exit_code == 2 and "99" in r.output and not (tmp_path / "other").exists()
    r = CliRunner().invoke(app, [*cmd, "--map", str(tmp_path / "x.db")])
    assert r.exit_code == 2 and "--map" in r.output
