"""Feature odometry on ray-cast scenes with known motion; degeneracy; keyframe composition."""

from __future__ import annotations

import numpy as np
import pytest
from scenes.synthetic import Box, Scene, parking_lot, render

from slam_movable.config import default_config
from slam_movable.features.extractor import FeatureExtractor
from slam_movable.odometry.keyframes import KeyframeSelector
from slam_movable.odometry.odometry import Odometry, adjoint, exp_so3_r3, log_so3_r3
from slam_movable.types import FeatureSet, OdometryResult, invert, make_pose


@pytest.fixture(scope="module")
def cfg():
    return default_config()


def _drive(cfg, scene, velocity, frames, start):
    """Render ``frames`` sweeps of a sensor moving with a constant body twist per sweep (distorted),
    run deskew -> extract -> register, and return the per-frame (estimate, truth) deltas and results."""
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    step = exp_so3_r3(np.asarray(velocity, dtype=float))
    pose = start.copy()
    out = []
    for i in range(frames):
        frame = render(scene, cfg.sensor, pose, velocity=velocity, seed=i, stamp=0.1 * i, index=i)
        res = odo.register(ex(odo.deskew(frame)))
        out.append((res, step))
        pose = pose @ step
    return out, odo


def test_known_motion_is_recovered_per_frame(cfg):
    velocity = np.array([0.0, 0.0, 0.02, 0.5, 0.05, 0.0])  # 5 m/s, 11 deg/s yaw: distorted sweeps
    out, odo = _drive(cfg, parking_lot(seed=1), velocity, 6, make_pose(t=[-15, 0, 1.73]))
    assert np.allclose(out[0][0].delta, np.eye(4))
    for res, truth in out[1:]:
        err = log_so3_r3(invert(truth) @ res.delta)
        assert np.linalg.norm(err[3:]) < 0.02, err
        assert np.degrees(np.linalg.norm(err[:3])) < 0.1, err
        assert res.converged
        assert len(res.degenerate_directions) == 0
        # a proper covariance in gtsam's (rx, ry, rz, tx, ty, tz) order
        cov = res.covariance
        assert cov.shape == (6, 6) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
        assert np.all(np.sqrt(np.diag(cov))[3:] < 0.1)
    truth_total = np.linalg.matrix_power(exp_so3_r3(velocity), 5)
    assert np.linalg.norm((invert(truth_total) @ odo.pose)[:3, 3]) < 0.05


def test_deskew_undoes_the_sweep_motion(cfg):
    velocity = np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0])
    scene = parking_lot(seed=2)
    pose = make_pose(t=[0, 0, 1.73])
    moving = render(scene, cfg.sensor, pose, velocity=velocity, noise_m=0.0)
    odo = Odometry(cfg)
    odo.frames, odo.velocity = 2, exp_so3_r3(velocity)  # as after two registered frames
    fixed = odo.deskew(moving)
    # the deskewed points are the world points seen from the sweep-start pose
    s = moving.times.astype(float) / cfg.sensor.period_s
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(s[:, None] * velocity[None, :3]).as_matrix()
    truth = np.einsum("nij,nj->ni", R, moving.xyz.astype(float)) + s[:, None] * velocity[None, 3:]
    assert np.abs(fixed.xyz - truth).max() < 1e-3
    assert np.abs(moving.xyz - truth).max() > 0.5  # it was distorted
    # without times nothing moves
    bare = type(moving)(0, 0.0, moving.points)
    assert odo.deskew(bare) is bare


def test_one_long_wall_reports_the_direction_along_it(cfg):
    # ground and a single 1 km wall along x: nothing fixes the motion along the wall
    scene = Scene(boxes=[Box((-500, 6, 0), (500, 7, 5))], ground_roughness_m=0.02)
    velocity = np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.0])
    out, _odo = _drive(cfg, scene, velocity, 4, make_pose(t=[0, 0, 1.73]))
    for res, truth in out[1:]:
        assert len(res.degenerate_directions) >= 1
        weak = np.abs(res.degenerate_directions)
        assert weak[:, 3].max() > 0.9  # tx: along the wall
        # the other directions stay measured: y (to the wall) and z (ground)
        err = log_so3_r3(invert(truth) @ res.delta)
        assert abs(err[4]) < 0.02 and abs(err[5]) < 0.02
        # the covariance says so: x is far less certain than y
        sd = np.sqrt(np.diag(res.covariance))
        assert sd[3] > 10 * sd[4]
        # and the estimate along the wall did not run away from the constant-velocity prediction
        assert abs(err[3]) < 0.5


