"""MovableFilter: remove the points of movable objects from a sweep before features are extracted.

Modes
-----
``learned`` (default)
    The paper's filter (Sec. III-A "Filtering Movable Objects"): the front-view and bird's-eye-view
    nets each predict p(movable) per pixel / cell; both are read back onto the 3D points through the
    index every point keeps, giving the per-point score ``w_bev * p_bev + w_fv * p_fv`` (weights 0.2 /
    0.1 from ``cfg.paper.fusion``); points whose score reaches ``candidate_score`` (ours) are grouped by
    Euclidean clustering (``cluster_tolerance_m``); a cluster is accepted when it holds at least
    ``cluster_min_points`` (50) points and its mean score reaches ``cluster_threshold`` (0.13);
    finally every point within ``removal_radius_m`` (10 cm) of an accepted point is removed.
    A point seen by only one view (outside the BEV grid, or outside the paper-mode camera FoV) gets
    that view's probability times the sum of both weights, so the threshold keeps its meaning.
    A scan without reflectivity (:func:`lacks_reflectivity`: a reader that found no intensity field
    sets 0) goes to a second pair of nets trained with the reflectivity channels off (``geometry_*``
    in ``configs/segmentation.yaml``), fused with that pair's own ``geometry_candidate_score``. So
    does a scan whose reflectivity lies outside the first pair's domain (:func:`reflectivity_median`
    outside ``reflectivity_domain``: another sensor's intensity scale, or real KITTI's against the
    simulator's); docs/segmentation.md, "The reflectivity domain".
``oracle``
    Ground truth: the frame's per-point labels, else its 3D boxes of movable classes. An upper bound
    for experiments, labelled as such -- never a silent substitute for ``learned``.
``none``
    Keeps every point.

Points with non-finite coordinates are never removed (and never projected).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from slam_movable.errors import ConfigError, DataError
from slam_movable.stages import FILTER_MODES
from slam_movable.types import Frame, finite_rows, unique_inverse

#: the scans int8 inference is calibrated on, cast when called (slam_movable.segmentation.quantize)
Calibration = Callable[[], Sequence[Frame]]

if TYPE_CHECKING:
    from slam_movable.config import Config

log = logging.getLogger("slam_movable.segmentation")

MODES = FILTER_MODES
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


@dataclass
class FilterResult:
    """What the filter did to one frame.

    ``static`` holds the kept points (all per-point arrays follow), ``removed`` is a bool mask over the
    input points, ``timings_ms`` the time of each stage in milliseconds. In learned mode ``p_fv`` /
    ``p_bev`` hold each view's p(movable) per input point (NaN where the view does not see the point)
    and ``score`` the fused per-point score that clusters are judged by.
    """

    static: Frame
    removed: np.ndarray
    mode: str
    timings_ms: dict[str, float] = field(default_factory=dict)
    p_fv: np.ndarray | None = None
    p_bev: np.ndarray | None = None
    score: np.ndarray | None = None
    #: the scan went to the geometry-only pair of nets (it had no reflectivity, or reflectivity outside
    #: the first pair's domain)
    geometry: bool = False


def reflectivity_returns(frame: Frame) -> tuple[np.ndarray, int]:
    """(which of the frame's returns are finite and have reflectivity, > 0, as a mask; the number of
    finite returns): what :func:`lacks_reflectivity` and :func:`reflectivity_median` read, found once."""
    pts = frame.points
    ok = finite_rows(pts[:, :3])
    n = int(np.count_nonzero(ok))
    with np.errstate(invalid="ignore"):
        ok &= pts[:, 3] > 0  # NaN > 0 is False: read as none
    return ok, n


def lacks_reflectivity(frame: Frame, share: float,
                       returns: tuple[np.ndarray, int] | None = None) -> bool:
    """True when at least ``share`` of the frame's finite returns have no reflectivity (<= 0, or NaN):
    what a reader gives a cloud without an intensity field, or a sensor that reports none. False for an
    empty frame. ``returns``: the frame's :func:`reflectivity_returns`, when already found."""
    has, n = reflectivity_returns(frame) if returns is None else returns
    return bool(n > 0 and n - int(np.count_nonzero(has)) >= share * n)


