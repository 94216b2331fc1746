"""Front-view and bird's-eye-view projections of a sweep (paper Sec. III-A), vectorised.

Every projection returns the image *and* the flat pixel / cell index of every input point (-1 where
the point falls outside the view or is not finite), so that predictions go back onto the 3D points.

Front view (FV), ``(2, H, W)``: channel 0 range / ``fv_range_scale_m``, channel 1 reflectivity.
Row = laser (``Frame.rings``, 0 = top beam); column = azimuth ``phi = atan2(y, x)``, from the left edge
``+half_fov`` to the right edge ``-half_fov`` (x forward, y left, so left of the car is left in the
image). *paper* mode: ``phi`` in +-40.5 deg over 448 columns; *full* mode: 360 deg over the sensor's
2000 columns. When several points share a pixel the image holds one of them (a spinning LiDAR gives
one return per laser and column); all of them read that pixel's prediction back.

Bird's-eye view (BEV), ``(6, H', W')``: binary occupancy, point count (log-scaled), mean reflectivity,
mean / min / max height. Row = x from ``x_max`` (row 0, far ahead) down, column = y from ``y_max`` (row
0 = left). Heights are ``(z + mount_height) / bev_z_scale_m``, so the ground is near 0. *paper* mode:
60 m x 50 m in front at 0.1 m (600 x 500); *full* mode: ``[-R, R]^2`` around the sensor.

Frames without ``rings`` (the readers recover them from the point order of laser-ordered scans,
:mod:`slam_movable.io.rings`; a shuffled or thinned scan has none) get rows from the elevation angle,
matched to the nearest laser of ``cfg.sensor``'s table. A point outside the table's elevation span is
left out of the front view (it keeps the BEV and the fusion), counted, and reported once per run with
its share; only when more than ``ring_fallback_max_outside`` of the points lie outside (clearly another
sensor, e.g. a 32-beam unit's +10 .. -30 deg) a :class:`DataError` names the frame and the test, because
nets trained on the HDL-64E image would silently mispredict (``ring_fallback_max_outside: 1.0`` turns
the test off).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from slam_movable.errors import DataError
from slam_movable.io.common import warn_once
from slam_movable.types import Frame, finite_rows, row_norms

if TYPE_CHECKING:
    from slam_movable.config import Config

FV_CHANNELS = 2
BEV_CHANNELS = 6


@dataclass
class Projection:
    """An image ``(C, H, W)`` float32 and the flat pixel index ``(N,)`` int64 of each input point."""

    image: np.ndarray
    index: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.index >= 0

    def gather(self, per_pixel: np.ndarray, fill: float = np.nan) -> np.ndarray:
        """Read a ``(H, W)`` map back onto the points; ``fill`` where a point has no pixel."""
        flat = np.asarray(per_pixel).reshape(-1)
        out = np.full(len(self.index), fill, dtype=np.float32)
        ok = self.index >= 0
        out[ok] = flat[self.index[ok]]
        return out

    def scatter_labels(self, point_mask: np.ndarray) -> np.ndarray:
        """Per-pixel target (H, W) int64 from a per-point bool mask: 1 where any point in the pixel is
        True, 0 where the pixel holds only False points, -1 (ignored) where it is empty."""
        h, w = self.image.shape[1:]
        target = np.full(h * w, -1, dtype=np.int64)
        ok = self.index >= 0
        idx = self.index[ok]
        target[idx] = 0
        target[idx[np.asarray(point_mask, dtype=bool)[ok]]] = 1
        return target.reshape(h, w)


def emitter_height(xyz: np.ndarray, hd: np.ndarray, table: np.ndarray, search: tuple[float, float],
                   sample: int = 3000) -> float:
    """The height above the points' origin that a ringless scan's rays seem to leave from: within
    ``search`` (m), the one that makes the elevations of (up to ``sample``) points beyond 4 m sharpest,
    i.e. most concentrated in 0.02 deg bins (the sum of the squared bin counts; coarse steps of
    0.02 m, then 0.004 m). A Velodyne's points are corrected for each laser's offset from the spin
    axis, so its lasers' elevations seen from the origin change with range: KITTI's HDL-64E frames are
    sharpest at 0.20 m (docs/segmentation.md, "Rows from the elevation"); the simulator casts from the
    origin (0). ``search`` (h, h) gives h without a search."""
    lo, hi = search
    if lo == hi:
        return float(lo)
    step = max(1, len(xyz) // sample)
    far = hd[::step] > 4.0
    z, d = xyz[::step, 2][far].astype(np.float64), hd[::step][far].astype(np.float64)
    if len(z) < 200:
        return 0.0
    e0, bins = float(table[-1]) - 2.0, int((float(table[0]) - float(table[-1]) + 4.0) / 0.02) + 1

    def best_of(heights: np.ndarray) -> float:
        el = np.degrees(np.arctan2(z[None, :] - heights[:, None], d[None, :]))
        b = np.clip(((el - e0) * 50.0).astype(np.int64), 0, bins - 1)
        b += np.arange(len(heights))[:, None] * bins
        n = np.bincount(b.ravel(), minlength=len(heights) * bins).reshape(len(heights), bins)
        return float(heights[int(np.argmax((n.astype(np.float64) ** 2).sum(axis=1)))])

    best = best_of(np.arange(lo, hi + 1e-9, 0.02))
    return best_of(np.arange(max(lo, best - 0.02), min(hi, best + 0.02) + 1e-9, 0.004))


@dataclass(frozen=True)
class FrontViewGrid:
    """Geometry of the front-view image: ``height`` lasers x ``width`` azimuth columns spanning
    ``+half_fov_deg`` (column 0) to ``-half_fov_deg``."""

    height: int
    width: int
    half_fov_deg: float
    elevations_deg: tuple[float, ...]
    range_scale_m: float
    max_outside: float
    #: column = floor(position + offset): 0.5 centres the columns on the firing azimuths; 0 (every
    #: checkpoint that does not record it) puts the simulator's rays on the column edges
    column_offset: float = 0.0
    #: scans without rings: the heights (m) over the points' origin searched for the one the rays seem
    #: to leave from (:func:`emitter_height`); (h, h): h itself. An inference setting
    #: (``segmentation.ringless_emitter_height_m``), not stored with a net
    emitter_search_m: tuple[float, float] = (0.0, 0.0)
    #: False: the reflectivity channel is held at 0 (a net that reads the range only); stored with a net
    reflectivity: bool = True

    @classmethod
    def from_config(cls, cfg: Config, mode: str | None = None) -> FrontViewGrid:
        mode = mode or cfg.segmentation.fv_mode
        fv = cfg.paper.front_view
        if mode == "paper":
            width, half = fv.width, fv.azimuth_half_fov_deg
        else:
            width, half = cfg.sensor.columns, 180.0
        return cls(fv.height, width, half, tuple(float(e) for e in cfg.sensor.elevations_deg),
                   cfg.segmentation.fv_range_scale_m, cfg.segmentation.ring_fallback_max_outside,
                   cfg.segmentation.fv_column_offset, cfg.segmentation.ringless_emitter_height_m,
                   cfg.segmentation.fv_reflectivity)

    def to_dict(self) -> dict[str, Any]:
        return {"height": self.height, "width": self.width, "half_fov_deg": self.half_fov_deg,
                "elevations_deg": list(self.elevations_deg), "range_scale_m": self.range_scale_m,
                "max_outside": self.max_outside, "column_offset": self.column_offset,
                "reflectivity": self.reflectivity}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FrontViewGrid:
        return cls(int(d["height"]), int(d["width"]), float(d["half_fov_deg"]),
                   tuple(float(e) for e in d["elevations_deg"]), float(d["range_scale_m"]),
                   float(d["max_outside"]), float(d.get("column_offset", 0.0)),
                   reflectivity=bool(d.get("reflectivity", True)))

    def rows_from_elevation(self, xyz: np.ndarray, frame: Frame) -> np.ndarray:
        """Laser row of each point from its elevation seen from :func:`emitter_height` above the
        origin (nearest laser of the table), -1 for a point outside the table's span (left out of the
        front view, reported once per run); raises :class:`DataError` when so many lie outside that the
        scan is another sensor's."""
        table = np.asarray(self.elevations_deg)  # decreasing, row 0 = top
        hd = np.hypot(xyz[:, 0], xyz[:, 1])
        h = emitter_height(xyz, hd, table, self.emitter_search_m)
        elev = np.degrees(np.arctan2(xyz[:, 2] - h if h else xyz[:, 2], hd))
        gap = float(np.max(np.abs(np.diff(table)))) if len(table) > 1 else 1.0
        outside = (elev > table[0] + gap) | (elev < table[-1] - gap)
        share = float(outside.mean()) if len(elev) else 0.0
        if share > self.max_outside:
            raise DataError(
                f"{frame.source or 'frame'} #{frame.index}: scan has no laser rings and "
                f"{100 * share:.0f} % of its points lie outside the elevation span "
                f"[{table[-1]:.1f}, {table[0]:.1f}] deg of the configured sensor (the test: more than "
                f"segmentation.ring_fallback_max_outside = {100 * self.max_outside:.0f} %), so it is another "
                f"sensor's; the front-view net was trained for this one (supply rings, configure "
                f"configs/sensor.yaml for that sensor, or set ring_fallback_max_outside: 1.0 to go on)")
        if share > 0:
            warn_once("front view", "outside the table",
                      "%s #%d: %.1f %% of the points of this scan without rings lie outside the elevation "
                      "span [%.1f, %.1f] deg of the laser table; they are left out of the front view and "
                      "keep the bird's-eye view (said once per run)", frame.source or "frame",
                      frame.index, 100 * share, table[-1], table[0])
        asc = table[::-1]
        pos = np.clip(np.searchsorted(asc, elev), 1, len(asc) - 1)
        nearer_low = (elev - asc[pos - 1]) < (asc[pos] - elev)
        asc_idx = np.where(nearer_low, pos - 1, pos)
        rows = (len(table) - 1 - asc_idx).astype(np.int64)
        rows[outside] = -1
        return rows

    def columns(self, xyz: np.ndarray) -> np.ndarray:
        """Column of each point of the (N, 3) ``xyz``: ``floor(position + column_offset)`` of its
        azimuth, wrapped around in full mode (outside ``[0, width)`` off the paper mode's field of view;
        garbage for a non-finite point, which the caller masks)."""
        phi = np.degrees(np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0]))
        colf = (self.half_fov_deg - phi) * (self.width / (2.0 * self.half_fov_deg)) + self.column_offset
        with np.errstate(invalid="ignore"):
            cols = np.floor(colf).astype(np.int64)
        return np.mod(cols, self.width) if self.half_fov_deg >= 180.0 else cols

    def project(self, frame: Frame) -> Projection:
        """Front-view image (2, H, W) and per-point flat pixel index."""
        pts = frame.points
        xyz = pts[:, :3]
        finite = finite_rows(pts)
        if frame.rings is not None:
            rings = np.asarray(frame.rings).astype(np.int64)
            if len(rings) and rings[finite].max(initial=0) >= self.height:
                raise DataError(f"{frame.source or 'frame'} #{frame.index}: laser ring "
                                f"{int(rings[finite].max())} does not exist on a {self.height}-laser front "
                                f"view (a different sensor?)")
        else:
            rings = np.zeros(len(pts), dtype=np.int64)
            if finite.any():
                rings[finite] = self.rows_from_elevation(xyz[finite], frame)
        rng = row_norms(xyz if xyz.dtype == np.float32 else xyz.astype(np.float32))
        cols = self.columns(xyz)
        ok = finite & (cols >= 0) & (cols < self.width) & (rings >= 0) & (rng > 0)
        index = np.where(ok, rings * self.width + cols, -1).astype(np.int64)
        image = np.zeros((FV_CHANNELS, self.height * self.width), dtype=np.float32)
        # gathered by index, not by the mask (a boolean mask over a column of an (N, 4) array costs
        # numpy several times more); the same points in the same order, so the same pixel values
        sel = None if ok.all() else np.flatnonzero(ok)
        idx, r = (index, rng) if sel is None else (index.take(sel), rng.take(sel))
        # ``image[c][idx]``, not ``image[c, idx]``: numpy's mixed scalar / array indexing is 2-3x slower
        image[0][idx] = r / self.range_scale_m
        if self.reflectivity:  # a net without the channel: nothing to gather
            image[1][idx] = pts[:, 3] if sel is None else pts[:, 3].take(sel)
        return Projection(image.reshape(FV_CHANNELS, self.height, self.width), index)


