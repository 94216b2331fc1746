"""ONNX Runtime and OpenVINO run the shipped nets (exported from the .pt at load time, cached by the
weight file's hash) with the outputs of torch float32, and a missing backend falls back to torch."""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest
from scenes.toy import toy_parking_frame

from slam_movable.config import default_config
from slam_movable.errors import ConfigError
from slam_movable.loops.frontend import int8_calibration
from slam_movable.segmentation.filter import MovableFilter

# float32 against float32: the runtimes fuse and reorder the convolutions' sums, nothing else (measured:
# max |dp| 3e-6 ONNX Runtime, 1e-7 OpenVINO on benchmark scans, tools/bench_backends.py)
TOLERANCE = 1e-4


@pytest.fixture(scope="module")
def frame():
    s = default_config().sensor
    return toy_parking_frame(s.elevations_deg, s.columns, s.mount_height_m, seed=3)


def _filter(backend: str) -> MovableFilter:
    cfg = default_config().replace("segmentation", inference_backend=backend, inference_dtype="float32",
                                   inference_int8=[])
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


# The front-view net in int8 against float32 (segmentation/quantize.py, 2 calibration scans): on the toy
# frame p moves by 0.006 on average (at most 0.28 on single points) and 0.5 % of its p >= 0.5 decisions
# flip; the bounds below leave room for the calibration scans of another simulator version.
INT8_MEAN_DP = 0.015
INT8_MASK_DIFF = 0.01


def _int8_filter(backend: str, views: tuple[str, ...] = ("fv",), calibration=None) -> MovableFilter:
    cfg = default_config().replace("segmentation", inference_backend=backend, inference_dtype="float32",
                                   inference_int8=views, int8_calibration_frames=2)
    return MovableFilter.from_config(cfg, "learned", calibration=calibration or int8_calibration(cfg))


def test_int8_nets_agree_with_float32_and_are_cached(frame, tmp_path, monkeypatch):
    pytest.importorskip("openvino")
    pytest.importorskip("onnxruntime.quantization")
    monkeypatch.setenv("SLAM_MOVABLE_CACHE", str(tmp_path))
    ref = _filter("openvino")(frame)
    filt = _int8_filter("openvino")
    got = filt(frame)
    assert filt.predictor.precision == {"fv": "int8", "bev": "float32"}
    assert filt.predictor.backend == {"fv": "openvino", "bev": "openvino"}
    seen = np.isfinite(ref.p_fv)
    assert np.array_equal(np.isfinite(got.p_fv), seen)
    dp = np.abs(got.p_fv[seen] - ref.p_fv[seen])
    assert dp.max() > 0 and dp.mean() <= INT8_MEAN_DP  # quantized (not the float graph), and close
    np.testing.assert_array_equal(got.p_bev, ref.p_bev)  # the BEV net left in float32
    assert np.mean(got.removed != ref.removed) <= INT8_MASK_DIFF
    int8_files = sorted(p.name for p in (tmp_path / "nets").glob("*int8*.onnx"))
    assert len(int8_files) == 1
    # a second load finds the int8 graphs in the cache: no calibration scans are cast
    def no_cast():
        raise AssertionError("calibration scans cast although the int8 graphs are cached")

    again = _int8_filter("openvino", calibration=no_cast)(frame)
    np.testing.assert_array_equal(again.removed, got.removed)


def test_int8_falls_back_to_float32_when_quantization_fails(frame, tmp_path, monkeypatch, caplog):
    pytest.importorskip("openvino")
    monkeypatch.setenv("SLAM_MOVABLE_CACHE", str(tmp_path))
    monkeypatch.setitem(sys.modules, "onnxruntime.quantization", None)  # the quantizer "not installed"
    with caplog.at_level(logging.WARNING, logger="slam_movable.segmentation"):
        filt = _int8_filter("openvino")
        got = filt(frame)
    assert filt.predictor.precision == {"fv": "float32", "bev": "float32"}
    assert "int8 quantization" in caplog.text and "float32" in caplog.text
    np.testing.assert_array_equal(got.removed, _filter("openvino")(frame).removed)


def test_int8_without_calibration_scans_is_a_config_error():
    cfg = default_config().replace("segmentation", inference_backend="onnxruntime", inference_int8=["fv"])
    with pytest.raises(ConfigError, match=r"inference_int8.*calibration scans"):
        MovableFilter.from_config(cfg, "learned")


def test_int8_on_torch_is_float32_and_says_so(frame, caplog):
    with caplog.at_level(logging.WARNING, logger="slam_movable.segmentation"):
        filt = _int8_filter("torch")
    assert filt.predictor.precision == {"fv": "float32", "bev": "float32"}
    assert "int8 inference needs the onnxruntime or openvino backend" in caplog.text
