"""Localization metrics with the definitions of ARCHITECTURE.md (they make our numbers comparable).

* MAE: mean over all frames of the Euclidean distance (m) between estimated and ground-truth (DGPS)
  positions, frames matched by index (both trajectories hold one pose per frame). No alignment: the
  map is georeferenced, as in the paper. This equals ``evo_ape tum GT EST`` (translation part, no
  ``--align``) mean when stamps coincide.
* 1st_r: index of the first frame whose pose came from an accepted map match (initial pose).
* #_r: number of frames with an accepted map match.
* x/y and z apart: ``mae_online_xy`` (mean horizontal distance, m), ``mae_online_z`` (mean |z| error, m)
  and ``z_error_max_online`` (largest |z| error, m), also from the initial pose on (``..._after_first_reloc``)
  and at the accepted frames (``accepted_error_xy_max_m``, ``accepted_error_z_max_m``). They say where an
  error lies; they never excuse one: MAE, ``accepted_error_max_m`` and ``accepted_over_1m`` stay 3D.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from slam_movable.types import Trajectory


@dataclass(frozen=True)
class ApeStats:
    """Absolute position error statistics (m), like evo's APE result."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    def to_dict(self) -> dict:
        return asdict(self)


def position_errors(est: Trajectory, gt: Trajectory) -> np.ndarray:
    """(N,) Euclidean position error (m) per frame; rows of ``est`` and ``gt`` correspond."""
    if len(est) != len(gt):
        raise ValueError(f"estimate has {len(est)} poses, ground truth {len(gt)}")
    return np.linalg.norm(est.positions - gt.positions, axis=1)


def axis_errors(est: Trajectory, gt: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """(N,) horizontal (x/y) and (N,) vertical (|z|) position errors (m) per frame; both NaN where the
    3D error is (a frame without a pose), so that both cover the frames of the MAE. ``hypot(xy, z)``
    is :func:`position_errors`."""
    if len(est) != len(gt):
        raise ValueError(f"estimate has {len(est)} poses, ground truth {len(gt)}")
    d = est.positions - gt.positions
    d[~np.all(np.isfinite(d), axis=1)] = np.nan
    return np.linalg.norm(d[:, :2], axis=1), np.abs(d[:, 2])


def _mean(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return float(e.mean()) if len(e) else None


def _max(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return float(e.max()) if len(e) else None


def split_errors(est: Trajectory, gt: Trajectory, start: int = 0, suffix: str = "") -> dict:
    """``mae_online_xy``, ``mae_online_z``, ``z_error_max_online`` (m) over the frames from ``start`` on
    (frames without a pose left out, as in the MAE; None where none has one), each key + ``suffix``."""
    xy, z = (e[start:] for e in axis_errors(est, gt))
    return {f"mae_online_xy{suffix}": _mean(xy), f"mae_online_z{suffix}": _mean(z),
            f"z_error_max_online{suffix}": _max(z)}


def ape(est: Trajectory, gt: Trajectory) -> ApeStats:
    e = position_errors(est, gt)
    e = e[np.isfinite(e)]
    if len(e) == 0:
        nan = float("nan")
        return ApeStats(nan, nan, nan, nan, nan, nan, 0)
    return ApeStats(float(np.sqrt(np.mean(e ** 2))), float(e.mean()), float(np.median(e)), float(e.std()),
                    float(e.min()), float(e.max()), len(e))


def localization_metrics(online: Trajectory, final: Trajectory, gt: Trajectory | None,
                         accepted: np.ndarray, overlap: np.ndarray | None = None) -> dict:
    """``first_reloc`` (frame index or None), ``n_reloc``, ``mae_online``/``mae_final`` (m, None without
    ground truth), APE stats, the x/y and z errors apart (:func:`split_errors`, whole run and from the
    initial pose on; at the accepted frames ``accepted_error_xy_max_m`` / ``accepted_error_z_max_m``),
    and ``n_overlap`` / ``reloc_ratio_overlap`` when ``overlap`` (per-frame bool: the frame lies over
    the map) is given."""
    accepted = np.asarray(accepted, dtype=bool)
    hits = np.flatnonzero(accepted)
    out: dict = {"frames": len(online), "first_reloc": int(hits[0]) if len(hits) else None,
                 "n_reloc": len(hits)}
    if gt is not None and len(gt) == len(online):
        a_on, a_fin = ape(online, gt), ape(final, gt)
        out.update(mae_online=a_on.mean, mae_final=a_fin.mean, ape_online=a_on.to_dict(),
                   ape_final=a_fin.to_dict())
        out.update(split_errors(online, gt))
        if len(hits):
            after = slice(int(hits[0]), None)
            out["mae_online_after_first_reloc"] = float(np.nanmean(position_errors(online, gt)[after]))
            out.update(split_errors(online, gt, int(hits[0]), "_after_first_reloc"))
            # Where the accepted poses are off, for reading only. Whether an accepted pose is wrong is
            # decided on its 3D error: ``accepted_error_max_m`` / ``accepted_over_1m`` (eval.run_folder.
            # accepted_errors, the norm of the x, y, z difference) count a pose right in x/y and 1.5 m off
            # in z as wrong; a large z sigma does not excuse a wrong z.
            if len(accepted) == len(online):
                xy, z = axis_errors(online, gt)
                out["accepted_error_xy_max_m"] = _max(xy[accepted])
                out["accepted_error_z_max_m"] = _max(z[accepted])
    else:
        out.update(mae_online=None, mae_final=None)
    if overlap is not None:
        overlap = np.asarray(overlap, dtype=bool)
        out["n_overlap"] = int(overlap.sum())
        out["reloc_ratio_overlap"] = float((accepted & overlap).sum() / max(int(overlap.sum()), 1))
    return out
