"""The map registrations in a worker process: the localization loop gives the in-process results bit for
bit (initial pose, continuous re-localization, an emptied scan), ``auto`` starts the worker only for long
runs without a viewer, and a failing or killed worker is one clear error."""

from __future__ import annotations

import numpy as np
import pytest

from slam_movable.config import default_config
from slam_movable.io import open_dataset
from slam_movable.localization.worker import MatchWorker, WorkerError
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.pipeline import Localizer, build_map, localize, match_worker
from slam_movable.types import Frame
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


class EmptiedScan:
    """The sequence with scan ``index`` emptied (the loop skips it and finishes the frame before)."""

    def __init__(self, ds, index: int):
        self.ds, self.index = ds, index
        self.kind, self.path, self.origin = ds.kind, ds.path, ds.origin

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> Frame:
        f = self.ds[i]
        return f.select(np.zeros(len(f), dtype=bool)) if i == self.index else f

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def info(self):
        return self.ds.info()


def _rows(res) -> list[dict]:
    return [{k: v for k, v in m.items() if k != "icp_ms"} for m in res.matches]  # icp_ms: a timing


def test_the_worker_gives_the_in_process_results_bit_for_bit(scene, monkeypatch):
    data, prior = scene
    ds = EmptiedScan(open_dataset(data, sequence="01"), 12)
    base = default_config()
    inline = localize(ds, prior, base.replace("localization", worker={"use": "off"}), "oracle",
                      show_progress=False)
    sent: list[str] = []
    real_call = MatchWorker._call

    def spy(self, name, *args, **kw):
        sent.append(name)
        return real_call(self, name, *args, **kw)

    monkeypatch.setattr(MatchWorker, "_call", spy)
    worked = localize(ds, prior, base.replace("localization", worker={"use": "on"}), "oracle",
                      show_progress=False)
    # the initial pose and the continuous re-localization both ran in the worker
    assert sent[0] == "init" and "initial_hypotheses" in sent and sent.count("match") >= FRAMES - 10
    assert np.array_equal(inline.online.poses, worked.online.poses, equal_nan=True)
    assert np.array_equal(inline.final.poses, worked.final.poses, equal_nan=True)
    assert _rows(inline) == _rows(worked) and len(_rows(worked)) >= FRAMES - 10
    assert [r.accepted for r in inline.records] == [r.accepted for r in worked.records]
    assert [r.index for r in worked.records if r.skipped] == [12]
    assert sum(r.accepted for r in worked.records) >= FRAMES - 10  # it localized: the test compares matches


class _Viewer(Recorder):
    enabled = True


class _Sized:
    def __init__(self, n: int):
        self.n = n

    def __len__(self) -> int:
        return self.n


def test_auto_starts_the_worker_for_long_runs_without_a_viewer(scene):
    _, prior = scene
    cfg = default_config()
    n = cfg.localization.worker.min_frames
    loc = Localizer(cfg, prior)
    with match_worker(loc, _Sized(n - 1)) as w:
        assert w is None and loc.relocalizer.registrar is loc.relocalizer
    with match_worker(loc, _Sized(n), _Viewer()) as w:  # a viewer shows this process's submap
        assert w is None
    with match_worker(loc, _Sized(n)) as w:
        assert isinstance(w, MatchWorker) and loc.relocalizer.registrar is w
    assert loc.relocalizer.registrar is loc.relocalizer and w._closed
    with match_worker(Localizer(cfg, prior, reloc=False), _Sized(n)) as w:  # nothing to overlap
        assert w is None


def test_a_failing_or_killed_worker_is_one_clear_error(scene):
    _, prior = scene
    with MatchWorker(default_config(), prior) as w:
        with pytest.raises(WorkerError, match=r"worker failed: .*Error"):
            w.match(np.zeros(5), np.eye(4))  # not an (N, 3) cloud: raised in the child, reported here
        T = prior.keyframes[0].pose
        m = w.match(prior.local_clouds[0], T)  # the worker still serves after an error
        assert np.isfinite(m.fitness) and m.map_idx >= 0
        w._proc.kill()
        w._proc.wait()
        with pytest.raises(WorkerError, match=r"exit code -9"):
            w.match(prior.local_clouds[0], T)
