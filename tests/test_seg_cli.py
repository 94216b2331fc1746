"""``slam-movable segment`` / ``eval-seg`` on a tiny simulated world, and their error paths."""

import json

import numpy as np
import pytest
import torch

from slam_movable import labels as sk
from slam_movable.cli import main
from slam_movable.config import default_config
from slam_movable.io.kitti_odometry import KittiOdometry
from slam_movable.segmentation.nets import build_net, save_checkpoint
from slam_movable.segmentation.projection import BevGrid, FrontViewGrid


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from slam_movable.sim import simulate

    torch.set_num_threads(2)
    root = tmp_path_factory.mktemp("segworld")
    simulate(root / "data", seed=5, sequences=["04"], frames=2, progress=False)
    cfg = default_config()
    wdir = root / "weights"
    torch.manual_seed(0)
    for view, grid in (("fv", FrontViewGrid.from_config(cfg)), ("bev", BevGrid.from_config(cfg))):
        save_checkpoint(wdir / f"{view}.pt", view, build_net(view, cfg), grid, {"untrained": True})
    return root / "data", wdir


def test_segment_oracle_writes_ground_truth(world, tmp_path):
    data, _ = world
    out = tmp_path / "labels"
    assert main(["segment", str(data), "--sequence", "04", "--out", str(out), "--mode", "oracle", "--png",
                 "--png-every", "1"]) == 0
    ds = KittiOdometry(data, "04")
    for i in range(2):
        lab = np.fromfile(out / f"{i:06d}.label", dtype=np.uint32)
        frame = ds[i]
        assert len(lab) == len(frame)
        np.testing.assert_array_equal(sk.is_movable(lab), frame.movable_mask())
    assert (out / "000000.png").stat().st_size > 1000


def test_eval_seg_json_keys(world, tmp_path):
    data, wdir = world
    js = tmp_path / "eval.json"
    assert main(["eval-seg", str(data), "--sequence", "04", "--weights", str(wdir), "--json", str(js),
                 "--frames", "1"]) == 0
    res = json.loads(js.read_text())
    for key in ("fv_iou", "bev_iou", "fused_iou", "precision", "recall", "ms_per_frame"):
        assert key in res
    assert res["frames"] == 1 and 0.0 <= res["recall"] <= 1.0


def test_errors_exit_2(world, tmp_path, capsys):
    data, _ = world
    assert main(["eval-seg", str(data), "--sequence", "04", "--weights", str(tmp_path / "none")]) == 2
    assert "weights not found" in capsys.readouterr().err
    assert main(["segment", str(tmp_path / "missing"), "--out", str(tmp_path / "o"), "--mode", "none"]) == 2


def test_segment_says_which_scans_had_no_reflectivity(world, tmp_path, capsys):
    """A PCD folder of x, y, z only through the shipped learned filter: the summary counts the scans that
    went to the geometry-only nets, and every label file is written."""
    from slam_movable.io import write_pcd

    data, _ = world
    ds = KittiOdometry(data, "04")
    clouds = tmp_path / "clouds"
    for i in range(2):
        write_pcd(clouds / f"{i:06d}.pcd", ds[i].points[:, :3])
    out = tmp_path / "labels"
    assert main(["segment", str(clouds), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "2 scans without reflectivity or outside the first nets' reflectivity domain, by the " \
           "geometry-only nets" in said
    assert sorted(p.name for p in out.glob("*.label")) == ["000000.label", "000001.label"]


def test_eval_seg_says_which_scans_went_to_the_geometry_nets(world, tmp_path, capsys):
    """A KITTI folder whose reflectivity reads 2.8 times the simulator's (real KITTI's scale): eval-seg
    with the shipped filter says that its scans went to the geometry-only nets; as cast, it says nothing."""
    import shutil

    data, _ = world
    bright = tmp_path / "bright"
    shutil.copytree(data, bright)
    for path in sorted((bright / "sequences" / "04" / "velodyne").glob("*.bin")):
        pts = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
        pts[:, 3] = np.clip(pts[:, 3] * 2.8, 0.0, 1.0)
        pts.tofile(path)
    assert main(["eval-seg", str(data), "--sequence", "04", "--frames", "1"]) == 0
    assert "geometry-only" not in capsys.readouterr().out
    assert main(["eval-seg", str(bright), "--sequence", "04", "--frames", "1"]) == 0
    assert "1 on the geometry-only nets" in capsys.readouterr().out
