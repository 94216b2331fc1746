"""Localization metrics with the definitions of ARCHITECTURE.md (they make our numbers comparable).

* MAE: mean over all frames of the Euclidean distance (m) between estimated and ground-truth (DGPS)
  positions, frames matched by index (both trajectories hold one pose per frame). No alignment: the
  map is georeferenced, as in the paper. This equals ``evo_ape tum GT EST`` (translation part, no
  ``--align``) mean when stamps coincide.
* 1st_r: index of the first frame whose pose came from an accepted map match (initial pose).
* #_r: number of frames with an accepted map match.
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
    ground truth), APE stats, and ``n_overlap`` / ``reloc_ratio_overlap`` when ``overlap`` (per-frame
    bool: the frame lies over the map) is given."""
    accepted = np.asarray(accepted, dtype=bool)
    hits = np.flatnonzero(accepted)
    out: dict = {"frames": len(online), "first_reloc": int(hits[0]) if len(hits) else None,
                 "n_reloc": len(hits)}
    if gt is not None and len(gt) == len(online):
        a_on, a_fin = ape(online, gt), ape(final, gt)
        out.update(mae_online=a_on.mean, mae_final=a_fin.mean, ape_online=a_on.to_dict(),
                   ape_final=a_fin.to_dict())
        if len(hits):
            after = slice(int(hits[0]), None)
            out["mae_online_after_first_reloc"] = float(np.nanmean(position_errors(online, gt)[after]))
    else:
        out.update(mae_online=None, mae_final=None)
    if overlap is not None:
        overlap = np.asarray(overlap, dtype=bool)
        out["n_overlap"] = int(overlap.sum())
        out["reloc_ratio_overlap"] = float((accepted & overlap).sum() / max(int(overlap.sum()), 1))
    return out