def test_empty_features_keep_the_prediction(cfg):
    odo = Odometry(cfg)
    empty = FeatureSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool), np.zeros((0, 3)),
                       np.zeros((0, 3)))
    r0 = odo.register(empty)
    r1 = odo.register(empty)
    assert np.allclose(r0.delta, np.eye(4)) and np.allclose(r1.delta, np.eye(4))
    assert not r1.converged and len(r1.degenerate_directions) == 6
    nan = FeatureSet(np.full((10, 3), np.nan), np.full((10, 3), np.nan), np.zeros(10, bool))
    assert np.all(np.isfinite(odo.register(nan).delta))


def test_keyframes_compose_deltas_and_covariances(cfg):
    import gtsam

    sel = KeyframeSelector(cfg)
    step = exp_so3_r3(np.array([0.0, 0.0, 0.01, 0.3, 0.02, 0.0]))
    cov = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 3e-3])
    first = sel.update(OdometryResult(np.eye(4), cov))
    assert first is not None and np.allclose(first.delta, np.eye(4))
    got, n = None, 0
    while got is None:
        got = sel.update(OdometryResult(step, cov))
        n += 1
    assert n == int(np.ceil(cfg.mapping.keyframe_distance_m / 0.3006))  # first time >= 1 m
    assert np.allclose(got.delta, np.linalg.matrix_power(step, n))
    # reference: gtsam's compose Jacobians, Sigma = H1 S1 H1^T + H2 S2 H2^T
    acc, S = gtsam.Pose3(np.eye(4)), np.zeros((6, 6))
    for _ in range(n):
        H1 = np.zeros((6, 6), order="F")
        H2 = np.zeros((6, 6), order="F")
        acc = acc.compose(gtsam.Pose3(step), H1, H2)
        S = H1 @ S @ H1.T + H2 @ cov @ H2.T
    assert np.allclose(got.covariance, S, atol=1e-9)
    assert np.allclose(adjoint(invert(step)), H1)
    # and it starts over
    assert sel.update(OdometryResult(step, cov)) is None
    # a turn alone also makes a keyframe
    sel.reset()
    sel.update(OdometryResult(np.eye(4), cov))
    turn = exp_so3_r3(np.array([0.0, 0.0, cfg.mapping.keyframe_angle_rad + 0.01, 0.0, 0.0, 0.0]))
    assert sel.update(OdometryResult(turn, cov)) is not None


@pytest.mark.parametrize("search", [True, False])
def test_sudden_turn_is_found_by_the_yaw_search(cfg, search):
    # constant velocity predicts straight on; the vehicle turned 20 deg between two sweeps
    cfg = cfg.replace("odometry", yaw_search={"enabled": search})
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    straight = exp_so3_r3(np.array([0, 0, 0, 0.3, 0, 0]))
    steps = [straight] * 3 + [exp_so3_r3(np.array([0, 0, np.radians(20), 0.3, 0, 0]))]
    pose = make_pose(t=[-15, 0, 1.73])
    scene = parking_lot(seed=1)
    res = None
    for i in range(len(steps) + 1):
        res = odo.register(ex(render(scene, cfg.sensor, pose, seed=i, stamp=0.1 * i, index=i)))
        if i < len(steps):
            pose = pose @ steps[i]
    err = log_so3_r3(invert(steps[-1]) @ res.delta)
    if search:
        assert np.degrees(np.linalg.norm(err[:3])) < 0.1 and np.linalg.norm(err[3:]) < 0.02, err
    else:  # without it the registration does not reach the turn
        assert np.degrees(np.linalg.norm(err[:3])) > 1.0, err
