"""The two segmentation nets (paper Sec. III-A, Fig. 2) and the inference wrapper.

``FrontViewNet``: the deconvolutional design the paper cites. A first 7x15 convolution with stride
1:2 along the width (64 x W -> 64 x W/2), two more stride-2 downsamplings, and an expansive path of
transposed convolutions that recovers them with skip connections; three heads give two-class logits
at 1/4, 1/2 and full resolution (the three partial losses).

``BevNet``: a U-Net with 5 contractive and 5 expansive levels; after every change of resolution a
fire module (1x1 squeeze, then parallel 1x1 and 3x3 expands, concatenated); skips between levels
of equal size; five heads give logits at 1/16 ... full resolution (the five partial losses). Inputs of
any size are padded to a multiple of 32 and the outputs cropped back.

Both use He (Kaiming) initialisation. Channel widths are ours (``cfg.segmentation.fv_channels`` /
``bev_channels``), kept small for the CPU budget; parameter counts are in ``docs/segmentation.md``.
At inference, batch norms are folded into the convolutions and the nets run channels-last under
``torch.inference_mode``, in bfloat16 where the processor has it natively (``inference_dtype``), the
two views side by side (``parallel_views``).
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from slam_movable.errors import ConfigError
from slam_movable.segmentation.projection import BEV_CHANNELS, FV_CHANNELS, BevGrid, FrontViewGrid
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config

N_CLASSES = 2  # static, movable


def _pair(v: Sequence[int]) -> tuple[int, int]:
    """Two ints of a pair (a checkpoint's arch holds lists)."""
    a, b = v
    return int(a), int(b)


def conv_bn(cin: int, cout: int, kernel: int | tuple[int, int] = 3,
            stride: int | tuple[int, int] = 1) -> nn.Sequential:
    """Convolution ('same' padding for odd kernels) + batch norm + ReLU."""
    k = (kernel, kernel) if isinstance(kernel, int) else _pair(kernel)
    pad = (k[0] // 2, k[1] // 2)
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride=stride, padding=pad, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _conv1(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Fire(nn.Module):
    """SqueezeNet fire module: 1x1 squeeze to ``cout // 2``, then 1x1 and 3x3 expands of ``cout // 2``
    each, concatenated (``cout`` channels out)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        s = max(cout // 2, 2)
        e = cout // 2
        self.squeeze = _conv1(cin, s)
        self.expand1 = _conv1(s, e)
        self.expand3 = nn.Sequential(nn.Conv2d(s, cout - e, 3, padding=1, bias=False),
                                     nn.BatchNorm2d(cout - e), nn.ReLU(inplace=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.squeeze(x)
        return torch.cat([self.expand1(x), self.expand3(x)], dim=1)


def he_init(module: nn.Module) -> None:
    """He (Kaiming normal, fan-out, ReLU) initialisation of every convolution; BN to identity."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


class FrontViewNet(nn.Module):
    """Front-view net: input (B, 2, H, W) with H divisible by 4 and W by 8; outputs a list of logits
    [(B, 2, H, W), (B, 2, H, W/2), (B, 2, H/2, W/4)] (full resolution first)."""

    DOWNSAMPLINGS = 2  # after the first layer's 1:2 stride (paper.front_view.downsamplings)
    N_HEADS = 3  # one partial loss each (paper.front_view.n_losses)

    def __init__(self, channels: tuple[int, int, int] = (16, 24, 32), first_kernel: tuple[int, int] = (7, 15),
                 first_stride: tuple[int, int] = (1, 2), in_channels: int = FV_CHANNELS,
                 fuse_kernels: tuple[int, int] = (3, 3)):
        super().__init__()
        c1, c2, c3 = channels
        k1, k2 = fuse_kernels  # the skip joins at H x W/2 and H/2 x W/4 (1: a 1x1 join, far cheaper)
        self.arch = {"channels": list(channels), "first_kernel": list(first_kernel),
                     "first_stride": list(first_stride), "in_channels": in_channels,
                     "fuse_kernels": [k1, k2]}
        self.stem = conv_bn(in_channels, c1, _pair(first_kernel), _pair(first_stride))  # H x W/2
        self.down1 = nn.Sequential(conv_bn(c1, c2, 3, 2), conv_bn(c2, c2))  # H/2 x W/4
        self.down2 = nn.Sequential(conv_bn(c2, c3, 3, 2), conv_bn(c3, c3))  # H/4 x W/8
        self.up2 = nn.ConvTranspose2d(c3, c2, 2, stride=2)
        self.fuse2 = conv_bn(2 * c2, c2, k2)  # H/2 x W/4
        self.up1 = nn.ConvTranspose2d(c2, c1, 2, stride=2)
        self.fuse1 = conv_bn(2 * c1, c1, k1)  # H x W/2
        self.head2 = nn.Conv2d(c2, N_CLASSES, 1)
        self.head1 = nn.Conv2d(c1, N_CLASSES, 1)
        # Recover the first layer's 1:2 stride: a transposed conv straight to the full-width logits.
        self.head0 = nn.ConvTranspose2d(c1, N_CLASSES, _pair(first_stride), stride=_pair(first_stride))
        he_init(self)

    def forward(self, x: torch.Tensor, all_scales: bool = True) -> list[torch.Tensor]:
        s0 = self.stem(x)
        s1 = self.down1(s0)
        s2 = self.down2(s1)
        d1 = self.fuse2(torch.cat([self.up2(s2), s1], dim=1))
        d0 = self.fuse1(torch.cat([self.up1(d1), s0], dim=1))
        full = self.head0(d0)
        if not all_scales:
            return [full]
        return [full, self.head1(d0), self.head2(d1)]


class BevNet(nn.Module):
    """BEV U-Net: input (B, 6, H, W); outputs a list of 5 logit maps, full resolution first, then
    1/2, 1/4, 1/8, 1/16."""

    def __init__(self, channels: tuple[int, ...] = (8, 12, 16, 24, 32), in_channels: int = BEV_CHANNELS):
        super().__init__()
        ch = list(channels)
        self.levels = len(ch)
        self.arch = {"channels": ch, "in_channels": in_channels}
        self.stem = conv_bn(in_channels, ch[0])
        widths = [ch[0], *ch]  # width at resolution 1, 1/2, ..., 1/32
        self.down = nn.ModuleList(
            nn.Sequential(conv_bn(widths[i], widths[i + 1], 3, 2), Fire(widths[i + 1], widths[i + 1]))
            for i in range(self.levels))
        self.up = nn.ModuleList(nn.ConvTranspose2d(widths[i + 1], widths[i], 2, stride=2)
                                for i in reversed(range(self.levels)))
        self.fuse = nn.ModuleList(Fire(2 * widths[i], widths[i]) for i in reversed(range(self.levels)))
        self.heads = nn.ModuleList(nn.Conv2d(widths[i], N_CLASSES, 1) for i in reversed(range(self.levels)))
        he_init(self)

    def forward(self, x: torch.Tensor, all_scales: bool = True) -> list[torch.Tensor]:
        h, w = x.shape[-2:]
        m = 2 ** self.levels
        ph, pw = (-h) % m, (-w) % m
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        skips = [self.stem(x)]
        for down in self.down:
            skips.append(down(skips[-1]))
        y = skips.pop()
        outs = []
        for j, (up, fuse, head) in enumerate(zip(self.up, self.fuse, self.heads, strict=True)):
            y = fuse(torch.cat([up(y), skips.pop()], dim=1))
            if all_scales or j == self.levels - 1:
                outs.append(head(y))
        outs = outs[::-1]  # full resolution first
        if ph or pw:
            outs = [o[..., : -(-h // 2 ** k), : -(-w // 2 ** k)] for k, o in enumerate(outs)] if all_scales \
                else [outs[0][..., :h, :w]]
        return outs


def build_net(view: str, cfg: Config) -> nn.Module:
    """A fresh (He-initialised) net for ``view`` ("fv" or "bev") with the configured widths and the
    paper's first layer and input channels; ConfigError when ``configs/paper.yaml`` asks for a structure
    the net does not have (:func:`check_paper_structure`)."""
    if view == "fv":
        fv = cfg.paper.front_view
        net: nn.Module = FrontViewNet(cfg.segmentation.fv_channels, fv.first_kernel, fv.first_stride,
                                      fv.channels, cfg.segmentation.fv_fuse_kernels)
    elif view == "bev":
        net = BevNet(tuple(cfg.segmentation.bev_channels), cfg.paper.birds_eye_view.channels)
    else:
        raise ConfigError(f"unknown view '{view}' (choose fv or bev)")
    check_paper_structure(view, net, cfg)
    return net


def check_paper_structure(view: str, net: nn.Module, cfg: Config) -> None:
    """The paper's net constants (``paper.front_view`` / ``paper.birds_eye_view``: input channels, which
    the projection makes, resolution decreases or levels, partial losses) against the net built and its
    projection: a ConfigError names the key that disagrees, so that no constant of paper.yaml is
    silently ignored."""
    got: dict[str, int]
    if view == "fv":
        fv, pre = cfg.paper.front_view, "paper.front_view"
        got = {"channels": FV_CHANNELS, "downsamplings": FrontViewNet.DOWNSAMPLINGS,
               "n_losses": FrontViewNet.N_HEADS}
        want = {"channels": fv.channels, "downsamplings": fv.downsamplings, "n_losses": fv.n_losses}
        where = "the front-view net (and its projection)"
    else:
        bev, pre = cfg.paper.birds_eye_view, "paper.birds_eye_view"
        assert isinstance(net, BevNet)
        got = {"channels": BEV_CHANNELS, "levels": int(net.levels), "n_losses": len(net.heads)}
        want = {"channels": bev.channels, "levels": bev.levels, "n_losses": bev.n_losses}
        where = "the BEV net (levels = len(segmentation.bev_channels); channels: its projection)"
    bad = [f"{pre}.{k} = {want[k]} but {where} has {got[k]}" for k in want if want[k] != got[k]]
    if bad:
        raise ConfigError("; ".join(bad))


def net_from_arch(view: str, arch: dict[str, Any]) -> nn.Module:
    if view == "fv":
        return FrontViewNet(tuple(arch["channels"]), tuple(arch["first_kernel"]), tuple(arch["first_stride"]),
                            arch["in_channels"], _pair(arch.get("fuse_kernels", (3, 3))))  # older: 3x3
    return BevNet(tuple(arch["channels"]), arch["in_channels"])


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def fold_batchnorm(net: nn.Module) -> nn.Module:
    """Fold every (Conv2d, BatchNorm2d) pair of our ``conv_bn`` / Fire blocks into the convolution (for
    inference; the net must be in eval mode). Returns the same module, changed in place."""
    for mod in net.modules():
        if not isinstance(mod, nn.Sequential):
            continue
        children = list(mod.children())
        for i in range(len(children) - 1):
            conv, bn = children[i], children[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                mean, var = bn.running_mean, bn.running_var
                if mean is None or var is None:  # no running statistics (batch statistics): nothing to fold
                    continue
                scale = bn.weight / torch.sqrt(var + bn.eps)
                with torch.no_grad():
                    conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
                    bias = bn.bias - mean * scale
                    if conv.bias is None:
                        conv.bias = nn.Parameter(bias.clone())
                    else:
                        conv.bias.copy_(conv.bias * scale + bias)
                mod[i + 1] = nn.Identity()
    return net


def save_checkpoint(path: Path | str, view: str, net: nn.Module, grid: FrontViewGrid | BevGrid,
                    meta: dict[str, Any], extra: dict[str, Any] | None = None) -> None:
    """Write a checkpoint: view, architecture, projection geometry, weights, metadata (+ ``extra``,
    e.g. optimiser state for resuming)."""
    state = {"view": view, "arch": net.arch, "grid": grid.to_dict(),
             "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}, "meta": meta}
    if extra:
        state.update(extra)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    try:
        return torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ConfigError(f"{path}: weights file not found") from None
    except Exception as exc:  # a corrupt or foreign file
        raise ConfigError(f"{path}: not a slam-movable segmentation checkpoint ({exc})") from exc


@overload
def load_net(path: Path | str, view: Literal["fv"]) -> tuple[nn.Module, FrontViewGrid, dict]:
    ...


@overload
def load_net(path: Path | str, view: Literal["bev"]) -> tuple[nn.Module, BevGrid, dict]:
    ...


@overload
def load_net(path: Path | str, view: str | None = None) -> tuple[nn.Module, FrontViewGrid | BevGrid, dict]:
    ...


def load_net(path: Path | str, view: str | None = None) -> tuple[nn.Module, FrontViewGrid | BevGrid, dict]:
    """Net (eval mode), its projection grid and metadata from a checkpoint."""
    ck = load_checkpoint(path)
    if not isinstance(ck, dict) or "state_dict" not in ck or "view" not in ck:
        raise ConfigError(f"{path}: not a slam-movable segmentation checkpoint")
    if view is not None and ck["view"] != view:
        raise ConfigError(f"{path}: holds a '{ck['view']}' net, expected '{view}'")
    net = net_from_arch(ck["view"], ck["arch"])
    net.load_state_dict(ck["state_dict"])
    net.eval()
    grid = FrontViewGrid.from_dict(ck["grid"]) if ck["view"] == "fv" else BevGrid.from_dict(ck["grid"])
    return net, grid, ck.get("meta", {})


def pick_device(setting: str) -> torch.device:
    if setting == "cuda" or (setting == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


@dataclass
class Prediction:
    """Per-point p(movable) of each view (NaN where the view does not see the point), the per-pixel
    probability maps, and timings in ms."""

    p_fv: np.ndarray
    p_bev: np.ndarray
    fv_map: np.ndarray
    bev_map: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: made by the geometry-only pair (a scan without reflectivity, or outside the first pair's
    #: reflectivity domain; MovableFilter.predict sets it)
    geometry: bool = False


def movable_probability(logits: torch.Tensor) -> torch.Tensor:
    """p(movable) from two-class logits (B, 2, H, W) -> (B, H, W) (softmax of two = sigmoid of the
    difference)."""
    return torch.sigmoid(logits[:, 1] - logits[:, 0])


def inference_dtype(setting: str, device: torch.device) -> torch.dtype:
    """The nets' inference precision: ``bfloat16`` / ``float32``, or ``auto`` = bfloat16 where the
    processor computes it natively (CUDA; x86 with AVX512-BF16 or AMX), else float32 (emulated bf16
    is slower than float32)."""
    if setting == "float32":
        return torch.float32
    if setting == "bfloat16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16
    cpu = torch.cpu
    native = any(getattr(cpu, name, lambda: False)() for name in ("_is_avx512_bf16_supported",
                                                                     "_is_amx_tile_supported"))
    return torch.bfloat16 if native else torch.float32


def _grid_digest(grid: FrontViewGrid | BevGrid) -> str:
    """A short hash of a projection grid (the int8 calibration's images depend on it)."""
    return hashlib.sha256(json.dumps(grid.to_dict(), sort_keys=True).encode()).hexdigest()[:8]


class DualViewPredictor:
    """Both nets with their projections: ``predict(frame)`` gives per-point probabilities.

    With ``parallel=True`` the bird's-eye-view branch (projection, net, read-back) runs in a worker
    thread while the calling thread runs the front-view branch: torch and most numpy kernels release
    the GIL, so on two cores the views cost about the slower one, not their sum. Each branch then
    uses one torch thread (intra-op threads of two concurrent nets would only fight for the cores).
    """

    def __init__(self, fv_net: nn.Module, fv_grid: FrontViewGrid, bev_net: nn.Module, bev_grid: BevGrid,
                 device: torch.device | None = None, meta: dict[str, Any] | None = None,
                 parallel: bool = False, dtype: torch.dtype = torch.float32, backend: str = "torch",
                 weights: tuple[Path | str, Path | str] | None = None,
                 int8: tuple[Callable[[], Sequence[Frame]], str, Sequence[str]] | None = None):
        """``int8``: (the calibration scans, the calibration's tag, the views) to run those views'
        exported nets in int8 (``segmentation.inference_int8``; segmentation/quantize.py); the scans are
        cast only when a net's int8 graph is not cached yet, once for both views."""
        from slam_movable.segmentation.backends import make_runner

        self.device = device or torch.device("cpu")
        self.dtype = dtype
        self.fv_net = fold_batchnorm(fv_net.eval())
        self.bev_net = fold_batchnorm(bev_net.eval())
        self.fv_grid = fv_grid
        self.bev_grid = bev_grid
        if weights is None:  # nets not from files: nothing to key an export by
            backend = "torch"
        w = weights or ("", "")
        self._calib: list[Frame] | None = None
        self._calib_lock = threading.Lock()
        q: dict[str, Any] = {"fv": None, "bev": None}
        if int8 is not None:
            frames, tag, views = int8
            for view, grid in (("fv", fv_grid), ("bev", bev_grid)):
                if view in views:
                    q[view] = (partial(self._calibration_images, view, frames),
                               f"{tag}-{_grid_digest(grid)}")
        self.runners = {"fv": make_runner(backend, self.fv_net, w[0], self.device, dtype, int8=q["fv"]),
                        "bev": make_runner(backend, self.bev_net, w[1], self.device, dtype, int8=q["bev"])}
        self.meta = meta or {}
        self.parallel = parallel
        self._pool = None
        if parallel:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bev-view")

    @classmethod
    def load(cls, cfg: Config, fv_path: Path | str, bev_path: Path | str,
             calibration: Callable[[], Sequence[Frame]] | None = None) -> DualViewPredictor:
        """The pair of nets in ``fv_path`` / ``bev_path``, run as ``cfg.segmentation`` says;
        ``calibration``: the scans int8 inference is calibrated on (needed with ``inference_int8``)."""
        fv_net, fv_grid, fv_meta = load_net(fv_path, "fv")
        bev_net, bev_grid, bev_meta = load_net(bev_path, "bev")
        seg = cfg.segmentation
        device = pick_device(seg.device)
        parallel = seg.parallel_views and device.type == "cpu"
        if device.type == "cpu":
            if parallel:
                torch.set_num_threads(1)
            elif seg.num_threads > 0:
                torch.set_num_threads(seg.num_threads)
        # The BEV net is fully convolutional (trained on crops): at inference a full-mode grid may span
        # another extent than the training cast, at the same cell size.
        run_grid = bev_grid
        # inference settings, not a net's: the emitter search and the foreign-sensor test
        fv_grid = replace(fv_grid, emitter_search_m=seg.ringless_emitter_height_m,
                          max_outside=seg.ring_fallback_max_outside)
        r = seg.bev_inference_range_m
        if r and bev_grid.x_min < 0:  # full mode: square around the sensor
            run_grid = replace(bev_grid, x_min=-r, x_max=r, y_min=-r, y_max=r)
        dtype = inference_dtype(seg.inference_dtype, device)
        int8 = None
        if seg.inference_int8:
            from slam_movable.segmentation.quantize import calibration_tag

            if calibration is None:
                raise ConfigError(f"segmentation.inference_int8 {list(seg.inference_int8)}: int8 inference "
                                  "needs calibration scans, and none were given to the filter")
            int8 = (calibration, calibration_tag(cfg), seg.inference_int8)
        return cls(fv_net, fv_grid, bev_net, run_grid, device, {"fv": fv_meta, "bev": bev_meta}, parallel,
                   dtype, seg.inference_backend, (fv_path, bev_path), int8)

    @property
    def backend(self) -> dict[str, str]:
        """The backend each view runs on (after any fallback)."""
        return {v: r.name for v, r in self.runners.items()}

    @property
    def precision(self) -> dict[str, str]:
        """The precision each view runs in: float32, bfloat16 or int8 (after any fallback)."""
        return {v: r.precision for v, r in self.runners.items()}

    def _calibration_images(self, view: str, frames: Callable[[], Sequence[Frame]],
                            shape: tuple[int, ...]) -> list[np.ndarray]:
        """The calibration scans projected into ``view`` (cast once, shared by both views)."""
        with self._calib_lock:
            if self._calib is None:
                self._calib = list(frames())
        grid = self.fv_grid if view == "fv" else self.bev_grid
        return [grid.project(f).image for f in self._calib]

    def _run(self, view: str, image: np.ndarray) -> np.ndarray:
        runner = self.runners[view]
        try:
            return runner(image)
        except Exception as exc:
            if runner.name == "torch":
                raise
            from slam_movable.segmentation.backends import _torch, log

            log.warning("movable filter: inference backend '%s' failed on the %s net (%s: %s); using torch",
                        runner.name, view, type(exc).__name__, exc)
            self.runners[view] = _torch(runner.net, self.device, self.dtype)
            return self.runners[view](image)

    def _branch(self, view: str, frame: Frame, pooled: bool = False
                ) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        """One view's projection, net and read-back; ``pooled``: run in the worker thread of
        ``parallel_views``, whose CPU time it then reports as ``pool_cpu`` (the caller's thread does
        not see it)."""
        grid = self.fv_grid if view == "fv" else self.bev_grid
        c0 = time.thread_time()
        t0 = time.perf_counter()
        proj = grid.project(frame)
        t1 = time.perf_counter()
        prob_map = self._run(view, proj.image)
        t2 = time.perf_counter()
        per_point = proj.gather(prob_map)
        t3 = time.perf_counter()
        timings = {f"{view}_projection": (t1 - t0) * 1e3, f"{view}_net": (t2 - t1) * 1e3,
                   f"{view}_gather": (t3 - t2) * 1e3}
        if pooled:
            timings["pool_cpu"] = (time.thread_time() - c0) * 1e3
        return per_point, prob_map, timings

    def predict(self, frame: Frame) -> Prediction:
        t0 = time.perf_counter()
        if self._pool is not None:
            bev_job = self._pool.submit(self._branch, "bev", frame, True)
            p_fv, fv_map, t_fv = self._branch("fv", frame)
            p_bev, bev_map, t_bev = bev_job.result()
        else:
            p_fv, fv_map, t_fv = self._branch("fv", frame)
            p_bev, bev_map, t_bev = self._branch("bev", frame)
        timings = {**t_fv, **t_bev, "views": (time.perf_counter() - t0) * 1e3}
        return Prediction(p_fv, p_bev, fv_map, bev_map, timings)
