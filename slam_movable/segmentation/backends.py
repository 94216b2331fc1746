"""Inference backends for the two nets: torch, ONNX Runtime, OpenVINO (``segmentation.inference_backend``).

The shipped weights are the ``.pt`` checkpoints only (they may be retrained at any time): an ONNX graph
is exported from the loaded, batch-norm-folded float32 net the first time an image of a given shape
is run, into a user cache folder keyed by the weight file's SHA-256, the torch version and the shape
(``$SLAM_MOVABLE_CACHE`` or ``~/.cache/slam-movable/nets``; a temporary folder when that is not
writable). Every runner maps a float32 (C, H, W) image to the per-pixel p(movable) (H, W) float32.

A backend that is not installed, or fails to export, load or run, falls back to torch with one
warning in the log; the run goes on. ``auto`` picks the fastest measured on the 2-core machine
(docs/segmentation.md "Backends").
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import threading
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

log = logging.getLogger("slam_movable.segmentation")
BACKENDS = ("torch", "onnxruntime", "openvino")
OPSET = 17
#: Version of the exported graph's rewrites (part of the cache file name): 1 = split_concat_convs.
GRAPH_VERSION = 1
_EXPORT_LOCK = threading.Lock()  # torch.onnx.export keeps global state: one export at a time


def cache_dir() -> Path:
    env = os.environ.get("SLAM_MOVABLE_CACHE")
    base = Path(env) if env else Path.home() / ".cache" / "slam-movable"
    return base / "nets"


def file_digest(path: Path | str) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:20]


class _Probability(nn.Module):
    """The net's full-resolution head as p(movable): sigmoid of the logit difference."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.net(x, all_scales=False)[0]
        return torch.sigmoid(logits[:, 1] - logits[:, 0])


def _conv_kernel_area(node: Any, weight: np.ndarray) -> int:
    for attr in node.attribute:
        if attr.name == "kernel_shape":
            return int(np.prod(attr.ints))
    return int(np.prod(weight.shape[2:]))


def split_concat_convs(path: Path | str) -> int:
    """Rewrite the ONNX file ``path`` in place: every ``Conv(Concat(a, b, ...))`` over channels whose
    concatenation feeds nothing else and whose kernel is larger than 1 x 1 becomes
    ``Conv(a, W_a) + Conv(b, W_b) + ...`` (the weight split along its input channels, the bias on the
    first part). The same sums in another order (outputs within ~1e-6); the runtime neither copies the
    concatenation (OpenVINO: a reference copy kernel in channels-last layout) nor reads it back.
    Measured on the front-view net: OpenVINO's layer time -16 %; on the BEV net's 1 x 1 fire squeezes
    the two small convolutions cost what the copy saved, hence the kernel rule. Returns the number of
    convolutions rewritten."""
    try:
        import onnx
        from onnx import helper, numpy_helper, shape_inference
    except ImportError:  # the graph runs as exported
        return 0
    model = shape_inference.infer_shapes(onnx.load(str(path)))
    graph = model.graph
    channels = {vi.name: vi.type.tensor_type.shape.dim[1].dim_value
                for vi in [*graph.value_info, *graph.input] if len(vi.type.tensor_type.shape.dim) > 1}
    inits = {i.name: i for i in graph.initializer}
    producer = {o: n for n in graph.node for o in n.output}
    uses: dict[str, int] = {}
    for n in graph.node:
        for i in n.input:
            uses[i] = uses.get(i, 0) + 1
    nodes, dropped = [], set()
    for n in graph.node:
        cat = producer.get(n.input[0]) if n.op_type == "Conv" and n.input else None
        axis = next((a.i for a in cat.attribute if a.name == "axis"), None) if cat is not None else None
        if (cat is None or cat.op_type != "Concat" or axis != 1 or len(cat.input) < 2
                or uses.get(cat.output[0]) != 1
                or n.input[1] not in inits or any(channels.get(i, 0) <= 0 for i in cat.input)):
            nodes.append(n)
            continue
        weight = numpy_helper.to_array(inits[n.input[1]])
        if _conv_kernel_area(n, weight) <= 1:
            nodes.append(n)
            continue
        start, acc = 0, ""
        for k, src in enumerate(cat.input):
            c = channels[src]
            wname = f"{n.input[1]}__part{k}"
            graph.initializer.append(numpy_helper.from_array(np.ascontiguousarray(weight[:, start:start + c]),
                                                             wname))
            start += c
            part = f"{n.output[0]}__part{k}"
            inputs = [src, wname] + ([n.input[2]] if k == 0 and len(n.input) > 2 else [])
            conv = helper.make_node("Conv", inputs, [part], name=f"{n.name}__part{k}")
            conv.attribute.extend(n.attribute)
            nodes.append(conv)
            if k:
                out = n.output[0] if k == len(cat.input) - 1 else f"{n.output[0]}__sum{k}"
                nodes.append(helper.make_node("Add", [acc, part], [out], name=f"{n.name}__add{k}"))
                part = out
            acc = part
        dropped.add(cat.output[0])
    if not dropped:
        return 0
    del graph.node[:]
    graph.node.extend(n for n in nodes if not (n.op_type == "Concat" and n.output[0] in dropped))
    del graph.value_info[:]
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return len(dropped)


