"""The filter's faster code paths give the results of the plain ones: the split concatenation +
convolution of the exported graph, the fused score, the point removal by indices."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from slam_movable.segmentation.backends import export_onnx, split_concat_convs
from slam_movable.segmentation.filter import fuse_scores, keep_points
from slam_movable.segmentation.nets import FrontViewNet, fold_batchnorm
from slam_movable.types import Frame


def _reference_fuse(p_fv: np.ndarray, p_bev: np.ndarray, w_fv: float, w_bev: float) -> np.ndarray:
    """The fused score as first written: both views' weighted sum, one view's scaled, else 0."""
    has_fv, has_bev = np.isfinite(p_fv), np.isfinite(p_bev)
    total = w_fv + w_bev
    score = (np.where(has_fv, w_fv * np.nan_to_num(p_fv), 0.0)
             + np.where(has_bev, w_bev * np.nan_to_num(p_bev), 0.0))
    only_fv, only_bev = has_fv & ~has_bev, has_bev & ~has_fv
    score[only_fv] = total * p_fv[only_fv]
    score[only_bev] = total * p_bev[only_bev]
    return score.astype(np.float32)


def test_fuse_scores_bit_identical_to_reference():
    rng = np.random.default_rng(0)
    p_fv, p_bev = rng.random(5000, dtype=np.float32), rng.random(5000, dtype=np.float32)
    p_fv[rng.random(5000) < 0.1] = np.nan
    p_bev[rng.random(5000) < 0.2] = np.nan
    got = fuse_scores(p_fv, p_bev, 0.1, 0.2)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, _reference_fuse(p_fv, p_bev, 0.1, 0.2))
    assert np.all(got[np.isnan(p_fv) & np.isnan(p_bev)] == 0.0)


def test_keep_points_equals_select():
    rng = np.random.default_rng(1)
    n = 1000
    frame = Frame(3, 1.5, rng.random((n, 4), dtype=np.float32), times=rng.random(n, dtype=np.float32),
                  rings=rng.integers(0, 64, n).astype(np.int16),
                  labels=rng.integers(0, 300, n).astype(np.uint32), source="x")
    mask = rng.random(n) > 0.3
    a, b = keep_points(frame, np.flatnonzero(mask)), frame.select(mask)
    for name in ("points", "times", "rings", "labels"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert getattr(a, name).dtype == getattr(b, name).dtype
    assert a.ignore is None and (a.index, a.stamp, a.source) == (3, 1.5, "x")


def test_split_concat_convs_same_outputs(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    monkeypatch.setenv("SLAM_MOVABLE_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(0)
    net = fold_batchnorm(FrontViewNet((4, 6, 8)).eval())
    shape = (2, 8, 64)
    path = export_onnx(net, shape, "test")  # exported with the rewrite
    assert split_concat_convs(path) == 0  # nothing left to rewrite
    import onnx

    ops = [n.op_type for n in onnx.load(str(path)).graph.node]
    assert "Concat" not in ops and ops.count("Add") == 2  # both skip joins of the front-view net
    x = np.random.default_rng(2).random((1, *shape), dtype=np.float32)
    out = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"image": x})[0]
    with torch.no_grad():
        logits = net(torch.from_numpy(x), all_scales=False)[0]
        ref = torch.sigmoid(logits[:, 1] - logits[:, 0]).numpy()
    assert np.max(np.abs(out - ref)) <= 1e-5
