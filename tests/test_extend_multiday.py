"""Multi-day map extension, merging, export and graph diagnostics: on a tiny simulated lot (two days of
20 frames) and on synthetic map files written here."""

from __future__ import annotations

import json
import sqlite3

import gtsam
import numpy as np
import pytest
from typer.testing import CliRunner

from slam_movable.config import default_config
from slam_movable.errors import DataError, MapStoreError
from slam_movable.eval.extension import extend_map, extension_fitness
from slam_movable.graph.backend import GraphBackend
from slam_movable.graph.map_factors import map_session_factors
from slam_movable.io import open_dataset, read_ply, read_tum
from slam_movable.loops.extension import extend_session
from slam_movable.mapping.merge import merge_maps
from slam_movable.mapping.store import MapMatchRecord, MapStore, OdometryRecord, PriorRecord
from slam_movable.types import make_pose

FRAMES = 20


@pytest.fixture(scope="module")
def data(simulated):
    return simulated(["01", "03"], FRAMES)


@pytest.fixture(scope="module")
def extended(data, tmp_path_factory, slow_start_cfg):
    base = tmp_path_factory.mktemp("ext")
    res = extend_map(data, ["03", "01"], base / "map.db", slow_start_cfg, "oracle", out=base / "run",
                     progress=False)
    return base, res


# ---------------------------------------------------------------------------------------------- extension
def test_extension_appends_our_estimate_not_dgps(extended):
    base, res = extended
    assert [s.mode for s in res.sessions] == ["mapped", "extended"]
    day2 = res.sessions[1]
    assert day2.n_reloc > 0 and day2.first_reloc is not None
    with MapStore(base / "map.db") as store:
        infos = store.sessions()
        assert [(s.name, s.letter) for s in infos] == [("seq03", "a"), ("seq01", "b")]
        assert infos[1].pose_source == "extension"
        kfs = store.keyframes(infos[1].id)
        assert len(kfs) == day2.keyframes >= 2
        err = np.array([np.linalg.norm(k.pose[:3, 3] - k.dgps[:3, 3]) for k in kfs])
        assert err.max() > 1e-4  # our estimate, not a copy of the ground truth
        assert err.mean() < 0.5 and day2.mae == pytest.approx(err.mean())
        facs = store.factors(infos[1].id)
        mm = [f for f in facs if f.type == "map_match"]
        assert mm and all(chr(gtsam.Symbol(f.key1).chr()) == "a" for f in mm)
        assert all(chr(gtsam.Symbol(f.key2).chr()) == "b" for f in mm)
        assert all(len(f.measurement) == 17 and 0 <= f.measurement[16] < 0.3 for f in mm)
        assert sum(f.type == "odometry" for f in facs) == len(kfs) - 1
    assert res.fitness is not None and 0 <= res.fitness < 0.05


def test_extension_run_folder(extended):
    base, res = extended
    run = base / "run"
    m = json.loads((run / "metrics.json").read_text())
    assert m["fitness"] == pytest.approx(res.fitness)
    assert [s["session"] for s in m["sessions"]] == ["seq03", "seq01"]
    # the whole map was in the graph of day 2: the GT-Map's keyframes held by their stored priors
    assert m["joint"] and m["sessions"][1]["graph"]["map_factors"]["prior"] == res.sessions[0].keyframes
    assert (run / "seq01_relocalization.csv").read_text().startswith("frame,accepted,fitness")
    assert (run / "map_extension.png").stat().st_size > 0
    assert len(read_tum(run / "seq01.tum")) == res.sessions[1].keyframes
    assert len(read_tum(run / "seq01_online.tum")) == FRAMES


def test_failed_extension_leaves_map_unchanged(data, tmp_path, extended, slow_start_cfg):
    base, _ = extended
    path = tmp_path / "map.db"
    path.write_bytes((base / "map.db").read_bytes())
    before = path.read_bytes()

    class Broken:
        def __init__(self, ds):
            self.ds, self.kind, self.path, self.origin = ds, ds.kind, ds.path, ds.origin

        def __len__(self):
            return len(self.ds)

        def __iter__(self):
            for i in range(len(self.ds)):
                if i == 5:
                    raise DataError(f"{self.path}: frame {i} unreadable")
                yield self.ds[i]

    with MapStore(path) as store, pytest.raises(DataError, match="frame 5"):
        extend_session(Broken(open_dataset(data, sequence="01")), store, slow_start_cfg, "oracle", "day3",
                       show_progress=False)
    assert path.read_bytes() == before


