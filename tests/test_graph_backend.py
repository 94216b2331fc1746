"""iSAM2 back-end on a synthetic drive with known noise: map matches and GPS correct odometry drift; a
false map match (one parking slot, 2.5 m), a 50 m GPS jump and 30 s without GPS do not hurt."""

from __future__ import annotations

import itertools

import gtsam
import numpy as np
import pytest

from slam_movable.config import default_config
from slam_movable.graph import GraphBackend, GraphError, key_name
from slam_movable.types import OdometryResult, invert, make_pose

N = 120  # keyframes, one per second


def yaw_pose(yaw: float, t) -> np.ndarray:
    return make_pose(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]), t)


def truth() -> list[np.ndarray]:
    """A 2 m/s drive round a 30 m loop, T_world_sensor per keyframe."""
    out = []
    for i in range(N):
        a = 2.0 * i / 30.0
        out.append(yaw_pose(a + np.pi / 2, [30 * np.cos(a), 30 * np.sin(a), 0.0]))
    return out


def odometry(gt: list[np.ndarray], rng) -> list[OdometryResult]:
    sig = np.array([0.002, 0.002, 0.004, 0.03, 0.03, 0.01])
    out = []
    for a, b in itertools.pairwise(gt):
        noise = gtsam.Pose3.Expmap(rng.normal(0, 1, 6) * sig).matrix()
        noise[:3, 3] += [0.02, 0.0, 0.0]  # a scale bias: odometry alone drifts
        out.append(OdometryResult(invert(a) @ b @ noise, np.diag(sig ** 2)))
    return out


def drive(gt, odo, gps, matches, cfg=None) -> tuple[float, GraphBackend]:
    """Localize in a map whose keyframe j sits at gt[j]; ``matches[i]`` = (T_world_sensor, fitness) or
    None; ``gps[i]`` = (enu, cov) or None. Returns the online MAE (m) and the backend."""
    g = GraphBackend(cfg or default_config().graph, "b")
    online = []
    first = next(i for i, m in enumerate(matches) if m is not None)
    for i in range(first, N):
        if i == first:
            g.start(matches[i][0], None)
        else:
            g.add_odometry(odo[i - 1])
        if gps[i] is not None:
            g.add_gps(*gps[i])
        if matches[i] is not None:
            g.add_map_match("a", i, gt[i], matches[i][0], matches[i][1], gate=i != first)
        online.append(g.update()[:3, 3])
    err = np.linalg.norm(np.array(online) - np.array([T[:3, 3] for T in gt[first:]]), axis=1)
    return float(err.mean()), g


@pytest.fixture(scope="module")
def scenario():
    rng = np.random.default_rng(7)
    gt = truth()
    odo = odometry(gt, rng)
    gps = [(T[:3, 3] + rng.normal(0, 1.5, 3), np.eye(3) * 1.5 ** 2) for T in gt]
    matches = []
    for i, T in enumerate(gt):
        if i % 3 == 0:  # a map match at every third keyframe
            xi = rng.normal(0, 1, 6) * np.array([0.003] * 3 + [0.05] * 3)
            matches.append((T @ gtsam.Pose3.Expmap(xi).matrix(), 0.02))
        else:
            matches.append(None)
    return gt, odo, gps, matches


def test_matches_beat_odometry_and_gps(scenario):
    gt, odo, gps, matches = scenario
    mae, g = drive(gt, odo, gps, matches)
    assert mae < 0.15
    no_match = [matches[0]] + [None] * (N - 1)
    mae_gps, _ = drive(gt, odo, gps, no_match)
    assert mae < mae_gps
    d = g.diag.to_dict()
    assert d["factors"]["map_match"] > 30 and d["updates"] == N
    assert d["gps_skipped"].get("constrained", 0) > 0  # LIO-SAM gating: well constrained -> skipped


def test_false_match_one_parking_slot_is_rejected(scenario):
    gt, odo, gps, matches = scenario
    clean, _ = drive(gt, odo, gps, matches)
    bad = list(matches)
    for i in (30, 60, 61):
        bad[i] = (make_pose(t=[0.0, 2.5, 0.0]) @ gt[i], 0.05)  # shifted by one slot, good fitness
    mae, g = drive(gt, odo, gps, bad)
    assert mae <= 1.10 * clean
    assert sum(g.diag.match_rejected.values()) >= 3


