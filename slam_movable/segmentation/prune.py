"""A narrower front-view net warm-started from a trained one (channel pruning), so that a cheaper
net starts from what the wider one learned instead of from He initialisation.

Each block's output channels are ranked by the L1 norm of their filters times their batch norm's scale
(``|gamma| / sqrt(var + eps)``: the size of what the channel passes on, Li et al. 2017, "Pruning Filters
for Efficient ConvNets"), the strongest kept, and every consumer of that block (the next convolution,
the skip join's half, a head) keeps the matching input channels. A skip join whose kernel shrinks
(3x3 -> 1x1) keeps the sum of each filter's taps: on a locally constant input the two give the same
response. The result is a starting point for fine-tuning (``tools/train_shipped.py --stage fv_lite``),
not a finished net.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from slam_movable.errors import ConfigError
from slam_movable.segmentation.nets import FrontViewNet


def _conv_bn(block: nn.Module) -> tuple[nn.Conv2d, nn.BatchNorm2d]:
    conv, bn = list(block.children())[:2]
    assert isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)
    return conv, bn


def _strongest(block: nn.Module, keep: int) -> torch.Tensor:
    """The ``keep`` output channels of a conv + BN block that pass on most, in their original order."""
    conv, bn = _conv_bn(block)
    assert bn.running_var is not None
    scale = bn.weight.detach().abs() / torch.sqrt(bn.running_var + bn.eps)
    score = conv.weight.detach().abs().sum(dim=(1, 2, 3)) * scale
    return torch.sort(torch.topk(score, keep).indices).values


def _strongest_transposed(conv: nn.ConvTranspose2d, keep: int) -> torch.Tensor:
    score = conv.weight.detach().abs().sum(dim=(0, 2, 3))  # weight: (in, out, kh, kw)
    return torch.sort(torch.topk(score, keep).indices).values


def _copy_conv_bn(src: nn.Module, dst: nn.Module, cin: torch.Tensor, cout: torch.Tensor) -> None:
    """``dst`` = ``src`` restricted to input channels ``cin`` and output channels ``cout``; a smaller
    ``dst`` kernel gets the sum of the taps it no longer has (centred)."""
    (sc, sb), (dc, db) = _conv_bn(src), _conv_bn(dst)
    w = sc.weight.detach()[cout][:, cin]
    kh, kw = dc.weight.shape[-2:]
    if (kh, kw) != tuple(w.shape[-2:]):
        if (kh, kw) != (1, 1):
            raise ConfigError(f"pruning: a {tuple(w.shape[-2:])} kernel shrinks to 1x1 only, not {(kh, kw)}")
        w = w.sum(dim=(2, 3), keepdim=True)
    with torch.no_grad():
        dc.weight.copy_(w)
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(db, name).copy_(getattr(sb, name).detach()[cout])
        if db.num_batches_tracked is not None and sb.num_batches_tracked is not None:
            db.num_batches_tracked.copy_(sb.num_batches_tracked)


def _copy_transposed(src: nn.ConvTranspose2d, dst: nn.ConvTranspose2d, cin: torch.Tensor,
                     cout: torch.Tensor) -> None:
    with torch.no_grad():
        dst.weight.copy_(src.weight.detach()[cin][:, cout])
        if src.bias is not None and dst.bias is not None:
            dst.bias.copy_(src.bias.detach()[cout])


def prune_front_view(net: FrontViewNet, channels: Sequence[int],
                     fuse_kernels: Sequence[int] = (3, 3)) -> FrontViewNet:
    """A :class:`FrontViewNet` of widths ``channels`` (each at most the source's) and skip-join kernels
    ``fuse_kernels``, its weights taken from ``net`` (eval-mode batch norms with running statistics).
    With the source's own widths and kernels the copy computes exactly what the source does."""
    arch: dict[str, Any] = net.arch
    c_old = [int(c) for c in arch["channels"]]
    n1, n2, n3 = (int(c) for c in channels)
    if any(n < 1 or n > c for n, c in zip((n1, n2, n3), c_old, strict=True)):
        raise ConfigError(f"pruning: widths {list(channels)} must lie in 1 .. the source's {c_old}")
    k_old = [int(k) for k in arch["fuse_kernels"]]
    if any(k > ko for k, ko in zip(fuse_kernels, k_old, strict=True)):
        raise ConfigError(f"pruning: skip-join kernels {list(fuse_kernels)} larger than the source's {k_old}")
    out = FrontViewNet((n1, n2, n3), tuple(arch["first_kernel"]), tuple(arch["first_stride"]),
                       int(arch["in_channels"]), (int(fuse_kernels[0]), int(fuse_kernels[1])))
    c1, c2, _ = c_old
    every_in = torch.arange(int(arch["in_channels"]))
    a = _strongest(net.stem, n1)  # s0
    _copy_conv_bn(net.stem, out.stem, every_in, a)
    b0 = _strongest(net.down1[0], n2)
    _copy_conv_bn(net.down1[0], out.down1[0], a, b0)
    b1 = _strongest(net.down1[1], n2)  # s1
    _copy_conv_bn(net.down1[1], out.down1[1], b0, b1)
    d0 = _strongest(net.down2[0], n3)
    _copy_conv_bn(net.down2[0], out.down2[0], b1, d0)
    d1 = _strongest(net.down2[1], n3)  # s2
    _copy_conv_bn(net.down2[1], out.down2[1], d0, d1)
    u2 = _strongest_transposed(net.up2, n2)
    _copy_transposed(net.up2, out.up2, d1, u2)
    f2 = _strongest(net.fuse2, n2)  # the join [up2(s2), s1]
    _copy_conv_bn(net.fuse2, out.fuse2, torch.cat([u2, c2 + b1]), f2)
    u1 = _strongest_transposed(net.up1, n1)
    _copy_transposed(net.up1, out.up1, f2, u1)
    f1 = _strongest(net.fuse1, n1)  # the join [up1(d1), s0]
    _copy_conv_bn(net.fuse1, out.fuse1, torch.cat([u1, c1 + a]), f1)
    every_class = torch.arange(out.head0.out_channels)
    with torch.no_grad():
        out.head2.weight.copy_(net.head2.weight.detach()[:, f2])
        out.head1.weight.copy_(net.head1.weight.detach()[:, f1])
        for h in ("head2", "head1"):
            bias = getattr(net, h).bias
            if isinstance(bias, torch.Tensor):
                getattr(out, h).bias.copy_(bias.detach())
    _copy_transposed(net.head0, out.head0, f1, every_class)
    return out.eval()
