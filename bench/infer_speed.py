"""Inference speed of a batch of 4 at 512x384 on this CPU: PyTorch eager, PyTorch with fused BN,
and onnxruntime on the exported ONNX file, median latency and images/s in one run.

    .venv/bin/python bench/infer_speed.py [--repeats 20]

Target (issue 5): onnxruntime at least 3x eager.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import onnxruntime
import torch

from vswarm_train.darknet import build_model
from vswarm_train.export import ExportConfig, export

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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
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
    print(
        f"batch 4 at 512x384, torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"onnxruntime {onnxruntime.__version__}"
    )
    for name, ms in results.items():
        print(
            f"  {name:17s} {ms:7.1f} ms  {4000 / ms:6.1f} img/s  "
            f"{results['PyTorch eager'] / ms:.2f}x eager"
        )
    ratio = results["PyTorch eager"] / results["onnxruntime"]
    print(f"onnxruntime / eager: {ratio:.2f}x (target >= 3x)")
    return 0 if ratio >= 3 else 1


if __name__ == "__main__":
    sys.exit(main())
