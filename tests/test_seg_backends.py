"""ONNX Runtime and OpenVINO run the shipped nets (exported from the .pt at load time, cached by the
weight file's hash) with the outputs of torch float32, and a missing backend falls back to torch."""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest
from scenes.toy import toy_parking_frame

from slam_movable.config import default_config
from slam_movable.segmentation.filter import MovableFilter

# float32 against float32: the runtimes fuse and reorder the convolutions' sums, nothing else (measured:
# max |dp| 3e-6 ONNX Runtime, 1e-7 OpenVINO on benchmark scans, tools/bench_backends.py)
TOLERANCE = 1e-4


@pytest.fixture(scope="module")
def frame():
    s = default_config().sensor
    return toy_parking_frame(s.elevations_deg, s.columns, s.mount_height_m, seed=3)


def _filter(backend: str) -> MovableFilter:
    cfg = default_config().replace("segmentation", inference_backend=backend, inference_dtype="float32")
    return MovableFilter.from_config(cfg, "learned")


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_backend_matches_torch(backend, frame, tmp_path, monkeypatch):
    pytest.importorskip(backend)
    monkeypatch.setenv("SLAM_MOVABLE_CACHE", str(tmp_path))
    ref = _filter("torch")(frame)
    filt = _filter(backend)
    got = filt(frame)
    assert filt.predictor.backend == {"fv": backend, "bev": backend}
    for a, b in ((got.p_fv, ref.p_fv), (got.p_bev, ref.p_bev)):
        seen = np.isfinite(b)
        assert np.array_equal(np.isfinite(a), seen)
        assert np.max(np.abs(a[seen] - b[seen])) <= TOLERANCE
    assert np.array_equal(got.removed, ref.removed)
    exported = sorted(p.name for p in (tmp_path / "nets").glob("*.onnx"))
    assert len(exported) == 2  # one per net and input shape, keyed by the weights' hash
    again = _filter(backend)  # a second load reuses the cache
    again(frame)
    assert sorted(p.name for p in (tmp_path / "nets").glob("*.onnx")) == exported


def test_missing_backend_falls_back_to_torch(frame, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("SLAM_MOVABLE_CACHE", str(tmp_path))
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # "not installed": import raises ImportError
    with caplog.at_level(logging.WARNING, logger="slam_movable.segmentation"):
        filt = _filter("onnxruntime")
        got = filt(frame)
    assert filt.predictor.backend == {"fv": "torch", "bev": "torch"}
    assert "onnxruntime" in caplog.text and "using torch" in caplog.text
    ref = _filter("torch")(frame)
    np.testing.assert_array_equal(got.removed, ref.removed)
