"""Footage to detector with no hand labels, judged by hand labels: the Halmstad train clips
labelled by `vswarm label` (size map fitted on those clips' hand boxes), a detector fine-tuned from
the COCO weights on those labels, and its AP@0.5 on the held-out clips' hand boxes. ``--hand``
trains the same way on the train clips' hand boxes too, for the baseline. Both take the
recipe ``--recipe auto`` picks for the run.

    .venv/bin/python bench/autolabel_train.py [--epochs 10] [--batch 16] [--img 320] [--every 5]
        [--hand]

Both runs see the same frames (every ``--every``-th, split by clip as in train_quality.py) and
are validated on the same held-out hand boxes; the autolabelled run trains only on the frames
the labeller accepted.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from results import record  # bench/, beside this file
from train_quality import REAL, VAL_CLIPS, real_dataset

from vswarm_train.formats import write_data_yaml
from vswarm_train.label.autolabel import calibrate_sources, label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.recipes import run_hyperparameters
from vswarm_train.train import TrainConfig, train

COCO = REAL.parents[1] / "weights" / "yolov3-tiny.weights"


def autolabelled(root: Path, hand: Path, every: int) -> tuple[Path, int]:
    """The train clips labelled by the labeller, with the size map fitted on their hand boxes,
    and the hand-labelled val clips copied beside them; (data.yaml, labels written)."""
    videos = [v for v in sorted((REAL / "videos").glob("*.mp4")) if v.stem not in VAL_CLIPS]
    cfg = LabelConfig(every=every)
    fit = calibrate_sources(videos, [REAL / "yolo" / v.stem for v in videos], cfg)
    print(
        f"size map from {fit.pairs} frames of {len(videos)} train clips: mean IoU with the hand "
        f"boxes {fit.iou_before:.3f} raw, {fit.iou_after:.3f} mapped"
    )
    flights = label_dataset(videos, root, cfg, size_map=fit.size_map)
    for clip in VAL_CLIPS:
        for folder in ("images", "labels"):
            shutil.copytree(hand / folder / clip, root / folder / clip)
    write_data_yaml(
        root / "data.yaml",
        root.resolve(),
        [f"images/{v.stem}" for v in videos],
        [f"images/{clip}" for clip in VAL_CLIPS],
    )
    return root / "data.yaml", sum(f.labelled for f in flights)


def fine_tune(data: Path, args, project: Path, name: str) -> tuple[float, float]:
    """(val AP@0.5, minutes) of the COCO weights fine-tuned on ``data``."""
    t0 = time.time()
    cfg = TrainConfig(
        data=data,
        weights=COCO,
        epochs=args.epochs,
        batch=args.batch,
        img=args.img,
        workers=args.workers,
        project=project,
        name=name,
        val_every=args.epochs,
    )
    hyp, _ = run_hyperparameters("auto", data=data, epochs=args.epochs, pretrained=True)
    return train(cfg, hyp, log=print).last_epoch["val/AP50"], (time.time() - t0) / 60


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--img", type=int, default=320)
    parser.add_argument("--every", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--hand", action="store_true", help="also train on the hand boxes")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        hand = real_dataset(tmp / "hand", args.every)
        auto, written = autolabelled(tmp / "auto", tmp / "hand", args.every)
        setting = f"{args.epochs} epochs at {args.img} px, batch {args.batch}, from COCO"
        auto_ap, minutes = fine_tune(auto, args, tmp / "runs", "auto")
        ap = auto_ap
        print(
            f"trained on {written} autolabelled frames ({setting}): AP@0.5 on the held-out "
            f"clips' hand boxes {ap:.3f}, {minutes:.1f} min",
            flush=True,
        )
        if args.hand:
            ap, minutes = fine_tune(hand, args, tmp / "runs", "hand")
            record(
                "autolabel_train",
                f"COCO fine-tuned on autolabels ({setting}): AP@0.5 on held-out hand boxes",
                auto_ap,
                "AP",
                "the same on hand boxes",
                ap,
            )
            print(
                f"trained on the hand boxes of the same clips ({setting}): AP@0.5 {ap:.3f}, "
                f"{minutes:.1f} min"
            )


if __name__ == "__main__":
    main()
