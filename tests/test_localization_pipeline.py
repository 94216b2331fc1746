"""End to end on a tiny simulated lot: build-map (oracle filter, DGPS poses, day 2) then localize day 1;
the run folder is what evo reads; an emptied scan is skipped with a warning, never a crash."""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import pytest
from scenes.wrappers import EmptiedScan
from typer.testing import CliRunner

from slam_movable.config import default_config
from slam_movable.io import open_dataset
from slam_movable.loops.frontend import map_clouds
from slam_movable.loops.localization import localize
from slam_movable.loops.mapping import build_map
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import FeatureSet, Frame, GpsFix

FRAMES = 30


@pytest.fixture(scope="module")
def data(simulated):
    return simulated(["01", "03"], FRAMES)


@pytest.fixture(scope="module")
def map_db(data, tmp_path_factory, slow_start_cfg):
    path = tmp_path_factory.mktemp("map") / "map.db"
    cfg = slow_start_cfg
    with MapStore(path, create=True) as store:
        res = build_map(open_dataset(data, sequence="03"), store, cfg, "oracle", "seq03", show_progress=False)
        assert res.pose_source == "dgps" and res.keyframes >= 2 and res.letter == "a"
    return path


def test_map_store_holds_filtered_features(map_db):
    with MapStore(map_db) as store:
        (s,) = store.sessions()
        kfs = store.keyframes(s.id)
        clouds = store.clouds([k.id for k in kfs], ("edge", "surface", "static"))
    for k in kfs:
        c = clouds[k.id]
        assert set(c) == {"edge", "surface", "static"} and len(c["surface"]) > 100
        np.testing.assert_allclose(k.pose, k.dgps)


def test_map_clouds_drop_ground_features_as_the_paper_says():
    rng = np.random.default_rng(0)
    surf = rng.uniform(-20, 20, (400, 3)).astype(np.float32)
    ground = np.zeros(400, dtype=bool)
    ground[:150] = True
    surf[:, 2] = np.where(ground, -1.73, np.abs(surf[:, 2]))
    feats = FeatureSet(rng.uniform(-20, 20, (50, 3)).astype(np.float32), surf, ground)
    static = Frame(0, 0.0, np.hstack([surf, np.ones((400, 1), np.float32)]))
    cfg = default_config().replace("mapping", feature_voxel_m=0.0)
    assert cfg.paper.mapping.drop_ground_features
    kept = map_clouds(feats, static, cfg)
    assert len(kept["surface"]) == 250 and np.all(kept["surface"][:, 2] > -1.73)
    assert len(kept["edge"]) == 50 and "static" in kept
    cfg_all = cfg.replace("paper", mapping={"drop_ground_features": False})
    assert len(map_clouds(feats, static, cfg_all)["surface"]) == 400


def test_localize_with_an_emptied_scan(data, map_db, caplog):
    cfg = default_config()
    with MapStore(map_db) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    ds = EmptiedScan(open_dataset(data, sequence="01"), 6)
    with caplog.at_level(logging.WARNING, logger="slam_movable.loops"):
        res = localize(ds, prior, cfg, "oracle", show_progress=False)
    assert any("frame 6" in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)
    assert len(res.online) == len(res.final) == FRAMES
    assert [r.index for r in res.records if r.skipped] == [6]
    err = np.linalg.norm(res.online.positions - res.groundtruth.positions, axis=1)
    first = next(i for i, r in enumerate(res.records) if r.accepted)
    assert first <= 3
    assert err[first:].mean() < 0.3


class GpsJump(EmptiedScan):
    """The sequence with its GPS fixes from frame ``index`` on 50 m east of the truth."""

    def __getitem__(self, i: int) -> Frame:
        f = self.ds[i]
        if i >= self.index and f.gps is not None and self.origin is not None:
            enu = self.origin.to_enu(f.gps.lat, f.gps.lon, f.gps.alt) + np.array([50.0, 0.0, 0.0])
            lat, lon, alt = self.origin.to_geodetic(enu)
            f = dataclasses.replace(f, gps=GpsFix(f.gps.stamp, float(lat), float(lon), float(alt),
                                                  f.gps.covariance))
        return f


def test_gps_jump_of_50_m_does_not_move_the_localized_pose(data, map_db):
    cfg = default_config()
    with MapStore(map_db) as store:
        prior = PriorMap(store, voxel_m=cfg.localization.map_voxel_m)
    ds = open_dataset(data, sequence="01")
    clean = localize(ds, prior, cfg, "oracle", show_progress=False)
    jumped = localize(GpsJump(ds, 5), prior, cfg, "oracle", show_progress=False)

    def mae(res):
        return float(np.linalg.norm(res.online.positions - res.groundtruth.positions, axis=1).mean())

    assert mae(clean) < 0.3
    assert mae(jumped) <= 1.10 * mae(clean)
    assert jumped.diagnostics["factors"]["gps"] == clean.diagnostics["factors"]["gps"] == 0
    assert sum(jumped.diagnostics["gps_skipped"].values()) >= 1


def test_cli_run_folder_matches_evo(data, map_db, tmp_path):
    from evo.core import metrics
    from evo.tools import file_interface

    from slam_movable.cli import _load_commands
    from slam_movable.cli.app import app

    _load_commands()
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["localize", str(data), "--sequence", "01", "--map", str(map_db), "--out",
                                 str(out), "--filter", "oracle", "--quiet"])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    for key in ("first_reloc", "n_reloc", "mae_online", "mae_final", "frames", "fps", "stage_ms_per_frame",
                "isam2_update_ms"):
        assert key in m
    # the loop alone is timed beside the whole call (start-up and shutdown of the nets and children)
    assert 0 < m["loop_seconds"] <= m["seconds"] and m["loop_fps"] >= m["fps"]
    # the default config filters one frame ahead: the loop's wait for the filter is reported too
    assert set(m["stage_ms_per_frame"]) == {"filter", "features", "odometry", "matching", "graph",
                                            "filter_wait"}
    gt = file_interface.read_tum_trajectory_file(str(out / "groundtruth.tum"))
    for name, mae in (("trajectory_online.tum", m["mae_online"]), ("trajectory_final.tum", m["mae_final"])):
        est = file_interface.read_tum_trajectory_file(str(out / name))
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((gt, est))
        assert ape.get_statistic(metrics.StatisticsType.mean) == pytest.approx(mae, abs=1e-6)
    rows = (out / "relocalization.csv").read_text().splitlines()
    assert rows[0].startswith("frame,accepted,fitness,map_keyframe") and len(rows) > 1
    assert (out / "error.png").stat().st_size > 0 and (out / "trajectory_map.png").stat().st_size > 0
    # a missing map is one clear message, exit status 2
    r = CliRunner().invoke(app, ["localize", str(data), "--sequence", "03", "--map", str(tmp_path / "no.db"),
                                 "--out", str(tmp_path / "run2"), "--filter", "oracle", "--quiet"])
    assert r.exit_code == 2 and "map file not found" in r.output
