"""Data model: geodesy round trip, Trajectory conversions (TUM, gtsam), pose helpers, Box3D, Frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slam_movable import labels as sk
from slam_movable.geodesy import LocalENU, ecef_to_geodetic, geodetic_to_ecef
from slam_movable.types import (
    Box3D,
    Frame,
    GpsFix,
    Trajectory,
    invert,
    make_pose,
    row_norms,
    transform_points,
)


@pytest.mark.parametrize("origin", [(48.137, 11.575, 519.0), (-33.86, 151.21, 10.0), (78.22, 15.65, 0.0),
                                    (0.0, -179.9, -20.0)])
def test_geodesy_round_trip_below_a_millimetre(origin: tuple[float, float, float]) -> None:
    enu = LocalENU(*origin)
    rng = np.random.default_rng(6)
    pts = np.vstack([rng.uniform(-20_000, 20_000, (200, 3)) * [1, 1, 0.01], [[0, 0, 0]]])
    lat, lon, alt = enu.to_geodetic(pts)
    back = enu.to_enu(lat, lon, alt)
    assert np.abs(back - pts).max() < 1e-3
    np.testing.assert_allclose(enu.to_enu(*origin), [0, 0, 0], atol=1e-6)


def test_geodesy_directions_and_ecef() -> None:
    enu = LocalENU(45.0, 7.0, 100.0)
    east = enu.to_enu(45.0, 7.001, 100.0)
    north = enu.to_enu(45.001, 7.0, 100.0)
    up = enu.to_enu(45.0, 7.0, 150.0)
    assert east[0] == pytest.approx(78.8, abs=0.1) and abs(east[1]) < 0.01  # 0.001 deg lon at 45 deg
    assert north[1] == pytest.approx(111.1, abs=0.1) and abs(north[0]) < 1e-6
    np.testing.assert_allclose(up, [0, 0, 50], atol=1e-6)
    lat, lon, alt = ecef_to_geodetic(geodetic_to_ecef(np.array([10.0, -60.0]), np.array([20.0, 170.0]),
                                                      np.array([0.0, 3000.0])))
    np.testing.assert_allclose(lat, [10.0, -60.0], atol=1e-10)
    np.testing.assert_allclose(lon, [20.0, 170.0], atol=1e-10)
    np.testing.assert_allclose(alt, [0.0, 3000.0], atol=1e-6)


def _traj(n: int = 5) -> Trajectory:
    rng = np.random.default_rng(7)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 1, (n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 10, (n, 3))
    return Trajectory(np.arange(n) * 0.1, poses)


def test_trajectory_tum_round_trip() -> None:
    traj = _traj()
    rows = traj.to_tum()
    assert rows.shape == (5, 8)
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0)
    # scalar-last quaternion: identity rotation -> (0, 0, 0, 1)
    ident = Trajectory([0.0], np.eye(4)[None]).to_tum()[0]
    np.testing.assert_allclose(ident, [0, 0, 0, 0, 0, 0, 0, 1])
    back = Trajectory.from_tum(rows)
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-12)
    np.testing.assert_allclose(back.stamps, traj.stamps)
    assert len(Trajectory.empty().to_tum()) == 0


def test_trajectory_gtsam_round_trip() -> None:
    import gtsam

    traj = _traj()
    poses = traj.to_gtsam()
    assert isinstance(poses[0], gtsam.Pose3)
    np.testing.assert_allclose(poses[2].translation(), traj.poses[2, :3, 3])
    back = Trajectory.from_gtsam(traj.stamps, poses)
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-12)
    with pytest.raises(ValueError, match="3 stamps for 5 poses"):
        Trajectory(np.arange(3), traj.poses)


def test_pose_helpers() -> None:
    traj = _traj(3)
    np.testing.assert_allclose(invert(traj.poses) @ traj.poses, np.tile(np.eye(4), (3, 1, 1)), atol=1e-12)
    T = make_pose(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [1, 2, 3])
    np.testing.assert_allclose(transform_points(T, np.array([[1.0, 0, 0]])), [[1, 3, 3]], atol=1e-12)
    moved = traj.transformed(T)
    np.testing.assert_allclose(moved.poses[1], T @ traj.poses[1])


def test_box_contains_and_transformed() -> None:
    box = Box3D(center=[10, 0, 0], size=[4, 2, 1.5], yaw=np.pi / 2, label=sk.CAR, track_id=3)
    pts = np.array([[10, 1.9, 0], [11.5, 0, 0], [10, 0, 0.8]])
    np.testing.assert_array_equal(box.contains(pts), [True, False, False])
    assert box.contains(pts, margin=0.2)[2]
    assert box.movable
    T = make_pose(Rotation.from_euler("z", -90, degrees=True).as_matrix(), [0, 0, 1])
    moved = box.transformed(T)
    np.testing.assert_allclose(moved.center, [0, -10, 1], atol=1e-12)
    assert moved.yaw == pytest.approx(0.0) and moved.track_id == 3


def test_frame_select_and_movable_mask() -> None:
    pts = np.array([[0, 0, 0, 0.1], [10, 0, 0, 0.2], [20, 0, 0, 0.3]], np.float32)
    labels = sk.compose(np.array([sk.ROAD, sk.MOVING_CAR, sk.PERSON]))
    f = Frame(0, 1.0, pts, times=np.zeros(3, np.float32), labels=labels)
    np.testing.assert_array_equal(f.movable_mask(), [False, True, True])
    sub = f.select(np.array([True, False, True]))
    assert len(sub) == 2 and len(sub.times) == 2 and sub.labels[1] == sk.PERSON
    boxed = Frame(0, 1.0, pts, boxes=[Box3D([10, 0, 0], [2, 2, 2], 0.0, sk.CAR)])
    np.testing.assert_array_equal(boxed.movable_mask(), [False, True, False])
    assert Frame(0, 0.0, pts).movable_mask() is None
    with pytest.raises(ValueError, match="times has 2 entries for 3 points"):
        Frame(0, 0.0, pts, times=np.zeros(2))


def test_gps_fix_validity() -> None:
    assert GpsFix(0.0, 48.0, 11.0, 500.0).valid
    assert not GpsFix(0.0, float("nan"), 11.0, 500.0).valid
    assert not GpsFix(0.0, 48.0, 11.0, 500.0, covariance=-np.eye(3)).valid


def test_unique_inverse_is_numpys_unique():
    """The stable-sort unique the voxel grids and the filter's clusters use: numpy's three arrays."""
    from slam_movable.types import unique_inverse

    rng = np.random.default_rng(3)
    runs = np.repeat(rng.integers(-40, 40, 300), rng.integers(1, 9, 300))  # runs, as from scan rows
    for keys in (runs, rng.integers(0, 5, 50), np.array([7]), np.zeros(0, np.int64), np.arange(9)[::-1]):
        want = np.unique(keys, return_inverse=True, return_counts=True)
        got = unique_inverse(keys)
        for w, g in zip(want, got, strict=True):
            assert np.array_equal(w, g) and g.dtype.kind == w.dtype.kind


def test_row_norms_are_the_einsum_of_a_scans_rows():
    """The range of each point, column by column: bit for bit what einsum gives on the rows of an
    (N, 4) float32 scan (the projections' old formula), non-finite rows staying non-finite."""
    rng = np.random.default_rng(5)
    pts = rng.normal(0, 30, (20000, 4)).astype(np.float32)
    pts[7, 1] = np.nan
    pts[9, 2] = np.inf
    xyz = pts[:, :3]
    with np.errstate(invalid="ignore"):
        ref = np.sqrt(np.einsum("ij,ij->i", xyz, xyz, dtype=np.float32))
        got = row_norms(xyz)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, ref)
    assert np.isnan(got[7]) and np.isinf(got[9])
    d = rng.normal(size=(50, 3))
    np.testing.assert_allclose(row_norms(d), np.linalg.norm(d, axis=1), rtol=1e-15)
    assert xyz[0, 0] == pts[0, 0]  # the input is left as it was
