"""Training speed on this machine: images/s of a training step at 320x320 and 384x512, the
forward+backward FLOP rate as a share of an fp32 GEMM measured in the same run, and the data
pipeline alone (decode, mosaic, jitter, collate) in images/s.

    .venv/bin/python bench/train_speed.py [--batch 16] [--steps 6] [--workers 2]

Target (issue 3): the data pipeline delivers >= 5x the images/s of the training step.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch
from results import record

from vswarm_train.augment import AugmentConfig
from vswarm_train.darknet import build_model
from vswarm_train.data import YoloDataset, collate, load_split, to_input
from vswarm_train.loss import build_targets, compute_loss
from vswarm_train.model import flops_per_image
from vswarm_train.schedule import make_optimizer
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train_config import Hyp

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def gemm_flops(n: int = 2048, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = min(_timed(lambda: torch.mm(a, b)) for _ in range(repeats))
    return 2 * n**3 / best


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def train_step_rate(
    batch: int, height: int, width: int, steps: int, targets: torch.Tensor
) -> float:
    """Images/s of forward + loss + backward + SGD step on random images."""
    model = build_model(CFG)
    model.train()
    opt = make_optimizer(model, Hyp())
    x = torch.rand(batch, 3, height, width)
    layers = model.yolo_layers

    def step() -> None:
        heads = model(x)
        lt = build_targets(
            targets,
            [h.shape[2:4] for h in heads],
            [y.anchors for y in layers],
            [y.stride for y in layers],
        )
        compute_loss(heads, lt).total.backward()
        opt.step()
        opt.zero_grad()

    step()  # warm-up
    seconds = min(_timed(step) for _ in range(steps))
    return batch / seconds


def pipeline_rate(data: Path, size: int, batch: int, workers: int, batches: int) -> float:
    ds = YoloDataset(load_split(data, "train"), size, AugmentConfig())
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=batch,
        shuffle=True,
        num_workers=workers,
        collate_fn=collate,
        persistent_workers=workers > 0,
    )
    it = iter(loader)
    next(it)  # start the workers
    t0, n = time.perf_counter(), 0
    for _ in range(batches):
        images, *_ = next(it)
        to_input(images, "cpu")
        n += len(images)
    return n / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    gemm = gemm_flops()
    print(
        f"fp32 GEMM (2048^3, torch {torch.__version__}, {torch.get_num_threads()} threads): "
        f"{gemm / 1e9:.0f} GFLOP/s"
    )
    targets = torch.tensor([[k, 0, 0.5, 0.5, 0.1, 0.1] for k in range(args.batch)])
    model = build_model(CFG)
    rates = {}
    for h, w in ((320, 320), (384, 512)):
        rate = train_step_rate(args.batch, h, w, args.steps, targets)
        flops = 3 * flops_per_image(model, h, w) * rate  # backward ~ 2x forward
        rates[(h, w)] = rate
        record(
            "train_speed",
            f"train step {w}x{h}, batch {args.batch}",
            flops / 1e9,
            "GFLOP/s",
            "fp32 GEMM 2048^3",
            gemm / 1e9,
        )
        print(
            f"train step {w}x{h}, batch {args.batch}: {rate:.1f} img/s, "
            f"{flops / 1e9:.0f} GFLOP/s = {flops / gemm:.2f} of the GEMM rate"
        )
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "ds", 240, 0, FlightConfig())
        pipe = pipeline_rate(data, 320, args.batch, args.workers, batches=8)
    ratio = pipe / rates[(320, 320)]
    record(
        "train_speed",
        f"data pipeline at 320, {args.workers} workers",
        pipe,
        "img/s",
        "training step at 320",
        rates[(320, 320)],
        ">= 5",
    )
    print(
        f"data pipeline (720x540 PNG decode, mosaic, jitter, collate; {args.workers} workers) "
        f"at 320: {pipe:.1f} img/s = {ratio:.1f}x the 320 training step (target >= 5x)"
    )
    return 0 if ratio >= 5 else 1


if __name__ == "__main__":
    sys.exit(main())