@dataclass(frozen=True)
class BevGrid:
    """Geometry of the BEV grid: x in [x_min, x_max), y in [y_min, y_max), square cells of ``cell_m``;
    row 0 = ``x_max`` side, column 0 = ``y_max`` side."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    cell_m: float
    z_offset_m: float
    z_scale_m: float
    #: False: the mean-reflectivity channel is held at 0 (a net that reads geometry only); stored with a net
    reflectivity: bool = True

    @property
    def height(self) -> int:
        return round((self.x_max - self.x_min) / self.cell_m)

    @property
    def width(self) -> int:
        return round((self.y_max - self.y_min) / self.cell_m)

    @classmethod
    def from_config(cls, cfg: Config, mode: str | None = None) -> BevGrid:
        mode = mode or cfg.segmentation.bev_mode
        seg = cfg.segmentation
        if mode == "paper":
            b = cfg.paper.birds_eye_view
            return cls(0.0, b.length_m, -b.width_m / 2, b.width_m / 2, b.cell_m,
                       cfg.sensor.mount_height_m, seg.bev_z_scale_m, seg.bev_reflectivity)
        r = seg.full_bev_range_m
        return cls(-r, r, -r, r, seg.full_bev_cell_m, cfg.sensor.mount_height_m, seg.bev_z_scale_m,
                   seg.bev_reflectivity)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("x_min", "x_max", "y_min", "y_max", "cell_m", "z_offset_m",
                                              "z_scale_m", "reflectivity")}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BevGrid:
        return cls(**{k: float(v) for k, v in d.items() if k != "reflectivity"},
                   reflectivity=bool(d.get("reflectivity", True)))

    def cells(self, xyz: np.ndarray) -> np.ndarray:
        """Flat cell index (N,) of points (N, 3) in the sensor frame, -1 outside the grid (or not
        finite: NaN fails every comparison)."""
        inv = 1.0 / self.cell_m
        fr = (self.x_max - xyz[:, 0]) * inv
        fc = (self.y_max - xyz[:, 1]) * inv
        ok = (fr >= 0) & (fr < self.height) & (fc >= 0) & (fc < self.width) & np.isfinite(xyz[:, 2])
        index = np.full(len(xyz), -1, dtype=np.int64)
        index[ok] = fr[ok].astype(np.int64) * self.width + fc[ok].astype(np.int64)  # >= 0: trunc = floor
        return index

    def project(self, frame: Frame) -> Projection:
        """BEV image (6, H', W') and per-point flat cell index."""
        pts = frame.points
        index = self.cells(pts[:, :3])
        index[~np.isfinite(pts[:, 3])] = -1
        n_cells = self.height * self.width
        ok = index >= 0
        idx = index[ok]
        # a boolean mask on one column of the (N, 4) array (``pts[:, 2][ok]``), not ``pts[ok, 2]``:
        # numpy's mixed boolean / integer indexing takes a path 4x slower, for the same values
        z = ((pts[:, 2][ok] + self.z_offset_m) * (1.0 / self.z_scale_m)).astype(np.float32)
        count = np.bincount(idx, minlength=n_cells).astype(np.float32)
        occupied = count > 0
        safe = np.maximum(count, 1.0)
        image = np.empty((BEV_CHANNELS, n_cells), dtype=np.float32)
        image[0] = occupied
        image[1] = np.log1p(count) * (1.0 / np.log(64.0))
        if self.reflectivity:
            image[2] = np.bincount(idx, weights=pts[:, 3][ok], minlength=n_cells) / safe
        else:
            image[2] = 0.0
        image[3] = np.bincount(idx, weights=z, minlength=n_cells) / safe
        zmin, zmax = image[4], image[5]
        zmin.fill(np.inf)
        zmax.fill(-np.inf)
        np.minimum.at(zmin, idx, z)
        np.maximum.at(zmax, idx, z)
        zmin[~occupied] = 0.0
        zmax[~occupied] = 0.0
        return Projection(image.reshape(BEV_CHANNELS, self.height, self.width), index)
