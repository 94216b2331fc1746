"""The localization loop never confidently wrong: a GPS that consistently disagrees with the estimate
drops the localized state (an integrity event in metrics.json and relocalization.csv); a start
without GPS localizes by place recognition; frames before any pose are left out, never at an origin."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
from test_localization_pipeline import FRAMES, EmptiedScan, GpsJump

from slam_movable.config import default_config
from slam_movable.eval.rows import match_rows
from slam_movable.eval.run_folder import write_run
from slam_movable.io import open_dataset
from slam_movable.loops.localization import localize
from slam_movable.loops.mapping import build_map
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import Frame


@pytest.fixture(scope="module")
def data(simulated):
    return simulated(["01", "03"], FRAMES)


@pytest.fixture(scope="module")
def prior(data, tmp_path_factory, slow_start_cfg):
    path = tmp_path_factory.mktemp("map") / "map.db"
    with MapStore(path, create=True) as store:
        build_map(open_dataset(data, sequence="03"), store, slow_start_cfg, "oracle", "seq03",
                  show_progress=False)
    with MapStore(path) as store:
        return PriorMap(store, voxel_m=slow_start_cfg.localization.map_voxel_m)


class NoGpsUntil(EmptiedScan):
    """The sequence without GPS fixes before frame ``index``."""

    def __getitem__(self, i: int) -> Frame:
        f = self.ds[i]
        if i < self.index:
            f = dataclasses.replace(f, gps=None)
        return f


def test_gps_that_consistently_disagrees_drops_the_localized_state(data, prior, tmp_path):
    cfg = default_config().replace("localization", integrity={"gps_window": 2})
    ds = GpsJump(open_dataset(data, sequence="01"), 8)  # fixes 50 m east from frame 8 on
    res = localize(ds, prior, cfg, "oracle", show_progress=False)
    rep = res.extra["integrity"]
    assert rep["integrity_lost"] == 1 and rep["reinitialised"] == 0 and rep["suspended_at_end"]
    lost = next(e for e in rep["events"] if e["kind"] == "integrity_lost")
    assert lost["frame"] >= 8 and lost["chi2"] > cfg.localization.integrity.gps_gate
    assert lost["residual_m"] == pytest.approx(50.0, abs=10.0)
    before = [r for r in res.records if r.index < lost["frame"]]
    after = [r for r in res.records if r.index >= lost["frame"]]
    assert before[-1].localized and not any(r.localized for r in after)
    m = write_run(tmp_path / "run", res, cfg, prior, {})
    assert m["integrity"]["integrity_lost"] == 1 and m["frames_not_localized"] >= len(after)
    rows = list(csv.DictReader((tmp_path / "run" / "relocalization.csv").open()))
    assert [r["frame"] for r in rows if r["kind"] == "integrity_lost"] == [str(lost["frame"])]
    # no re-initialisation was accepted 50 m away where the GPS points: the map says otherwise
    assert not any(r["accepted"] == "1" and r["kind"] == "reinit" for r in rows)


def test_start_without_gps_by_place_recognition(data, prior, tmp_path):
    cfg = default_config()
    res = localize(open_dataset(data, sequence="01"), prior, cfg, "oracle", show_progress=False,
                   use_gps=False)
    first = next(i for i, r in enumerate(res.records) if r.accepted)
    assert first <= 5
    err = np.linalg.norm(res.online.positions - res.groundtruth.positions, axis=1)
    assert np.all(np.isnan(err[:first])) and err[first:].mean() < 0.3
    m = write_run(tmp_path / "run", res, cfg, prior, {})
    assert m["frames_without_pose"] == first and m["first_reloc"] == first
    kinds = {r["kind"] for r in csv.DictReader((tmp_path / "run" / "relocalization.csv").open())}
    assert "initial" in kinds and res.diagnostics["factors"]["gps"] == 0


def test_start_without_gps_is_held_to_its_own_fitness_bound(data, prior):
    """Without GPS the fitness is the only evidence: a bound below every candidate's fitness refuses the
    start that the paper's 0.4 accepts above (no pose at all rather than a doubtful one)."""
    base = default_config()
    cfg = base.replace("localization", hypotheses={"no_gps_fitness_max": 1e-4})
    res = localize(open_dataset(data, sequence="01"), prior, cfg, "oracle", show_progress=False,
                   use_gps=False)
    assert not any(r.accepted for r in res.records)
    assert not any(np.all(np.isfinite(r.online)) for r in res.records)  # never placed at an origin
    tried = [m for m in match_rows(res.attempts) if m["kind"] == "initial"]
    assert tried and not any(m["accepted"] for m in tried)
    assert min(float(m["fitness"]) for m in tried) < base.paper.localization.init_fitness_max


def test_frames_before_any_pose_are_left_out_never_at_the_origin(data, prior, tmp_path):
    cfg = default_config().replace("localization", placerec={"use": False})
    ds = NoGpsUntil(open_dataset(data, sequence="01"), 12)
    res = localize(ds, prior, cfg, "oracle", show_progress=False)
    nopose = [r.index for r in res.records if not np.all(np.isfinite(r.online))]
    first_fix = next(i for i in range(len(ds)) if ds[i].gps is not None and ds[i].gps.valid)
    assert nopose == list(range(first_fix)) and first_fix >= 12
    m = write_run(tmp_path / "run", res, cfg, prior, {})
    assert m["frames_without_pose"] == len(nopose) and m["frames_not_localized"] >= len(nopose)
    tum = np.loadtxt(tmp_path / "run" / "trajectory_online.tum", ndmin=2)
    assert len(tum) == FRAMES - len(nopose) and np.all(np.isfinite(tum))
    assert m["mae_online"] is not None and np.isfinite(m["mae_online"]) and m["mae_online"] < 5.0
    json.dumps(m)


def test_a_lost_track_is_counted_as_lost_not_as_localized(data, prior, tmp_path):
    """After the initial pose, no re-localization passes a fitness bound below every fit: from the
    ``lost_after``-th keyframe without a match on, the frames are lost (odometry from the last match),
    not localized; the counts add up to the frames. With the paper's bound none is lost."""
    base = default_config()
    good = localize(open_dataset(data, sequence="01"), prior, base, "oracle", show_progress=False)
    m = write_run(tmp_path / "good", good, base, prior, {})
    assert m["frames_lost"] == 0 and m["frames_localized"] > FRAMES // 2
    cfg = base.replace("paper", localization={"reloc_fitness_max": 1e-6})
    res = localize(open_dataset(data, sequence="01"), prior, cfg, "oracle", show_progress=False)
    first = next(i for i, r in enumerate(res.records) if r.accepted)  # the initial pose (its own bound)
    assert not any(r.accepted for r in res.records[first + 1:])
    after = res.records[first + 1:]
    lost_after = cfg.localization.reloc.lost_after
    assert all(r.localized for r in after)  # the pose still comes from the map's graph ...
    assert not any(r.lost for r in after[:lost_after - 1]) and all(r.lost for r in after[lost_after:])
    m = write_run(tmp_path / "lost", res, cfg, prior, {})
    assert m["frames_lost"] >= len(after) - lost_after > 0  # ... but it is reported as lost
    assert m["frames_localized"] + m["frames_lost"] + m["frames_not_localized"] == FRAMES
