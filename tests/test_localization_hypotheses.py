"""Aliasing-safe initial pose: hypotheses scored by fitness and GPS consistency, the ambiguity check, and
the integrity monitor, on a lot built to repeat itself every 12 m (aisle after aisle)."""

from __future__ import annotations

import numpy as np
import pytest
from test_registration_icp import yaw_pose

from slam_movable.config import default_config
from slam_movable.localization import Relocalizer
from slam_movable.localization.hypotheses import GpsWindow, Hypothesis, decide
from slam_movable.localization.integrity import IntegrityMonitor
from slam_movable.mapping.prior_map import PriorMap
from slam_movable.mapping.store import MapStore
from slam_movable.types import invert, transform_points

PERIOD = 12.0
GPS_COV = np.diag([3.5 ** 2, 3.5 ** 2, 6.0 ** 2])


def periodic_lot(seed: int = 5) -> np.ndarray:
    """One 12 m module (boxes, poles, a wall segment) repeated along x from -66 to 66 m."""
    rng = np.random.default_rng(seed)
    module = []
    for _ in range(4):  # parked "cars"
        c = np.array([rng.uniform(-5, 5), rng.uniform(-14, 14)])
        u = rng.uniform(-1, 1, (600, 3)) * [0.9, 2.2, 0.75]
        face = rng.integers(0, 3, len(u))
        u[np.arange(len(u)), face] = np.sign(u[np.arange(len(u)), face]) * np.array([0.9, 2.2, 0.75])[face]
        module.append(np.column_stack([u[:, :2] + c, u[:, 2] + 0.75]))
    for _ in range(3):  # poles
        c = rng.uniform([-5, -18], [5, 18])
        a = rng.uniform(0, 2 * np.pi, 200)
        ring = [c[0] + 0.15 * np.cos(a), c[1] + 0.15 * np.sin(a), rng.random(200) * 5]
        module.append(np.column_stack(ring))
    for y in (-20.0, 20.0):  # walls
        t = rng.uniform(-PERIOD / 2, PERIOD / 2, 800)
        module.append(np.column_stack([t, np.full(800, y), rng.random(800) * 3]))
    module = np.vstack(module)
    return np.vstack([module + np.array([k * PERIOD, 0.0, 0.0]) for k in range(-5, 6)])


def visible(world: np.ndarray, T: np.ndarray, radius: float = 35.0) -> np.ndarray:
    local = transform_points(invert(T), world)
    return local[np.hypot(local[:, 0], local[:, 1]) < radius].astype(np.float32)


@pytest.fixture(scope="module")
def aliased(tmp_path_factory):
    world = periodic_lot()
    path = tmp_path_factory.mktemp("alias") / "map.db"
    with MapStore(path, create=True) as store, store.session_writer("day1", pose_source="dgps") as w:
        for i, x in enumerate(np.arange(-24.0, 25.0, 4.0)):
            T = yaw_pose(0.0, [x, 0.0, 1.7])
            w.add_keyframe(i, float(i), T, {"edge": visible(world, T)}, dgps=T)
    with MapStore(path) as store:
        prior = PriorMap(store, voxel_m=default_config().localization.map_voxel_m)
    return world, prior


def window_with(fix_xy, T_odo=np.eye(4)) -> GpsWindow:
    w = GpsWindow(5, 10.0)
    w.add(0.0, np.array([fix_xy[0], fix_xy[1], 0.0]), GPS_COV, T_odo)
    return w


def test_aliased_aisles_are_refused_without_gps_consistency_and_resolved_with_it(aliased):
    world, prior = aliased
    cfg = default_config()
    T_true = yaw_pose(30.0, [1.0, 0.0, 1.7])
    src = visible(world, T_true)
    reloc = Relocalizer(cfg, prior)
    fix = T_true[:3, 3] + [1.0, 0.5, 3.0]
    # fitness alone cannot tell the aisles apart: the paper's test (< 0.4) passes, the ambiguity check not
    m = reloc.initial(src, fix)
    assert m is not None and not m.accepted and m.reason == "ambiguous"
    assert m.fitness < cfg.paper.localization.init_fitness_max and m.rival_fitness < 1.5 * m.fitness
    # consistency with the fix rules the aliases 12 m away out: the true pose is accepted
    w = window_with(fix[:2])
    m = reloc.initial(src, fix, gps_chi2=lambda T: w.chi2(T, np.eye(4), 0.0))
    assert m.accepted and m.reason == "accepted"
    assert np.linalg.norm(m.T[:2, 3] - T_true[:2, 3]) < 0.2
    # a fix half-way between two aisles is consistent with both: wait, never guess
    mid = T_true[:3, 3] + [PERIOD / 2, 0.0, 0.0]
    w = window_with(mid[:2])
    m = reloc.initial(src, mid, gps_chi2=lambda T: w.chi2(T, np.eye(4), 0.0))
    assert not m.accepted and m.reason == "ambiguous"


def hyp(x: float, fitness: float, chi2: float = float("nan"), yaw: float = 0.0) -> Hypothesis:
    return Hypothesis(yaw_pose(yaw, [x, 0.0, 0.0]), fitness, 0.9, "gps", gps_chi2=chi2)


