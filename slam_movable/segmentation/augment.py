"""Point-level training augmentation that closes the shortcuts a simulator offers (docs/segmentation.md,
"Training that cannot take the reflectivity shortcut"). Every knob is in ``configs/segmentation.yaml``
under ``augment`` (:class:`AugmentConfig`); ranges are ``[low, high]`` drawn uniformly per scan.

Applied in this order to one scan (points in the sensor frame, laser rings, per-point object ids):

0. **pasted objects** (copy-paste), with ``paste_probability`` and an :class:`ObjectBank` of labelled
   movable objects cut from real training scans: up to ``paste_max_objects`` of them, each turned
   about the sensor's z axis to a free azimuth (so its range, its elevations, hence its laser rows and
   its point density stay those the sensor saw) where no movable object and no static structure above
   the ground stands, and the scan's returns it hides (behind it, in its pixels) dropped; so that a
   handful of real scans are not memorised scene by scene;
1. **field-of-view crop**, with ``fov_crop_probability``: only the points within ``fov_half_deg`` of
   an azimuth drawn from ``fov_center_deg`` and above ``fov_min_elevation_deg`` (the KITTI object
   scans are cropped to the front camera's frustum: about +-41 deg, elevation >= about -15 deg);
   first, so that the rest works on fewer points;
2. **resized objects**: each movable object, with ``resize_probability``, scaled by ``resize_scale``
   about its bottom centre (sizes spread as in real traffic, not the simulator's few models);
3. **sensor pose**: height offset ``sensor_height_m``, pitch ``pitch_deg`` and roll ``roll_deg`` (a
   different mount or a loaded car);
4. **range noise**: extra Gaussian noise along the ray, sigma from ``range_noise_m``;
5. **dropped points** (a share from ``drop_points``) and, with ``drop_beams_probability``, up to
   ``drop_beams_max`` whole lasers (dead or dim beams);
6. **reflectivity**: with ``reflectivity_zero_probability`` none at all (every return 0); else
   ``clip(r * scale + offset + N(0, sigma))`` and a share ``reflectivity_zero_share`` of returns set to
   0 (real HDL-64E scans hold 6-15 % zero returns); movable points get a further factor
   ``reflectivity_movable_factor`` and zero share ``reflectivity_movable_zero_share``, so that "brighter
   than the background" never marks a car (simulated cars are brighter than their ground, real KITTI
   cars darker: median 0.14 with 45 % zero returns against 0.29 for static points); before that,
   with ``reflectivity_kitti_probability``, the simulator's profile ``kitti`` mapping (``cfg.sim.kitti``:
   bright ground -- points ``kitti_ground_below_m`` under the sensor --, zero returns with range and
   per object) is applied to the cached default-profile scan; with ``static_patch_probability``
   each patch of ``static_patch_m`` x ``static_patch_m`` of the static points above the ground gets
   the movable points' treatment too (its own factor and zero share from the same ranges, and in the
   kitti mapping its own zero share), so that "darker, with holes" does not mark an object movable
   either (a real pedestrian's cloth is as bright as the real ground, with 3 % zero returns); with
   ``small_object_zero_share`` set, small objects (people, cyclists: ``small_object_extent_m``) draw
   their zero share from it in both, not from the vehicles' (glass and dark paint);
7. **rings dropped** with ``ringless_probability``: the rows then come from the elevation (nearest
   laser of the table), as for a KITTI ``.bin`` that carries no ring field; first each laser's
   elevation is moved by its own angle, N(0, sigma) with sigma from ``ringless_elevation_jitter_deg``,
   and by its own height off the sensor's origin, N(0, sigma) with sigma from
   ``ringless_vertical_offset_m`` (seen from the origin: that height over the horizontal distance): a
   real unit's lasers sit off the nominal table and off the origin (the KITTI object frames: peaks up
   to 0.16 deg off it, some above its top laser), so rows from the elevation collide on some rows and
   leave gaps in others (those frames: 18 % of the returns share a pixel).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
from pydantic import field_validator

from slam_movable.config import Strict
from slam_movable.types import unique_inverse


class AugmentConfig(Strict):
    enabled: bool
    resize_probability: float
    resize_scale: tuple[float, float]
    sensor_height_m: tuple[float, float]
    pitch_deg: tuple[float, float]
    roll_deg: tuple[float, float]
    range_noise_m: tuple[float, float]
    drop_points: tuple[float, float]
    drop_beams_probability: float
    drop_beams_max: int
    fov_crop_probability: float
    fov_half_deg: tuple[float, float]
    fov_center_deg: tuple[float, float]
    fov_min_elevation_deg: tuple[float, float]
    reflectivity_zero_probability: float
    reflectivity_scale: tuple[float, float]
    reflectivity_offset: tuple[float, float]
    reflectivity_noise: tuple[float, float]
    reflectivity_zero_share: tuple[float, float]
    reflectivity_movable_factor: tuple[float, float]
    reflectivity_movable_zero_share: tuple[float, float]
    reflectivity_kitti_probability: float
    kitti_ground_below_m: float
    static_patch_probability: float
    static_patch_m: float
    small_object_zero_share: tuple[float, float] | None = None
    ringless_probability: float
    ringless_elevation_jitter_deg: tuple[float, float] = (0.0, 0.0)
    ringless_vertical_offset_m: tuple[float, float] = (0.0, 0.0)
    small_object_anchor_probability: float
    small_object_extent_m: float
    paste_probability: float = 0.0
    paste_max_objects: int = 0
    paste_min_points: int = 50

    @field_validator("resize_probability", "drop_beams_probability", "fov_crop_probability",
                     "reflectivity_zero_probability", "ringless_probability",
                     "reflectivity_kitti_probability", "small_object_anchor_probability",
                     "static_patch_probability", "paste_probability")
    @classmethod
    def _probability(cls, v: float) -> float:
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"a probability must lie in [0, 1], got {v}")
        return v

    @field_validator("resize_scale", "sensor_height_m", "pitch_deg", "roll_deg", "range_noise_m",
                     "drop_points", "fov_half_deg", "fov_center_deg", "fov_min_elevation_deg",
                     "reflectivity_scale", "reflectivity_offset", "reflectivity_noise",
                     "reflectivity_zero_share", "reflectivity_movable_factor",
                     "reflectivity_movable_zero_share", "ringless_elevation_jitter_deg",
                     "ringless_vertical_offset_m")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] > v[1]:
            raise ValueError(f"a range must be [low, high] with low <= high, got {list(v)}")
        return v

    @field_validator("small_object_zero_share")
    @classmethod
    def _share(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not 0.0 <= v[0] <= v[1] <= 1.0:
            raise ValueError(f"a share range must be [low, high] within [0, 1], got {list(v)}")
        return v


@dataclass
class PointScan:
    """One training scan: ``points`` (N, 4) float32 x, y, z, reflectivity (sensor frame); ``rings``
    (N,) int64 or None; ``obj`` (N,) int32: -1 static, -2 left out of the targets, >= 0 the id of the
    movable object the point belongs to; ``ringless``: project with rows from the elevation (the rings
    are kept as the fallback for a scan whose elevations do not fit the laser table)."""

    points: np.ndarray
    rings: np.ndarray | None
    obj: np.ndarray
    ringless: bool = False

    @property
    def movable(self) -> np.ndarray:
        return self.obj >= 0

    def select(self, keep: np.ndarray) -> PointScan:
        return PointScan(self.points[keep], None if self.rings is None else self.rings[keep], self.obj[keep],
                         self.ringless)


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(r[0]) if r[0] == r[1] else float(rng.uniform(r[0], r[1]))


def resize_objects(scan: PointScan, rng: np.random.Generator, probability: float,
                   scale: tuple[float, float]) -> PointScan:
    """Scale each movable object (with ``probability``) about its bottom centre (vectorised: one pass)."""
    mov = np.flatnonzero(scan.obj >= 0)
    if not len(mov) or probability <= 0:
        return scan
    ids, inv, _ = unique_inverse(scan.obj[mov])
    s = np.where(rng.random(len(ids)) < probability, rng.uniform(scale[0], scale[1], len(ids)), 1.0)
    pts = scan.points.copy()
    xyz = pts[mov, :3].astype(np.float64)
    n = np.bincount(inv, minlength=len(ids))
    base = np.empty((len(ids), 3))
    base[:, 0] = np.bincount(inv, xyz[:, 0], len(ids)) / n
    base[:, 1] = np.bincount(inv, xyz[:, 1], len(ids)) / n
    base[:, 2] = np.inf
    np.minimum.at(base[:, 2], inv, xyz[:, 2])
    pts[mov, :3] = ((xyz - base[inv]) * s[inv, None] + base[inv]).astype(np.float32)
    return PointScan(pts, scan.rings, scan.obj, scan.ringless)


def tilt_and_lift(scan: PointScan, dz: float, pitch_deg: float, roll_deg: float) -> PointScan:
    """Points seen from a sensor ``dz`` higher, pitched and rolled (rings unchanged: a laser keeps its
    index when the head tilts)."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    R = (Ry @ Rx).astype(np.float32)
    pts = scan.points.copy()
    x, y, z = scan.points[:, 0], scan.points[:, 1], scan.points[:, 2]  # column ops: a strided matmul is slow
    for i in range(3):
        pts[:, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z
    pts[:, 2] -= np.float32(dz)
    return PointScan(pts, scan.rings, scan.obj, scan.ringless)


def range_noise(scan: PointScan, rng: np.random.Generator, sigma: float) -> PointScan:
    """Extra Gaussian noise of ``sigma`` metres along each point's ray."""
    if sigma <= 0:
        return scan
    pts = scan.points.copy()
    rng_m = np.sqrt(pts[:, 0] ** 2 + pts[:, 1] ** 2 + pts[:, 2] ** 2)
    noise = rng.standard_normal(len(pts)).astype(np.float32) * np.float32(sigma)
    factor = 1.0 + noise / np.maximum(rng_m, 1e-3)
    pts[:, :3] *= factor[:, None]
    return PointScan(pts, scan.rings, scan.obj, scan.ringless)


def drop(scan: PointScan, rng: np.random.Generator, share: float, beams: int, n_beams: int) -> PointScan:
    """Drop a random ``share`` of the points and ``beams`` whole lasers (of ``n_beams``)."""
    keep = rng.random(len(scan.points)) >= share
    if beams > 0:
        if scan.rings is None:
            raise ValueError("dropping beams needs rings")
        dead = rng.choice(n_beams, size=min(beams, n_beams), replace=False)
        keep &= ~np.isin(scan.rings, dead)
    return scan.select(keep)


def fov_crop(scan: PointScan, center_deg: float, half_deg: float, min_elevation_deg: float) -> PointScan:
    """Keep the points within ``half_deg`` of azimuth ``center_deg`` and above ``min_elevation_deg``."""
    x, y, z = scan.points[:, 0], scan.points[:, 1], scan.points[:, 2]
    az = np.degrees(np.arctan2(y, x))
    diff = (az - center_deg + 180.0) % 360.0 - 180.0
    elev = np.degrees(np.arctan2(z, np.hypot(x, y)))
    return scan.select((np.abs(diff) <= half_deg) & (elev >= min_elevation_deg))


def static_patches(scan: PointScan, rng: np.random.Generator, probability: float, size_m: float,
                   ground_below_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The static points above the ground (higher than ``ground_below_m`` under the sensor) that fall
    in a chosen patch, and each one's patch number (0..K-1): the x-y plane cut into squares of
    ``size_m``, each chosen with ``probability``."""
    none = np.zeros(0, np.int64)
    if probability <= 0.0:
        return none, none
    idx = np.flatnonzero((scan.obj == -1) & (scan.points[:, 2] >= -ground_below_m))
    if len(idx) == 0:
        return none, none
    cell = np.floor(scan.points[idx, :2] * np.float32(1.0 / size_m)).astype(np.int64)
    _, inv, _ = unique_inverse(cell[:, 0] * 1_000_003 + cell[:, 1])
    chosen = rng.random(int(inv.max()) + 1) < probability
    _, patch, _ = unique_inverse(inv[chosen[inv]]) if chosen.any() else (None, none, None)
    return idx[chosen[inv]], patch


def reflectivity(scan: PointScan, rng: np.random.Generator, zero: bool, scale: float, offset: float,
                 sigma: float, zero_share: float, movable_factor: float = 1.0,
                 movable_zero_share: float = 0.0, patches: tuple[np.ndarray, np.ndarray] | None = None,
                 factor_range: tuple[float, float] = (1.0, 1.0),
                 zero_share_range: tuple[float, float] = (0.0, 0.0),
                 small: tuple[np.ndarray, float] | None = None) -> PointScan:
    """No reflectivity at all (``zero``), or ``clip(r * scale + offset + N(0, sigma))`` with a share
    ``zero_share`` of the returns set to 0; movable points also scaled by ``movable_factor`` and a
    further share ``movable_zero_share`` of them set to 0; the static points of each of ``patches``
    (:func:`static_patches`) the same way with a factor and a zero share of their own, drawn from
    ``factor_range`` and ``zero_share_range``; ``small`` = (point indices, zero share): those movable
    points (people, cyclists) take that zero share instead of ``movable_zero_share``."""
    pts = scan.points.copy()
    if zero:
        pts[:, 3] = 0.0
        return PointScan(pts, scan.rings, scan.obj, scan.ringless)
    r = pts[:, 3] * np.float32(scale) + np.float32(offset)
    mov = scan.obj >= 0
    if movable_factor != 1.0:
        r[mov] *= np.float32(movable_factor)
    p_zero = np.where(mov, np.float32(movable_zero_share), np.float32(0.0))
    if small is not None:
        p_zero[small[0]] = small[1]
    if patches is not None and len(patches[0]):
        at, patch = patches
        k = int(patch.max()) + 1
        r[at] *= rng.uniform(*factor_range, k).astype(np.float32)[patch]
        p_zero[at] = rng.uniform(*zero_share_range, k)[patch]
    if sigma > 0:
        r += rng.standard_normal(len(r)).astype(np.float32) * np.float32(sigma)
    if zero_share > 0:
        r[rng.random(len(r)) < zero_share] = 0.0
    if p_zero.any():
        r[rng.random(len(r)) < p_zero] = 0.0
    pts[:, 3] = np.clip(r, 0.0, 1.0)
    return PointScan(pts, scan.rings, scan.obj, scan.ringless)


def kitti_like(scan: PointScan, rng: np.random.Generator, k, ground_below_m: float,
               patches: tuple[np.ndarray, np.ndarray] | None = None,
               small: tuple[np.ndarray, tuple[float, float]] | None = None) -> PointScan:
    """The simulator profile ``kitti``'s reflectivity model (``cfg.sim.kitti``, sim/sensor.py) applied
    to a default-profile scan; ground = points lower than ``ground_below_m`` under the sensor. The
    static points of each of ``patches`` (:func:`static_patches`) get a zero share of their own, as
    each movable object does; ``small`` = (point indices, range): those objects (people, cyclists) draw
    their zero share from that range instead of ``k.movable_zero_share``."""
    pts = scan.points.copy()
    r = pts[:, 3]
    mov = scan.obj >= 0
    ground = ~mov & (pts[:, 2] < -ground_below_m)
    other = ~mov & ~ground
    for m, (a, b) in ((ground, k.ground_reflectivity), (other, k.static_reflectivity),
                      (mov, k.movable_reflectivity)):
        r[m] = r[m] * np.float32(a) + np.float32(b)
    rng_m = np.sqrt(pts[:, 0] ** 2 + pts[:, 1] ** 2 + pts[:, 2] ** 2)
    p_zero = np.minimum(k.zero_share_near + (rng_m / k.zero_share_range_m) ** k.zero_share_exponent,
                        k.zero_share_max)
    ids = np.unique(scan.obj[mov])
    if len(ids):
        lo, hi = k.movable_zero_share
        share = dict(zip(ids.tolist(), rng.uniform(lo, hi, len(ids)), strict=True))
        if small is not None and len(small[0]):
            people = np.unique(scan.obj[small[0]])
            share.update(zip(people.tolist(), rng.uniform(*small[1], len(people)), strict=True))
        p_obj = np.array([share[i] for i in scan.obj[mov].tolist()])
        p_zero[mov] = 1.0 - (1.0 - p_zero[mov]) * (1.0 - p_obj)
    if patches is not None and len(patches[0]):
        at, patch = patches
        zlo, zhi = k.movable_zero_share
        p_patch = rng.uniform(zlo, zhi, int(patch.max()) + 1)[patch]
        p_zero[at] = 1.0 - (1.0 - p_zero[at]) * (1.0 - p_patch)
    r[rng.random(len(r)) < p_zero] = 0.0
    pts[:, 3] = np.clip(r, 0.0, 1.0)
    return PointScan(pts, scan.rings, scan.obj, scan.ringless)


def small_object_points(scan: PointScan, extent_m: float) -> np.ndarray:
    """Indices of the points of movable objects whose points span less than ``extent_m`` in x and y
    (people, cyclists, a bicycle; a car seen whole spans more)."""
    mov = np.flatnonzero(scan.obj >= 0)
    if len(mov) == 0:
        return mov
    ids, inv, _ = unique_inverse(scan.obj[mov])
    span = np.zeros(len(ids))
    for d in (0, 1):
        c = scan.points[mov, d].astype(np.float64)
        lo = np.full(len(ids), np.inf)
        hi = np.full(len(ids), -np.inf)
        np.minimum.at(lo, inv, c)
        np.maximum.at(hi, inv, c)
        span = np.maximum(span, hi - lo)
    return mov[span[inv] < extent_m]


def augment(scan: PointScan, cfg: AugmentConfig, rng: np.random.Generator, n_beams: int,
            select: Callable[[PointScan], np.ndarray] | None = None, kitti=None,
            bank: ObjectBank | None = None) -> PointScan:
    """The whole chain of the module docstring, drawn from ``cfg`` with ``rng`` (``kitti``: the
    simulator's ``cfg.sim.kitti`` settings, for the kitti-like reflectivity). ``select`` (optional)
    picks the points to keep after the field-of-view crop (a training crop's window: the rest of the
    chain then works on those only). ``bank``: the objects to paste (nothing is drawn for the paste
    without one, or with ``paste_probability`` 0: the chain's draws are then the shipped recipe's)."""
    if not cfg.enabled:
        return scan if select is None else scan.select(select(scan))
    if (bank is not None and len(bank) and cfg.paste_probability > 0 and cfg.paste_max_objects > 0
            and rng.random() < cfg.paste_probability):
        scan = paste_objects(scan, bank, rng, int(rng.integers(1, cfg.paste_max_objects + 1)))
    if rng.random() < cfg.fov_crop_probability:
        scan = fov_crop(scan, _u(rng, cfg.fov_center_deg), _u(rng, cfg.fov_half_deg),
                        _u(rng, cfg.fov_min_elevation_deg))
    if select is not None:
        scan = scan.select(select(scan))
    scan = resize_objects(scan, rng, cfg.resize_probability, cfg.resize_scale)
    scan = tilt_and_lift(scan, _u(rng, cfg.sensor_height_m), _u(rng, cfg.pitch_deg), _u(rng, cfg.roll_deg))
    scan = range_noise(scan, rng, _u(rng, cfg.range_noise_m))
    dead = cfg.drop_beams_max > 0 and scan.rings is not None and rng.random() < cfg.drop_beams_probability
    beams = int(rng.integers(1, cfg.drop_beams_max + 1)) if dead else 0
    scan = drop(scan, rng, _u(rng, cfg.drop_points), beams, n_beams)
    patches = static_patches(scan, rng, cfg.static_patch_probability, cfg.static_patch_m,
                             cfg.kitti_ground_below_m)
    few = cfg.small_object_zero_share  # people's points and their zero-share range, or None
    people = None if few is None else (small_object_points(scan, cfg.small_object_extent_m), few)
    if kitti is not None and rng.random() < cfg.reflectivity_kitti_probability:
        scan = kitti_like(scan, rng, kitti, cfg.kitti_ground_below_m, patches, people)
    scan = reflectivity(scan, rng, rng.random() < cfg.reflectivity_zero_probability,
                        _u(rng, cfg.reflectivity_scale), _u(rng, cfg.reflectivity_offset),
                        _u(rng, cfg.reflectivity_noise), _u(rng, cfg.reflectivity_zero_share),
                        _u(rng, cfg.reflectivity_movable_factor),
                        _u(rng, cfg.reflectivity_movable_zero_share), patches,
                        cfg.reflectivity_movable_factor, cfg.reflectivity_movable_zero_share,
                        None if people is None else (people[0], _u(rng, people[1])))
    if rng.random() < cfg.ringless_probability:
        scan = elevation_jitter(scan, rng, _u(rng, cfg.ringless_elevation_jitter_deg),
                                _u(rng, cfg.ringless_vertical_offset_m), n_beams)
        scan = PointScan(scan.points, scan.rings, scan.obj, ringless=True)
    return scan


def elevation_jitter(scan: PointScan, rng: np.random.Generator, sigma_deg: float, sigma_m: float,
                     n_beams: int) -> PointScan:
    """Each laser's points moved in elevation by the laser's own angle, N(0, ``sigma_deg``), and its
    own height off the origin, N(0, ``sigma_m``), seen from the origin (the horizontal distance
    kept): a unit whose lasers sit off the nominal table. Nothing without rings or with both 0."""
    if (sigma_deg <= 0 and sigma_m <= 0) or scan.rings is None or len(scan.points) == 0:
        return scan
    angle = np.radians(rng.normal(0.0, sigma_deg, n_beams + 1))  # sigma 0: all 0
    height = rng.normal(0.0, sigma_m, n_beams + 1)
    ring = np.minimum(scan.rings.astype(np.int64), n_beams)
    pts = scan.points.copy()
    hd = np.hypot(pts[:, 0], pts[:, 1])
    el = np.arctan2(pts[:, 2], hd) + angle[ring] + height[ring] / np.maximum(hd, 1.0)
    pts[:, 2] = (hd * np.tan(el)).astype(np.float32)
    return PointScan(pts, scan.rings, scan.obj, scan.ringless)


def real_like(scan: PointScan, cfg: AugmentConfig, kitti=None) -> PointScan:
    """The fixed 'looks like a KITTI object scan' variant used for validation: no rings, cropped to the
    forward camera frustum (the middle of each configured range), and the kitti-like reflectivity
    (``kitti``: ``cfg.sim.kitti``; fixed draws) or, without it, none."""
    mid = lambda r: 0.5 * (r[0] + r[1])  # noqa: E731
    scan = fov_crop(scan, 0.0, mid(cfg.fov_half_deg), mid(cfg.fov_min_elevation_deg))
    if kitti is not None:
        scan = kitti_like(scan, np.random.default_rng(0), kitti, cfg.kitti_ground_below_m)
        return PointScan(scan.points, scan.rings, scan.obj, ringless=True)
    pts = scan.points.copy()
    pts[:, 3] = 0.0
    return PointScan(pts, scan.rings, scan.obj, ringless=True)


@dataclass(frozen=True)
class ObjectBank:
    """Labelled movable objects for copy-paste: object ``i`` is ``points[offsets[i]:offsets[i + 1]]``
    (x, y, z, reflectivity in its scan's sensor frame) with its laser ``rings`` (-1: its scan had
    none)."""

    points: np.ndarray
    rings: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def get(self, i: int) -> tuple[np.ndarray, np.ndarray | None]:
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        rings = self.rings[a:b]
        return self.points[a:b], (None if len(rings) and rings[0] < 0 else rings)

    @classmethod
    def from_scans(cls, scans: Iterable[PointScan], min_points: int) -> ObjectBank:
        """Every movable object of ``scans`` with at least ``min_points`` points (a far car of a few
        returns would teach nothing, and would be pasted as noise)."""
        pts: list[np.ndarray] = []
        rings: list[np.ndarray] = []
        offsets = [0]
        for scan in scans:
            mov = np.flatnonzero(scan.obj >= 0)
            if not len(mov):
                continue
            ids, inv, counts = unique_inverse(scan.obj[mov])
            order = np.argsort(inv, kind="stable")
            bounds = np.concatenate([[0], np.cumsum(counts)])
            for j in range(len(ids)):
                if counts[j] < min_points:
                    continue
                idx = mov[order[bounds[j]:bounds[j + 1]]]
                pts.append(np.asarray(scan.points[idx], np.float32))
                rings.append(np.full(len(idx), -1, np.int64) if scan.rings is None
                             else np.asarray(scan.rings[idx], np.int64))
                offsets.append(offsets[-1] + len(idx))
        if not pts:
            return cls(np.zeros((0, 4), np.float32), np.zeros(0, np.int64), np.zeros(1, np.int64))
        return cls(np.concatenate(pts), np.concatenate(rings), np.asarray(offsets, np.int64))


#: Pixel of the occlusion test of a pasted object: azimuth bins (deg) and, without rings, elevation
#: bins (deg) -- about an HDL-64E's spacing, so that a pasted car hides the returns it would hide.
_PASTE_AZ_DEG = 0.2
_PASTE_EL_DEG = 0.4
_PASTE_TRIES = 6
_PASTE_CLEARANCE_M = 0.5


def _pixels(xyz: np.ndarray, rings: np.ndarray | None) -> np.ndarray:
    az = np.floor((np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) + 180.0) / _PASTE_AZ_DEG).astype(np.int64)
    if rings is not None:
        row = rings.astype(np.int64)
    else:
        el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
        row = np.floor((el + 90.0) / _PASTE_EL_DEG).astype(np.int64)
    return row * 100_000 + az


def paste_objects(scan: PointScan, bank: ObjectBank, rng: np.random.Generator, count: int) -> PointScan:
    """``count`` objects of ``bank`` pasted into ``scan`` (step 0 of the module docstring). An object is
    turned about z to a random azimuth; the spot is refused (another is drawn, up to a few tries) where
    a movable point or a static point above the object's lowest point + 0.3 m lies within its
    footprint (its xy radius + 0.5 m). The scan's returns in the object's pixels and farther away are
    dropped. Rings are kept when both the scan and the object have them; an object without rings is
    not pasted into a scan with rings (its rows are unknown) and vice versa the object's rings are
    dropped. Each pasted object gets a new object id."""
    if count <= 0 or not len(bank) or not len(scan.points):
        return scan
    for _ in range(count):
        obj_pts, obj_rings = bank.get(int(rng.integers(len(bank))))
        if scan.rings is not None and obj_rings is None:
            continue
        xyz0 = obj_pts[:, :3].astype(np.float64)
        c0 = xyz0[:, :2].mean(axis=0)
        radius = float(np.max(np.hypot(*(xyz0[:, :2] - c0).T))) + _PASTE_CLEARANCE_M
        bottom = float(xyz0[:, 2].min())
        sxy = scan.points[:, :2].astype(np.float64)
        blocking = (scan.obj >= 0) | (scan.points[:, 2] > bottom + 0.3)
        for _try in range(_PASTE_TRIES):
            t = float(rng.uniform(-np.pi, np.pi))
            c, s = np.cos(t), np.sin(t)
            centre = np.array([c * c0[0] - s * c0[1], s * c0[0] + c * c0[1]])
            near = np.hypot(sxy[:, 0] - centre[0], sxy[:, 1] - centre[1]) < radius
            if not np.any(near & blocking):
                break
        else:
            continue
        xyz = xyz0.copy()
        xyz[:, 0], xyz[:, 1] = c * xyz0[:, 0] - s * xyz0[:, 1], s * xyz0[:, 0] + c * xyz0[:, 1]
        rings = obj_rings if scan.rings is not None else None
        # the object's pixels, each widened by one azimuth bin either side (its returns are spaced by
        # the sensor's azimuth step, which the bins need not share once it is turned)
        pix = _pixels(xyz, rings)
        n_az = round(360.0 / _PASTE_AZ_DEG)
        row, az = pix // 100_000, pix % 100_000
        pix_obj = np.concatenate([row * 100_000 + (az + d) % n_az for d in (-1, 0, 1)])
        pix_scan = _pixels(scan.points[:, :3].astype(np.float64), scan.rings)
        rng_obj = np.tile(np.linalg.norm(xyz, axis=1), 3)
        order = np.argsort(pix_obj)
        u, first = np.unique(pix_obj[order], return_index=True)
        nearest = np.minimum.reduceat(rng_obj[order], first)
        pos = np.searchsorted(u, pix_scan)
        pos = np.minimum(pos, len(u) - 1)
        hit = u[pos] == pix_scan
        rng_scan = np.linalg.norm(scan.points[:, :3], axis=1)
        hidden = hit & (rng_scan > nearest[pos] - 0.2)
        kept = scan.select(~hidden)
        new = np.concatenate([xyz.astype(np.float32), obj_pts[:, 3:4]], axis=1)
        new_id = int(kept.obj.max(initial=-1)) + 1
        scan = PointScan(np.concatenate([kept.points, new]),
                         None if kept.rings is None else np.concatenate([kept.rings, rings]),
                         np.concatenate([kept.obj, np.full(len(new), new_id, kept.obj.dtype)]), kept.ringless)
    return scan
