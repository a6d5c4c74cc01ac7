"""Evaluation cost beside inference: for 2,000 images at 512x384 on this CPU, the time
`vswarm eval` spends on everything but the model (NMS, mapping to original pixels, matching,
pycocotools AP, precision/recall) against the model's inference time, in one run.

    .venv/bin/python bench/eval_speed.py [--images 2000] [--weights best.pt]

Inference runs the fused PyTorch model on every batch of 4 (images from a synthetic dataset,
reused cyclically); the evaluation is `evaluate_split` fed those same decoded rows from memory,
so its time holds no inference and no image decoding. Target (issue 4): under 10 % of the
inference time. Without --weights the model is the COCO transfer with fresh heads, which keeps
far more boxes above confidence 0.001 than a trained detector: a worst case for NMS.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from results import record

from vswarm_train.darknet import load_model
from vswarm_train.data import PlainResize, collate, load_split, to_input
from vswarm_train.evaluate import evaluate_split
from vswarm_train.synth import FlightConfig, write_dataset

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "yolov3-tiny.cfg"
COCO = ROOT.parent / "shared" / "weights" / "yolov3-tiny.weights"


class Replay(torch.utils.data.Dataset):
    """``count`` items cycling over a dataset's (image, labels, path, shape) items."""

    def __init__(self, items: list, count: int, base: PlainResize):
        self.items, self.count, self.base = items, count, base

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, i: int):
        return self.items[i % len(self.items)]

    def input_to_original(self, height: int, width: int) -> tuple[float, float]:
        return self.base.input_to_original(height, width)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=2000)
    parser.add_argument("--distinct", type=int, default=48, help="synthetic images to cycle")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--weights", type=Path, default=COCO)
    args = parser.parse_args()
    torch.manual_seed(0)
    model = load_model(args.weights, CFG).fuse()
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "ds", args.distinct * 5 // 4, 0, FlightConfig())
        base = PlainResize(load_split(data, "train"), 512, 384)
        items = [base[i] for i in range(len(base))]
    loader = torch.utils.data.DataLoader(
        Replay(items, args.images, base), batch_size=args.batch, collate_fn=collate
    )
    rows, inference = [], 0.0
    with torch.no_grad():
        for images, _, _, _ in loader:
            x = to_input(images, "cpu")
            t0 = time.perf_counter()
            rows.append(model(x))
            inference += time.perf_counter() - t0
    replayed = iter(rows)
    t0 = time.perf_counter()
    scores = evaluate_split(lambda _: next(replayed), loader)
    evaluation = time.perf_counter() - t0
    boxes = len(scores.results)
    record(
        "eval_speed",
        f"evaluation without inference, {args.images} images at 512x384",
        evaluation,
        "s",
        "inference",
        inference,
        "< 0.10",
    )
    print(
        f"{args.images} images at 512x384 (batch {args.batch}, {len(items)} distinct), weights "
        f"{args.weights.name}: inference {inference:.1f} s, evaluation without inference "
        f"{evaluation:.2f} s = {evaluation / inference:.3f} of inference (target < 0.10); "
        f"{boxes} detections kept at confidence 0.001 ({boxes / args.images:.0f} per image), "
        f"AP@0.5 {scores.metrics.ap50:.3f}"
    )


if __name__ == "__main__":
    main()