# ------------------------------------------------------------------------------------------ synthetic maps
def _straight(n: int, y: float, x0: float = 0.0) -> list[np.ndarray]:
    return [make_pose(np.eye(3), np.array([x0 + i, y, 1.7])) for i in range(n)]


def _write_session(store: MapStore, name: str, poses, prior: bool, matches=(), clouds=True):
    """``matches``: (map key, own idx, T_map_own)."""
    rng = np.random.default_rng(len(name))
    with store.session_writer(name, pose_source="dgps" if prior else "extension") as w:
        for i, p in enumerate(poses):
            c = {"edge": rng.normal(size=(20, 3)).astype(np.float32)} if clouds else {}
            w.add_keyframe(i, 0.1 * i, p, c, dgps=p)
            if prior:
                w.add_factor(PriorRecord(p, np.full(6, 0.01)), i)
            elif i:
                delta = np.linalg.inv(poses[i - 1]) @ p
                w.add_factor(OdometryRecord(delta, np.diag(np.full(6, 1e-4))), i - 1, i)
        for key, i, T in matches:
            w.add_factor(MapMatchRecord(T, 0.05, np.array([0.01, 0.01, 0.01, 0.05, 0.05, 0.05])), key,
                         gtsam.symbol(w.letter, i))
        return w.letter


def test_map_sessions_are_free_but_the_first_is_anchored(tmp_path):
    """A later session stored 0.4 m off, with matches saying where it is: joint optimisation moves it and
    leaves the anchored first session in place (a tight-prior map would not move)."""
    c = default_config()
    a = _straight(5, 0.0)
    b_true = _straight(5, 3.0)
    b_stored = [p @ make_pose(np.eye(3), np.array([0.0, 0.4, 0.0])) for p in b_true]
    with MapStore(tmp_path / "m.db", create=True) as store:
        _write_session(store, "d1", a, prior=True)
        matches = [(gtsam.symbol("a", i), i, np.linalg.inv(a[i]) @ b_true[i]) for i in range(5)]
        _write_session(store, "d2", b_stored, prior=False, matches=matches)
        values, factors, counts = map_session_factors(store, c, store.sessions()[0])
    assert counts == {"prior": 5, "odometry": 4, "gps": 0, "map_match": 5}
    g = GraphBackend(c.graph, "c")
    g.add_map_session(values, factors)
    g.start(make_pose(np.eye(3), np.array([0.0, 6.0, 1.7])), np.full(6, 0.1))
    g.update()
    est = g.map_estimates()
    for i in range(5):
        assert np.linalg.norm(est[gtsam.symbol("b", i)][:3, 3] - b_true[i][:3, 3]) < 0.05
        assert np.linalg.norm(est[gtsam.symbol("a", i)][:3, 3] - a[i][:3, 3]) < 1e-3


def test_extension_fitness_ranks_a_shifted_day():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2 * np.pi, 200)
    gt = np.c_[20 * np.cos(t), 10 * np.sin(2 * t), np.full_like(t, 1.7)]
    good = gt + rng.normal(scale=0.05, size=gt.shape)
    bad = good.copy()
    bad[100:, :2] += 1.0  # the second day off by 1.4 m
    f_good, _ = extension_fitness(good, gt)
    f_bad, _ = extension_fitness(bad, gt)
    assert f_good < 0.01 and f_bad > 5 * f_good
    # a small rigid offset of everything is aligned away
    f_moved, _ = extension_fitness(good + np.array([0.3, -0.2, 0.0]), gt)
    assert f_moved < 0.01


