"""Pruning the front-view net: the same widths copy it exactly, narrower widths keep the channels that
pass on most, a 3x3 skip join shrunk to 1x1 answers a flat image as before, and the pruned weights
fine-tune through train_view with their own (narrower) architecture."""

import pytest
import torch
from scenes.toy import toy_parking_frame

from slam_movable.config import default_config
from slam_movable.errors import ConfigError
from slam_movable.segmentation.data import cache_frames
from slam_movable.segmentation.nets import FrontViewNet, conv_bn, load_net, save_checkpoint
from slam_movable.segmentation.projection import FrontViewGrid
from slam_movable.segmentation.prune import _copy_conv_bn, prune_front_view
from slam_movable.segmentation.train import train_view


def trained_like(seed: int = 0, channels=(8, 12, 16)) -> FrontViewNet:
    """A net whose batch norms hold statistics of their own (as a trained net's), in eval mode."""
    torch.manual_seed(seed)
    net = FrontViewNet(channels)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            with torch.no_grad():
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return net.eval()


def test_the_same_widths_copy_the_net_exactly():
    net = trained_like()
    copy = prune_front_view(net, (8, 12, 16), (3, 3))
    x = torch.rand(2, 2, 64, 128)
    with torch.no_grad():
        for a, b in zip(net(x), copy(x), strict=True):
            assert torch.equal(a, b)


def test_narrower_widths_keep_the_strongest_channels():
    net = trained_like()
    with torch.no_grad():  # three stem channels that pass on nothing
        net.stem[0].weight[[1, 4, 6]] *= 1e-4
    small = prune_front_view(net, (5, 8, 12), (1, 3))
    assert small.arch["channels"] == [5, 8, 12] and small.arch["fuse_kernels"] == [1, 3]
    assert tuple(small.fuse1[0].kernel_size) == (1, 1) and tuple(small.fuse2[0].kernel_size) == (3, 3)
    kept = [0, 2, 3, 5, 7]
    assert torch.equal(small.stem[0].weight, net.stem[0].weight[kept])
    assert torch.equal(small.down1[0][0].weight, net.down1[0][0].weight[:, kept][
        torch.sort(torch.topk(net.down1[0][0].weight.abs().sum((1, 2, 3)) * (
            net.down1[0][1].weight.abs() / torch.sqrt(net.down1[0][1].running_var + net.down1[0][1].eps)),
            8).indices).values])
    outs = small(torch.rand(1, 2, 64, 128))
    assert [tuple(o.shape) for o in outs] == [(1, 2, 64, 128), (1, 2, 64, 64), (1, 2, 32, 32)]


def test_a_join_shrunk_to_1x1_answers_a_flat_image_as_before():
    torch.manual_seed(3)
    src, dst = conv_bn(6, 4, 3).eval(), conv_bn(6, 4, 1).eval()
    src[1].running_var.uniform_(0.5, 2.0)
    _copy_conv_bn(src, dst, torch.arange(6), torch.arange(4))
    flat = torch.ones(1, 6, 9, 9) * torch.rand(1, 6, 1, 1)
    with torch.no_grad():
        a, b = src(flat), dst(flat)
    assert torch.allclose(a[..., 1:-1, 1:-1], b[..., 1:-1, 1:-1], atol=1e-5)  # away from the padding


def test_pruning_refuses_wider_nets_and_larger_kernels():
    net = trained_like()
    with pytest.raises(ConfigError, match="widths"):
        prune_front_view(net, (8, 12, 20))
    small = prune_front_view(net, (8, 12, 16), (1, 1))
    with pytest.raises(ConfigError, match="kernels"):
        prune_front_view(small, (8, 12, 16), (3, 1))


def test_pruned_weights_fine_tune_with_their_own_architecture(tmp_path):
    torch.set_num_threads(2)
    cfg = default_config().replace("segmentation", fv_crop_width=128, checkpoint_every=4,
                                   fv_channels=[8, 12, 16])
    e = cfg.sensor.elevations_deg
    items = ((toy_parking_frame(e, 2000, 1.73, seed=s, index=s), {"seed": s}, "val" if s == 2 else "train")
             for s in range(3))
    cache = cache_frames(items, 3, cfg, tmp_path / "cache", progress=False)
    pruned = tmp_path / "fv_pruned.pt"
    save_checkpoint(pruned, "fv", prune_front_view(trained_like(), (6, 8, 12), (1, 3)),
                    FrontViewGrid.from_config(cfg), {})
    out = tmp_path / "fv_lite.pt"
    meta = train_view(cfg, "fv", cache, out, iterations=3, progress=False, log=lambda s: None,
                      val_every=3, init=pruned)
    assert meta["init"]["path"] == str(pruned)
    net, _grid, _m = load_net(out, "fv")
    assert net.arch["channels"] == [6, 8, 12] and net.arch["fuse_kernels"] == [1, 3]
