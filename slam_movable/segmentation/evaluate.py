"""Held-out evaluation of the learned filter on one sequence: per-view pixel IoU, fused 3D IoU,
precision, recall and latency (the figures ``slam-movable eval-seg`` prints).

* ``fv_iou`` / ``bev_iou``: movable IoU of each net alone, on its own image (threshold 0.5 on
  p(movable); targets = the ground-truth mask projected into the view; empty pixels ignored).
* ``fused_iou``, ``precision``, ``recall``: over the 3D points, the filter's removed mask against the
  ground-truth movable mask (labels, else boxes), summed over all evaluated frames.
* ``fv_static_fp`` / ``bev_static_fp``: share of the static (scored) 3D points a view sees that it
  calls movable (p >= 0.5): the false alarms each net would feed the fusion.
* ``ms_per_frame``: mean wall time of the whole filter (projections, both nets, fusion) per frame;
  the first frame (warm-up) is excluded when there are more than one.

Points flagged in ``Frame.ignore`` (unlabelled: KITTI DontCare / Misc boxes, and everything outside
the camera image that box labels cover) count in no figure: not in the 3D counts, not in the static
false alarms, and a pixel / cell that holds only such points is left out of the view IoU.
``labelled_points`` / ``labelled_share`` say how many of the points were scored.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from tqdm import tqdm

from slam_movable.errors import ConfigError
from slam_movable.segmentation.filter import MovableFilter
from slam_movable.segmentation.masks import ground_truth, scored, view_target
from slam_movable.segmentation.train import iou_counts, iou_of
from slam_movable.types import Frame


def point_counts(removed: np.ndarray, gt: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(true positives, false positives, false negatives) of a removed mask against the ground-truth
    movable mask ``gt``, over the scored points ``keep`` (int64 (3,))."""
    rem, gt_k = removed[keep], gt[keep]
    return np.array([(rem & gt_k).sum(), (rem & ~gt_k).sum(), (~rem & gt_k).sum()], dtype=np.int64)


def evaluate_frames(filt: MovableFilter, frames: Iterable[Frame], total: int | None = None,
                    progress: bool = True) -> dict[str, Any]:
    """Run the learned filter over ``frames`` and compare with their ground truth."""
    if filt.mode != "learned":
        raise ValueError("evaluate_frames needs a learned filter")
    pred = filt.predictor
    fv_c = np.zeros(3, dtype=np.int64)
    bev_c = np.zeros(3, dtype=np.int64)
    pt_c = np.zeros(3, dtype=np.int64)
    fp_c = np.zeros(4, dtype=np.int64)  # fv: static seen, called movable; bev: the same
    times: list[float] = []
    stages: dict[str, list[float]] = {}
    n_points = 0
    n_labelled = 0
    n_geometry = 0
    for frame in tqdm(frames, total=total, desc="eval-seg", disable=not progress):
        gt = ground_truth(frame)
        keep = scored(frame)
        res = filt(frame)
        n_geometry += int(res.geometry)
        times.append(res.timings_ms["total"])
        for k, v in res.timings_ms.items():
            stages.setdefault(k, []).append(v)
        # Per-view IoU on the images (the maps the filter computed are recomputed cheaply here).
        fvp = pred.fv_grid.project(frame)
        bevp = pred.bev_grid.project(frame)
        fv_map = np.full(fvp.image.shape[1:], 0.0, dtype=np.float32).reshape(-1)
        bev_map = np.full(bevp.image.shape[1:], 0.0, dtype=np.float32).reshape(-1)
        ok_f = fvp.index >= 0
        ok_b = bevp.index >= 0
        if res.p_fv is None or res.p_bev is None:
            raise ConfigError("segmentation evaluation: the filter gave no per-view probabilities "
                              f"(mode '{res.mode}'; the learned mode gives them)")
        p_fv, p_bev = res.p_fv, res.p_bev
        fv_map[fvp.index[ok_f]] = p_fv[ok_f]
        bev_map[bevp.index[ok_b]] = p_bev[ok_b]
        fv_c += iou_counts(fv_map.reshape(fvp.image.shape[1:]), view_target(fvp, gt, keep))
        bev_c += iou_counts(bev_map.reshape(bevp.image.shape[1:]), view_target(bevp, gt, keep))
        static = keep & ~gt
        for j, p in enumerate((p_fv, p_bev)):
            seen = static & np.isfinite(p)
            fp_c[2 * j] += int(seen.sum())
            fp_c[2 * j + 1] += int((p[seen] >= 0.5).sum())
        pt_c += point_counts(res.removed, gt, keep)
        n_points += len(frame)
        n_labelled += int(keep.sum())
    tp, fp, fn = (int(c) for c in pt_c)
    timed = times[1:] if len(times) > 1 else times
    return {
        "frames": len(times),
        "points": n_points,
        "labelled_points": n_labelled,  # the scored points (Frame.ignore left out)
        "labelled_share": n_labelled / n_points if n_points else float("nan"),
        "fv_iou": iou_of(fv_c),
        "bev_iou": iou_of(bev_c),
        "fused_iou": iou_of(pt_c),
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / (tp + fn) if tp + fn else float("nan"),
        "fv_static_fp": fp_c[1] / fp_c[0] if fp_c[0] else float("nan"),
        "bev_static_fp": fp_c[3] / fp_c[2] if fp_c[2] else float("nan"),
        "ms_per_frame": float(np.mean(timed)) if timed else float("nan"),
        "ms_stages": {k: float(np.mean(v[1:] if len(v) > 1 else v)) for k, v in stages.items()},
        "movable_points": tp + fn,
        "geometry_frames": n_geometry,  # frames the geometry-only pair filtered (no reflectivity, or outside
        # the first pair's reflectivity domain)
    }
