"""`vswarm review` judged by hand boxes, as issue 29 asks, on the 81 Halmstad clips: each fold's
clips labelled with a size map calibrated once on the other folds' clips (4 hand-boxed frames
each, as a user who calibrated at the start of the season), `vswarm review --no-serve`, the
queued calibration frames corrected to their hand boxes (written into each queued LabelMe JSON,
as a save in LabelMe would), then `vswarm review apply --refit`.

    .venv/bin/python bench/review_quality.py [--folds 3] [--every 3] [--per-flight 5] [--jobs N]
        [--weights 'runs/train/n32_fold{fold}/weights/best.pt']

``--weights``: the detector's second opinion (`vswarm review --weights`), one per fold with
``{fold}`` in the path (0-based), e.g. the fold runs of ``footage_train.py --runs``: each
fold's clips judged by a detector that never saw them, trained on the other folds'
autolabels, so no clip's own hand boxes enter its ranking.

Reports, over the frames nobody corrected, precision and recall at IoU 0.5 against the hand
boxes before and after (pooled over the frames, and the mean over clips), and how well the
suspect score finds bad labels (IoU < 0.5 with the hand box): their share among the top 10 % of
the queue against their share among all labelled frames, and the same ranking all labelled
frames by each signal alone.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from results import record  # bench/, beside this file
from train_quality import assign_folds, clip_frames, clip_rows

from vswarm_train.boxes import BoxXYXY
from vswarm_train.formats import read_json, read_yolo
from vswarm_train.label.autolabel import calibrate_sources, label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.parallel import default_jobs
from vswarm_train.review.apply import apply_review
from vswarm_train.review.queue import (
    SCALES,
    SIGNALS,
    Detections,
    ReviewConfig,
    build_queue,
    dataset_flights,
    detector_opinion,
    detector_signal,
    frame_signals,
    item_paths,
    read_report,
    suspect_score,
)
from vswarm_train.train import TrainConfig


def hand_box(row: dict, index: int, width: int, height: int) -> BoxXYXY | None:
    """The hand box of a clip's frame (its YOLO file), in pixels, or None."""
    path = row["root"] / "yolo" / row["clip"] / f"frame_{index:06d}.txt"
    if not path.exists():
        return None
    labels = read_yolo(path)
    if not labels:
        return None
    b = labels[0]
    return BoxXYXY.from_yolo(b.cx, b.cy, b.w, b.h, width, height)


def label_boxes(ds: Path, clip: str) -> dict[int, BoxXYXY]:
    """The dataset's label of each frame of ``clip`` (its first box), by frame index."""
    out = {}
    for row in read_report(ds / "report" / f"{clip}.csv"):
        if row.status in ("labelled", "reviewed") and row.box is not None:
            out[row.index] = row.box
    return out


def precision_recall(labels, hands, skip) -> tuple[int, int, int]:
    """(true positives, labels, hand boxes) over the decided frames not in ``skip``."""
    tp = n_labels = n_hand = 0
    for index, hand in hands.items():
        if index in skip:
            continue
        n_hand += hand is not None
        label = labels.get(index)
        if label is not None:
            n_labels += 1
            tp += hand is not None and label.iou(hand) >= 0.5
    return tp, n_labels, n_hand


def enrichment(scores: list[float], bad: list[bool], top: float = 0.1) -> float:
    """Share of bad labels among the ``top`` share ranked by score, over their share in all."""
    order = np.argsort(-np.asarray(scores), kind="stable")
    k = max(1, round(top * len(order)))
    overall = float(np.mean(bad))
    return float(np.mean(np.asarray(bad)[order[:k]])) / overall if overall else float("nan")