def test_merge_reletters_and_refuses(tmp_path):
    a_path, b_path = tmp_path / "a.db", tmp_path / "b.db"
    with MapStore(a_path, create=True) as store:
        _write_session(store, "d1", _straight(3, 0.0), prior=True)
        _write_session(store, "d2", _straight(3, 2.0), prior=False,
                       matches=[(gtsam.symbol("a", 1), 1, np.eye(4))])
    with MapStore(b_path, create=True) as store:
        _write_session(store, "d1", _straight(4, 10.0), prior=True)
        _write_session(store, "e2", _straight(2, 12.0), prior=False,
                       matches=[(gtsam.symbol("a", 2), 0, np.eye(4))])
    r = merge_maps(a_path, b_path, tmp_path / "c.db")
    assert r.sessions == 4 and r.keyframes == 12
    assert r.letters == {"d1": "a", "d2": "b", "d1@b": "c", "e2": "d"}
    with MapStore(tmp_path / "c.db") as c, MapStore(b_path) as b:
        s = c.session("e2")
        mm = [f for f in c.factors(s.id) if f.type == "map_match"]
        assert [gtsam.Symbol(mm[0].key1).string(), gtsam.Symbol(mm[0].key2).string()] == ["c2", "d0"]
        src = b.keyframes(b.session("d1").id)
        dst = c.keyframes(c.session("d1@b").id)
        np.testing.assert_array_equal(np.array([k.pose for k in src]), np.array([k.pose for k in dst]))
        np.testing.assert_array_equal(b.clouds([src[1].id])[src[1].id]["edge"],
                                      c.clouds([dst[1].id])[dst[1].id]["edge"])
        assert len(c.keyframes_near(0.0, 10.0, 1.5)) == 2  # the R*Tree came along
    with pytest.raises(MapStoreError, match="exists"):
        merge_maps(a_path, b_path, tmp_path / "c.db")
    con = sqlite3.connect(b_path)
    con.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
    con.commit()
    con.close()
    with pytest.raises(MapStoreError, match="version 99"):
        merge_maps(a_path, b_path, tmp_path / "d.db")
    assert not (tmp_path / "d.db").exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "a.db", "b.db", "c.db"]


def test_export_and_graph_info_cli(tmp_path):
    import slam_movable.cli.cmd_extend  # noqa: F401  (registers the commands)
    from slam_movable.cli.app import app

    path = tmp_path / "m.db"
    with MapStore(path, create=True) as store:
        _write_session(store, "d1", _straight(4, 0.0), prior=True)
        _write_session(store, "d2", _straight(3, 2.0), prior=False,
                       matches=[(gtsam.symbol("a", 1), 1, np.eye(4))])
    run = CliRunner()
    r = run.invoke(app, ["export", str(path), "--out", str(tmp_path / "x"), "--cloud", "map.ply",
                         "--voxel", "0"])
    assert r.exit_code == 0, r.output
    assert len(read_tum(tmp_path / "x" / "d2.tum")) == 3
    ply = read_ply(tmp_path / "x" / "map.ply")
    assert len(ply["x"]) == 7 * 20 and set(np.unique(ply["session"])) == {0, 1}
    r = run.invoke(app, ["export", str(path), "--out", str(tmp_path / "k"), "--session", "d1",
                         "--format", "kitti"])
    assert r.exit_code == 0 and np.loadtxt(tmp_path / "k" / "d1.txt").shape == (4, 12)
    assert not (tmp_path / "k" / "d2.txt").exists()
    r = run.invoke(app, ["graph-info", str(path), "--g2o", str(tmp_path / "g.g2o"), "--json",
                         str(tmp_path / "i.json")])
    assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "i.json").read_text())
    assert info["factors"] == {"prior": 4, "odometry": 2, "map_match": 1}
    assert info["sessions"][1]["map_match_fitness"]["mean"] == pytest.approx(0.05)
    g2o = (tmp_path / "g.g2o").read_text().splitlines()
    assert sum(ln.startswith("VERTEX_SE3") for ln in g2o) == 7
    assert sum(ln.startswith("EDGE_SE3") for ln in g2o) == 3
    r = run.invoke(app, ["graph-info", str(tmp_path / "nothere.db")])
    assert r.exit_code == 2 and "not found" in r.output


# ---------------------------------------------------------------------------------- frames without a pose
def _loop(n: int = 200) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n)
    return np.c_[20 * np.cos(t), 10 * np.sin(2 * t), np.full_like(t, 1.7)]


