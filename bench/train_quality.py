"""Learning: train from scratch on a synthetic dataset at 320 px on this CPU for a fixed number
of epochs; report AP@0.5 on held-out images and the wall-clock time.

    .venv/bin/python bench/train_quality.py [--images 600] [--epochs 10] [--batch 16]

Issue 3 asks for the same run of Ultralytics' yolov3-tiny.yaml beside it (in a throwaway venv)
and for the same comparison on real Halmstad frames, plus fine-tuning from the COCO weights;
this script measures our side only (see the session note).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import Hyp, TrainConfig, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=600)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--img", type=int, default=320)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--weights", type=Path, default=None, help="e.g. the COCO .weights")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "ds", args.images, 0, FlightConfig())
        t0 = time.time()
        cfg = TrainConfig(
            data=data,
            epochs=args.epochs,
            batch=args.batch,
            img=args.img,
            workers=args.workers,
            weights=args.weights,
            project=Path(tmp) / "runs",
            val_every=args.epochs,
        )
        result = train(cfg, Hyp())
        minutes = (time.time() - t0) / 60
    print(
        f"{args.images} synthetic images ({round(args.images * 0.8)} train), {args.epochs} "
        f"epochs at {args.img} px, batch {args.batch}, from "
        f"{args.weights or 'scratch'}: AP@0.5 {result['val/AP50']:.3f} on held-out images, "
        f"{minutes:.1f} min"
    )


if __name__ == "__main__":
    main()