def fold_opinion(pattern: str, folds: dict[str, int], found: dict) -> Detections:
    """`vswarm review --weights` with the detector of each flight's fold (``{fold}`` in
    ``pattern``); keeps every answer in ``found`` (image path -> detections)."""
    opinions = {}

    def detect(images: list[Path]) -> list[np.ndarray]:
        k = folds[images[0].parent.name]  # build_queue asks one flight at a time
        if k not in opinions:
            opinions[k] = detector_opinion(Path(pattern.format(fold=k)), TrainConfig.cfg, 0.1)
        out = opinions[k](images)
        found.update(zip(images, out, strict=True))
        return out

    return detect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folds", type=int, default=3)
    parser.add_argument("--fold-seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=3, help="label every n-th frame")
    parser.add_argument("--per-flight", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=default_jobs())
    parser.add_argument("--clips", type=int, default=None, help="only the first N (a quick check)")
    parser.add_argument("--weights", default=None, help="a detector per fold: a path with {fold}")
    parser.add_argument(
        "--save", type=Path, default=None, help="every label's signals, hand IoU and detections"
    )
    args = parser.parse_args()
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        rows = clip_rows()[: args.clips]
        every_clip = {r["clip"]: r for r in rows}
        folds = assign_folds(rows, args.folds, args.fold_seed)
        clip_frames(root / "hand", rows, 4)
        ds = root / "ds"
        cfg = LabelConfig(every=args.every)
        for k in range(args.folds):
            others = [r for r in rows if folds[r["clip"]] != k]
            fit = calibrate_sources(
                [r["root"] / "videos" / r["video"] for r in others],
                [root / "hand" / "labels" / r["clip"] for r in others],
                LabelConfig(),
            )
            mine = [r["root"] / "videos" / r["video"] for r in rows if folds[r["clip"]] == k]
            label_dataset(mine, ds, cfg, size_map=fit.size_map, jobs=args.jobs)
            print(
                f"fold {k + 1}: map from {fit.pairs} boxes, {len(mine)} clips labelled", flush=True
            )
        found: dict[Path, np.ndarray] = {}  # every labelled frame's detections, for the figures
        opinion = fold_opinion(args.weights, folds, found) if args.weights else None
        items = build_queue(ds, ReviewConfig(per_flight=args.per_flight), opinion, log=print)
        # every clip's report, also of those whose every frame the labeller skipped (not in
        # data.yaml, not queued): their hand boxes count as missed
        by_clip = {c: r for c, r in every_clip.items() if (ds / "report" / f"{c}.csv").exists()}
        labelled = set(dataset_flights(ds))
        print(f"{len(labelled)} of {len(by_clip)} clips have labels", flush=True)
        before = {c: label_boxes(ds, c) for c in by_clip}
        hands, signals = {}, {}
        for clip, row in by_clip.items():
            width, height = int(row["width"]), int(row["height"])  # the manifest's
            report = read_report(ds / "report" / f"{clip}.csv")
            hands[clip] = {r.index: hand_box(row, r.index, width, height) for r in report}
            signals[clip] = frame_signals(report, width, height)
            for i in signals[clip]:
                image = ds / "images" / clip / f"frame_{i:06d}.png"
                if image in found:
                    signals[clip][i]["detector"] = detector_signal(before[clip][i], found[image])
        corrected = {c: set() for c in by_clip}
        for item in items:
            if item.purpose != "calibrate":
                continue
            index = int(item.frame.split("_")[1])
            hand = hands[item.flight][index]
            json_path = item_paths(ds, item)[0]
            doc = read_json(json_path)
            points = [[hand.x1, hand.y1], [hand.x2, hand.y2]] if hand else None
            shape = {"label": "drone", "points": points, "shape_type": "rectangle"}
            doc["shapes"] = [shape] if hand else []
            json_path.write_text(json.dumps(doc))
            corrected[item.flight].add(index)
        apply_review(ds, refit=True, log=print)
        after = {c: label_boxes(ds, c) for c in by_clip}
        report_figures(by_clip, hands, before, after, corrected, items, signals)
        if args.save:
            save_labels(args.save, ds, hands, before, signals, found)
    print(f"{(time.time() - t0) / 60:.1f} min")


def save_labels(path: Path, ds: Path, hands, before, signals, found) -> None:
    """One JSON line per label before review: its signals, its IoU with the hand box (-1: no
    hand box) and the detector's boxes, to try other scores without labelling again."""
    with path.open("w") as f:
        for clip, labels in before.items():
            for i, box in labels.items():
                hand = hands[clip].get(i)
                dets = found.get(ds / "images" / clip / f"frame_{i:06d}.png")
                row = {
                    "clip": clip,
                    "index": i,
                    "hand_iou": box.iou(hand) if hand else -1.0,
                    "signals": signals[clip].get(i, {}),
                    "detections": [] if dets is None else np.asarray(dets).tolist(),
                    "box": [box.x1, box.y1, box.x2, box.y2],
                }
                f.write(json.dumps(row) + "\n")


def report_figures(by_clip, hands, before, after, corrected, items, signals) -> None:
    for name, labels in (("before review", before), ("after review --refit", after)):
        pooled, per_clip = np.zeros(3), []
        for clip in by_clip:
            counts = np.array(precision_recall(labels[clip], hands[clip], corrected[clip]))
            pooled += counts
            if counts[1] and counts[2]:
                per_clip.append((counts[0] / counts[1], counts[0] / counts[2]))
        p, r = pooled[0] / pooled[1], pooled[0] / pooled[2]
        mp, mr = np.mean(per_clip, axis=0)
        print(
            f"{name}: over {int(pooled[2])} uncorrected hand-boxed frames, precision {p:.3f}, "
            f"recall {r:.3f} (mean over {len(per_clip)} clips: {mp:.3f} / {mr:.3f})"
        )
        record("review_quality", f"{name}: precision at IoU 0.5, uncorrected frames", p, "share")
        record("review_quality", f"{name}: recall at IoU 0.5, uncorrected frames", r, "share")
    bad = {
        (c, i): hands[c].get(i) is None or b.iou(hands[c][i]) < 0.5
        for c in by_clip
        for i, b in before[c].items()
    }
    ranked = sorted(items, key=lambda it: -it.score)
    top = ranked[: max(1, round(0.1 * len(ranked)))]
    top_bad = np.mean([bad[(it.flight, int(it.frame.split("_")[1]))] for it in top])
    overall = np.mean(list(bad.values()))
    print(
        f"suspects: {overall:.3f} of {len(bad)} labels are bad (IoU < 0.5 with the hand box); "
        f"{top_bad:.3f} of the queue's top 10 % ({len(top)}): {top_bad / overall:.2f}x"
    )
    lift = top_bad / overall
    record("review_quality", "bad labels in the queue's top 10 %, over their share", lift, "x")
    keys = list(bad)
    scores = [suspect_score(signals[c][i]) for c, i in keys]
    lift = enrichment(scores, [bad[k] for k in keys])
    print(f"  all labels ranked by score: the top 10 % hold {lift:.2f}x the bad share")
    for signal in SIGNALS:  # what each signal flags alone (one unit or more)
        flagged = [signals[c][i][signal] / SCALES[signal] >= 1 for c, i in keys]
        hits = [bad[k] for k, f in zip(keys, flagged, strict=True) if f]
        share = np.mean(hits) / overall if hits else float("nan")
        print(f"  {signal}: flags {sum(flagged)} labels, {share:.2f}x the bad share")


if __name__ == "__main__":
    main()
