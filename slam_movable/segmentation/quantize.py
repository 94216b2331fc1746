"""Static int8 quantization of the exported nets (``segmentation.inference_int8``).

The float32 ONNX graph of a net (exported by :func:`backends.export_onnx`) is quantized once with ONNX
Runtime's static post-training quantizer and cached beside it:

* weights int8 per output channel, activations uint8 per tensor (QDQ format, min-max ranges);
* the head (the logit difference and its sigmoid) stays float32, so p(movable) is not rounded to 256
  levels;
* the activation ranges are calibrated on ``int8_calibration_frames`` scans of the embedded simulator
  (world ``int8_calibration_seed``, a training world, never the benchmark's; sequence 01, spread along
  the route), projected by the filter's own grids. The calibration therefore does not depend on which
  data a user runs first, and the cached file is named by the calibration as well as by the weights.

OpenVINO runs the QDQ graph with int8 kernels (on AVX2 too). ONNX Runtime runs it as well, but its
int8 convolutions were not faster than float32 on the 2-core machine (docs/segmentation.md "int8").
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from slam_movable.config import Config

log = logging.getLogger("slam_movable.segmentation")
#: Version of the quantization recipe (part of the cache file name).
QUANT_VERSION = 1
#: Ops left in float32: the two-class logits' difference and its sigmoid (and the channel gathers).
FLOAT_OPS = ("Gather", "Sub", "Sigmoid")
_LOCK = threading.Lock()


def calibration_tag(cfg: Config) -> str:
    """The part of the int8 file's name that identifies its calibration (the recipe, the simulator
    world and the frame count; the predictor appends its projection grid's digest)."""
    seg = cfg.segmentation
    text = json.dumps({"seed": seg.int8_calibration_seed, "frames": seg.int8_calibration_frames,
                       "sim": cfg.sim.model_dump(mode="json"),
                       "sensor": cfg.sensor.model_dump(mode="json"), "v": QUANT_VERSION}, sort_keys=True)
    return f"int8q{QUANT_VERSION}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def _quiet_quantizer(record: logging.LogRecord) -> bool:
    return "onnxruntime" not in record.pathname


class _Reader:
    """ONNX Runtime's calibration data reader over a list of (C, H, W) images."""

    def __init__(self, name: str, images: Sequence[np.ndarray]):
        self._it = iter(images)
        self._name = name

    def get_next(self) -> dict[str, np.ndarray] | None:
        img = next(self._it, None)
        return None if img is None else {self._name: np.ascontiguousarray(img, dtype=np.float32)[None]}


def quantize_onnx(src: Path, images: Callable[[], Sequence[np.ndarray]], tag: str) -> Path:
    """The int8 ONNX file of the float32 graph ``src``, calibrated on ``images()`` (called only when
    the file is not cached yet); written atomically beside ``src`` as ``<src stem>-<tag>.onnx``."""
    dst = src.with_name(f"{src.stem}-{tag}.onnx")
    if dst.is_file():
        return dst
    import onnx
    import onnxruntime
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    with _LOCK:  # the two views may ask at once; the quantizer's temporary files are not shared
        if dst.is_file():
            return dst
        calib = list(images())
        if not calib:
            raise ValueError("int8 quantization: no calibration images")
        expect = tuple(onnx.load(str(src)).graph.input[0].type.tensor_type.shape.dim)
        shape = tuple(d.dim_value for d in expect)[1:]
        if any(tuple(c.shape) != shape for c in calib):
            raise ValueError(f"int8 quantization of {src.name}: calibration images {calib[0].shape} do not "
                             f"match the graph's input {shape}")
        excluded = [n.name for n in onnx.load(str(src)).graph.node if n.op_type in FLOAT_OPS]

        class Reader(_Reader, CalibrationDataReader):
            pass

        tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
        onnxruntime.set_default_logger_severity(3)  # not its notes on initializers the graph leaves unused
        root = logging.getLogger()
        root.addFilter(_quiet_quantizer)  # its advice to pre-process the graph (shape inference) is moot
        try:
            quantize_static(str(src), str(tmp), Reader("image", calib), quant_format=QuantFormat.QDQ,
                            per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                            nodes_to_exclude=excluded)
        finally:
            root.removeFilter(_quiet_quantizer)
        tmp.replace(dst)
        log.info("movable filter: %s quantized to int8 on %d calibration scans", src.name, len(calib))
    return dst
