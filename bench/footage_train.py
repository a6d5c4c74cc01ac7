"""Footage to detector, as a user runs it, judged on clips it never saw: the raw video of the
81 Halmstad clips through `vswarm label` (its defaults, `--select N` frames per clip), `vswarm
train --time T` from the COCO weights (`--recipe auto`), scored on the held-out clips' hand
boxes, cross-validated by clip (the folds of train_quality.py).

    .venv/bin/python bench/footage_train.py [--per-clip 4 16 64 | 0] [--time 10] [--folds 3]
        [--label-select M] [--fold-seed 0] [--fold K] [--img 512] [--batch 8] [--jobs N]
        [--background] [--background-every 10] [--background-share 0] [--runs DIR]
        [--decoys | --decoys-from DIR [--decoy-conf 0.25]]
        [--hyp-set KEY=VALUE ...]

Per fold, the training clips are labelled once, with ``--select`` the largest N (or
``--label-select M``, to train on the frames of an earlier run with more N) and a size map
calibrated on their 4 hand-boxed frames each (the hand labelling of train_quality.py --folds;
``--no-size-map``: the labeller's own boxes, which on these clips are the warm parts of the
drone, 5 px where a hand draws 30); a smaller N keeps the spread ``select_spread`` makes of
those frames. Each fold trains on the other folds' clips and
validates (best.pt, its recommended confidence) on 4 hand-boxed frames of each held-out clip;
``vswarm eval`` then scores best.pt there (AP@0.5, P / R at 0.5 and at the recommended
confidence) and counts its false positives per frame on half the negative clips (birds,
airplanes, helicopters: every 10th frame) there and at the least confidence that keeps them
within 0.02 a frame, with the recall at that confidence. ``--background`` also trains on the
other half's every ``--background-every``-th frame (default 10) as background images (empty
label files); ``--background-share S``: `vswarm train --background-share`, each of them
shown as often an epoch as makes them S of its images (``data.with_background_share``).
``--decoys`` also writes those clips' hand boxes of the bird, airplane or helicopter as
decoys/ beside their background images (``data.decoy_path``), which the recipe's ``decoys``
pastes into every sample with no label (``--hyp-set decoys=N`` for another count).
``--decoys-from DIR`` writes them without a hand: per fold, `vswarm dataset decoys` with the
best.pt of that fold in an earlier run of this bench (``--runs DIR``:
DIR/n<N>_fold<k>/weights/best.pt), its detections at ``--decoy-conf`` or more on the background
images (``decoys.mine_folders``).
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from results import record  # bench/, beside this file
from train_quality import MORE, REAL, assign_folds, clip_frames, clip_rows

from vswarm_train.boxes import BoxXYXY
from vswarm_train.decoys import MINE_CONF, mine_folders
from vswarm_train.evaluate import EvalConfig, run_eval
from vswarm_train.formats import write_data_yaml, write_yolo
from vswarm_train.label.autolabel import calibrate_sources, label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.parallel import default_jobs
from vswarm_train.label.select import select_spread
from vswarm_train.label.size_map import SizeMap
from vswarm_train.options import key_values
from vswarm_train.recipes import run_hyperparameters
from vswarm_train.train import TrainConfig, train

COCO = REAL.parents[1] / "weights" / "yolov3-tiny.weights"
NEGATIVES = MORE.parent / "halmstad-negatives" / "videos"
HAND_PER_CLIP = 4  # validation frames of each held-out clip, as train_quality.py --folds
ALL = 0  # --per-clip 0: every labelled frame, `vswarm label`'s default (no --select)
MAX_FP = EvalConfig.max_false_positives  # issue 27's bar: false positives per negative frame


def kept_frames(root: Path, clip: str, n: int) -> list[str]:
    """The images of ``clip`` in the autolabelled dataset at ``root`` that ``--select n``
    keeps of those written (their boxes from the report; n = ALL: all of them), relative to
    ``root``."""
    with (root / "report" / f"{clip}.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "labelled"]
    boxes = [
        (int(r["index"]), BoxXYXY(*(float(r[k]) for k in ("x1", "y1", "x2", "y2")))) for r in rows
    ]
    kept = [i for i, _ in boxes] if n == ALL else select_spread(boxes, n, 0.25)
    return [f"auto/images/{clip}/frame_{i:06d}.png" for i in kept]


def negative_halves() -> tuple[list[Path], list[Path]]:
    """(the negative clips to train on as background, the others, scored): alternate ones of
    the sorted list, so that each half has birds, airplanes and helicopters."""
    videos = sorted(NEGATIVES.glob("*.mp4"))
    return videos[::2], videos[1::2]


def split_negatives(tmp: Path) -> tuple[list[Path], Path]:
    """(the negative clips to train on as background, a folder linking the others to score)."""
    background, others = negative_halves()
    scored = tmp / "negatives"
    scored.mkdir()
    for v in others:
        (scored / v.name).symlink_to(v)
    return background, scored


def object_boxes(video: Path) -> dict[int, np.ndarray]:
    """Frame index -> the (m, 4) boxes [x1, y1, x2, y2], 0-based pixels, of the objects that
    the negative clip ``video``'s labels box in it (``labels/<clip>.csv``: frame, x, y
    (1-based, MATLAB's), w, h; one row per object, a bird clip's frame holds up to 7)."""
    rows: dict[int, list[list[float]]] = {}
    with (video.parents[1] / "labels" / f"{video.stem}.csv").open(newline="") as f:
        for r in csv.DictReader(f):
            x, y, w, h = (float(r[k]) for k in "xywh")
            rows.setdefault(int(r["frame"]), []).append([x - 1, y - 1, x - 1 + w, y - 1 + h])
    return {frame: np.array(boxes) for frame, boxes in rows.items()}


def write_decoys(dataset: Path, videos: list[Path]) -> int:
    """Each background image of ``videos`` in ``dataset`` (``vswarm label --background``:
    images/<clip>/frame_<index>.png) gets a decoys file of the clip's hand boxes in that frame
    (``object_boxes``), clipped to the frame; returns how many boxes were written."""
    written = 0
    for video in videos:
        hand = object_boxes(video)
        for image in sorted((dataset / "images" / video.stem).glob("frame_*.png")):
            boxes = hand.get(int(image.stem.removeprefix("frame_")), [])
            if len(boxes):
                height, width = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE).shape
                out = dataset / "decoys" / video.stem / f"{image.stem}.txt"
                out.parent.mkdir(parents=True, exist_ok=True)
                write_yolo(out, [BoxXYXY(*b).clip(width, height) for b in boxes], width, height)
                written += len(boxes)
    return written


def mine_fold_decoys(args, root: Path, background: list[Path], name: str) -> None:
    """The background images' decoys files, mined by run ``name`` of ``args.decoys_from``
    (replacing those of another fold)."""
    weights = args.decoys_from / name / "weights" / "best.pt"
    folders = [root / "auto" / "images" / v.stem for v in background]
    summary = mine_folders(folders, weights, TrainConfig.cfg, args.img, args.decoy_conf, True)
    print(f"{name}: {summary.line()}, by {weights} at {args.decoy_conf}", flush=True)


def run_fold(args, root: Path, data: Path, name: str, negatives: Path) -> dict:
    """Train for ``args.time`` minutes on ``data``, then `vswarm eval` best.pt on its val
    split and the negatives; the figures of the fold."""
    cfg = TrainConfig(
        data=data,
        weights=COCO,
        time=args.time,
        batch=args.batch,
        img=args.img,
        workers=args.workers,
        project=args.runs or root / "runs",
        name=name,
        background_share=args.background_share,
        seed=args.seed,
    )

    overrides = key_values(args.hyp_set, "--hyp-set")

    def recipe(epochs: float):
        hyp, why = run_hyperparameters(
            "auto",
            data=data,
            epochs=epochs,
            pretrained=True,
            overrides=overrides,
            background_share=args.background_share,
        )
        print(why, flush=True)
        return hyp

    t0 = time.time()
    result = train(cfg, recipe, log=print)
    minutes = (time.time() - t0) / 60
    ecfg = EvalConfig(
        long_side=args.img,
        negatives=negatives,
        max_false_positives=MAX_FP,
        project=root / "eval",
        name=name,
        previews=0,
    )
    report = run_eval(result.run_dir / "weights" / "best.pt", data, cfg.cfg, ecfg, log=print)
    m, rec = report.metrics, report.metrics["recommended"]
    within = m["negatives"]["within"]  # the least confidence with <= 0.02 false positives a frame
    return {
        "AP50": m["AP50"],
        "P": m["P"],
        "R": m["R"],
        "conf": rec["confidence"],
        "P_rec": rec["P"],
        "R_rec": rec["R"],
        "fp": rec["false_positives_per_frame"],
        "fp_still": rec["still_false_positives_per_frame"],
        "conf_within": within["confidence"] or 1.0,  # none on the grid: as good as never flying
        "R_within": within.get("R", 0.0),
        "epochs": float(result.last_epoch["epoch"]) + 1,  # the row counts from 0
        "minutes": minutes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--per-clip",
        type=int,
        nargs="+",
        default=[4, 16, 64],
        help=f"--select N of each clip; {ALL}: every labelled frame (vswarm label's default)",
    )
    parser.add_argument(
        "--label-select",
        type=int,
        default=None,
        help="label with --select this (default: the largest --per-clip), so that a lever's run "
        "trains on the frames of an earlier run with more --per-clip values",
    )
    parser.add_argument("--time", type=float, default=10.0, help="minutes of training per fold")
    parser.add_argument("--folds", type=int, default=3)
    parser.add_argument("--fold-seed", type=int, default=0)
    parser.add_argument("--fold", type=int, default=None, help="only this fold (1 to --folds)")
    # vswarm train's own defaults, so that a run without them is the user's path
    parser.add_argument("--img", type=int, default=TrainConfig.img)
    parser.add_argument("--batch", type=int, default=TrainConfig.batch)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--jobs", type=int, default=default_jobs())
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--background", action="store_true", help="train on negatives too")
    parser.add_argument(
        "--background-every", type=int, default=10, help="every n-th negative frame as background"
    )
    parser.add_argument(
        "--background-share",
        type=float,
        default=TrainConfig.background_share,
        help="vswarm train --background-share",
    )
    parser.add_argument(
        "--decoys",
        action="store_true",
        help="with --background: the background clips' hand boxes as decoys (data.decoy_path)",
    )
    parser.add_argument(
        "--decoys-from",
        type=Path,
        default=None,
        help="with --background: decoys mined by DIR/n<N>_fold<k>/weights/best.pt (an earlier "
        "--runs DIR of this bench) from the background images",
    )
    parser.add_argument(
        "--decoy-conf", type=float, default=MINE_CONF, help="--decoys-from's confidence"
    )
    parser.add_argument("--runs", type=Path, default=None, help="keep the runs in this folder")
    parser.add_argument(
        "--hyp-set", nargs="*", default=[], metavar="KEY=VALUE", help="e.g. close_mosaic=0"
    )
    parser.add_argument(
        "--size-map",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="label with a size map calibrated on the training clips' hand frames",
    )
    parser.add_argument("--clips", type=int, default=None, help="only the first N (a quick check)")
    args = parser.parse_args()
    if not 0 <= args.background_share < 1:
        parser.error(f"--background-share must lie in [0, 1), got {args.background_share}")
    if (args.decoys or args.decoys_from) and not args.background:
        parser.error("--decoys and --decoys-from box the --background images: give them with it")
    if args.decoys and args.decoys_from:
        parser.error("--decoys (hand boxes) or --decoys-from (mined), not both")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        rows = clip_rows()[: args.clips]
        folds = assign_folds(rows, args.folds, args.fold_seed)
        clip_frames(root / "hand", rows, HAND_PER_CLIP)
        background, scored = split_negatives(root)
        extra = []
        if args.background:
            label_dataset(
                background,
                root / "auto",
                LabelConfig(every=args.background_every),
                background=True,
                jobs=args.jobs,
            )
            extra = [f"auto/images/{v.stem}" for v in background]
            if args.decoys:
                boxes = write_decoys(root / "auto", background)
                print(f"decoys: {boxes} hand boxes of {len(background)} negative clips", flush=True)
        results: dict[int, list[dict]] = {n: [] for n in args.per_clip}
        for k in range(args.folds) if args.fold is None else [args.fold - 1]:
            trained = [r for r in rows if folds[r["clip"]] != k]
            size_map = fold_size_map(args, root, trained, k)
            t0 = time.time()
            videos = [r["root"] / "videos" / r["video"] for r in trained]
            most = None if ALL in args.per_clip else max(*args.per_clip, args.label_select or 0)
            flights = label_dataset(
                videos,
                root / "auto",
                LabelConfig(select=most),
                size_map=size_map,
                overwrite=True,
                jobs=args.jobs,
            )
            print(
                f"fold {k + 1}: labelled {len(videos)} clips with --select "
                f"{most or 'none'}: {sum(f.labelled for f in flights)} frames in "
                f"{(time.time() - t0) / 60:.1f} min",
                flush=True,
            )
            val = [f"hand/images/{c}" for c in sorted(folds) if folds[c] == k]
            for n in sorted(args.per_clip):
                images = [f for r in trained for f in kept_frames(root / "auto", r["clip"], n)]
                train_list = root / f"train_n{n}_fold{k}.txt"
                train_list.write_text("\n".join(images) + "\n")
                data = root / f"n{n}_fold{k}.yaml"
                write_data_yaml(data, root.resolve(), [train_list.name, *extra], val)
                if args.decoys_from:
                    mine_fold_decoys(args, root, background, f"n{n}_fold{k}")
                r = run_fold(args, root, data, f"n{n}_fold{k}", scored)
                results[n].append(r)
                print(
                    f"--select {n or 'none'}, fold {k + 1}/{args.folds}: {len(images)} frames, "
                    f"{r['epochs']:.0f} epochs in {r['minutes']:.1f} min: AP@0.5 {r['AP50']:.3f}, "
                    f"P / R at 0.5 {r['P']:.3f} / {r['R']:.3f}, at the recommended "
                    f"{r['conf']:.2f} {r['P_rec']:.3f} / {r['R_rec']:.3f}, "
                    f"{r['fp']:.4f} false positives per negative frame ({r['fp_still']:.4f} "
                    f"still); at most {MAX_FP} of them from {r['conf_within']:.2f}, recall there "
                    f"{r['R_within']:.3f}",
                    flush=True,
                )
        for n in sorted(args.per_clip):
            summarise(args, n, results[n])


def fold_size_map(args, root: Path, trained: list[dict], k: int) -> SizeMap | None:
    """The size map a user calibrates once on other clips: fitted (``vswarm label
    calibrate``) on the training clips' ``HAND_PER_CLIP`` hand-boxed frames each, the frames
    train_quality.py --folds trains on; None with ``--no-size-map`` (the labeller's boxes)."""
    if not args.size_map:
        return None
    videos = [r["root"] / "videos" / r["video"] for r in trained]
    refs = [root / "hand" / "labels" / r["clip"] for r in trained]
    fit = calibrate_sources(videos, refs, LabelConfig())
    print(
        f"fold {k + 1}: size map from {fit.pairs} hand boxes of {len(videos)} clips: mean IoU "
        f"{fit.iou_before:.3f} raw, {fit.iou_after:.3f} mapped",
        flush=True,
    )
    return fit.size_map


def summarise(args, n: int, results: list[dict]) -> None:
    """Print and record the mean and spread (sd) over folds of each figure."""
    background = f", one negative frame in {args.background_every} as background" + (
        f" (share {args.background_share:g})" if args.background_share else ""
    )
    decoys = ", their hand boxes as decoys" if args.decoys else ""
    if args.decoys_from:
        decoys = f", decoys mined at {args.decoy_conf:g} by the runs in {args.decoys_from}"
    setting = (
        f"real footage, vswarm label {f'--select {n}' if n != ALL else '(every frame)'}, "
        f"{args.folds} folds by clip (fold seed "
        f"{args.fold_seed}), --time {args.time:g} at {args.img} px, batch {args.batch}, from "
        f"COCO{background if args.background else ''}"
        f"{decoys}"
        f"{'' if args.size_map else ', no size map'}"
        f"{''.join(f', {item}' for item in args.hyp_set)}"
        f"{'' if args.fold is None else f', fold {args.fold} only'}"
    )
    parts = []
    for key, what in (
        ("AP50", "AP@0.5"),
        ("R", "recall at 0.5"),
        ("R_rec", "recall at the recommended confidence"),
        ("fp", "false positives per negative frame at the recommended confidence"),
        ("fp_still", "of those, still (at one place in half a clip's frames)"),
        ("conf_within", f"the least confidence with at most {MAX_FP} false positives per frame"),
        ("R_within", "recall there"),
    ):
        values = np.array([r[key] for r in results])
        record("footage_train", f"{setting}: {what}, mean of folds", float(values.mean()), "share")
        # one fold (--fold K) has no spread to show: a "+- 0.000" would claim one
        spread = f" +- {values.std(ddof=1):.3f}" if len(values) > 1 else ""
        parts.append(f"{what} {values.mean():.3f}{spread}")
    print(f"{setting}: " + ", ".join(parts), flush=True)


if __name__ == "__main__":
    main()
