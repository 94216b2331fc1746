"""The shipped weights load, and on a simulated world they never saw (seed 77: neither the benchmark
nor a training world) the learned filter removes most movable points and keeps buildings and poles.
A regression guard well below the benchmark target (fused IoU >= 0.90)."""

import json
import logging

import numpy as np
import pytest
import torch

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter
from slam_movable.segmentation.gap import zero_reflectivity
from slam_movable.sim.training_frames import sim_frames

UNSEEN_SEED = 77


@pytest.fixture(scope="module")
def cfg():
    torch.set_num_threads(2)
    c = default_config()
    assert UNSEEN_SEED not in c.segmentation.train_seeds and c.sim.seed != UNSEEN_SEED
    return c


def test_shipped_weights_and_card(cfg):
    seg = cfg.segmentation
    files = [WEIGHTS_DIR / seg.fv_weights, WEIGHTS_DIR / seg.bev_weights,
             WEIGHTS_DIR / seg.geometry_fv_weights, WEIGHTS_DIR / seg.geometry_bev_weights]
    assert sum(f.stat().st_size for f in files) <= 10 * 1024 * 1024
    for name in (seg.card, seg.geometry_card):
        card = json.loads((WEIGHTS_DIR / name).read_text())
        assert cfg.sim.seed not in card["data"]["seeds"]
        for view in ("fv", "bev"):
            assert card[view]["iterations"] > 0 and 0.0 < card[view]["best_val_iou"] <= 1.0
    first = json.loads((WEIGHTS_DIR / seg.card).read_text())
    assert first["fusion"]["candidate_score"] == seg.candidate_score
    assert first["reflectivity_domain"]["configured"] == list(seg.reflectivity_domain)
    assert first["heldout_benchmark"]["bench_seed"] == cfg.sim.seed
    geo = json.loads((WEIGHTS_DIR / seg.geometry_card).read_text())
    assert geo["fusion"]["candidate_score"] == seg.geometry_candidate_score
    assert not geo["fv"]["grid"]["reflectivity"] and not geo["bev"]["grid"]["reflectivity"]
    filt = MovableFilter.from_config(cfg, "learned")
    assert filt.predictor.fv_grid.width == cfg.sensor.columns


@pytest.mark.parametrize("reflectivity", [True, False], ids=["as cast", "reflectivity 0"])
def test_learned_filter_on_an_unseen_world(cfg, reflectivity):
    """The same figures with and without reflectivity: a scan without it goes to the geometry-only
    pair (``res.geometry``), a scan with it to the first pair."""
    filt = MovableFilter.from_config(cfg, "learned")
    c = np.zeros(3, np.int64)
    kept_static = {sk.BUILDING: [0, 0], sk.POLE: [0, 0]}
    car_removed = [0, 0]
    frames = sim_frames(cfg, [(UNSEEN_SEED, "04", 60), (UNSEEN_SEED, "02", 100)])
    for f in frames if reflectivity else zero_reflectivity(frames):
        res = filt(f)
        assert res.geometry is not reflectivity
        gt = f.movable_mask()
        sem = sk.semantic(f.labels)
        rem = res.removed
        c += [(rem & gt).sum(), (rem & ~gt).sum(), (~rem & gt).sum()]
        for cls in kept_static:
            kept_static[cls][0] += int((~rem & (sem == cls)).sum())
            kept_static[cls][1] += int((sem == cls).sum())
        car_removed[0] += int((rem & (sem == sk.CAR)).sum())
        car_removed[1] += int((sem == sk.CAR).sum())
        assert len(res.static) == len(f) - rem.sum()
        p = res.p_fv[np.isfinite(res.p_fv)]
        assert len(p) > 0.9 * len(f) and p.min() >= 0.0 and p.max() <= 1.0
    tp, fp, fn = c
    assert tp / (tp + fp + fn) > 0.6
    assert car_removed[0] > 0.8 * car_removed[1]
    for kept, total in kept_static.values():
        assert total > 100 and kept > 0.85 * total


def test_foreign_sensor_gets_a_clear_error(cfg):
    from slam_movable.errors import DataError
    from slam_movable.types import Frame

    # A 32-beam scan without rings, reaching +15 deg: not the HDL-64E the nets were trained for.
    el = np.radians(np.repeat(np.linspace(15.0, -25.0, 32), 100))
    az = np.radians(np.tile(np.linspace(-180, 180, 100, endpoint=False), 32))
    xyz = 10.0 * np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    frame = Frame(5, 0.5, np.column_stack([xyz, np.full(len(xyz), 0.3)]), source="vlp32.pcd")
    with pytest.raises(DataError, match=r"vlp32.pcd #5"):
        MovableFilter.from_config(cfg, "learned")(frame)