def test_extension_fitness_and_kabsch_leave_out_rows_without_a_pose():
    """A frame or keyframe without a pose is NaN: it must never reach an SVD (whole-length
    ``experiment map-extension`` failed with 'LinAlgError: SVD did not converge')."""
    from slam_movable.odometry.odometry import rigid
    from slam_movable.registration.align import finite_pairs, kabsch

    gt = _loop()
    est = gt + np.random.default_rng(0).normal(scale=0.05, size=gt.shape) + np.array([0.3, -0.2, 0.0])
    holes = [0, 5, 50, 150]
    est_nan, gt_nan = est.copy(), gt.copy()
    est_nan[holes] = np.nan
    gt_nan[7] = np.inf
    f_nan, T_nan = extension_fitness(est_nan, gt_nan)
    f_ref, T_ref = extension_fitness(np.delete(est, holes, axis=0), np.delete(gt, 7, axis=0))
    assert np.isfinite(f_nan) and f_nan == pytest.approx(f_ref) and f_nan < 0.01
    np.testing.assert_allclose(T_nan, T_ref)
    _, _, dropped = finite_pairs(est_nan, gt_nan)
    assert dropped == len(holes) + 1
    keep = np.setdiff1d(np.arange(len(gt)), [*holes, 7])
    np.testing.assert_allclose(kabsch(est_nan, gt_nan), kabsch(est[keep], gt[keep]))
    assert np.isnan(extension_fitness(np.full((5, 3), np.nan), gt)[0])
    with pytest.raises(ValueError, match="non-finite"):
        rigid(np.full((4, 4), np.nan))


def test_map_fitness_counts_keyframes_without_dgps_values(tmp_path):
    from slam_movable.eval.extension import map_fitness

    gt = _loop(40)
    with MapStore(tmp_path / "m.db", create=True) as store, store.session_writer("d1", pose_source="x") as w:
        for i, p in enumerate(gt):
            T = make_pose(np.eye(3), p)
            dgps = np.full((4, 4), np.nan) if i == 3 else T
            w.add_keyframe(i, 0.1 * i, T, {}, dgps=dgps)
    with MapStore(tmp_path / "m.db") as store:
        fit = map_fitness(store)
    assert fit["keyframes_non_finite"] == 1 and fit["keyframes"] == len(gt) - 1
    assert fit["fitness"] == pytest.approx(0.0, abs=1e-12)
    assert fit["mae_per_session"]["d1"] == pytest.approx(0.0)


def test_extension_run_folder_leaves_out_frames_without_a_pose(tmp_path):
    """A day whose first frames have no pose yet (no GPS fix, no map match: NaN): its TUM files hold
    the frames with a pose (today's writer handed the NaN rotations to scipy: SVD did not converge)."""
    from types import SimpleNamespace

    from slam_movable.eval.extension import ExtensionResult, SessionMetrics
    from slam_movable.eval.run_folder import write_extension_run
    from slam_movable.types import Trajectory

    poses = [make_pose(np.eye(3), p) for p in _loop(10)]
    stamps = 0.1 * np.arange(10)
    online = Trajectory.from_list(stamps, [np.full((4, 4), np.nan)] * 3 + poses[3:])
    run = SimpleNamespace(online=online, final=online, groundtruth=Trajectory.from_list(stamps, poses),
                          attempts=[])
    kf = Trajectory.from_list(stamps[3:], poses[3:])
    result = ExtensionResult(0.01, [SessionMetrics("01", "seq01", "b", 7, 10, 0.01, "extended")],
                             tmp_path / "m.db", "oracle", {"fitness": 0.01})
    write_extension_run(tmp_path / "run", result, {"seq01": (kf, kf)}, {"seq01": run})
    assert len(read_tum(tmp_path / "run" / "seq01_online.tum")) == 7
    assert len(read_tum(tmp_path / "run" / "seq01_final.tum")) == 7
    assert len(read_tum(tmp_path / "run" / "seq01_frames_gt.tum")) == 10
    assert (tmp_path / "run" / "map_extension.png").stat().st_size > 0
