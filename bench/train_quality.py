"""Learning: AP@0.5 on held-out images after a fixed number of epochs at 320 px on this CPU,
for our trainer and, beside it on the same images, Ultralytics' yolov3-tiny.yaml; wall-clock
time of each.

    .venv/bin/python bench/train_quality.py [--data synthetic|real] [--epochs 10] [--batch 8]
        [--img 320] [--images 600] [--every 5] [--weights COCO.weights]
        [--ultralytics /path/to/throwaway-venv/bin/python] [--yolov5 PYTHON] [--no-ours]
        [--recipe auto] [--seed 0]
        [--hyp-set KEY=VALUE ...] [--runs DIR]
        [--folds K [--per-clip N] [--fold-seed S] [--json OUT.json] [--against BASE.json]]

- ``synthetic``: ``--images`` images from ``write_dataset`` (80 % train, 20 % val).
- ``real``: every ``--every``-th frame of the Halmstad clips with their hand-drawn boxes,
  split by clip (VAL_CLIPS held out, one per distance bin and drone size).
- ``real --folds K``: the 81 clips of ``halmstad-dev`` and ``halmstad-more``, ``--per-clip``
  hand-boxed frames each (spread evenly over the clip), cross-validated by clip: K folds,
  balanced over distance bin and drone type (``assign_folds``), each trained on the other K-1
  and scored on its own clips; each fold's figures and their mean and spread (sample standard
  deviation) are printed and recorded. ``--fold-seed`` deals the clips anew: another split.
  A lever holds only where its gain exceeds that spread. ``--json`` writes each fold (its
  held-out clips and figures) to a file; ``--against`` names such a file from a run of the
  same split (the same clips, fold seed, epochs, size, batch and weights; only the recipe,
  ``--hyp-set`` and ``--seed`` may differ) and prints each fold's difference from it, the
  paired comparison a lever is judged by.
- a dataset YAML: its train and val splits as they are (e.g. ``data/demo/dataset/data.yaml``).
- ``--weights``: our run starts from that file (e.g. ../shared/weights/yolov3-tiny.weights,
  the paper's way) instead of from scratch; Ultralytics always runs from scratch.
- ``--runs``: keep our run folders there (default: a temporary folder, removed at the end), to
  look at the checkpoint afterwards.
- ``--ultralytics``: a Python with ``ultralytics`` installed (never a dependency of ours), e.g.
  ``python3 -m venv /tmp/ultra && /tmp/ultra/bin/pip install torch==2.14.1 torchvision==0.29.1
  ultralytics``. Its detections on the val images (confidence 0.001, NMS 0.6, at ``--img``)
  are scored by our pycocotools code, so both sides meet one evaluator; Ultralytics' own
  mAP50 is printed too. Its ``yolov3-tiny.yaml`` is the YOLOv3-tiny backbone under its own
  anchor-free v8 head (two 3x3 convolutions per branch, DFL boxes; 12.1 M parameters for one
  class against our 8.7 M), not a network the flight stack can load; and with ``epochs`` <=
  its ``close_mosaic`` of 10 it trains on whole frames throughout.
- ``--yolov5``: a Python with Ultralytics YOLOv5 7.0 (the ``yolov5`` pip package, e.g. in the
  same venv: ``pip install yolov5``). It trains ``models/hub/yolov3-tiny.yaml``, which is our
  network: the same layers, the same 1x1 anchor head and anchors, 8.7 M parameters (its
  convolutions use SiLU where ours use leaky ReLU, and its decode is YOLOv5's). Its defaults
  (``hyp.scratch-low.yaml``: SGD 0.01, mosaic, scale 0.5, HSV) but no AutoAnchor, so the
  anchors stay the flight stack's. Scored as ``--ultralytics`` is. It validates after every
  epoch (its ``noval`` fails in the pip package's 7.0.14), so its wall time includes 10 vals.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from results import record

from vswarm_train.boxes import BoxXYXY
from vswarm_train.data import load_split, read_gray
from vswarm_train.files import atomic_write_text
from vswarm_train.formats import write_data_yaml
from vswarm_train.label.sources import VideoSource
from vswarm_train.media import encode_image
from vswarm_train.metrics import coco_ap, match_detections, operating_point
from vswarm_train.recipes import RECIPES, run_hyperparameters
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "real" / "halmstad-dev"
MORE = ROOT.parent / "shared" / "real" / "halmstad-more"
VAL_CLIPS = ("V_DRONE_010", "V_DRONE_042", "V_DRONE_075", "V_DRONE_091")

ULTRALYTICS_RUN = r"""
import json, sys, time
from pathlib import Path
from ultralytics import YOLO
data, epochs, batch, img, workers, project, val_list, out, seed = sys.argv[1:]
t0 = time.time()
model = YOLO("yolov3-tiny.yaml")
result = model.train(data=data, epochs=int(epochs), batch=int(batch), imgsz=int(img),
                     workers=int(workers), device="cpu", project=project, name="u",
                     seed=int(seed), exist_ok=True, pretrained=False, amp=False, plots=False,
                     val=False, verbose=False)
