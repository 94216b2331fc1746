"""A few training steps lower the loss on a tiny set; checkpoints resume; the lr schedule scales."""

import json

import numpy as np
import pytest
import torch
from scenes.toy import toy_parking_frame

from slam_movable.config import default_config
from slam_movable.segmentation.data import CachedSet, cache_frames
from slam_movable.segmentation.loss import multires_loss
from slam_movable.segmentation.nets import BevNet, FrontViewNet, build_net, load_net, parameter_count
from slam_movable.segmentation.train import lr_at, train_view


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.set_num_threads(2)
    cfg = default_config().replace("segmentation", fv_crop_width=128, bev_crop=32, checkpoint_every=4,
                                   fv_channels=[8, 12, 16], bev_channels=[4, 6, 8, 8, 8])
    e = cfg.sensor.elevations_deg
    items = ((toy_parking_frame(e, 2000, 1.73, seed=s, index=s), {"seed": s}, "val" if s == 3 else "train")
             for s in range(4))
    cache = cache_frames(items, 4, cfg, tmp_path_factory.mktemp("segcache"), progress=False)
    return cfg, cache


def test_net_shapes_and_he_init():
    fv = FrontViewNet((8, 12, 16))
    outs = fv(torch.zeros(2, 2, 64, 448))
    assert [tuple(o.shape) for o in outs] == [(2, 2, 64, 448), (2, 2, 64, 224), (2, 2, 32, 112)]
    assert tuple(fv.stem[0].kernel_size) == (7, 15) and tuple(fv.stem[0].stride) == (1, 2)
    bev = BevNet((4, 6, 8, 8, 8))
    outs = bev(torch.zeros(1, 6, 600, 500))  # the paper's grid: padded to a multiple of 32 inside
    assert [tuple(o.shape[-2:]) for o in outs] == [(600, 500), (300, 250), (150, 125), (75, 63), (38, 32)]
    w = bev.stem[0].weight
    fan_out = w.shape[0] * w.shape[2] * w.shape[3]
    assert float(w.detach().std()) == pytest.approx(np.sqrt(2.0 / fan_out), rel=0.3)
    assert parameter_count(fv) > 0


def test_lr_schedule_scaled_to_budget():
    cfg = default_config()
    # Paper: 400k iterations, halved every 50k after 150k; scaled to 4000: after 1500, every 500.
    assert lr_at(0, cfg, 4000) == pytest.approx(1e-3)
    assert lr_at(1499, cfg, 4000) == pytest.approx(1e-3)
    assert lr_at(1500, cfg, 4000) == pytest.approx(5e-4)
    assert lr_at(2000, cfg, 4000) == pytest.approx(2.5e-4)


@pytest.mark.parametrize("view", ["fv", "bev"])
def test_few_steps_lower_the_loss(tiny, tmp_path, view):
    cfg, cache = tiny
    data = CachedSet.open(cache, view)
    crop = (64, 128) if view == "fv" else (32, 32)
    x, y = data.batch(np.random.default_rng(1), 6, crop, 0.0)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    torch.manual_seed(cfg.segmentation.seed)
    fresh = build_net(view, cfg)  # the same initialisation train_view starts from
    with torch.no_grad():
        before = float(multires_loss(fresh(xt), yt, 10.0))
    out = tmp_path / f"{view}.pt"
    its = 15 if view == "fv" else 30
    meta = train_view(cfg, view, cache, out, iterations=its, progress=False, log=lambda s: None,
                      val_every=its)
    assert out.is_file() and (tmp_path / f"{view}.pt.ckpt").is_file()
    assert json.loads((tmp_path / f"{view}.json").read_text())["iterations"] == its
    ck = torch.load(tmp_path / f"{view}.pt.ckpt", weights_only=False)
    trained = build_net(view, cfg)
    trained.load_state_dict(ck["state_dict"])
    with torch.no_grad():
        after = float(multires_loss(trained(xt), yt, 10.0))
    assert after < 0.9 * before
    assert np.isfinite(meta["best_val_iou"])
    _net, grid, m = load_net(out, view)
    assert m["view"] == view and grid.to_dict() == data.grid.to_dict()


def test_resume_continues(tiny, tmp_path):
    cfg, cache = tiny
    out = tmp_path / "bev.pt"
    train_view(cfg, "bev", cache, out, iterations=4, progress=False, log=lambda s: None, val_every=4)
    logs = []
    meta = train_view(cfg, "bev", cache, out, iterations=6, resume=True, progress=False, log=logs.append,
                      val_every=3)
    assert any("resumed" in s and "iteration 4" in s for s in logs)
    assert torch.load(tmp_path / "bev.pt.ckpt", weights_only=False)["iteration"] == 6
    assert [h["iteration"] for h in meta["history"]][-1] == 6


def test_warm_start_phase_two(tiny, tmp_path):
    """A second phase starts from the first phase's weights (not a fresh init), restarts the schedule
    at its own learning rate, keeps the first phase's history and the architecture of the weights it
    starts from (not the configured widths), and refuses another view's weights."""
    cfg, cache = tiny
    first = tmp_path / "bev.pt"
    train_view(cfg, "bev", cache, first, iterations=6, progress=False, log=lambda s: None, val_every=6)
    w1 = torch.load(first, weights_only=True)["state_dict"]
    second = tmp_path / "bev_ft.pt"
    meta = train_view(cfg, "bev", cache, second, iterations=4, progress=False, log=lambda s: None,
                      val_every=4, init=first, lr0=2e-4)
    assert meta["init"]["path"] == str(first) and meta["init"]["iterations"] == 6
    assert meta["lr0"] == pytest.approx(2e-4) and meta["history"][-1]["lr"] <= 2e-4
    # Adam's first steps move each weight by about lr: phase two stays near phase one.
    w2 = torch.load(second, weights_only=True)["state_dict"]
    k = "stem.0.weight"
    torch.manual_seed(cfg.segmentation.seed)
    fresh = build_net("bev", cfg).state_dict()[k]
    assert float((w2[k] - w1[k]).abs().max()) < 0.2 * float((w2[k] - fresh).abs().max())
    wide = cfg.replace("segmentation", bev_channels=[4, 6, 8, 8, 12])
    kept = tmp_path / "bev_kept.pt"
    train_view(wide, "bev", cache, kept, iterations=2, progress=False, log=lambda s: None, init=first)
    assert load_net(kept, "bev")[0].arch["channels"] == [4, 6, 8, 8, 8]
    with pytest.raises(Exception, match="expected a fv net"):
        train_view(cfg, "fv", cache, tmp_path / "x.pt", iterations=2, progress=False, log=lambda s: None,
                   init=first)