def test_decide_rules():
    p = default_config().localization.hypotheses
    thr, ov = 0.4, 0.3
    v = decide([hyp(0, 0.03), hyp(11, 0.031)], thr, ov, p)
    assert not v.accepted and v.reason == "ambiguous" and v.rival is not None
    v = decide([hyp(0, 0.03), hyp(11, 0.08)], thr, ov, p)  # rival fits > 1.5x worse
    assert v.accepted and v.best.T[0, 3] == 0 and v.margin > 1.5
    v = decide([hyp(0, 0.03), hyp(0.5, 0.02, yaw=3.0)], thr, ov, p)  # the same place: not distinct
    assert v.accepted and v.best.fitness == 0.02
    v = decide([hyp(0, 0.032, 1.0), hyp(11, 0.03, 9.0)], thr, ov, p)  # GPS prefers the other by > 6 chi2
    assert v.accepted and v.best.T[0, 3] == 0
    v = decide([hyp(0, 0.05, 1.0), hyp(11, 0.03, 30.0)], thr, ov, p)  # outside the gate: no rival
    assert v.accepted and v.best.T[0, 3] == 0
    v = decide([hyp(0, 0.03, 20.0)], thr, ov, p)
    assert not v.accepted and v.reason == "gps"
    v = decide([hyp(0, 0.5)], thr, ov, p)  # the paper's 0.4 stays necessary
    assert not v.accepted and v.reason == "fitness"
    assert decide([], thr, ov, p).reason == "no_hypothesis"


def test_a_pose_that_explains_less_of_the_scan_does_not_win_by_fitting_its_part_better():
    """The figures of whole-length seq 05 in GT-Map 03, 50 m from the map's keyframes: the aisle 6 m
    north fits its 69 % of the scan better than the true pose fits 99 % of it."""
    p = default_config().localization.hypotheses
    thr, ov = 0.4, 0.3

    def h(x, fitness, overlap, out_m2):
        return Hypothesis(yaw_pose(0.0, [0.0, x, 0.0]), fitness, overlap, "gps", outlier_m2=out_m2)

    # by PCL's fitness alone the wrong aisle is accepted, 1.5x clear of the truth ...
    v = decide([h(0.0, 0.129, 0.99, 0.0), h(6.0, 0.049, 0.69, 0.0)], thr, ov, p)
    assert v.accepted and v.best.T[1, 3] == 6.0
    # ... with the points it leaves unexplained counted, the truth is (cost 0.17 vs 1.27)
    v = decide([h(0.0, 0.129, 0.99, 4.0), h(6.0, 0.049, 0.69, 4.0)], thr, ov, p)
    assert v.accepted and v.best.T[1, 3] == 0.0 and v.margin > 7
    # better fit but less overlap on one side, worse fit but more on the other: neither is clear, wait
    v = decide([h(0.0, 0.127, 0.84, 4.0), h(6.0, 0.078, 0.79, 4.0)], thr, ov, p)
    assert not v.accepted and v.reason == "ambiguous"
    # a pose just below the paper's 0.4 is not clear of a distinct one just above it
    v = decide([h(0.0, 0.39, 0.85, 4.0), h(6.0, 0.41, 0.85, 4.0)], thr, ov, p)
    assert not v.accepted and v.reason == "ambiguous" and v.rival is not None and v.rival.fitness == 0.41
    v = decide([h(0.0, 0.05, 0.95, 4.0), h(6.0, 0.41, 0.85, 4.0)], thr, ov, p)
    assert v.accepted and v.best.T[1, 3] == 0.0
    # the paper's 0.4 on the fitness stays necessary, whatever the cost
    v = decide([h(0.0, 0.45, 1.0, 4.0)], thr, ov, p)
    assert not v.accepted and v.reason == "fitness"


def test_gps_window_moves_the_hypothesis_back_by_odometry():
    w = GpsWindow(5, 10.0)
    T_w_odo = yaw_pose(90.0, [10.0, 5.0, 0.0])
    for k in range(5):  # fixes along the track, each at its own odometry pose
        T_odo = yaw_pose(0.0, [2.0 * k, 0.0, 0.0])
        w.add(float(k), (T_w_odo @ T_odo)[:3, 3], GPS_COV, T_odo)
    T_odo_now = yaw_pose(0.0, [8.0, 0.0, 0.0])
    assert w.chi2(T_w_odo @ T_odo_now, T_odo_now, 4.0) == pytest.approx(0.0, abs=1e-9)
    off = yaw_pose(0.0, [11.0, 0.0, 0.0]) @ T_w_odo @ T_odo_now
    assert w.chi2(off, T_odo_now, 4.0) == pytest.approx((11.0 / 3.5) ** 2)
    assert np.isnan(w.chi2(off, T_odo_now, 60.0))  # the fixes are too old


def test_integrity_monitor_fires_on_a_consistent_offset_not_on_noise():
    p = default_config().localization.integrity
    rng = np.random.default_rng(0)
    mon = IntegrityMonitor(p)
    est = np.eye(4)
    noise = [mon.lost(mon.gps(rng.normal(0, 2.5, 3), GPS_COV, est)) for _ in range(60)]
    assert not any(noise)
    mon.reset()
    off = [mon.lost(mon.gps(np.array([14.0, 0.0, 0.0]) + rng.normal(0, 1.0, 3), GPS_COV, est))
           for _ in range(p.gps_window)]
    assert off[-1] and not any(off[:-1])  # after gps_window fixes, not before
    s = mon.summary()
    assert s["gps_residual_m"]["n"] == 60 + p.gps_window and s["gps_window_chi2"]["max"] > p.gps_gate
