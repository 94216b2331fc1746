"""The typed records a map file stores beside its keyframes (:mod:`.store`): a keyframe's consumer GPS
fix and the factors (prior, odometry, map match), each encoded as float64 blobs and decoded with
their lengths checked (a wrong length is a corrupt map file, named)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from slam_movable.errors import MapStoreError


def _floats(blob: np.ndarray | None, n: int | tuple[int, ...], what: str) -> np.ndarray:
    """A stored float64 blob checked for length ``n`` (one of several lengths when a tuple)."""
    a = np.asarray(blob if blob is not None else [], dtype=np.float64).ravel()
    sizes = (n,) if isinstance(n, int) else n
    if a.size not in sizes:
        raise MapStoreError(f"{what}: {a.size} stored floats, expected {' or '.join(map(str, sizes))}: the "
                            f"map file is corrupt")
    return a


@dataclass(frozen=True)
class KeyframeGps:
    """A keyframe's GPS fix in the map's ENU frame: ``position`` (3,) m, ``covariance`` (3, 3) m^2.
    Stored as 12 float64: position, then the covariance row-major."""

    position: np.ndarray
    covariance: np.ndarray

    @classmethod
    def from_fix(cls, fix: tuple[np.ndarray, np.ndarray] | None) -> KeyframeGps | None:
        """The (ENU position, 3x3 covariance) pair the pipeline carries, or None."""
        if fix is None:
            return None
        return cls(np.asarray(fix[0], dtype=np.float64).reshape(3),
                   np.asarray(fix[1], dtype=np.float64).reshape(3, 3))

    @property
    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.position)) and np.all(np.isfinite(self.covariance)))

    def encode(self) -> np.ndarray:
        return np.concatenate([np.ravel(self.position), np.ravel(self.covariance)]).astype(np.float64)

    @classmethod
    def decode(cls, blob: np.ndarray) -> KeyframeGps:
        a = _floats(blob, 12, "keyframe GPS")
        return cls(a[:3].copy(), a[3:].reshape(3, 3).copy())


@dataclass(frozen=True)
class PriorRecord:
    """A prior on keyframe ``key1`` of the session: ``pose`` T_world_sensor, 6 ``sigmas`` (rad x3, m x3)."""

    TYPE: ClassVar[str] = "prior"
    pose: np.ndarray
    sigmas: np.ndarray

    def encode(self) -> tuple[np.ndarray, np.ndarray]:
        return np.ravel(self.pose).astype(np.float64), np.ravel(self.sigmas).astype(np.float64)

    @classmethod
    def decode(cls, measurement: np.ndarray | None, noise: np.ndarray | None) -> PriorRecord:
        return cls(_floats(measurement, 16, "prior pose").reshape(4, 4), _floats(noise, 6, "prior sigmas"))


@dataclass(frozen=True)
class OdometryRecord:
    """Odometry between keyframes ``key1`` and ``key2`` of the session: ``delta`` T_key1_key2 and its 6x6
    ``covariance`` (gtsam Pose3 tangent order). Stored as 16 + 36 float64."""

    TYPE: ClassVar[str] = "odometry"
    delta: np.ndarray
    covariance: np.ndarray

    def encode(self) -> tuple[np.ndarray, np.ndarray]:
        return np.ravel(self.delta).astype(np.float64), np.ravel(self.covariance).astype(np.float64)

    @classmethod
    def decode(cls, measurement: np.ndarray | None, noise: np.ndarray | None) -> OdometryRecord:
        return cls(_floats(measurement, 16, "odometry delta").reshape(4, 4),
                   _floats(noise, 36, "odometry covariance").reshape(6, 6))


@dataclass(frozen=True)
class MapMatchRecord:
    """A map match between gtsam keys ``key1`` (map keyframe) and ``key2`` (new keyframe): ``T_map_new``,
    the match's PCL ``fitness`` (m^2; None in a record stored without it) and 6 ``sigmas``. Stored as
    16 float64 (T row-major) + the fitness, and the sigmas."""

    TYPE: ClassVar[str] = "map_match"
    T_map_new: np.ndarray
    fitness: float | None
    sigmas: np.ndarray

    def encode(self) -> tuple[np.ndarray, np.ndarray]:
        m = np.ravel(self.T_map_new).astype(np.float64)
        if self.fitness is not None:
            m = np.append(m, float(self.fitness))
        return m, np.ravel(self.sigmas).astype(np.float64)

    @classmethod
    def decode(cls, measurement: np.ndarray | None, noise: np.ndarray | None) -> MapMatchRecord:
        m = _floats(measurement, (16, 17), "map match")
        fitness = float(m[16]) if m.size > 16 else None
        return cls(m[:16].reshape(4, 4), fitness, _floats(noise, 6, "map match"))


FactorRecord = PriorRecord | OdometryRecord | MapMatchRecord
#: factor type -> its record
RECORDS: dict[str, type[PriorRecord] | type[OdometryRecord] | type[MapMatchRecord]] = {
    r.TYPE: r for r in (PriorRecord, OdometryRecord, MapMatchRecord)}