minutes = (time.time() - t0) / 60
best = YOLO(str(Path(project) / "u" / "weights" / "best.pt"))
detections = {}
for path in Path(val_list).read_text().split():
    r = best.predict(path, imgsz=int(img), conf=0.001, iou=0.6, device="cpu", verbose=False)[0]
    boxes = r.boxes
    detections[path] = [[*b, s] for b, s in zip(boxes.xyxy.tolist(), boxes.conf.tolist())]
Path(out).write_text(json.dumps({"minutes": minutes, "map50": float(result.box.map50),
                                 "detections": detections}))
"""


def real_dataset(root: Path, every: int) -> Path:
    """Every ``every``-th frame of each Halmstad clip with its hand box, split by clip."""
    train, val = [], []
    for video in sorted((REAL / "videos").glob("*.mp4")):
        clip = video.stem
        for frame in VideoSource(video).frames():  # the labeller's reader: same frame indices
            label = REAL / "yolo" / clip / f"frame_{frame.index:06d}.txt"
            if frame.index % every or not label.exists():
                continue
            stem = f"frame_{frame.index:06d}"
            (root / "images" / clip).mkdir(parents=True, exist_ok=True)
            (root / "labels" / clip).mkdir(parents=True, exist_ok=True)
            (root / "images" / clip / f"{stem}.png").write_bytes(encode_image(frame.image, ".png"))
            (root / "labels" / clip / f"{stem}.txt").write_text(label.read_text())
        (val if clip in VAL_CLIPS else train).append(f"images/{clip}")
    write_data_yaml(root / "data.yaml", root.resolve(), train, val)
    return root / "data.yaml"


def clip_rows() -> list[dict]:
    """Manifest rows of the 81 clips (``halmstad-dev`` and ``halmstad-more``), each with its
    folder under "root"."""
    rows = []
    for root in (REAL, MORE):
        with (root / "manifest.csv").open(newline="") as f:
            rows += [{**r, "root": root, "clip": Path(r["video"]).stem} for r in csv.DictReader(f)]
    return rows


def assign_folds(rows: list[dict], k: int, seed: int) -> dict[str, int]:
    """Clip -> fold 0..k-1, balanced over distance bin and drone type: the clips of each
    (bin, type) group, in an order the ``seed`` shuffles, are dealt round the folds by one
    counter that runs on from group to group, so every fold gets its share of each group and
    the folds differ in size by at most one clip."""
    rng = random.Random(seed)
    groups: dict[tuple[str, str], list[str]] = {}
    for r in sorted(rows, key=lambda r: r["clip"]):
        groups.setdefault((r["distance_bin"], r["drone_type"]), []).append(r["clip"])
    folds, dealt = {}, 0
    for key in sorted(groups):
        clips = groups[key]
        rng.shuffle(clips)
        for clip in clips:
            folds[clip] = dealt % k
            dealt += 1
    return folds


def clip_frames(root: Path, rows: list[dict], per_clip: int) -> None:
    """``per_clip`` hand-boxed frames of each clip, spread evenly over it, as images/<clip>/
    and labels/<clip>/ under ``root``."""
    for r in rows:
        clip, labels = r["clip"], r["root"] / "yolo" / r["clip"]
        boxed = sorted(int(p.stem.split("_")[1]) for p in labels.glob("frame_*.txt"))
        wanted = {boxed[round(i)] for i in np.linspace(0, len(boxed) - 1, per_clip)}
        (root / "images" / clip).mkdir(parents=True, exist_ok=True)
        (root / "labels" / clip).mkdir(parents=True, exist_ok=True)
        for frame in VideoSource(r["root"] / "videos" / r["video"]).frames():
            if frame.index in wanted:
                stem = f"frame_{frame.index:06d}"
                png = encode_image(frame.image, ".png")
                (root / "images" / clip / f"{stem}.png").write_bytes(png)
                (root / "labels" / clip / f"{stem}.txt").write_text(
                    (labels / f"{stem}.txt").read_text()
                )


PAIRED = (("ap50", "AP@0.5"), ("recall", "recall at 0.5"))  # the figures a lever is paired on


def split_key(args, n_clips: int) -> dict:
    """What two cross-validations must share for their folds to be paired: the same clips
    dealt the same way, trained as long at the same size. The lever (recipe, --hyp-set, the
    training seed) is what may differ. ``scored`` names the pixels validation scores: as the
    flight stack feeds its model since 340c062, letterboxed before (files without the key)."""
    return {
        "scored": "as flown",
        "clips": n_clips,
        "per_clip": args.per_clip,
        "folds": args.folds,
        "fold_seed": args.fold_seed,
        "epochs": args.epochs,
        "img": args.img,
        "batch": args.batch,
        "weights": args.weights.name if args.weights else None,
    }


def read_baseline(path: Path, split: dict, held_out: list[list[str]]) -> list[dict]:
    """The folds of an earlier ``--json`` run to pair against; a one-line error where that run
    cross-validated another split (its folds are then other clips, and a paired difference
    would mean nothing)."""
    try:
        base = json.loads(path.read_text())
        theirs, folds = base["split"], base["folds"]
        theirs_held = [f["clips"] for f in folds]
        if not all(isinstance(f[key], float) for f in folds for key, _ in PAIRED):
            raise ValueError(f"a fold's {' or '.join(k for k, _ in PAIRED)} is not a number")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"{path}: not a train_quality.py --json file ({e!r})") from None
    if theirs != split:
        diff = ", ".join(
            f"{k} {theirs.get(k)} there, {v} here" for k, v in split.items() if theirs.get(k) != v
        )
        raise SystemExit(f"{path}: another split, its folds cannot be paired ({diff})")
    for k, clips in enumerate(theirs_held):
        if clips != held_out[k]:
            raise SystemExit(f"{path}: fold {k + 1} held out other clips than this run's")
    return folds


def paired(base: list[dict], ours: list[dict], key: str) -> list[float]:
    """Each fold's ``key`` minus the baseline's on the same fold, for the folds both ran."""
    return [b[key] - a[key] for a, b in zip(base, ours, strict=False)]  # a run cut short


def cross_validate(args, tmp: Path) -> None:
    """Train and score each of ``args.folds`` folds by clip; print and record each fold and
    the mean and spread; with ``--json`` write the folds (after each one, so that a run cut
    short keeps what it measured), with ``--against`` print each fold's difference from that
    earlier run's on the same clips."""
    rows = clip_rows()
    folds = assign_folds(rows, args.folds, args.fold_seed)
    held_out = [[c for c in sorted(folds) if folds[c] == k] for k in range(args.folds)]
    split = split_key(args, len(rows))
    base = read_baseline(args.against, split, held_out) if args.against else None
    root = tmp / "ds"
    clip_frames(root, rows, args.per_clip)
    setting = (
        f"real, {len(rows)} clips x {args.per_clip} frames, {args.folds} folds by clip (fold "
        f"seed {args.fold_seed}), {args.epochs} epochs at {args.img} px, batch {args.batch}, "
        f"recipe {args.recipe}{' ' + ' '.join(args.hyp_set) if args.hyp_set else ''}, seed "
        f"{args.seed}, from {args.weights.name if args.weights else 'scratch'}"
    )
    done: list[dict] = []
    for k, clips in enumerate(held_out):
        val = [f"images/{c}" for c in clips]
        train_ = [f"images/{c}" for c in sorted(folds) if folds[c] != k]
        data = root / f"fold{k}.yaml"
        write_data_yaml(data, root.resolve(), train_, val)
        t0 = time.time()
        result, _ = train_run(args, data, f"fold{k}", tmp)
        ap, p, r = (float(result[key]) for key in ("val/AP50", "val/P", "val/R"))
        minutes = (time.time() - t0) / 60
        done.append({"clips": clips, "ap50": ap, "precision": p, "recall": r, "minutes": minutes})
        print(
            f"fold {k + 1}/{args.folds} ({len(val)} clips held out): AP@0.5 {ap:.3f}, "
            f"P / R at confidence 0.5 {p:.3f} / {r:.3f}, {minutes:.1f} min",
            flush=True,
        )
        if base and k < len(base):
            diffs = (f"{what} {paired(base, done, key)[k]:+.3f}" for key, what in PAIRED)
            print(f"  paired against {args.against.name}: " + ", ".join(diffs), flush=True)
        if args.json:
            run = {"recipe": args.recipe, "hyp_set": args.hyp_set, "seed": args.seed}
            text = json.dumps({"setting": setting, "split": split, "run": run, "folds": done})
            atomic_write_text(args.json, text + "\n")
    table = np.array([(f["ap50"], f["precision"], f["recall"]) for f in done])
    mean, spread = table.mean(0), table.std(0, ddof=1) if len(table) > 1 else np.zeros(3)
    for j, what in enumerate(("AP@0.5", "precision at confidence 0.5", "recall at 0.5")):
        record("train_quality", f"{setting}: {what}, mean of folds", mean[j], "share")
        record("train_quality", f"{setting}: {what}, spread (sd) of folds", spread[j], "share")
    print(
        f"{setting}: AP@0.5 {mean[0]:.3f} +- {spread[0]:.3f}, P {mean[1]:.3f} +- "
        f"{spread[1]:.3f}, R {mean[2]:.3f} +- {spread[2]:.3f} (mean +- sd over folds: "
        + ", ".join(f"{a:.3f}" for a in table[:, 0])
        + ")"
    )
    if base:
        for key, what in PAIRED:
            d = paired(base, done, key)
            print(
                f"paired against {args.against.name} by fold, {what}: "
                + ", ".join(f"{x:+.3f}" for x in d)
                + f" (mean {np.mean(d):+.3f})"
            )


