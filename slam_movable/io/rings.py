"""Laser rings and per-point times recovered from the point order of a scan that stores neither.

A KITTI-family ``.bin`` scan (KITTI odometry, raw, tracking and 3D object, SemanticKITTI, KITTI-360)
holds its points laser by laser, each laser's points in the order the head turned. Walking the points,
the azimuth therefore sweeps one full turn per laser: the number of turns is the number of lasers, and
the turn a point lies in is its ring. This module finds those turns and says when a scan is not laid
out that way (shuffled, voxel-thinned, several sensors merged, points stored column by column), so that
the reader falls back to elevation-based rows and says why (``slam-movable info``: "rings: ...").

How (:func:`rings_from_order`):

1. The azimuth steps between consecutive points, taken in the direction the head turns (from the
   median step), are summed into an unwrapped angle ``U``. A step backwards of less than
   ``jitter_deg`` is range / calibration jitter, kept as a small negative step; a larger backwards step
   is a forward jump over an empty sector (a camera crop, the sky) and counts as forward.
2. The azimuth where one laser ends and the next begins (the cut; KITTI's is forward, where the camera
   is triggered) is where the elevation jumps between consecutive points: the most common azimuth of
   those jumps.
3. A point's ring is the number of times ``U`` passed the cut; it is accepted when the scan gives
   between ``min_share * n_lasers`` and ``n_lasers`` turns (fewer when some lasers returned nothing,
   as the lowest ones inside a camera crop) and every ring holds points.
4. Rows are rings ordered top to bottom by their measured elevation (the median elevation of each
   ring's points beyond ``far_m``); with fewer rings than lasers the missing ones are the lowest or the
   highest lasers, whichever the sensor's table fits better.
5. A point's time is how far the head turned from the cut to the point's azimuth, as a share of the
   turn, times the sweep period, in the direction the head spins (``spin``; an HDL-64E turns clockwise
   seen from above, so a KITTI scan, stored counter-clockwise laser by laser, runs backwards in time
   along each laser): the per-point times that deskewing needs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from slam_movable.config import SensorConfig
    from slam_movable.types import Frame

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class RingRecovery:
    """What :func:`rings_from_order` found: ``rings`` (N,) int16 rows (0 = top) and ``times`` (N,)
    float32 seconds after the sweep's first firing, or both None with ``reason`` saying why."""

    rings: np.ndarray | None
    times: np.ndarray | None
    turns: int  # laser turns found in the point order (0 when the order is not laser by laser)
    reason: str  # "" when recovered
    elevations_deg: np.ndarray | None = None  # (rows,) measured median elevation per row, top first

    @property
    def ok(self) -> bool:
        return self.rings is not None

    def describe(self) -> str:
        """One line for ``info``: "from point order (64)" or why not."""
        return f"from point order ({self.turns})" if self.ok else f"none ({self.reason})"


def _fail(reason: str, turns: int = 0) -> RingRecovery:
    return RingRecovery(None, None, turns, reason)