def export_onnx(net: nn.Module, shape: tuple[int, ...], key: str) -> Path:
    """The ONNX file of ``net`` (float32, eval) for inputs (1, *shape); exported once per ``key`` and
    shape, written atomically."""
    name = (f"{key}-torch{torch.__version__.split('+')[0]}-g{GRAPH_VERSION}-"
            f"{'x'.join(map(str, shape))}.onnx")
    for folder in (cache_dir(), Path(tempfile.gettempdir()) / "slam-movable-nets"):
        path = folder / name
        if path.is_file():
            return path
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"
            model = _Probability(net.float().eval())
            with _EXPORT_LOCK, warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
                warnings.simplefilter("ignore")  # tracer notes on the static padding of a fixed shape
                torch.onnx.export(model, (torch.zeros((1, *shape)),), str(tmp), dynamo=False,
                                  input_names=["image"], output_names=["p_movable"], opset_version=OPSET)
            split_concat_convs(tmp)
            tmp.replace(path)
            return path
        except OSError as exc:  # not writable: try the next folder
            log.debug("cannot write %s (%s)", path, exc)
    raise OSError(f"no writable folder for the ONNX export of {name}")


#: int8 inference of an exported net: (calibration images for an input shape, the calibration's tag).
Int8 = tuple[Callable[[tuple[int, ...]], Sequence[np.ndarray]], str]


