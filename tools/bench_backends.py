#!/usr/bin/env python
"""Inference backends of the movable filter's two nets: torch, ONNX Runtime, OpenVINO (not a test).

    .venv/bin/python tools/bench_backends.py --data bench --sequence 04 --frames 10 \\
        [--reps 3] [--json PATH]

For each backend and precision (int8: segmentation/quantize.py, both nets per net; the whole filter with
the front-view net in int8, and with both): per-net forward ms (median over the frames, one thread, the
image of the shipped projection), the largest |p - p_torch_float32| over all pixels, the share of pixels
whose p >= 0.5 decision differs from torch float32, and the whole filter's ms per frame (both views side
by side as configured, fusion included). Repeated ``--reps`` times one after the other in one process;
the table gives each figure's range. The first call of an exported backend (export + compile, cached per
weight hash) is excluded.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from slam_movable.config import default_config  # noqa: E402
from slam_movable.io import open_dataset  # noqa: E402
from slam_movable.jsonio import write_json  # noqa: E402
from slam_movable.loops.frontend import int8_calibration  # noqa: E402
from slam_movable.segmentation.backends import make_runner  # noqa: E402
from slam_movable.segmentation.filter import WEIGHTS_DIR, MovableFilter  # noqa: E402
from slam_movable.segmentation.nets import fold_batchnorm, inference_dtype, load_net  # noqa: E402

VARIANTS = (("torch", "float32"), ("torch", "bfloat16"), ("onnxruntime", "float32"),
            ("openvino", "float32"), ("openvino", "bfloat16"), ("onnxruntime", "int8"), ("openvino", "int8"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--sequence", default="04")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = default_config()
    ds = open_dataset(args.data, sequence=args.sequence)
    idx = np.linspace(0, len(ds) - 1, min(args.frames, len(ds))).astype(int)
    frames = [ds[int(i)] for i in idx]
    base = MovableFilter.from_config(cfg, "learned").predictor  # the shipped projections (run grid)
    grids = {"fv": base.fv_grid, "bev": base.bev_grid}
    images = {v: [grids[v].project(f).image for f in frames] for v in grids}
    seg = cfg.segmentation
    paths = {"fv": WEIGHTS_DIR / seg.fv_weights, "bev": WEIGHTS_DIR / seg.bev_weights}
    native_bf16 = inference_dtype("auto", torch.device("cpu")) == torch.bfloat16
    out: dict = {"uptime": os.popen("uptime").read().strip(), "frames": len(frames),
                 "native_bf16": native_bf16, "nets": {}, "filter": {}, "filter_cpu": {}}
    ref: dict[str, list[np.ndarray]] = {}
    for rep in range(args.reps):
        for backend, prec in VARIANTS:
            dtype = torch.bfloat16 if prec == "bfloat16" else torch.float32
            name = f"{backend}/{prec}"
            int8_views: dict[str, object] = {}
            if prec == "int8":  # both nets quantized (segmentation/quantize.py), calibrated as configured
                qcfg = cfg.replace("segmentation", inference_backend=backend, inference_dtype="float32",
                                   inference_int8=("fv", "bev"))
                qfilt = MovableFilter.from_config(qcfg, "learned", calibration=int8_calibration(qcfg))
                int8_views = dict(qfilt.predictor.runners)
            for view in ("fv", "bev"):
                net = fold_batchnorm(load_net(paths[view], view)[0].eval())
                run = int8_views.get(view) or make_runner(backend, net, paths[view], torch.device("cpu"),
                                                          dtype)
                if run.name != backend:
                    print(f"{name}: not available, skipped")
                    break
                run(images[view][0])  # export / compile / warm up
                ms, probs = [], []
                cpu = []
                for im in images[view]:
                    t0, c0 = time.perf_counter(), time.process_time()
                    probs.append(run(im))
                    ms.append((time.perf_counter() - t0) * 1e3)
                    cpu.append((time.process_time() - c0) * 1e3)
                if name == "torch/float32" and view not in ref:
                    ref[view] = probs
                diff = max(float(np.max(np.abs(p - r))) for p, r in zip(probs, ref[view], strict=True))
                flips = float(np.mean([np.mean((p >= 0.5) != (r >= 0.5)) for p, r in
                                       zip(probs, ref[view], strict=True)]))
                rec = out["nets"].setdefault(f"{name}/{view}",
                                             {"ms": [], "max_abs_diff": diff, "flip_share": flips})
                rec["ms"].append(float(np.median(ms)))
                rec.setdefault("cpu_ms", []).append(float(np.median(cpu)))
            if backend == "torch" and prec == "bfloat16" and not native_bf16:
                continue
            for views in ((("fv",), ("fv", "bev")) if prec == "int8" else ((),)):
                fcfg = cfg.replace("segmentation", inference_backend=backend, inference_int8=views,
                                   inference_dtype="bfloat16" if prec == "bfloat16" else "float32")
                filt = MovableFilter.from_config(fcfg, "learned", calibration=int8_calibration(fcfg))
                if set(filt.predictor.backend.values()) != {backend}:
                    continue
                filt(frames[0])
                ms, cpu = [], []
                for f in frames:
                    t0, c0 = time.perf_counter(), time.process_time()
                    filt(f)
                    ms.append((time.perf_counter() - t0) * 1e3)
                    cpu.append((time.process_time() - c0) * 1e3)  # both views' threads together
                fname = f"{name} ({'+'.join(views)})" if views else name
                out["filter"].setdefault(fname, []).append(float(np.mean(ms)))
                out["filter_cpu"].setdefault(fname, []).append(float(np.mean(cpu)))
        print(f"rep {rep + 1}/{args.reps} done")
    print(out["uptime"])
    print(f"{'variant/net':<28} {'wall ms (range)':>16} {'CPU ms (range)':>16} {'max|dp|':>9} {'flips':>8}")
    for k, r in out["nets"].items():
        print(f"{k:<28} {min(r['ms']):>7.1f}-{max(r['ms']):<8.1f} {min(r['cpu_ms']):>7.1f}-"
              f"{max(r['cpu_ms']):<8.1f} {r['max_abs_diff']:>9.2e} {r['flip_share']:>8.2e}")
    print(f"{'whole filter, per frame':<28} {'wall ms (range)':>16} {'CPU ms (range)':>16}")
    for k, v in out["filter"].items():
        c = out["filter_cpu"][k]
        print(f"{k:<28} {min(v):>7.1f}-{max(v):<8.1f} {min(c):>7.1f}-{max(c):<8.1f}")
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