def test_gps_jump_of_50_m_is_rejected(scenario):
    gt, odo, gps, matches = scenario
    sparse = [m if i < 10 else None for i, m in enumerate(matches)]  # then GPS + odometry only
    clean, _ = drive(gt, odo, gps, sparse)
    jumped = list(gps)
    for i in range(40, 50):
        jumped[i] = (gps[i][0] + [50.0, 0.0, 0.0], gps[i][1])
    mae, g = drive(gt, odo, jumped, sparse)
    assert mae <= 1.10 * clean
    assert g.diag.gps_skipped.get("jump", 0) >= 1


def test_30_s_without_gps_carried_by_odometry_and_matches(scenario):
    gt, odo, gps, matches = scenario
    clean, _ = drive(gt, odo, gps, matches)
    outage = [None if 40 <= i < 70 else f for i, f in enumerate(gps)]  # 30 keyframes at 1 s
    mae, _ = drive(gt, odo, outage, matches)
    assert mae <= 1.10 * clean
    # without GPS and without matches for the same 30 s, odometry alone carries it (bounded drift)
    gap = [None if 40 <= i < 70 else m for i, m in enumerate(matches)]
    mae_gap, g = drive(gt, odo, outage, gap)
    assert mae_gap < 0.5
    assert g.n == N


def test_underconstrained_graph_names_the_key():
    g = GraphBackend(default_config().graph, "c")
    g.start(np.eye(4), None)  # no prior, no match: nothing fixes c0
    with pytest.raises(GraphError, match="c0"):
        g.update()
    assert key_name(gtsam.symbol("a", 12)) == "a12"
    g = GraphBackend(default_config().graph, "d")
    g.start(np.eye(4), None)
    assert g.add_gps(np.zeros(3), np.eye(3)).accepted  # a position fixes no rotation
    with pytest.raises(GraphError, match=r"indeterminate.*d0"):
        g.update()


def test_odometry_noise_survives_bad_covariance():
    g = GraphBackend(default_config().graph, "b")
    g.start(np.eye(4), np.full(6, 0.01))
    g.add_odometry(OdometryResult(make_pose(t=[1.0, 0, 0]), np.full((6, 6), np.nan)))
    g.add_gps(np.array([np.nan, 0, 0]), np.eye(3))
    T = g.update()
    np.testing.assert_allclose(T[:3, 3], [1.0, 0, 0], atol=1e-6)


def test_height_prior_fixes_z_only():
    g = GraphBackend(default_config().graph, "b")
    g.start(make_pose(t=[3.0, 4.0, 0.0]), np.array([0.01, 0.01, 0.01, 0.05, 0.05, 10.0]))
    g.add_height(1.7, 0.05)
    T = g.update()
    assert T[2, 3] == pytest.approx(1.7, abs=0.01)
    np.testing.assert_allclose(T[:2, 3], [3.0, 4.0], atol=1e-3)
    assert g.diag.factors["height"] == 1


def test_cut_odometry_frees_a_reinitialisation_from_the_wrong_track(scenario):
    """A track held 8 m off by wrong matches, then a re-initialisation at the truth: without the cut the
    wrong past holds the new pose metres off; with it the new pose is the re-initialisation's."""
    gt, odo, _, _ = scenario
    wrong = make_pose(t=[8.0, 0.0, 0.0])
    ends = {}
    for cut in (False, True):
        g = GraphBackend(default_config().graph, "b")
        g.start(wrong @ gt[0], None)
        g.add_map_match("a", 0, gt[0], wrong @ gt[0], 0.02, gate=False)
        g.update()
        for i in range(1, 20):
            g.add_odometry(odo[i - 1])
            g.add_map_match("a", i, gt[i], wrong @ gt[i], 0.02)  # the wrong track, confirmed
            g.update()
        g.add_odometry(odo[19])
        if cut:
            assert g.cut_odometry(gt[20])
        g.add_map_match("a", 20, gt[20], gt[20], 0.02, gate=False, robust=False)
        ends[cut] = float(np.linalg.norm(g.update()[:3, 3] - gt[20][:3, 3]))
        assert g.diag.factors.get("odometry_cut", 0) == int(cut)
        assert not g.cut_odometry(gt[20])  # the link is in iSAM2 now: nothing left to cut
    assert ends[False] > 1.0 and ends[True] < 0.05
