"""The data model every stage shares: frames, GPS fixes, boxes, trajectories, feature sets.

Conventions
-----------
* Points are float32 ``(N, 4)``: x, y, z in metres in the sensor frame, reflectivity in [0, 1].
* Poses are float64 ``(4, 4)`` homogeneous matrices ``T_world_sensor`` (they map sensor points into
  the world frame).
* Times are seconds (float64). Per-point times are float32 seconds *relative to the frame stamp*.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from slam_movable import labels as sk

if TYPE_CHECKING:
    import gtsam


@dataclass(frozen=True)
class GpsFix:
    """A geodetic fix (WGS84) with its 3x3 position covariance in ENU metres^2."""

    stamp: float
    lat: float
    lon: float
    alt: float
    covariance: np.ndarray = field(default_factory=lambda: np.eye(3) * 6.25)

    def __post_init__(self) -> None:
        cov = np.asarray(self.covariance, dtype=np.float64).reshape(3, 3)
        object.__setattr__(self, "covariance", cov)

    @property
    def valid(self) -> bool:
        """True when the fix holds finite numbers and a positive-definite covariance."""
        finite = np.all(np.isfinite([self.lat, self.lon, self.alt]))
        if not finite or not np.all(np.isfinite(self.covariance)):
            return False
        try:
            np.linalg.cholesky(self.covariance)
        except np.linalg.LinAlgError:
            return False
        return True


@dataclass(frozen=True)
class Box3D:
    """An oriented 3D box in the sensor frame: ``size`` is (length, width, height) along the box's
    own x (heading ``yaw`` about z), y and z; ``center`` is the geometric centre."""

    center: np.ndarray
    size: np.ndarray
    yaw: float
    label: int  # SemanticKITTI class id (labels.CAR, labels.PERSON, ...)
    track_id: int = -1
    moving: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64).reshape(3))
        object.__setattr__(self, "size", np.asarray(self.size, dtype=np.float64).reshape(3))

    @property
    def movable(self) -> bool:
        return self.label in sk.MOVABLE_CLASSES

    def contains(self, xyz: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of the points ``xyz`` (N, 3) inside the box grown by ``margin`` metres."""
        d = np.asarray(xyz, dtype=np.float64)[:, :3] - self.center
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        local_x = c * d[:, 0] + s * d[:, 1]
        local_y = -s * d[:, 0] + c * d[:, 1]
        half = self.size / 2.0 + margin
        return (np.abs(local_x) <= half[0]) & (np.abs(local_y) <= half[1]) & (np.abs(d[:, 2]) <= half[2])

    def transformed(self, T: np.ndarray) -> Box3D:
        """The same box expressed in another frame, ``T`` mapping this frame into that one (yaw-only
        rotations about z are exact; roll/pitch of ``T`` are dropped from the box)."""
        center = T[:3, :3] @ self.center + T[:3, 3]
        yaw = self.yaw + float(np.arctan2(T[1, 0], T[0, 0]))
        return Box3D(center, self.size, yaw, self.label, self.track_id, self.moving)


@dataclass(frozen=True)
class Frame:
    """One LiDAR sweep with everything a dataset may know about it (frozen: a changed frame is a new
    one, ``dataclasses.replace(frame, points=...)``)."""

    index: int
    stamp: float
    points: np.ndarray  # (N, 4) float32: x, y, z, reflectivity
    times: np.ndarray | None = None  # (N,) float32 seconds relative to ``stamp``
    rings: np.ndarray | None = None  # (N,) int16 laser index, 0 = topmost beam
    gps: GpsFix | None = None
    gt_pose: np.ndarray | None = None  # (4, 4) T_world_sensor (DGPS / ground truth)
    labels: np.ndarray | None = None  # (N,) uint32 SemanticKITTI labels
    boxes: list[Box3D] | None = None
    source: str = ""  # file or bag the frame came from, for messages
    #: (N,) bool: points left out of every score (neither movable nor static ground truth, e.g. inside a
    #: KITTI DontCare / Misc box); None = every point is scored.
    ignore: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", np.ascontiguousarray(self.points, dtype=np.float32).reshape(-1, 4))
        n = len(self.points)
        for name in ("times", "rings", "labels", "ignore"):
            arr = getattr(self, name)
            if arr is not None and len(arr) != n:
                raise ValueError(f"{self.source or 'frame'} #{self.index}: {name} has {len(arr)} entries "
                                 f"for {n} points")

    def __len__(self) -> int:
        return len(self.points)

    @property
    def xyz(self) -> np.ndarray:
        return self.points[:, :3]

    def movable_mask(self) -> np.ndarray | None:
        """Ground-truth movable mask from labels, else from boxes of movable classes, else None."""
        if self.labels is not None:
            return sk.is_movable(self.labels)
        if self.boxes is not None:
            mask = np.zeros(len(self), dtype=bool)
            for box in self.boxes:
                if box.movable:
                    mask |= box.contains(self.xyz)
            return mask
        return None

    def select(self, mask: np.ndarray) -> Frame:
        """A frame holding only the points where ``mask`` is True (all per-point arrays follow)."""
        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[mask]

        return replace(self, points=self.points[mask], times=pick(self.times), rings=pick(self.rings),
                       labels=pick(self.labels), ignore=pick(self.ignore))


