"""The learned filter and the map registrations in child processes: the localization loop gives the
in-process results bit for bit (initial pose, continuous re-localization, an emptied scan), ``auto``
starts them only for long runs without a viewer, and a failing or killed child is one clear error."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scenes.wrappers import EmptiedScan

from slam_movable.child import Child
from slam_movable.config import default_config
from slam_movable.eval.rows import match_rows
from slam_movable.io import open_dataset
from slam_movable.localization.localizer import MapLocalizer
from slam_movable.localization.worker import MatchWorker, WorkerError
from slam_movable.loops.frontend import FrontEnd
from slam_movable.loops.localization import localize
from slam_movable.loops.mapping import build_map
from slam_movable.loops.processes import loop_processes
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.segmentation.filter import MovableFilter, reflectivity_median
from slam_movable.segmentation.gap import zero_reflectivity
from slam_movable.segmentation.process import FilterProcess
from slam_movable.viz.recorder import Recorder

FRAMES = 30


@pytest.fixture(scope="module")
def scene(simulated, tmp_path_factory, slow_start_cfg):
    data = simulated(["01", "03"], FRAMES)
    path = tmp_path_factory.mktemp("map") / "map.db"
    with MapStore(path, create=True) as store:
        build_map(open_dataset(data, sequence="03"), store, slow_start_cfg, "oracle", "seq03",
                  show_progress=False)
    with MapStore(path) as store:
        prior = PriorMap(store, voxel_m=slow_start_cfg.localization.map_voxel_m)
    return data, prior


def _rows(res) -> list[dict]:
    return [{k: v for k, v in m.items() if k != "icp_ms"} for m in match_rows(res.attempts)]  # icp_ms: timing


def test_the_children_give_the_in_process_results_bit_for_bit(scene, monkeypatch):
    data, prior = scene
    ds = EmptiedScan(open_dataset(data, sequence="01"), 12)
    base = default_config()
    off = base.replace("execution", processes={"filter": "off", "matching": "off"})
    on = base.replace("execution", processes={"filter": "on", "matching": "on"})
    inline = localize(ds, prior, off, "learned", show_progress=False)
    sent: list[str] = []
    real_call = Child.call

    def spy(self, name, *args, **kw):
        sent.append(f"{self.what}: {name}")
        return real_call(self, name, *args, **kw)

    monkeypatch.setattr(Child, "call", spy)
    worked = localize(ds, prior, on, "learned", show_progress=False)
    # the filter, the initial pose and the continuous re-localization all ran in the children
    assert sent.count("movable-filter: removed") == FRAMES
    assert "map-matching worker: initial_hypotheses" in sent
    assert sent.count("map-matching worker: match") >= FRAMES - 10
    assert np.array_equal(inline.online.poses, worked.online.poses, equal_nan=True)
    assert np.array_equal(inline.final.poses, worked.final.poses, equal_nan=True)
    assert _rows(inline) == _rows(worked) and len(_rows(worked)) >= FRAMES - 10
    assert [r.accepted for r in inline.records] == [r.accepted for r in worked.records]
    assert [r.index for r in worked.records if r.skipped] == [12]
    assert sum(r.accepted for r in worked.records) >= FRAMES - 10  # it localized: the test compares matches


def test_the_filter_child_keeps_the_points_the_filter_keeps(scene):
    data, _ = scene
    cfg = default_config()
    filt = MovableFilter.from_config(cfg, "learned")
    ds = open_dataset(data, sequence="01")
    with FilterProcess.like(filt) as child:
        for i in (0, 7, 19):
            a, b = filt(ds[i]), child(ds[i])
            assert b.removed.any() and np.array_equal(a.removed, b.removed)
            assert np.array_equal(a.static.points, b.static.points)
            assert np.array_equal(a.static.times, b.static.times)
            assert np.array_equal(a.static.rings, b.static.rings)
            assert b.timings_ms["fv_net"] > 0
        # a scan without reflectivity goes to the geometry-only pair in the child as it does here
        bare = next(zero_reflectivity([ds[7]]))
        a, b = filt(bare), child(bare)
        assert a.geometry and b.geometry and b.removed.any() and np.array_equal(a.removed, b.removed)
        # ... and so does a scan whose reflectivity lies outside the first pair's domain
        pts = ds[7].points.copy()
        hi = cfg.segmentation.reflectivity_domain[1]
        pts[:, 3] = np.clip(pts[:, 3] * (1.5 * hi / reflectivity_median(ds[7])), 0.0, 1.0)
        bright = dataclasses.replace(ds[7], points=pts)
        a, b = filt(bright), child(bright)
        assert a.geometry and b.geometry and np.array_equal(a.removed, b.removed)


class _Viewer(Recorder):
    enabled = True




def test_auto_starts_the_children_for_long_runs_without_a_viewer(scene):
    _, prior = scene
    cfg = default_config().replace("execution", processes={"filter": "auto"})  # the default: "off"
    n = cfg.execution.processes.min_frames
    fe, loc = FrontEnd.build(cfg, "learned"), MapLocalizer(cfg, prior)
    inline = fe.movable_filter
    with loop_processes(fe, loc, n - 1):
        assert fe.movable_filter is inline and loc.relocalizer.registrar is loc.relocalizer
    with loop_processes(fe, loc, n, _Viewer()):  # a viewer shows this process's submap
        assert fe.movable_filter is inline and loc.relocalizer.registrar is loc.relocalizer
    with loop_processes(fe, loc, n):
        child, worker = fe.movable_filter, loc.relocalizer.registrar
        assert isinstance(child, FilterProcess) and isinstance(worker, MatchWorker)
        # both built before the block: their start-up is not the loop's
        assert child._pending is None and worker._pending is None
    assert fe.movable_filter is inline and loc.relocalizer.registrar is loc.relocalizer
    assert child._closed and worker._closed
    oracle, no_reloc = FrontEnd.build(cfg, "oracle"), MapLocalizer(cfg, prior, reloc=False)
    with loop_processes(oracle, no_reloc, n):  # nothing worth a process
        assert not isinstance(oracle.movable_filter, FilterProcess)
        assert no_reloc.relocalizer.registrar is no_reloc.relocalizer
    inline_cfg = cfg.replace("segmentation", prefetch_frames=0)  # the filter runs in the loop's thread
    fe0, loc0 = FrontEnd.build(inline_cfg, "learned"), MapLocalizer(inline_cfg, prior)
    with loop_processes(fe0, loc0, n):
        assert isinstance(fe0.movable_filter, MovableFilter)
        assert isinstance(loc0.relocalizer.registrar, MatchWorker)


def test_a_failing_or_killed_worker_is_one_clear_error(scene):
    _, prior = scene
    broken = MatchWorker(None, prior)  # type: ignore[arg-type]  # its start fails in the child
    with broken, pytest.raises(WorkerError, match=r"worker process failed: AttributeError"):
        broken.wait_ready()
    with MatchWorker(default_config(), prior) as w:
        with pytest.raises(WorkerError, match=r"worker process failed: .*Error"):
            w.match(np.zeros(5), np.eye(4))  # not an (N, 3) cloud: raised in the child, reported here
        T = prior.keyframes[0].pose
        m = w.match(prior.local_clouds[0], T)  # the worker still serves after an error
        assert np.isfinite(m.fitness) and m.map_idx >= 0
        w._proc.kill()
        w._proc.wait()
        with pytest.raises(WorkerError, match=r"exit code -9"):
            w.match(prior.local_clouds[0], T)