def reflectivity_median(frame: Frame, stride: int = 4,
                        returns: tuple[np.ndarray, int] | None = None) -> float:
    """Median reflectivity of the frame's finite returns that have one (> 0), over every ``stride``-th
    return (within 0.0015 of the full median on the benchmark's scans); NaN when none has one.
    ``returns``: as for :func:`lacks_reflectivity`."""
    has, _ = reflectivity_returns(frame) if returns is None else returns
    values = frame.points[::stride, 3][has[::stride]]
    return float(np.median(values)) if len(values) else float("nan")


def outside_domain(median: float, domain: tuple[float, float] | None) -> bool:
    """True when the scan's reflectivity ``median`` (:func:`reflectivity_median`) lies outside the
    first pair's ``domain`` (lo, hi); False without a domain or a median."""
    if domain is None or not np.isfinite(median):
        return False
    return not domain[0] <= median <= domain[1]


def fuse_scores(p_fv: np.ndarray, p_bev: np.ndarray, w_fv: float, w_bev: float) -> np.ndarray:
    """Per-point weighted score ``w_bev * p_bev + w_fv * p_fv``; NaN = view does not see the point,
    then the other view's probability is scaled by ``w_fv + w_bev`` (0 when neither sees it)."""
    p_fv = np.asarray(p_fv, dtype=np.float32)
    p_bev = np.asarray(p_bev, dtype=np.float32)
    score = np.multiply(p_fv, np.float32(w_fv))
    score += np.multiply(p_bev, np.float32(w_bev))
    miss = np.flatnonzero(~np.isfinite(score))  # seen by at most one view: few points
    if len(miss):
        total = np.float32(w_fv + w_bev)
        fv, bev = p_fv[miss], p_bev[miss]
        score[miss] = np.where(np.isfinite(fv), total * fv, np.where(np.isfinite(bev), total * bev, 0.0))
    return score