@dataclass
class FeatureSet:
    """LeGO-LOAM features of one sweep, in the sensor frame (float32 (N, 3) each)."""

    edges: np.ndarray  # sharp + less sharp edge points, never ground
    surfaces: np.ndarray  # flat + less flat (voxelled) planar points, ground included
    ground: np.ndarray  # (M,) bool over ``surfaces``: which planar points lie on the ground
    sharp: np.ndarray | None = None  # (K, 3) the few sharpest edges (scan-to-scan source)
    flat: np.ndarray | None = None  # (L, 3) the few flattest planar points (scan-to-scan source)
    stamp: float = 0.0
    cloud: np.ndarray | None = None  # (P, 3) the (deskewed) scan itself, for the GICP odometry
    organised: bool = True  # False: no range image holds the scan (edges empty, surfaces voxelled)
    layout: str = ""  # why not, when not organised

    @property
    def surfaces_no_ground(self) -> np.ndarray:
        """Planar features without ground: what a map keeps (paper Sec. III-B)."""
        return self.surfaces[~self.ground]

    def map_points(self) -> np.ndarray:
        """Edges plus non-ground surfaces: the cloud matched against a map."""
        return np.vstack([self.edges, self.surfaces_no_ground]).astype(np.float32)


@dataclass
class OdometryResult:
    """Relative motion between two consecutive keyframes/frames with its uncertainty."""

    delta: np.ndarray  # (4, 4) T_prev_curr
    covariance: np.ndarray  # (6, 6) over (rx, ry, rz, tx, ty, tz): gtsam Pose3 tangent order
    degenerate_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    converged: bool = True


# --------------------------------------------------------------------------------------------
# Arrays
# --------------------------------------------------------------------------------------------