class TorchRunner:
    name = "torch"

    @property
    def precision(self) -> str:
        return str(self.dtype).removeprefix("torch.")

    def __init__(self, net: nn.Module, device: torch.device, dtype: torch.dtype):
        self.net, self.device, self.dtype = net, device, dtype

    def __call__(self, image: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(image).unsqueeze(0).to(self.device, self.dtype).contiguous(
            memory_format=torch.channels_last)
        with torch.inference_mode():
            logits = self.net(x, all_scales=False)[0]
            prob = torch.sigmoid(logits[:, 1] - logits[:, 0])
        return prob[0].float().cpu().numpy()


class _ExportedRunner(ABC):
    """Compiles lazily per input shape (the export needs one); a backend implements :meth:`_compile`."""

    name = ""

    def __init__(self, net: nn.Module, key: str, bf16: bool, int8: Int8 | None = None):
        self.net = net  # float32 copy, eval, batch norms folded
        self.key = key
        self.bf16 = bf16
        self.int8 = int8
        self._compiled: dict[tuple[int, ...], Any] = {}
        self._lock = threading.Lock()

    @property
    def precision(self) -> str:
        return "int8" if self.int8 is not None else "bfloat16" if self.bf16 else "float32"

    def _get(self, shape: tuple[int, ...]) -> Any:
        with self._lock:
            if shape not in self._compiled:
                path = export_onnx(self.net, shape, self.key)
                if self.int8 is not None:
                    path = self._quantized(path, shape)
                self._compiled[shape] = self._compile(path)
            return self._compiled[shape]

    def _quantized(self, path: Path, shape: tuple[int, ...]) -> Path:
        """The int8 graph of ``path``; the float32 one (logged, once) when quantization fails."""
        from slam_movable.segmentation.quantize import quantize_onnx

        images, tag = self.int8  # type: ignore[misc]
        try:
            return quantize_onnx(path, lambda: images(shape), tag)
        except Exception as exc:  # quantizer missing or failing: the float32 graph goes on
            log.warning("movable filter: int8 quantization of %s failed (%s: %s); running it in float32",
                        path.name, type(exc).__name__, exc)
            self.int8 = None
            return path

    @abstractmethod
    def _compile(self, path: Path) -> Any:
        """The backend's executable model of the ONNX file ``path``."""

    def prepare(self, shape: tuple[int, ...]) -> None:
        """Export and compile for ``shape`` now (the first frame need not pay for it)."""
        self._get(tuple(shape))


class OrtRunner(_ExportedRunner):
    name = "onnxruntime"

    def _compile(self, path: Path) -> Any:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = 1  # the two views run side by side, one thread each (as torch)
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    def __call__(self, image: np.ndarray) -> np.ndarray:
        sess = self._get(tuple(image.shape))
        out = sess.run(None, {"image": np.ascontiguousarray(image, dtype=np.float32)[None]})[0]
        return np.asarray(out[0], dtype=np.float32)


class OpenVinoRunner(_ExportedRunner):
    name = "openvino"

    def _compile(self, path: Path) -> Any:
        import openvino as ov

        core = ov.Core()
        # no CPU pinning: OpenVINO pins each model's single inference thread, and on this 2-core machine
        # it pinned both views' nets to the same core, so the two ran one after the other (parallel wall
        # 85 ms = the sum of the nets; unpinned 46-60 ms, docs/segmentation.md "Backends")
        conf: dict[str, Any] = {"INFERENCE_NUM_THREADS": 1, "PERFORMANCE_HINT": "LATENCY",
                                "ENABLE_CPU_PINNING": False}
        if self.int8 is None:  # a float hint would also run an int8 graph's convolutions in float (measured)
            conf["INFERENCE_PRECISION_HINT"] = "bf16" if self.bf16 else "f32"
        return core.compile_model(core.read_model(str(path)), "CPU", conf).create_infer_request()

    def __call__(self, image: np.ndarray) -> np.ndarray:
        req = self._get(tuple(image.shape))
        # share_inputs: the request reads the caller's array in place (no copy into its own tensor)
        req.infer({0: np.ascontiguousarray(image, dtype=np.float32)[None]}, share_inputs=True)
        return np.asarray(req.get_output_tensor(0).data[0], dtype=np.float32).copy()


def make_runner(backend: str, net: nn.Module, weights: Path | str, device: torch.device,
                dtype: torch.dtype, shape: tuple[int, ...] | None = None, int8: Int8 | None = None):
    """The runner of ``backend`` for ``net`` (float32, eval, folded) loaded from ``weights``; torch on
    a GPU, or when the backend is missing or fails (logged). ``shape`` (C, H, W): compile for it now.
    ``int8``: run the exported graph quantized to int8 (segmentation/quantize.py; torch ignores it)."""
    if backend == "torch" or device.type != "cpu":
        if int8 is not None:
            log.warning("movable filter: int8 inference needs the onnxruntime or openvino backend; "
                        "torch runs in %s", str(dtype).removeprefix("torch."))
        return _torch(net, device, dtype)
    try:
        key = file_digest(weights)
        bf16 = dtype == torch.bfloat16 and int8 is None
        cls = OrtRunner if backend == "onnxruntime" else OpenVinoRunner
        runner = cls(net, key, bf16, int8)
        if shape is not None:
            runner.prepare(tuple(shape))
        return runner
    except Exception as exc:  # missing package, export or compile failure: torch goes on
        log.warning("movable filter: inference backend '%s' unavailable for %s (%s: %s); using torch",
                    backend, Path(weights).name, type(exc).__name__, exc)
        return _torch(net, device, dtype)


def _torch(net: nn.Module, device: torch.device, dtype: torch.dtype) -> TorchRunner:
    # Module.to takes memory_format at run time (torch._C._nn._parse_to); torch's stubs leave it out
    net = net.to(device, dtype).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    return TorchRunner(net, device, dtype)
