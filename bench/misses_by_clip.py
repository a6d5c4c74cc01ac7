"""Where a cross-validated detector's missed drones went, clip by clip: the kinds of
``vswarm_train.metrics.miss_kinds`` (found; seen with a box drawn otherwise; found only below
the confidence; not found) and the label's side over the detected side, for each held-out
clip of each fold of a ``bench/train_quality.py --folds K --runs DIR`` run.

    .venv/bin/python bench/train_quality.py --data real --folds 3 --per-clip 4 --epochs 10 \\
        --img 416 --weights ../shared/weights/yolov3-tiny.weights --fold-seed 1 --runs DIR
    .venv/bin/python bench/misses_by_clip.py --runs DIR --fold-seed 1 [--folds 3] [--every 10]
        [--img 416x320] [--conf 0.5]

Each fold's ``last.pt`` scores every ``--every``-th hand-boxed frame of the clips it held out
(the fold assignment of ``train_quality.assign_folds``), as ``vswarm eval`` does: plain resize
to ``--img``, confidence 0.001 and NMS 0.6, kinds at ``--conf`` (default: the confidence the
weights recommend). Prints one row per clip, then the totals by distance bin and drone type,
and the spread of the clips' side ratios (10th, 50th and 90th percentile).
"""

from __future__ import annotations

import argparse
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
from train_quality import assign_folds, clip_rows

from vswarm_train.boxes import BoxXYXY
from vswarm_train.detect import detect_frames
from vswarm_train.label.sources import VideoSource
from vswarm_train.metrics import miss_kinds
from vswarm_train.options import parse_size
from vswarm_train.runtime import make_predictor
from vswarm_train.shipped import MODEL_CFG
from vswarm_train.thresholds import EVAL_CONF, EVAL_IOU, recommended_thresholds

KINDS = ("found", "off", "below", "missed")


def clip_boxes(row: dict, every: int) -> tuple[list[np.ndarray], list[list[BoxXYXY]]]:
    """Every ``every``-th hand-boxed frame of a clip, and its true boxes in pixels."""
    frames, truth = [], []
    labels = row["root"] / "yolo" / row["clip"]
    for f in VideoSource(row["root"] / "videos" / row["video"]).frames():
        label = labels / f"frame_{f.index:06d}.txt"
        if f.index % every or not label.exists():
            continue
        h, w = f.image.shape
        rows = np.loadtxt(label, ndmin=2)[:, 1:] * [w, h, w, h]
        frames.append(f.image)
        truth.append([BoxXYXY.from_center_size(*r) for r in rows.tolist()])
    return frames, truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True, help="train_quality.py's --runs")
    parser.add_argument("--fold-seed", type=int, default=0)
    parser.add_argument("--folds", type=int, default=3)
    parser.add_argument("--every", type=int, default=10, help="every n-th hand-boxed frame")
    parser.add_argument("--img", default="416x320", help="WIDTHxHEIGHT, plain resize")
    parser.add_argument("--conf", type=float, default=None, help="default: the recommended")
    args = parser.parse_args()
    width, height = parse_size(args.img)
    rows = clip_rows()
    folds = assign_folds(rows, args.folds, args.fold_seed)
    totals: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(len(KINDS)))
    ratios = []
    print("clip         bin     drone type      boxes found  off below missed  side ratio")
    for k in range(args.folds):
        weights = args.runs / f"fold{k}" / "weights" / "last.pt"
        conf = recommended_thresholds(weights, args.conf)["confidence"]
        print(f"fold {k + 1}/{args.folds}: {weights}, kinds at confidence {conf:.2f}")
        with tempfile.TemporaryDirectory() as tmp:
            predict = make_predictor(weights, MODEL_CFG, width=width, height=height, tmp=Path(tmp))
            for row in sorted(rows, key=lambda r: r["clip"]):
                if folds[row["clip"]] != k:
                    continue
                frames, truth = clip_boxes(row, args.every)
                dets = []
                for i in range(0, len(frames), 8):
                    batch = frames[i : i + 8]
                    dets += detect_frames(predict, batch, width, height, EVAL_CONF, EVAL_IOU)
                m = miss_kinds(truth, dets, conf)
                counts = np.array([getattr(m, kind) for kind in KINDS], float)
                for key in ("all", row["distance_bin"], row["drone_type"]):
                    totals[key] += counts
                ratio = "-" if m.side_ratio is None else f"{m.side_ratio:.2f}"
                if m.side_ratio is not None:
                    ratios.append(m.side_ratio)
                print(
                    f"{row['clip']:12s} {row['distance_bin']:7s} {row['drone_type']:15s} "
                    f"{m.boxes:5d} " + " ".join(f"{int(c):5d}" for c in counts) + f"  {ratio}",
                    flush=True,
                )
    print("share of the boxes:  " + "  ".join(KINDS))
    for key, counts in sorted(totals.items()):
        shares = "  ".join(f"{c / counts.sum():.3f}" for c in counts)
        print(f"{key:15s} {int(counts.sum()):5d} boxes  {shares}")
    p10, p50, p90 = np.percentile(ratios, [10, 50, 90])
    print(
        f"label side / detected side by clip, {len(ratios)} clips: 10th percentile {p10:.2f}, "
        f"median {p50:.2f}, 90th {p90:.2f}"
    )


if __name__ == "__main__":
    main()