def train_run(args, data: Path, name: str, tmp: Path, recipe: str | None = None):
    """Our run of ``recipe`` (``args.recipe``) on ``data``: (its last epoch's row, validated;
    why the recipe)."""
    cfg = TrainConfig(
        data=data,
        epochs=args.epochs,
        batch=args.batch,
        img=args.img,
        workers=args.workers,
        weights=args.weights,
        project=args.runs or tmp / "runs",
        name=name,
        val_every=args.epochs,
        seed=args.seed,
    )
    hyp, why = run_hyperparameters(
        recipe or args.recipe,
        data=data,
        epochs=args.epochs,
        pretrained=args.weights is not None,
        overrides=dict(item.split("=", 1) for item in args.hyp_set),
    )
    return train(cfg, hyp, log=print).last_epoch, why


YOLOV5_RUN = r"""
import json, os, sys, time
from pathlib import Path
# YOLOv5 downloads its plotting font into its config dir unless one is there; nothing is plotted
(Path(os.environ["YOLOV5_CONFIG_DIR"]) / "Arial.ttf").touch()
# YOLOv5 7.0 pickles its whole model and reads its own checkpoints back (in training too), which
# torch >= 2.6's weights_only refuses; this process reads only the checkpoints it writes itself
os.environ["TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD"] = "1"
import numpy as np
if not hasattr(np, "trapz"):  # YOLOv5 7.0's AP uses np.trapz, which numpy 2.4 removed
    np.trapz = np.trapezoid
import yolov5
from yolov5 import train
data, epochs, batch, img, workers, project, val_list, out, seed = sys.argv[1:]
cfg = Path(yolov5.__file__).parent / "models" / "hub" / "yolov3-tiny.yaml"
t0 = time.time()
train.run(data=data, cfg=str(cfg), weights="", epochs=int(epochs), batch_size=int(batch),
          imgsz=int(img), workers=int(workers), device="cpu", project=project, name="u",
          seed=int(seed), exist_ok=True, noplots=True,
          noautoanchor=True)  # noval breaks yolov5 7.0.14's loop
minutes = (time.time() - t0) / 60
model = yolov5.load(str(Path(project) / "u" / "weights" / "last.pt"), device="cpu")
model.conf, model.iou = 0.001, 0.6
detections = {}
for path in Path(val_list).read_text().split():
    boxes = model(path, size=int(img)).xyxy[0].tolist()
    detections[path] = [b[:5] for b in boxes]
Path(out).write_text(json.dumps({"minutes": minutes, "map50": float("nan"),
                                 "detections": detections}))
"""


