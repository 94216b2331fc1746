"""Class-weighted, multi-resolution cross-entropy (paper Sec. III-A "Training the Networks").

``L = sum_r lambda_r * CE_w(logits_r, target_r)`` with class weights ``(1, omega)`` (static, movable)
and ``lambda_r = cfg.paper.training.loss_lambda`` for every resolution. ``target_r`` is the full-size
target max-pooled to the resolution of head ``r``: a low-resolution pixel is movable when any pixel
under it is, static when it covers only static pixels, ignored (-1) when it covers only empty ones.
Empty pixels / cells (no LiDAR return) are ignored at every resolution: they never map back to a point.

A target may also hold 2 (``SMALL``): a movable pixel of a small object (a pedestrian, a cyclist), whose
loss weighs ``small_weight`` times that of other movable pixels (``segmentation.small_object_weight``,
ours). A low-resolution pixel is 2 when any pixel under it is.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

IGNORE = -1
SMALL = 2


def downsample_target(target: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Target (B, H, W) int64 in {-1, 0, 1, 2} -> (B, h, w) for an output of ``size``; H, W must be
    multiples of h, w (extra rows / columns of a padded output are ignored)."""
    h, w = size
    H, W = target.shape[-2:]
    if (h, w) == (H, W):
        return target
    kh, kw = -(-H // h), -(-W // w)
    t = target.unsqueeze(1).float()
    ph, pw = h * kh - H, w * kw - W
    if ph or pw:
        t = F.pad(t, (0, pw, 0, ph), value=IGNORE)
    movable = F.max_pool2d((t >= 1).float(), (kh, kw))
    if (t == SMALL).any():
        movable = movable + F.max_pool2d((t == SMALL).float(), (kh, kw))
    occupied = F.max_pool2d((t >= 0).float(), (kh, kw))
    out = torch.where(occupied > 0, movable, torch.full_like(movable, IGNORE))
    return out[:, 0].long()


def multires_loss(outputs: list[torch.Tensor], target: torch.Tensor, omega: float,
                  lam: float = 1.0, small_weight: float = 1.0) -> torch.Tensor:
    """Sum over resolutions of the class-weighted cross-entropy (weighted mean over non-ignored
    pixels); pixels marked ``SMALL`` count as movable, weighted ``small_weight * omega``."""
    weight = torch.tensor([1.0, float(omega)], device=target.device)
    total = outputs[0].new_zeros(())
    for logits in outputs:
        t = downsample_target(target, (int(logits.shape[-2]), int(logits.shape[-1])))
        if not (t >= 0).any():
            continue
        small = t == SMALL
        if not small.any():
            total = total + lam * F.cross_entropy(logits, t, weight=weight, ignore_index=IGNORE)
            continue
        t = torch.where(small, torch.ones_like(t), t)
        nll = F.cross_entropy(logits, t, reduction="none", ignore_index=IGNORE)
        w = weight[t.clamp(min=0)] * (t >= 0) * (1.0 + (float(small_weight) - 1.0) * small)
        total = total + lam * (w * nll).sum() / w.sum()
    return total


def class_weight_from_counts(n_static: int, n_movable: int, cap: float) -> float:
    """omega = inverse class ratio n_static / n_movable, clipped to [1, cap] (paper: 25 FV, 1000 BEV)."""
    if n_movable <= 0:
        return float(cap)
    return float(np.clip(n_static / n_movable, 1.0, cap))