def unique_inverse(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True, return_counts=True)`` of a 1-D integer array, the same
    three arrays (sorted unique keys, each key's index among them, counts), 1.4-1.7 times as fast on
    the voxel and cluster keys of a scan: a stable argsort (timsort, which runs of equal or ordered keys
    from consecutive scan rows or map frames speed up) instead of numpy's quicksort."""
    keys = np.asarray(keys).reshape(-1)
    if len(keys) == 0:
        return keys.copy(), np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    first = np.empty(len(sk), dtype=bool)
    first[0] = True
    np.not_equal(sk[1:], sk[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    inverse = np.empty(len(keys), dtype=np.intp)
    inverse[order] = np.cumsum(first) - 1
    counts = np.diff(np.append(starts, len(sk)))
    return sk[starts], inverse, counts


def row_norms(xyz: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of an (N, 3) array (or the first three columns of a wider one), in its
    own float type, summed ``(x*x + y*y) + z*z``: column by column, 3x faster than ``np.einsum("ij,ij->i",
    xyz, xyz)`` on the rows of an (N, 4) scan and the same values (einsum sums a strided array's three
    products in that order; ``tests/test_types.py``)."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    s = x * x
    s += y * y
    s += z * z
    return np.sqrt(s, out=s)


def finite_rows(a: np.ndarray) -> np.ndarray:
    """bool (N,): rows of an (N, K) array whose every entry is finite. Column by column, because
    ``np.isfinite(a).all(axis=1)`` on a narrow array is about 20x slower (numpy reduces short rows
    one by one)."""
    a = np.asarray(a)
    if a.ndim != 2:
        raise ValueError(f"finite_rows: expected an (N, K) array, got shape {a.shape}")
    ok = np.ones(len(a), dtype=bool)
    for k in range(a.shape[1]):
        ok &= np.isfinite(a[:, k])
    return ok


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------

def make_pose(R: np.ndarray | None = None, t: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (batched over leading axes)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Apply ``T`` (4, 4) to ``xyz`` (N, 3); keeps the dtype of ``xyz``."""
    xyz = np.asarray(xyz)
    return (xyz[:, :3] @ T[:3, :3].T.astype(xyz.dtype) + T[:3, 3].astype(xyz.dtype)).astype(xyz.dtype)


def yaw_of(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def rotation_angle(T: np.ndarray) -> float:
    """Rotation angle (rad, in [0, pi]) of the rotation block of ``T`` (a (4, 4) pose or a (3, 3)
    rotation): ``acos((trace R - 1) / 2)``, the argument clipped to [-1, 1] against round-off."""
    c = (np.trace(T[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def pose_to_gtsam(T: ArrayLike) -> gtsam.Pose3:
    """A ``gtsam.Pose3`` of a (4, 4) pose, or of its 16 values in row-major order (a flat array or a
    stored record's first 16 floats, as :meth:`numpy.ndarray.ravel` writes them)."""
    import gtsam

    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        if a.size != 16:
            raise ValueError(f"pose_to_gtsam: expected a (4, 4) pose or 16 values, got shape {a.shape}")
        a = a.reshape(4, 4)
    return gtsam.Pose3(a)


def pose_from_gtsam(pose: gtsam.Pose3) -> np.ndarray:
    return np.asarray(pose.matrix(), dtype=np.float64)


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint of the pose ``T`` in gtsam's (rotation, translation) tangent order,
    ``T Exp(xi) = Exp(Ad_T xi) T`` (``gtsam.Pose3.AdjointMap``)."""
    return np.asarray(pose_to_gtsam(T).AdjointMap(), dtype=np.float64)


@dataclass
class Trajectory:
    """Timestamps (N,) and poses (N, 4, 4) T_world_sensor."""

    stamps: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(self.stamps) != len(self.poses):
            raise ValueError(f"trajectory has {len(self.stamps)} stamps for {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3].copy()

    @classmethod
    def empty(cls) -> Trajectory:
        return cls(np.zeros(0), np.zeros((0, 4, 4)))

    @classmethod
    def from_list(cls, stamps: Iterable[float], poses: Iterable[np.ndarray]) -> Trajectory:
        poses = list(poses)
        return cls(np.asarray(list(stamps)), np.stack(poses) if poses else np.zeros((0, 4, 4)))

    # TUM: t tx ty tz qx qy qz qw
    def to_tum(self) -> np.ndarray:
        """(N, 8) array: t, tx, ty, tz, qx, qy, qz, qw (scalar-last quaternion, as TUM and evo). Poses that
        are not finite (a frame never localized is NaN) have no row: a TUM file lists the poses there are."""
        ok = np.isfinite(self.poses.reshape(len(self), 16)).all(axis=1) & np.isfinite(self.stamps)
        if not ok.any():
            return np.zeros((0, 8))
        q = Rotation.from_matrix(self.poses[ok, :3, :3]).as_quat()  # x, y, z, w
        return np.column_stack([self.stamps[ok], self.poses[ok, :3, 3], q])

    @classmethod
    def from_tum(cls, rows: np.ndarray) -> Trajectory:
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
        poses = np.tile(np.eye(4), (len(rows), 1, 1))
        if len(rows):
            poses[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
            poses[:, :3, 3] = rows[:, 1:4]
        return cls(rows[:, 0], poses)

    def to_gtsam(self) -> list:
        return [pose_to_gtsam(T) for T in self.poses]

    @classmethod
    def from_gtsam(cls, stamps: Sequence[float], poses: Sequence) -> Trajectory:
        return cls.from_list(stamps, [pose_from_gtsam(p) for p in poses])

    def transformed(self, T: np.ndarray) -> Trajectory:
        """Left-multiply every pose by ``T`` (change of world frame)."""
        return Trajectory(self.stamps.copy(), T @ self.poses)