def test_parallel_views_match_serial_and_bev_extent(cfg):
    """The concurrent BEV branch gives the same probabilities as running the views one after the
    other; a smaller BEV inference extent leaves the far points to the front view alone."""
    frame = next(iter(sim_frames(cfg, [(UNSEEN_SEED, "03", 40)])))
    par = MovableFilter.from_config(cfg.replace("segmentation", parallel_views=True), "learned")
    ser = MovableFilter.from_config(cfg.replace("segmentation", parallel_views=False), "learned")
    assert par.predictor._pool is not None and ser.predictor._pool is None
    a, b = par(frame), ser(frame)
    np.testing.assert_allclose(a.p_fv, b.p_fv, atol=1e-5, equal_nan=True)
    np.testing.assert_allclose(a.p_bev, b.p_bev, atol=1e-5, equal_nan=True)
    assert (a.removed == b.removed).all()
    assert {"fv_net", "bev_net", "views", "fusion", "total"} <= set(a.timings_ms)
    # the worker thread's CPU is reported (the loop's "filter_cpu" adds it); the serial run has none
    assert a.timings_ms["pool_cpu"] > 0 and "pool_cpu" not in b.timings_ms
    small = MovableFilter.from_config(cfg.replace("segmentation", bev_inference_range_m=20.0), "learned")
    assert small.predictor.bev_grid.height == round(40.0 / small.predictor.bev_grid.cell_m)
    c = small(frame)
    far = np.max(np.abs(frame.xyz[:, :2]), axis=1) >= 20.0
    assert far.any() and np.isnan(c.p_bev[far]).all() and np.isfinite(c.p_bev[~far]).mean() > 0.99


def test_bfloat16_inference_agrees_with_float32(cfg):
    """bfloat16 nets (the default where the CPU has it) give the float32 probabilities to a few
    hundredths and nearly the same removed points."""
    import torch as _torch

    frame = next(iter(sim_frames(cfg, [(UNSEEN_SEED, "05", 30)])))
    f32 = MovableFilter.from_config(cfg.replace("segmentation", inference_dtype="float32"), "learned")
    b16 = MovableFilter.from_config(cfg.replace("segmentation", inference_dtype="bfloat16"), "learned")
    assert f32.predictor.dtype == _torch.float32 and b16.predictor.dtype == _torch.bfloat16
    a, b = f32(frame), b16(frame)
    for pa, pb in ((a.p_fv, b.p_fv), (a.p_bev, b.p_bev)):
        ok = np.isfinite(pa)
        assert (np.isfinite(pb) == ok).all()
        assert np.percentile(np.abs(pa[ok] - pb[ok]), 99) < 0.05
    assert (a.removed == b.removed).mean() > 0.995


def test_without_the_geometry_pair_a_scan_without_reflectivity_loses_its_static_points(cfg, caplog):
    """Why the second pair exists: the first pair alone (weights given, so no geometry pair) calls
    much of a scan without reflectivity movable, where the geometry-only pair keeps its buildings."""
    seg = cfg.segmentation
    first = MovableFilter.from_config(cfg, "learned",
                                      weights=(WEIGHTS_DIR / seg.fv_weights, WEIGHTS_DIR / seg.bev_weights))
    routed = MovableFilter.from_config(cfg, "learned")
    assert first.geometry_weights is None and routed.geometry_weights is not None
    f = next(zero_reflectivity(sim_frames(cfg, [(UNSEEN_SEED, "04", 60)])))
    static = ~f.movable_mask()
    with caplog.at_level(logging.INFO, logger="slam_movable.segmentation"):
        a, b = first(f), routed(f)
        first(f)
    assert not a.geometry and b.geometry
    said = [r for r in caplog.records if "no reflectivity" in r.getMessage()]
    assert [r.levelno for r in said] == [logging.WARNING, logging.INFO]  # each once, the warning first
    assert "no geometry-only pair" in said[0].getMessage() and "geometry-only nets" in said[1].getMessage()
    assert a.removed[static].mean() > 0.1  # measured: 25 % of the static points
    assert b.removed[static].mean() < 0.02  # measured: 1 %
    assert b.removed[~static].mean() > 0.8


