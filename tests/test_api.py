"""The public streaming API as a user calls it (docs/api.md): ``slam_movable.Localizer`` stepped scan by
scan gives what ``localize`` gives over the whole data set, bit for bit; ``Odometry`` and
``MapBuilder`` do what the command line does; the README's example runs as written; and the
localization state machine goes through each of its transitions on a small simulated scene."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

import slam_movable
from slam_movable.config import default_config
from slam_movable.errors import DataError
from slam_movable.io import open_dataset
from slam_movable.localization.localizer import MapLocalizer, State
from slam_movable.localization.relocalize import Match
from slam_movable.loops.frontend import FrontEnd
from slam_movable.loops.localization import localize
from slam_movable.loops.mapping import build_map
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import OdometryResult

FRAMES = 24
README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def world(simulated, tmp_path_factory, slow_start_cfg):
    data = simulated(["01", "03"], FRAMES)
    path = tmp_path_factory.mktemp("api") / "map.db"
    with MapStore(path, create=True) as store:
        build_map(open_dataset(data, sequence="03"), store, slow_start_cfg, "oracle", "seq03",
                  show_progress=False)
    return data, path


def _inline():
    """One process, no read-ahead: what the streaming API runs (the loop's results do not depend on it,
    tests/test_loop_processes.py)."""
    return default_config().replace("execution", processes={"filter": "off", "matching": "off"})


def test_stepping_scans_gives_the_localize_run_bit_for_bit(world):
    data, path = world
    cfg = _inline()
    ds = open_dataset(data, sequence="01")
    with MapStore(path) as store:
        prior = PriorMap.for_localization(store, cfg)
    whole = localize(ds, prior, cfg, "learned", show_progress=False)
    seen = []
    with slam_movable.Localizer.open(path, config=cfg, origin=ds.origin) as loc:
        assert loc.status == "initializing"
        for f in ds:
            est = loc.step(f.points, f.stamp, gps=f.gps, times=f.times, rings=f.rings)
            seen.append(est)
    res = loc.result
    assert res is not None
    assert np.array_equal(np.stack([e.pose for e in seen]), whole.online.poses, equal_nan=True)
    assert np.array_equal(res.final.poses, whole.final.poses, equal_nan=True)
    assert [r.accepted for r in res.records] == [r.accepted for r in whole.records]
    # it localized: the comparison is over map matches, not dead reckoning alone
    assert seen[-1].status == "tracking" and seen[-1].localized and seen[-1].match is not None
    assert sum(e.match is not None for e in seen) >= FRAMES // 2
    first = next(i for i, e in enumerate(seen) if e.localized)
    assert all(e.status == "initializing" for e in seen[:first])
    c = seen[-1].covariance
    assert c.shape == (6, 6) and np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) > 0)
    assert np.sqrt(c[3, 3]) < 0.5  # on the map the position is known to decimetres
    with pytest.raises(DataError, match="after close"):
        loc.step(ds[0].points, 99.0)


def test_gps_in_the_maps_frame_and_bad_scans(world):
    data, path = world
    cfg = _inline()
    ds = open_dataset(data, sequence="01")
    loc = slam_movable.Localizer.open(path, config=cfg)  # no georeference: fixes given in ENU
    enu = [None if f.gps is None else (ds.origin.to_enu(f.gps.lat, f.gps.lon, f.gps.alt), f.gps.covariance)
           for f in ds]
    assert sum(g is not None for g in enu) >= 2
    with loc:
        ests = [loc.step(f.points, f.stamp, gps=g, times=f.times, rings=f.rings)
                for f, g in zip(ds, enu, strict=True)]
        assert ests[-1].localized
        gt = ds[FRAMES - 1].gt_pose
        assert np.linalg.norm(ests[-1].pose[:3, 3] - gt[:3, 3]) < 0.3
        with pytest.raises(DataError, match=r"scan 24 .*N x 4"):
            loc.step(np.zeros((10, 5), np.float32), 100.0)
        empty = loc.step(np.zeros((0, 4), np.float32), 100.1)  # an empty scan: a skipped frame
        assert empty.skipped and np.array_equal(empty.pose, ests[-1].pose)


def test_odometry_steps_as_the_front_end_registers(world):
    data, _ = world
    cfg = _inline()
    ds = open_dataset(data, sequence="01")
    odo = slam_movable.Odometry(cfg, filter_mode="none")
    fe = FrontEnd.build(cfg, "none")
    for f in list(ds)[:8]:
        T = odo.step(f.points, f.stamp, times=f.times, rings=f.rings)
        fe.odometry.register(fe.extractor(fe.odometry.deskew(fe.movable_filter(f).static)))
        assert np.array_equal(T, fe.odometry.pose)
    gt0, gt7 = ds[0].gt_pose, ds[7].gt_pose
    assert np.linalg.norm(T[:3, 3] - (np.linalg.inv(gt0) @ gt7)[:3, 3]) < 0.1


def test_map_builder_writes_the_session_build_map_writes(world, tmp_path, slow_start_cfg):
    data, _ = world
    ds = open_dataset(data, sequence="03")
    b = slam_movable.MapBuilder(tmp_path / "new" / "m.db", "seq03", config=slow_start_cfg, filter_mode="none")
    with pytest.raises(DataError, match="no keyframe"):
        b.close()
    for f in ds:
        b.add(f.points, f.stamp, pose=f.gt_pose, times=f.times, rings=f.rings)
    assert b.close() == "a"
    ref = tmp_path / "ref.db"
    with MapStore(ref, create=True) as store:
        build_map(ds, store, slow_start_cfg, "none", "seq03", show_progress=False)
    with MapStore(tmp_path / "new" / "m.db") as a, MapStore(ref) as r:
        ka, kr = a.keyframes(a.sessions()[0].id), r.keyframes(r.sessions()[0].id)
        assert len(ka) == len(kr) > 3
        assert all(np.array_equal(x.pose, y.pose) for x, y in zip(ka, kr, strict=True))
    with pytest.raises(DataError, match="needs each scan's pose"):
        slam_movable.MapBuilder(tmp_path / "x.db", "s", config=slow_start_cfg).add(ds[0].points, 0.0)


def test_the_readme_example_runs_as_written(world, tmp_path, monkeypatch):
    data, path = world
    block = re.search(r"<!-- api-example -->\s*```python\n(.*?)```", README.read_text(), re.S)
    assert block, "README.md: the streaming API example (marked <!-- api-example -->) is missing"
    os.symlink(data, tmp_path / "bench")
    os.symlink(path, tmp_path / "map.db")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(block.group(1), "README.md", "exec"), scope)
    assert scope["loc"].result is not None and len(scope["loc"].result.records) == FRAMES


# ---------------------------------------------------------------------------------------------- states
def _match(prior: PriorMap, T: np.ndarray, kind: str, ok: bool = True) -> Match:
    letter, kf, _ = prior.nearest_keyframe(T[:2, 3])
    return Match(T, 0.05 if ok else 0.9, 0.9, ok, letter, kf.idx, kf.pose, kind=kind,
                 reason="accepted" if ok else "fitness")


def test_every_transition_of_the_state_machine(world):
    """INITIALIZING -> TRACKING -> LOST -> TRACKING -> SUSPENDED -> TRACKING, each recorded once, the
    handlers doing what their state says."""
    data, path = world
    cfg = default_config()
    with MapStore(path) as store:
        prior = PriorMap.for_localization(store, cfg)
    ds = open_dataset(data, sequence="03")
    truth = [f.gt_pose for f in ds]
    loc = MapLocalizer(cfg, prior)
    cov = np.eye(3) * 0.25

    def key(i: int, fix: np.ndarray | None = None) -> None:
        step = np.linalg.inv(truth[i - 1]) @ truth[i] if i else np.eye(4)
        loc.add_odometry(OdometryResult(step, np.eye(6) * 1e-6), truth[i])
        loc.add_gps(0.1 * i, None if fix is None else (fix, cov), truth[i])

    key(0)
    assert loc.state is State.INITIALIZING and not loc.has_graph
    assert np.all(np.diag(loc.covariance()) >= 1e4)  # no fix, no map: nothing is known
    loc.add_map_match(_match(prior, truth[0], "initial"))
    loc.update()
    assert loc.state is State.TRACKING and loc.map_localized
    lost_after = cfg.localization.reloc.lost_after
    for i in range(1, 1 + lost_after):
        key(i)
        loc.add_map_match(_match(prior, truth[i], "reloc", ok=False))
        loc.update()
    assert loc.state is State.LOST and loc.keys_since_match == lost_after
    i = 1 + lost_after
    key(i)
    ok, _ = loc.add_map_match(_match(prior, truth[i], "reloc"))
    loc.update()
    assert ok and loc.state is State.TRACKING
    # the GPS 40 m off for a window of fixes while the matches hold: integrity lost, dead reckoning
    for j in range(i + 1, i + 1 + cfg.localization.integrity.gps_window):
        assert loc.state is State.TRACKING
        key(j, truth[j][:3, 3] + [40.0, 0.0, 0.0])
        if loc.state is State.TRACKING:
            loc.add_map_match(_match(prior, truth[j], "reloc"))
        loc.update()
    assert loc.state is State.SUSPENDED and not loc.map_localized
    j += 1
    key(j, truth[j][:3, 3])
    loc.add_map_match(_match(prior, truth[j], "reinit"))
    loc.update()
    assert loc.state is State.TRACKING
    events, moves = loc.take_events()
    assert [(t.before.value, t.after.value) for t in moves] == [
        ("initializing", "tracking"), ("tracking", "lost"), ("lost", "tracking"), ("tracking", "suspended"),
        ("suspended", "tracking")]
    assert {e.kind for e in events} >= {"integrity_lost", "reinitialised"}
    assert loc.take_events() == ([], [])


def test_a_localize_run_reports_its_states(world):
    data, path = world
    cfg = _inline()
    with MapStore(path) as store:
        prior = PriorMap.for_localization(store, cfg)
    res = localize(open_dataset(data, sequence="01"), prior, cfg, "learned", show_progress=False)
    states = res.extra["states"]
    assert states["final"] == "tracking" and sum(states["frames"].values()) == FRAMES
    assert states["transitions"][0]["from"] == "initializing" and states["transitions"][0]["frame"] >= 0
    assert [r.state for r in res.records][-1] == "tracking"


@pytest.mark.parametrize("gated", [True, False])
def test_while_lost_a_match_at_the_prediction_still_passes_the_gate(world, gated):
    """A lost track takes a recovery or a re-initialisation ungated (the prediction may be what is
    wrong), but a re-localization at the prediction 2.5 m along the aisle is gated: ungated, such matches
    pulled an unseen world's track 4.4 m in 3 s (``reloc.gate_while_lost``)."""
    data, path = world
    cfg = default_config()
    cfg = cfg.replace("localization", reloc={**cfg.localization.reloc.model_dump(), "gate_while_lost": gated})
    with MapStore(path) as store:
        prior = PriorMap.for_localization(store, cfg)
    truth = [f.gt_pose for f in open_dataset(data, sequence="03")]
    loc = MapLocalizer(cfg, prior)
    loc.add_odometry(OdometryResult(np.eye(4), np.eye(6) * 1e-6), truth[0])
    loc.add_gps(0.0, None, truth[0])
    loc.add_map_match(_match(prior, truth[0], "initial"))
    loc.update()
    for i in range(1, 2 + cfg.localization.reloc.lost_after):
        step = np.linalg.inv(truth[i - 1]) @ truth[i]
        loc.add_odometry(OdometryResult(step, np.eye(6) * 1e-6), truth[i])
        loc.add_gps(0.1 * i, None, truth[i])
        if i <= cfg.localization.reloc.lost_after:
            loc.add_map_match(_match(prior, truth[i], "reloc", ok=False))
            loc.update()
    assert loc.state is State.LOST
    off = truth[i].copy()
    off[1, 3] += 2.5
    ok, _ = loc.add_map_match(_match(prior, off, "reloc"))
    assert ok is (not gated)
    assert loc.state is (State.LOST if gated else State.TRACKING)
    assert loc._passes_gate(_match(prior, truth[i], "reloc"), loc.graph.predicted_pose())
    assert not loc._passes_gate(_match(prior, off, "reloc"), loc.graph.predicted_pose())