def baseline_ap(
    python: str, run: str, name: str, data: Path, args, tmp: Path
) -> tuple[float, float, float, tuple]:
    """(AP@0.5 by our evaluator, the tool's own mAP50, minutes, (P, R) at confidence 0.5) of
    another trainer's run: ``run`` (ULTRALYTICS_RUN or YOLOV5_RUN) under ``python``, in the
    folder ``tmp / name``."""
    split = load_split(data, "val")
    val_list = tmp / "val.txt"
    val_list.write_text("\n".join(str(p) for p in split.images))
    work = tmp / name
    out = work / "detections.json"
    env = dict(os.environ, YOLO_OFFLINE="true", YOLO_CONFIG_DIR=str(work / "cfg"))
    env["YOLOV5_CONFIG_DIR"] = str(work / "cfg5")
    cmd = [python, "-c", run, str(data), str(args.epochs), str(args.batch)]
    cmd += [str(args.img), str(args.workers), str(work), str(val_list), str(out), str(args.seed)]
    (work / "cfg5").mkdir(parents=True)
    subprocess.run(cmd, check=True, env=env, cwd=work)
    result = json.loads(out.read_text())
    truth, dets, sizes = [], [], []
    for image, labels in zip(split.images, split.labels, strict=True):
        h, w = read_gray(image).shape
        truth.append([BoxXYXY.from_center_size(*(r[1:] * [w, h, w, h])) for r in labels])
        dets.append(np.array(result["detections"][str(image)], np.float64).reshape(-1, 5))
        sizes.append((h, w))
    deploy = operating_point(*match_detections(truth, dets), 0.5)
    pr = (deploy.precision, deploy.recall)
    return coco_ap(truth, dets, sizes)[0], result["map50"], result["minutes"], pr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--data", default="synthetic", help="synthetic, real, or a dataset YAML (e.g. the demo's)"
    )
    parser.add_argument("--images", type=int, default=600, help="synthetic images")
    parser.add_argument("--every", type=int, default=5, help="real: every n-th frame")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--batch", type=int, default=TrainConfig.batch)
    parser.add_argument("--img", type=int, default=320)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--weights", type=Path, default=None, help="e.g. the COCO .weights")
    parser.add_argument("--ultralytics", default=None, help="a Python with ultralytics")
    parser.add_argument("--yolov5", default=None, help="a Python with yolov5 (7.0)")
    parser.add_argument("--no-ours", action="store_true", help="run only Ultralytics")
    parser.add_argument("--recipe", choices=RECIPES, default="auto")
    parser.add_argument(
        "--baseline-recipe",
        choices=RECIPES,
        default=None,
        help="also train with this recipe on the same images, as the baseline",
    )
    parser.add_argument(
        "--hyp-set", nargs="*", default=[], metavar="KEY=VALUE", help="e.g. mosaic=false"
    )
    parser.add_argument("--runs", type=Path, default=None, help="keep our runs in this folder")
    parser.add_argument(
        "--seed",
        type=int,
        default=TrainConfig.seed,
        help="every run's seed (ours, Ultralytics', YOLOv5's): rerun to see the noise",
    )
    parser.add_argument("--folds", type=int, default=None, help="real: cross-validate by clip")
    parser.add_argument("--per-clip", type=int, default=4, help="--folds: frames per clip")
    parser.add_argument("--fold-seed", type=int, default=0, help="--folds: deal the clips anew")
    parser.add_argument(
        "--json", type=Path, default=None, help="--folds: write each fold's figures to this file"
    )
    parser.add_argument(
        "--against",
        type=Path,
        default=None,
        help="--folds: an earlier run's --json file of the same split: print paired differences",
    )
    args = parser.parse_args()
    if (args.json or args.against) and not args.folds:
        parser.error("--json and --against record and pair the folds of --folds K")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.folds:
            if args.data != "real":
                parser.error("--folds cross-validates the real clips: give --data real")
            if args.json and args.json.exists():  # a finished run's folds are never overwritten
                parser.error(f"{args.json}: exists; name another --json file or remove it")
            cross_validate(args, tmp)
            return
        if args.data not in ("synthetic", "real"):
            data = Path(args.data).resolve()
        elif args.data == "real":
            data = real_dataset(tmp / "ds", args.every)
        else:
            data = write_dataset(tmp / "ds", args.images, 0, FlightConfig())
        n_train, n_val = (len(load_split(data, s).images) for s in ("train", "val"))
        setting = (
            f"{args.data}: {n_train} train / {n_val} val images, {args.epochs} epochs at "
            f"{args.img} px, batch {args.batch}"
        )
        ours = {}
        recipes = [] if args.no_ours else [args.recipe]
        recipes += [args.baseline_recipe] if args.baseline_recipe else []
        for k, recipe in enumerate(recipes):
            t0 = time.time()
            result, why = train_run(args, data, f"run{k}", tmp, recipe)
            ours[recipe] = result
            print(
                f"ours ({why}){' ' + ' '.join(args.hyp_set) if args.hyp_set else ''}, {setting}, "
                f"seed {args.seed}, "
                f"from {args.weights or 'scratch'}: AP@0.5 {result['val/AP50']:.3f}, P / R at "
                f"confidence 0.5 {result['val/P']:.3f} / {result['val/R']:.3f}, "
                f"{(time.time() - t0) / 60:.1f} min",
                flush=True,
            )
        if args.baseline_recipe and not args.no_ours:
            base = ours[args.baseline_recipe]
            for key, what in (("val/AP50", "AP@0.5"), ("val/R", "recall at confidence 0.5")):
                record(
                    "train_quality",
                    f"{setting}, recipe {args.recipe}: {what}",
                    ours[args.recipe][key],
                    "share",
                    f"recipe {args.baseline_recipe}",
                    base[key],
                )
        if args.ultralytics:
            ap50, own, minutes, (p, r) = baseline_ap(
                args.ultralytics, ULTRALYTICS_RUN, "ultralytics", data, args, tmp
            )
            print(
                f"Ultralytics yolov3-tiny.yaml, {setting}, from scratch: AP@0.5 {ap50:.3f} "
                f"(its own mAP50 {own:.3f}), P / R at confidence 0.5 {p:.3f} / {r:.3f}, "
                f"{minutes:.1f} min (training and its final val)",
                flush=True,
            )
        if args.yolov5:
            ap50, _, minutes, (p, r) = baseline_ap(
                args.yolov5, YOLOV5_RUN, "yolov5", data, args, tmp
            )
            print(
                f"YOLOv5 7.0 models/hub/yolov3-tiny.yaml (our network), {setting}, from scratch: "
                f"AP@0.5 {ap50:.3f}, P / R at confidence 0.5 {p:.3f} / {r:.3f}, "
                f"{minutes:.1f} min (training and a val after each epoch)",
                flush=True,
            )


if __name__ == "__main__":
    main()
