"""``slam-movable train --real``: the geometry-only pair fine-tuned on labelled scans of a folder written
here, mixed with simulator frames (segmentation/finetune.py), into a weights folder that --weights takes;
and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from slam_movable.cli import main
from slam_movable.config import default_config
from slam_movable.segmentation import finetune as ft
from slam_movable.segmentation.filter import WEIGHTS_DIR
from slam_movable.segmentation.nets import load_checkpoint
from slam_movable.types import Frame

#: a small mix: one training world, one frame per sequence, two iterations per net
SMALL = """segmentation:
  train_seeds: [101]
  real_finetune:
    iterations: 2
    sim_stride: 1000
    sim_per_sequence: 1
"""


@pytest.fixture(scope="module")
def labelled(tmp_path_factory) -> Path:
    """A KITTI-layout folder of two labelled 64-ring scans (written by the simulator: SemanticKITTI
    .label files beside the .bin scans)."""
    from slam_movable.sim import simulate

    root = tmp_path_factory.mktemp("real")
    simulate(root / "data", seed=5, sequences=["04"], frames=2, progress=False)
    return root / "data"


def _state(path: Path) -> dict:
    return load_checkpoint(path)["state_dict"]


def test_train_real_writes_a_weights_folder_the_filter_takes(labelled: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture) -> None:
    torch.set_num_threads(2)
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text(SMALL)
    out = tmp_path / "mine"
    assert main(["train", "--real", str(labelled), "--out", str(out), "-c", str(cfg_file)]) == 0
    seg = default_config().segmentation
    names = {seg.fv_weights, seg.bev_weights, str(seg.geometry_fv_weights), str(seg.geometry_bev_weights),
             "card_real.json"}
    assert {p.name for p in out.iterdir()} == names
    assert not out.with_name(out.name + ".work").exists()  # the work folder goes once the folder is whole
    # the first pair is the shipped one; the geometry pair moved from the shipped one by training
    assert (out / seg.fv_weights).read_bytes() == (WEIGHTS_DIR / seg.fv_weights).read_bytes()
    for view in ("fv", "bev"):
        name = str(getattr(seg, f"geometry_{view}_weights"))
        new, old = _state(out / name), _state(WEIGHTS_DIR / name)
        assert new.keys() == old.keys()
        assert any(not torch.equal(new[k], old[k]) for k in new if new[k].is_floating_point())
        ck = load_checkpoint(out / name)
        assert ck["meta"]["iterations"] == 2
    card = json.loads((out / "card_real.json").read_text())
    assert card["real_scans"] == 2 and card["iterations"] == 2 and card["views_trained"] == ["fv", "bev"]
    assert card["command"].startswith(f"slam-movable train --real {labelled}")
    # the folder is a filter's weights: eval-seg runs on it
    js = tmp_path / "e.json"
    assert main(["eval-seg", str(labelled), "--sequence", "04", "--weights", str(out), "--json", str(js),
                 "--frames", "1"]) == 0
    assert json.loads(js.read_text())["frames"] == 1
    # ... and so are the loops, by --weights or segmentation.weights_dir
    from slam_movable.cli.app import with_weights
    from slam_movable.segmentation.filter import MovableFilter

    filt = MovableFilter.from_config(with_weights(default_config(), out), "learned")
    assert filt.weights == (out.resolve() / seg.fv_weights, out.resolve() / seg.bev_weights)
    assert filt.geometry_weights == (out.resolve() / str(seg.geometry_fv_weights),
                                     out.resolve() / str(seg.geometry_bev_weights))
    assert main(["localize", str(labelled), "-s", "04", "--map", str(tmp_path / "m.db"), "--out",
                 str(tmp_path / "r"), "--weights", str(labelled)]) == 2  # no weights there: refused
    assert "--weights holds no fv.pt, bev.pt" in capsys.readouterr().err
    # a second run into the same folder is refused without --overwrite
    assert main(["train", "--real", str(labelled), "--out", str(out), "-c", str(cfg_file)]) == 2


def test_train_real_refuses_unlabelled_scans_and_mixed_options(labelled: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture) -> None:
    from slam_movable.io import write_pcd

    clouds = tmp_path / "clouds"
    rng = np.random.default_rng(0)
    for i in range(2):
        write_pcd(clouds / f"{i:06d}.pcd", rng.uniform(-20, 20, (500, 3)).astype(np.float32))
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text(SMALL)
    out = tmp_path / "w"
    assert main(["train", "--real", str(clouds), "--out", str(out), "-c", str(cfg_file)]) == 2
    err = capsys.readouterr().err
    assert "no labels" in err and "000000.pcd" in err
    assert not out.exists() and not out.with_name("w.work").exists()  # nothing left behind
    assert main(["train", "--real", str(labelled), "--data", str(labelled), "--view", "fv",
                 "--out", str(tmp_path / "x.pt")]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["train", "--real", str(tmp_path / "absent"), "--out", str(out)]) == 2
    assert "no such data set" in capsys.readouterr().err
    assert main(["train", "--real", str(labelled), "--sequences", "09", "--out", str(out)]) == 2
    assert "no sequence 09" in capsys.readouterr().err


def test_views_of_a_real_scan() -> None:
    from slam_movable.segmentation.projection import FrontViewGrid

    grid = FrontViewGrid.from_config(default_config())
    rng = np.random.default_rng(0)
    r, a = rng.uniform(8, 20, 400), rng.uniform(-np.pi, np.pi, 400)
    pts = np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1.7, 0.0, 400), np.zeros(400)].astype(np.float32)
    assert ft.frame_views(Frame(0, 0.0, pts), grid) == ("fv", "bev")
    rings = rng.integers(0, 64, 400).astype(np.int16)
    rings[0] = 63
    assert ft.frame_views(Frame(0, 0.0, pts, rings=rings), grid) == ("fv", "bev")
    # two 32-beam units: their rings fill no 64-row front view
    assert ft.frame_views(Frame(0, 0.0, pts, rings=rings % 32), grid) == ("bev",)
    # no rings, and most points far above the table's top laser: another sensor's scan
    steep = pts.copy()
    steep[:, 2] = r * 0.5
    assert ft.frame_views(Frame(0, 0.0, steep), grid) == ("bev",)


def test_real_sets_split_a_kitti_layout_by_sequence(tmp_path: Path) -> None:
    for s in ("00", "01"):
        (tmp_path / "sk" / "sequences" / s / "velodyne").mkdir(parents=True)
    sets = ft.real_sets([tmp_path / "sk"])
    assert [(s.sequence, s.group) for s in sets] == [("00", "sk/00"), ("01", "sk/01")]
    assert [s.sequence for s in ft.real_sets([tmp_path / "sk"], ["01"])] == ["01"]


def test_weigh_real_gives_the_real_scans_their_share(tmp_path: Path) -> None:
    from slam_movable.segmentation.pointdata import PointSet, cache_point_frames

    cfg = default_config()
    rng = np.random.default_rng(0)
    r, a = rng.uniform(8, 20, 2000), rng.uniform(-np.pi, np.pi, 2000)  # within the laser table's span
    pts = np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1.7, 0.0, 2000),
                rng.uniform(0, 1, 2000)].astype(np.float32)
    labels = np.where(np.arange(2000) < 100, 10, 40).astype(np.uint32)
    f = Frame(0, 0.0, pts, labels=labels, source="scan")
    items = [(f, {}, "train")] * 6 + [(f, {"real": "r", "group": "a"}, "train"),
                                     (f, {"real": "r", "group": "b"}, "train")]
    cache = cache_point_frames(items, cfg, tmp_path / "c", progress=False)
    w = ft.weigh_real(cache, tmp_path / "w", 0.5)
    ps = PointSet.open(w, "bev", cfg)
    assert ps.train_p is not None
    assert ps.train_p[6:].sum() == pytest.approx(0.5)  # two real scans: half of every batch
    held = ft.weigh_real(cache, tmp_path / "h", 0.5, hold="b")
    ps = PointSet.open(held, "bev", cfg)
    assert len(ps.train_idx) == 7  # group b is the fold's test scan: not trained on
    with pytest.raises(Exception, match="real_share"):
        ft.weigh_real(cache, tmp_path / "x", 1.0)
