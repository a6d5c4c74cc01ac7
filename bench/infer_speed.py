"""Inference speed of a batch of 4 at 512x384 on this CPU: PyTorch eager, PyTorch with fused BN,
and onnxruntime on the exported ONNX file, median latency and images/s in one run.

    .venv/bin/python bench/infer_speed.py [--repeats 20] [--profile]

Target (issue 5, restated in issue 28): onnxruntime's convolution FLOP rate >= 0.8 of this
machine's fp32 GEMM rate, measured in the same run (issue 5 asked for 3x eager: a runtime near
the GEMM rate has nothing left to gain, so a ratio to eager says how slow eager is, not how fast
the runtime could be). Every runtime's rate is printed beside the GEMM rate.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import onnxruntime
import torch
from results import record
from train_speed import gemm_flops  # bench/, beside this file

from vswarm_train.darknet import build_model
from vswarm_train.export import ExportConfig, export
from vswarm_train.model import flops_per_image

# Issue 5 asked for onnxruntime >= 3x eager; issue 28 restates it from what bounds it: a runtime
# that runs the convolutions near the machine's GEMM rate has nothing left to gain, however far
# eager is behind, so the target is a share of the GEMM rate measured in the same run.
GEMM_SHARE = 0.8
CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def median_ms(fn, repeats: int) -> float:
    for _ in range(3):  # warm-up
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def print_operator_shares(onnx_path: Path, feed: dict, tmp: Path, runs: int = 10) -> None:
    """onnxruntime's own profile: the share of kernel time per operator type."""
    options = onnxruntime.SessionOptions()
    options.enable_profiling = True
    options.profile_file_prefix = str(tmp / "ort_profile")
    session = onnxruntime.InferenceSession(str(onnx_path), options, ["CPUExecutionProvider"])
    for _ in range(runs):
        session.run(None, feed)
    events = json.loads(Path(session.end_profiling()).read_text())
    per_op: dict[str, float] = defaultdict(float)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            per_op[e["args"]["op_name"]] += e["dur"]
    total = sum(per_op.values())
    print("onnxruntime kernel time by operator type:")
    for op, us in sorted(per_op.items(), key=lambda kv: -kv[1])[:6]:
        print(f"  {op:12s} {100 * us / total:5.1f} %  {us / runs / 1000:6.2f} ms per batch")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--profile", action="store_true", help="also print onnxruntime's time per operator type"
    )
    args = parser.parse_args()
    torch.manual_seed(0)
    x = torch.rand(4, 3, 384, 512)
    with tempfile.TemporaryDirectory() as tmp:
        weights = Path(tmp) / "w.pt"
        torch.save({"model": build_model(CFG).state_dict()}, weights)
        export(weights, CFG, ExportConfig(formats=("onnx",), project=Path(tmp)), log=lambda _: None)
        session = onnxruntime.InferenceSession(
            str(Path(tmp) / "exp" / "yolov3_tiny.onnx"), providers=["CPUExecutionProvider"]
        )
        eager = build_model(CFG).eval()
        eager.load_state_dict(torch.load(weights, weights_only=True)["model"])
        fused = build_model(CFG).eval()
        fused.load_state_dict(torch.load(weights, weights_only=True)["model"])
        fused.fuse()
        feed = {"images": x.numpy()}
        with torch.inference_mode():
            results = {
                "PyTorch eager": median_ms(lambda: eager(x), args.repeats),
                "PyTorch fused BN": median_ms(lambda: fused(x), args.repeats),
                "onnxruntime": median_ms(lambda: session.run(None, feed), args.repeats),
            }
        if args.profile:
            print_operator_shares(Path(tmp) / "exp" / "yolov3_tiny.onnx", feed, Path(tmp))
    flops = 4 * flops_per_image(eager, 384, 512)
    gemm = gemm_flops()
    print(
        f"batch 4 at 512x384 ({flops / 1e9:.1f} GFLOP), torch {torch.__version__} "
        f"({torch.get_num_threads()} threads), onnxruntime {onnxruntime.__version__}; "
        f"fp32 GEMM (2048^3) {gemm / 1e9:.0f} GFLOP/s"
    )
    for name, ms in results.items():
        rate = flops / (ms / 1000)
        print(
            f"  {name:17s} {ms:7.1f} ms  {4000 / ms:6.1f} img/s  "
            f"{results['PyTorch eager'] / ms:.2f}x eager  {rate / 1e9:4.0f} GFLOP/s = "
            f"{rate / gemm:.2f} of GEMM"
        )
    for name in ("PyTorch fused BN", "onnxruntime"):
        record(
            "infer_speed",
            f"{name}, batch 4 at 512x384",
            4000 / results[name],
            "img/s",
            "PyTorch eager",
            4000 / results["PyTorch eager"],
        )
    ort_rate = flops / (results["onnxruntime"] / 1000)
    record(
        "infer_speed",
        "onnxruntime's convolution FLOP rate, batch 4 at 512x384",
        ort_rate / 1e9,
        "GFLOP/s",
        "fp32 GEMM 2048^3",
        gemm / 1e9,
        f">= {GEMM_SHARE}",
    )
    share = ort_rate / gemm
    print(f"onnxruntime at {share:.2f} of this machine's GEMM rate (target >= {GEMM_SHARE})")
    return 0 if share >= GEMM_SHARE else 1


if __name__ == "__main__":
    sys.exit(main())