def rings_from_order(xyz: np.ndarray, n_lasers: int, period_s: float, *, jitter_deg: float = 10.0,
                     jump_deg: float = 0.15, far_m: float = 5.0, reference_deg: np.ndarray | None = None,
                     spin: str = "clockwise", min_share: float = 0.5) -> RingRecovery:
    """Rings and per-point times of the (N, 3) finite points ``xyz`` from their order (see the module).

    ``n_lasers`` is the sensor's laser count, ``min_share`` the fewest turns accepted as a share of it,
    ``jitter_deg`` the largest backwards azimuth step taken as jitter, ``jump_deg`` the elevation change
    between consecutive points that marks a possible ring boundary, ``far_m`` the horizontal range beyond
    which points measure a ring's elevation, ``reference_deg`` the sensor's nominal elevations (top
    first; used to place rows when fewer rings than lasers were found), ``spin`` the direction the head
    turns seen from above ("clockwise" or "counterclockwise"), which sets the times."""
    xyz = np.asarray(xyz)
    n = len(xyz)
    if n < 16 * n_lasers:
        return _fail(f"{n} points are too few for {n_lasers} lasers")
    x, y, z = (np.ascontiguousarray(xyz[:, k], dtype=np.float32) for k in range(3))
    az = np.arctan2(y, x)
    d = np.diff(az)
    sample = d[:: max(1, len(d) // 4000)]
    flipped = bool(np.median((sample + np.pi) % TWO_PI - np.pi) < 0)
    if flipped:  # the azimuth falls along the order: count the turns the other way
        az, d = -az, -d
        sample = -sample
    # a laser-ordered scan takes small forward steps (0.1-0.5 deg); a shuffled one jumps anywhere
    if np.median(np.abs((sample + np.pi) % TWO_PI - np.pi)) > np.radians(2.0):
        return _fail("points are not in azimuth order (shuffled, thinned or stored column by column)")
    # unwrapped azimuth u = az + 2 pi w: w counts the turns, a step back of less than the jitter is not
    # one, a larger one is a jump forward over an empty sector
    jit = np.float32(np.radians(jitter_deg))
    dw = (d < -jit).astype(np.int32) - (d >= np.float32(TWO_PI) - jit)
    w = np.empty(n, dtype=np.int32)
    w[0] = 0
    np.cumsum(dw, out=w[1:])
    turns_total = float(w[-1]) + float(az[-1] - az[0]) / TWO_PI
    if turns_total > n_lasers + 1.5:
        return _fail(f"the azimuth turns {turns_total:.0f} times along the points, more than the "
                     f"{n_lasers} lasers (several sweeps merged, or another sensor)", round(turns_total))
    if turns_total < min_share * n_lasers - 1.0:
        return _fail(f"the azimuth turns {turns_total:.0f} times along the points, too few for the "
                     f"{n_lasers} lasers", round(turns_total))
    # the cut: where consecutive points' elevations step, all the same way (rings are stored in
    # elevation order); an object's edge steps up and back down, so signed counts cancel there
    hd = np.hypot(x, y)
    tan_el = z / np.maximum(hd, 1e-3)
    de = np.diff(tan_el)
    jump = np.flatnonzero(np.abs(de) > np.tan(np.radians(jump_deg))) + 1
    if len(jump) < n_lasers // 2:
        return _fail("no ring boundaries in the elevations along the points")
    bins = 720
    b = ((az[jump] + np.float32(np.pi)) * np.float32(bins / TWO_PI)).astype(np.int64) % bins
    signed = np.bincount(b, weights=np.sign(de[jump - 1]), minlength=bins)
    window = np.abs(signed[np.arange(bins) - 1] + signed + signed[(np.arange(bins) + 1) % bins])
    best: tuple[float, np.ndarray, int, float] | None = None
    for peak in np.argsort(-window, kind="stable")[:3]:
        # just before the boundary bins, as an azimuth in [-pi, pi)
        cut = (int(peak) - 1.0) * TWO_PI / bins - np.pi
        ring = _rings_at_cut(az, w, cut)
        turns = int(ring[-1]) + 1
        if not (min_share * n_lasers <= turns <= n_lasers):
            continue
        rs, ts = ring[::4], tan_el[::4]  # a quarter of the points tell the spreads apart
        cnt = np.bincount(rs, minlength=turns).astype(np.float64)
        mean = np.bincount(rs, weights=ts, minlength=turns) / np.maximum(cnt, 1)
        spread = float(np.mean(np.abs(ts - mean[rs])))
        if best is None or spread < best[0]:
            best = (spread, ring, turns, cut)
    if best is None:
        ring = _rings_at_cut(az, w, (int(np.argmax(window)) - 1.0) * TWO_PI / bins - np.pi)
        return _fail(f"the point order gives {int(ring[-1]) + 1} laser turns, not the sensor's {n_lasers}",
                     int(ring[-1]) + 1)
    _, ring, turns, cut = best
    counts = np.bincount(ring, minlength=turns)
    if (counts < 8).any():
        return _fail(f"the point order gives {turns} turns but {int((counts < 8).sum())} of them hold "
                     f"fewer than 8 points", turns)
    # rows: rings ordered by their measured elevation, top first
    far = hd > far_m
    order = np.argsort(ring, kind="stable")
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    med = np.empty(turns)
    for r in range(turns):  # one median per ring, over every other point of it
        idx = order[starts[r]:starts[r] + counts[r]:2 if counts[r] >= 16 else 1]
        e = tan_el[idx][far[idx]]
        med[r] = np.median(e) if len(e) >= 3 else np.median(tan_el[idx])
    med = np.degrees(np.arctan(med))
    rank = np.argsort(-med, kind="stable")  # rank[k] = the ring at row k (of the rings found)
    rows_found = np.arange(turns)
    if turns < n_lasers and reference_deg is not None and len(reference_deg) == n_lasers:
        rows_found = _align_to_table(med[rank], np.asarray(reference_deg, dtype=np.float64))
    row_of_ring = np.empty(turns, dtype=np.int64)
    row_of_ring[rank] = rows_found
    rows = row_of_ring[ring].astype(np.int16)
    elevations = np.full(n_lasers, np.nan)
    elevations[rows_found] = med[rank]

    # the turn from the cut to each point, in the (possibly flipped) order of the points; against the
    # order when the head spins the other way
    share = ((az - np.float32(cut)) % np.float32(TWO_PI)) * np.float32(1.0 / TWO_PI)
    along_order_ccw = not flipped  # the azimuth grows along the points: they run counter-clockwise
    if (spin == "clockwise") == along_order_ccw:
        share = (np.float32(1.0) - share) % np.float32(1.0)
    times = (share * np.float32(period_s)).astype(np.float32)
    return RingRecovery(rows, times, turns, "", elevations)


def _rings_at_cut(az: np.ndarray, w: np.ndarray, cut: float) -> np.ndarray:
    """Ring of each point: the turns of the unwrapped azimuth ``az + 2 pi w`` past ``cut``, from 0; a
    few jittered points before the first cut or after the last one join their neighbour ring."""
    ring = w + (az < np.float32(cut)) * np.int32(-1)
    ring -= ring[0]
    if ring[-1] > 0 and np.count_nonzero(ring == 0) < 8:
        ring = np.maximum(ring - 1, 0)
    if ring[-1] > 0 and np.count_nonzero(ring == ring[-1]) < 8:
        ring = np.minimum(ring, ring[-1] - 1)
    return ring


def _align_to_table(measured: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Rows of the sensor's ``table`` (top first) for the ``measured`` ring elevations (top first,
    fewer than the table's): the lasers that returned nothing are taken to be the lowest ones (a camera
    crop) or the highest ones (open sky), whichever fits the measured elevations better. A real unit's
    lasers lie up to a degree off a nominal table, so only these two placements are compared."""
    m, k = len(measured), len(table)
    low = float(np.nanmean(np.abs(measured - table[:m])))
    high = float(np.nanmean(np.abs(measured - table[k - m:])))
    return np.arange(m) + (0 if low <= high else k - m)


class ScanOrganiser:
    """The reader side of the above, one per dataset: gives a scan without rings its rings and, where
    the data set's scans are not motion-compensated, its per-point times; remembers what it found for
    ``info`` and the run's ``metrics.json``.

    ``sensor`` is the configured sensor (the defaults of ``configs/sensor.yaml`` when None);
    ``compensated`` what the reader knows of its data set's scans (``sensor.motion_compensated``
    overrides it); ``dataset`` names the data set in the deskew note."""

    def __init__(self, sensor: SensorConfig | None, compensated: bool, dataset: str):
        if sensor is None:
            from slam_movable.config import default_config

            sensor = default_config().sensor
        self.sensor = sensor
        self.options = sensor.rings_from_order
        user = sensor.motion_compensated
        self.compensated = compensated if user is None else bool(user)
        self.deskew_note = (f"{'no' if self.compensated else 'yes'} ("
                            + (f"{dataset} scans are {'' if compensated else 'not '}motion-compensated"
                               if user is None else
                               f"sensor.motion_compensated: {str(user).lower()}") + ")")
        self.first: RingRecovery | None = None  # what the first scan organised gave
        self.recovered = 0
        self.refused = 0

    def organise(self, xyz: np.ndarray, rings: np.ndarray | None, times: np.ndarray | None
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Rings and times for the finite (N, 3) points ``xyz`` of one scan: those it has, else those
        its point order gives (times only where its scans are not compensated); None where neither."""
        if self.compensated:
            times = None  # never deskew a compensated scan a second time
        if rings is not None or not self.options.enabled:
            return rings, times
        got = self.recover(xyz)
        if self.first is None:
            self.first = got
        if not got.ok:
            self.refused += 1
            return None, times
        self.recovered += 1
        return got.rings, (times if times is not None or self.compensated else got.times)

    def recover(self, xyz: np.ndarray) -> RingRecovery:
        """:func:`rings_from_order` of the finite (N, 3) points ``xyz`` with the sensor's settings."""
        o, s = self.options, self.sensor
        return rings_from_order(xyz, s.n_lasers, s.period_s, jitter_deg=o.jitter_deg, jump_deg=o.jump_deg,
                                far_m=o.far_m, min_share=o.min_share, reference_deg=s.elevations_deg,
                                spin=o.spin)

    def summary(self) -> dict[str, object]:
        """For a run's ``metrics.json``: how the scans read so far got their rings, and the deskew."""
        return {"rings_from_order": self.recovered, "rings_refused": self.refused,
                "refused_reason": None if self.first is None or self.first.ok else self.first.reason,
                "deskew": self.deskew_note}


def describe_first(organiser: ScanOrganiser, read: Callable[[], Frame]) -> dict[str, str]:
    """``info``'s "rings" and "deskew" lines from the first scan, which ``read()`` reads through
    ``organiser`` (whose counts it leaves as they were); a scan that cannot be read leaves the rings
    line out."""
    from slam_movable.errors import DataError

    out = {"deskew": organiser.deskew_note}
    saved = (organiser.first, organiser.recovered, organiser.refused)
    organiser.first = None
    try:
        frame = read()
    except DataError:
        return out
    finally:
        got = organiser.first
        organiser.first, organiser.recovered, organiser.refused = saved
    if got is not None:
        out["rings"] = got.describe() + " (first scan)"
    elif not organiser.options.enabled:
        out["rings"] = "none (sensor.rings_from_order.enabled: false)"
    else:
        out["rings"] = "from the data" if frame.rings is not None else "none"
    return out


def scan_layout(dataset: object) -> dict[str, object] | None:
    """What a run's ``metrics.json`` says of how its scans got rings and whether they were deskewed:
    the summary of the dataset's organiser (a reader of stored rings, such as a bag's, has none)."""
    org = getattr(dataset, "organiser", None)
    if org is None and hasattr(dataset, "dataset"):  # FirstFrames and other wrappers
        org = getattr(dataset.dataset, "organiser", None)
    return org.summary() if isinstance(org, ScanOrganiser) else None