def euclidean_clusters(xyz: np.ndarray, tolerance: float) -> np.ndarray:
    """Cluster id per point (N,) by Euclidean connectivity at ``tolerance`` metres.

    Points are first binned into voxels of ``tolerance / 2``; voxels whose centres lie within
    ``tolerance`` of each other are connected (scipy cKDTree + connected components). This matches
    point-wise Euclidean clustering up to the voxel quantisation and stays fast on dense objects.
    """
    n = len(xyz)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    voxel = tolerance / 2.0
    keys = []
    for k in range(3):  # column-wise: reducing an (N, 3) array along axis 0 is several times slower
        q = np.floor(np.ascontiguousarray(xyz[:, k], dtype=np.float64) / voxel).astype(np.int64)
        keys.append(q - q.min())
    span = [int(q.max()) + 1 for q in keys]
    flat = (keys[0] * span[1] + keys[1]) * span[2] + keys[2]
    uflat, inverse, _ = unique_inverse(flat)
    uniq = np.stack([uflat // (span[1] * span[2]), (uflat // span[2]) % span[1], uflat % span[2]], axis=1)
    centres = (uniq + 0.5) * voxel
    tree = cKDTree(centres, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(tolerance * 1.0001, output_type="ndarray")
    m = len(uniq)
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, comp = connected_components(graph, directed=False)
    return comp[inverse].astype(np.int64)


def select_movable(xyz: np.ndarray, score: np.ndarray, candidate: np.ndarray, *, tolerance: float,
                   min_points: int, threshold: float, radius: float) -> np.ndarray:
    """The paper's cluster validation and 10 cm removal (all points in metres, sensor frame).

    ``candidate`` marks the points either view predicts movable; they are clustered, clusters with at
    least ``min_points`` points whose mean ``score`` reaches ``threshold`` are accepted, and every point
    of ``xyz`` within ``radius`` of an accepted point is returned as removed (bool (N,)).
    """
    removed = np.zeros(len(xyz), dtype=bool)
    cand_idx = np.flatnonzero(candidate)
    if len(cand_idx) < min_points:
        return removed
    labels = euclidean_clusters(xyz[cand_idx], tolerance)
    counts = np.bincount(labels)
    means = np.bincount(labels, weights=score[cand_idx]) / np.maximum(counts, 1)
    good = (counts >= min_points) & (means >= threshold)
    if not good.any():
        return removed
    accepted = np.zeros(len(xyz), dtype=bool)
    accepted[cand_idx[good[labels]]] = True
    return within_radius(xyz, accepted, radius)


class _GridBuffers(threading.local):
    """Three float32 work grids per thread, kept between frames and grown only when a frame needs more
    cells. :func:`within_radius` fills a grid over the seeds' bounding box (about 0.7 M cells on a full
    parking lot); fresh arrays of that size each frame cost more in page faults than the work in them."""

    def __init__(self) -> None:
        self.data = np.empty((3, 0), dtype=np.float32)

    def get(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.data.shape[1] < n:
            self.data = np.empty((3, n), dtype=np.float32)
        return self.data[0, :n], self.data[1, :n], self.data[2, :n]


_GRIDS = _GridBuffers()


def _spread3(grid: np.ndarray, tmp: np.ndarray, op: np.ufunc) -> None:
    """3 x 3 neighbourhood reduction of a 2D grid with ``op`` (np.minimum: min filter, np.maximum: max
    filter), in place, from shifted slices; ``tmp`` is a work grid of the same shape."""
    np.copyto(tmp, grid)
    op(grid[1:], tmp[:-1], out=grid[1:])
    op(grid[:-1], tmp[1:], out=grid[:-1])
    np.copyto(tmp, grid)
    op(grid[:, 1:], tmp[:, :-1], out=grid[:, 1:])
    op(grid[:, :-1], tmp[:, 1:], out=grid[:, :-1])


def _z_bounds(shape: tuple[int, int], flat: np.ndarray, z: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Per xy cell (flat index), the z interval that the points in it and its 8 neighbours span, as two
    flat arrays (+inf / -inf where none): a point farther in z than the radius from that interval
    cannot be within the radius of any of them. The arrays are this thread's work grids, valid until
    the next call."""
    zmin, zmax, tmp = _GRIDS.get(shape[0] * shape[1])
    zmin.fill(np.inf)
    zmax.fill(-np.inf)
    np.minimum.at(zmin, flat, z)
    np.maximum.at(zmax, flat, z)
    _spread3(zmin.reshape(shape), tmp.reshape(shape), np.minimum)
    _spread3(zmax.reshape(shape), tmp.reshape(shape), np.maximum)
    return zmin, zmax


def within_radius(xyz: np.ndarray, seeds: np.ndarray, radius: float,
                  cell_factor: float = 1.5, max_cells: int = 1 << 21) -> np.ndarray:
    """bool (N,): the ``seeds`` points and every point of ``xyz`` within ``radius`` (exact Euclidean
    distance) of one of them.

    Points and seeds are binned into square xy cells of ``cell_factor * radius`` (> radius; 1.5 was
    the fastest on crowded scans) over the seeds' bounding box, larger cells when that box would need
    more than ``max_cells`` of them. A point can be within ``radius`` of a seed only when their cells
    touch (3 x 3) and its height lies within ``radius`` of the heights the seeds span there, so the
    exact KD-tree test runs on those few points, against only the seeds that pass the same test
    towards them. Any cell larger than ``radius`` gives the same result. (Column arrays throughout:
    numpy reduces an (N, 3) array along axis 0 several times slower.)
    """
    out = np.asarray(seeds, dtype=bool).copy()
    if not out.any() or radius <= 0:
        return out
    cols = [np.ascontiguousarray(xyz[:, k]) for k in range(3)]
    lo, hi = [], []
    inside = np.ones(len(out), dtype=bool)
    for c in cols:
        sc = c[out]
        lo.append(float(sc.min()) - radius)
        hi.append(float(sc.max()) + radius)
        inside &= (c >= lo[-1]) & (c <= hi[-1])
    seed_idx = np.flatnonzero(out)
    other_idx = np.flatnonzero(inside & ~out)
    if len(other_idx) == 0:
        return out
    cell = max(radius * cell_factor, float(np.sqrt((hi[0] - lo[0]) * (hi[1] - lo[1]) / max_cells)))
    inv_cell = 1.0 / cell  # > radius: rounding never puts two such points 2 cells apart

    def cells(idx: np.ndarray) -> np.ndarray:
        cx = ((cols[0][idx] - lo[0]) * inv_cell).astype(np.int64)  # >= 0, so truncation = floor
        cy = ((cols[1][idx] - lo[1]) * inv_cell).astype(np.int64)
        return cx * shape[1] + cy

    shape = (int((hi[0] - lo[0]) * inv_cell) + 1, int((hi[1] - lo[1]) * inv_cell) + 1)
    s_flat, o_flat = cells(seed_idx), cells(other_idx)
    s_z, o_z = cols[2][seed_idx], cols[2][other_idx]
    s_min, s_max = _z_bounds(shape, s_flat, s_z)
    # empty neighbourhood: inf > z > -inf fails
    near_mask = (o_z >= s_min.take(o_flat) - radius) & (o_z <= s_max.take(o_flat) + radius)
    if not near_mask.any():
        return out
    near = other_idx[near_mask]
    n_min, n_max = _z_bounds(shape, o_flat[near_mask], o_z[near_mask])
    useful = seed_idx[(s_z >= n_min.take(s_flat) - radius) & (s_z <= n_max.take(s_flat) + radius)]
    tree = cKDTree(xyz[useful], balanced_tree=False, compact_nodes=False)
    dist, _ = tree.query(xyz[near], k=1, distance_upper_bound=radius)
    out[near[np.isfinite(dist)]] = True
    return out


def keep_points(frame: Frame, keep: np.ndarray) -> Frame:
    """``frame.select`` by the sorted indices ``keep``: the same frame, gathered with ``take`` (a
    boolean mask over an (N, 4) array costs numpy several times more)."""
    def take(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.asarray(a).take(keep, axis=0)

    return replace(frame, points=frame.points.take(keep, axis=0), times=take(frame.times),
                   rings=take(frame.rings), labels=take(frame.labels), ignore=take(frame.ignore))


class MovableFilter:
    """Remove movable objects from frames. Build with :meth:`from_config`; call on a :class:`Frame`."""

    def __init__(self, cfg: Config, mode: str = "learned", predictor: Any = None):
        if mode not in MODES:
            raise ConfigError(f"movable filter: unknown mode '{mode}' (choose one of {', '.join(MODES)})")
        if mode == "learned" and predictor is None:
            raise ConfigError("movable filter: learned mode needs trained nets (use from_config)")
        self.cfg = cfg
        self.mode = mode
        self.predictor = predictor
        #: the (fv, bev) weight files :meth:`from_config` loaded (a child process loads them again)
        self.weights: tuple[Path, Path] | None = None
        #: the geometry-only pair for scans without reflectivity or outside the first pair's reflectivity
        #: domain (None: such scans go to ``predictor``); loaded on the first such scan
        self.geometry_weights: tuple[Path, Path] | None = None
        #: the scans int8 inference is calibrated on (``segmentation.inference_int8``), cast on demand
        self.calibration: Calibration | None = None
        self._geometry: Any = None
        self._geometry_lock = threading.Lock()
        self._warned_no_geometry = False
        self._told_domain = False

    @classmethod
    def from_config(cls, cfg: Config | None = None, mode: str = "learned",
                    weights_dir: Path | str | None = None, *,
                    weights: tuple[Path | str, Path | str] | None = None,
                    geometry_weights: tuple[Path | str, Path | str] | None = None,
                    calibration: Calibration | None = None) -> MovableFilter:
        """A filter in ``mode``; learned mode loads ``fv.pt`` and ``bev.pt`` (names from
        ``cfg.segmentation``) from ``weights_dir`` (default: ``segmentation.weights_dir``, and where
        that is null the weights shipped in the package), or
        the two files ``weights = (fv_file, bev_file)``. Scans without reflectivity, or outside the
        first pair's ``reflectivity_domain``, go to the geometry-only pair ``geometry_weights``;
        without it, to ``geometry_fv_weights`` / ``geometry_bev_weights`` of ``weights_dir`` when
        ``weights`` is not given and both files exist. A filter with neither sends every scan to the
        first pair. ``calibration``: the scans int8 inference is calibrated on, needed when
        ``segmentation.inference_int8`` names a view (the loops pass the simulator's,
        :func:`slam_movable.sim.training_frames.int8_calibration_frames`)."""
        if cfg is None:
            from slam_movable.config import default_config

            cfg = default_config()
        if mode not in MODES:
            raise ConfigError(f"movable filter: unknown mode '{mode}' (choose one of {', '.join(MODES)})")
        predictor = None
        if mode == "learned":
            if weights_dir is None and cfg.segmentation.weights_dir:
                weights_dir = cfg.segmentation.weights_dir
            wdir = Path(weights_dir) if weights_dir is not None else WEIGHTS_DIR
            fv_path = wdir / cfg.segmentation.fv_weights
            bev_path = wdir / cfg.segmentation.bev_weights
            if weights is not None:
                fv_path, bev_path = (Path(w) for w in weights)
            for path in (fv_path, bev_path):
                if not path.is_file():
                    raise ConfigError(
                        f"{path}: learned movable-filter weights not found; train them with "
                        f"`slam-movable train` (or tools/train_shipped.py), pass weights_dir, or use "
                        f"mode 'oracle' (ground-truth upper bound) / 'none'")
            from slam_movable.segmentation.nets import DualViewPredictor

            seg = cfg.segmentation
            geo: tuple[Path, Path] | None = None
            if geometry_weights is not None:
                geo = (Path(geometry_weights[0]), Path(geometry_weights[1]))
                for path in geo:
                    if not path.is_file():
                        raise ConfigError(f"{path}: geometry-only movable-filter weights not found")
            elif weights is None and seg.geometry_fv_weights and seg.geometry_bev_weights:
                both = (wdir / seg.geometry_fv_weights, wdir / seg.geometry_bev_weights)
                geo = both if all(p.is_file() for p in both) else None
            predictor = DualViewPredictor.load(cfg, fv_path, bev_path, calibration)
            filt = cls(cfg, mode, predictor)
            filt.weights = (fv_path, bev_path)
            filt.geometry_weights = geo
            filt.calibration = calibration
            return filt
        return cls(cfg, mode, predictor)

    def __call__(self, frame: Frame) -> FilterResult:
        t0 = time.perf_counter()
        if self.mode == "none":
            removed = np.zeros(len(frame), dtype=bool)
            return FilterResult(frame, removed, "none", {"total": (time.perf_counter() - t0) * 1e3})
        if self.mode == "oracle":
            gt = frame.movable_mask()
            if gt is None:
                raise DataError(f"{frame.source or 'frame'} #{frame.index}: the oracle movable filter needs "
                                f"per-point labels or 3D boxes, and this frame has neither")
            removed = np.asarray(gt, dtype=bool)
            return FilterResult(frame.select(~removed), removed, "oracle",
                                {"total": (time.perf_counter() - t0) * 1e3})
        return self._learned(frame, t0)

    def _learned(self, frame: Frame, t0: float) -> FilterResult:
        return self.fuse(frame, self.predict(frame), t0)

    def predict(self, frame: Frame) -> Any:
        """Both views' prediction of ``frame`` (the first stage): by the geometry-only pair when the
        filter has one and the scan lacks reflectivity or its reflectivity lies outside the first pair's
        domain (``reflectivity_domain``), else by :attr:`predictor` (a scan without reflectivity and no
        geometry pair: one warning per filter)."""
        if self.geometry_weights is None and self._warned_no_geometry:  # nothing left to decide
            return self.predictor.predict(frame)
        seg = self.cfg.segmentation
        share = seg.no_reflectivity_share
        returns = reflectivity_returns(frame)
        if lacks_reflectivity(frame, share, returns):
            if self.geometry_weights is not None:
                return replace(self.geometry_predictor("a scan with no reflectivity").predict(frame),
                               geometry=True)
            self._warned_no_geometry = True
            log.warning("%s #%d: no reflectivity (>= %.0f %% of the returns at 0), and this movable "
                        "filter has no geometry-only pair: its nets %s read reflectivity and may call "
                        "static points movable (ship a pair: `tools/train_robust.py --stage ship "
                        "--geometry`)",
                        frame.source or "frame", frame.index, 100 * share,
                        " / ".join(str(w) for w in self.weights or ()))
            return self.predictor.predict(frame)
        if self.geometry_weights is not None and seg.reflectivity_domain is not None:
            median = reflectivity_median(frame, returns=returns)
            if outside_domain(median, seg.reflectivity_domain):
                if not self._told_domain:
                    self._told_domain = True
                    log.info("%s #%d: median reflectivity %.3f lies outside %.3f-%.3f, the range the "
                             "first pair of nets holds up in: such scans go to the geometry-only pair",
                             frame.source or "frame", frame.index, median, *seg.reflectivity_domain)
                why = "a scan with reflectivity outside the first pair's domain"
                return replace(self.geometry_predictor(why).predict(frame), geometry=True)
        return self.predictor.predict(frame)

    def geometry_predictor(self, why: str = "asked for") -> Any:
        """The geometry-only pair's predictor (loaded on the first call, which logs ``why``); needs
        ``geometry_weights``."""
        with self._geometry_lock:
            if self._geometry is None:
                from slam_movable.segmentation.nets import DualViewPredictor

                if self.geometry_weights is None:
                    raise ConfigError("movable filter: no geometry-only pair of nets was loaded")
                log.info("%s: the movable filter loads its geometry-only nets %s / %s", why,
                         *self.geometry_weights)
                self._geometry = DualViewPredictor.load(self.cfg, *self.geometry_weights, self.calibration)
            return self._geometry

    def stages(self) -> tuple[Callable[[Frame], Any], Callable[[Frame, Any], FilterResult]] | None:
        """The learned filter as two stages, ``predict(frame) -> prediction`` (both views: projections and
        nets) and ``fuse(frame, prediction) -> FilterResult`` (fusion, clusters, removal), for a loop
        that runs them in two threads one frame apart; ``fuse(frame, predict(frame))`` is ``self(frame)``
        but for the ``total`` timing. None in the other modes (one cheap stage)."""
        if self.mode != "learned":
            return None
        return self.predict, self.fuse

    def fuse(self, frame: Frame, pred: Any, t0: float | None = None) -> FilterResult:
        """The second stage: the views' prediction ``pred`` of ``frame`` fused back to its points,
        clustered, and the movable clusters removed (``t0``: when the frame's filtering began, for the
        ``total`` timing; default: this stage's start)."""
        fus = self.cfg.paper.fusion
        seg = self.cfg.segmentation
        timings = dict(pred.timings_ms)
        t1 = time.perf_counter()
        t0 = t1 if t0 is None else t0
        score = fuse_scores(pred.p_fv, pred.p_bev, fus.fv_weight, fus.bev_weight)
        candidate = score >= (seg.geometry_candidate_score if pred.geometry else seg.candidate_score)
        finite = finite_rows(frame.xyz)
        candidate &= finite
        if finite.all():  # float32 points as they are: every use below gathers rows or columns of them
            xyz = frame.xyz if frame.xyz.dtype == np.float32 else frame.xyz.astype(np.float32)
        else:
            xyz = np.where(finite[:, None], frame.xyz, 0.0).astype(np.float32)
        removed = select_movable(xyz, score, candidate, tolerance=seg.cluster_tolerance_m,
                                 min_points=fus.cluster_min_points, threshold=fus.cluster_threshold,
                                 radius=fus.removal_radius_m)
        removed &= finite
        t2 = time.perf_counter()
        timings["fusion"] = (t2 - t1) * 1e3
        static = keep_points(frame, np.flatnonzero(~removed))
        timings["removal"] = (time.perf_counter() - t2) * 1e3
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FilterResult(static, removed, "learned", timings, pred.p_fv, pred.p_bev, score,
                            pred.geometry)