@pytest.mark.parametrize("scale", [0.4, 2.8])
def test_a_scan_with_reflectivity_outside_the_domain_gets_the_geometry_pair(cfg, caplog, scale):
    """Another sensor's intensity scale (real KITTI's median is 2.6 times the simulator's): outside
    ``reflectivity_domain`` the shipped filter sends the scan to the geometry-only pair, and says so
    once; a scan of the simulator as cast stays with the first pair (the benchmark's path)."""
    import dataclasses

    from slam_movable.segmentation.filter import outside_domain, reflectivity_median

    f = next(sim_frames(cfg, [(UNSEEN_SEED, "04", 60)]))
    pts = f.points.copy()
    pts[:, 3] = np.clip(pts[:, 3] * scale, 0.0, 1.0)
    g = dataclasses.replace(f, points=pts)
    dom = cfg.segmentation.reflectivity_domain
    assert not outside_domain(reflectivity_median(f), dom) and outside_domain(reflectivity_median(g), dom)
    routed = MovableFilter.from_config(cfg, "learned")
    with caplog.at_level(logging.INFO, logger="slam_movable.segmentation"):
        as_cast, a, b = routed(f), routed(g), routed(g)
    assert not as_cast.geometry and a.geometry and b.geometry
    said = [r.getMessage() for r in caplog.records if "outside" in r.getMessage()]
    assert len(said) == 2 and "median reflectivity" in said[0] and "geometry-only nets" in said[1]
    static = ~f.movable_mask()
    assert a.removed[~static].mean() > 0.8 and a.removed[static].mean() < 0.02
    seg = cfg.segmentation
    first = MovableFilter.from_config(cfg, "learned",
                                      weights=(WEIGHTS_DIR / seg.fv_weights, WEIGHTS_DIR / seg.bev_weights))
    alone = first(g)  # weights given: no geometry pair, so no domain check either
    assert not alone.geometry
    assert alone.removed[static].mean() > 0.08  # why: measured 18 % at both scales (routed: 0.4 %)


def test_a_folder_without_reflectivity_gets_the_geometry_pair(cfg, tmp_path, caplog):
    """A user's PCD folder with x, y, z only: the reader sets reflectivity 0 (and warns), and the shipped
    filter runs the geometry-only pair on it, ringless rows included: the cars go, the rest stays."""
    from slam_movable.io import open_dataset, write_pcd

    f = next(sim_frames(cfg, [(UNSEEN_SEED, "04", 60)]))
    write_pcd(tmp_path / "000000.pcd", f.points[:, :3])
    scan = open_dataset(tmp_path)[0]
    assert scan.rings is None and not scan.points[:, 3].any()
    res = MovableFilter.from_config(cfg, "learned")(scan)
    assert res.geometry
    order = np.lexsort(f.points[:, :3].T)  # the same points; match them up by their coordinates
    back = np.lexsort(scan.points[:, :3].T)
    gt = np.zeros(len(scan), bool)
    gt[back] = f.movable_mask()[order]
    assert res.removed[gt].mean() > 0.8 and res.removed[~gt].mean() < 0.03


def test_the_opt_in_front_view(cfg):
    """fv_lite.pt (segmentation.fv_weights: fv_lite.pt): the pruned front view, narrower and with a 1x1
    join at full resolution, loads with the shipped BEV net and removes most movable points of the
    unseen world while keeping buildings."""
    card = json.loads((WEIGHTS_DIR / cfg.segmentation.card).read_text())
    entry = card["opt_in"]["fv_lite.pt"]
    lite = cfg.replace("segmentation", fv_weights="fv_lite.pt")
    filt = MovableFilter.from_config(lite, "learned")
    arch = filt.predictor.fv_net.arch
    assert arch == entry["arch"] and arch["channels"] == [16, 24, 32] and arch["fuse_kernels"] == [1, 3]
    c = np.zeros(3, np.int64)
    building = [0, 0]
    for f in sim_frames(cfg, [(UNSEEN_SEED, "04", 60)]):
        res = filt(f)
        gt, sem = f.movable_mask(), sk.semantic(f.labels)
        c += [(res.removed & gt).sum(), (res.removed & ~gt).sum(), (~res.removed & gt).sum()]
        building[0] += int((~res.removed & (sem == sk.BUILDING)).sum())
        building[1] += int((sem == sk.BUILDING).sum())
    tp, fp, fn = c
    assert tp / (tp + fp + fn) > 0.6
    assert building[1] > 100 and building[0] > 0.85 * building[1]
