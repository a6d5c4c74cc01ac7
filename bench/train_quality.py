"""Learning: AP@0.5 on held-out images after a fixed number of epochs at 320 px on this CPU,
for our trainer and, beside it on the same images, Ultralytics' yolov3-tiny.yaml; wall-clock
time of each.

    .venv/bin/python bench/train_quality.py [--data synthetic|real] [--epochs 10] [--batch 16]
        [--img 320] [--images 600] [--every 5] [--weights COCO.weights]
        [--ultralytics /path/to/throwaway-venv/bin/python] [--yolov5 PYTHON] [--no-ours]
        [--recipe auto] [--seed 0]
        [--hyp-set KEY=VALUE ...] [--runs DIR]

- ``synthetic``: ``--images`` images from ``write_dataset`` (80 % train, 20 % val).
- ``real``: every ``--every``-th frame of the Halmstad clips with their hand-drawn boxes,
  split by clip (VAL_CLIPS held out, one per distance bin and drone size).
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
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from results import record

from vswarm_train.boxes import BoxXYXY
from vswarm_train.data import load_split, read_gray
from vswarm_train.formats import write_data_yaml
from vswarm_train.label.sources import VideoSource
from vswarm_train.media import encode_image
from vswarm_train.metrics import coco_ap, match_detections, operating_point
from vswarm_train.recipes import RECIPES, run_hyperparameters
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "real" / "halmstad-dev"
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
    parser.add_argument("--batch", type=int, default=16)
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
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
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
            cfg = TrainConfig(
                data=data,
                epochs=args.epochs,
                batch=args.batch,
                img=args.img,
                workers=args.workers,
                weights=args.weights,
                project=args.runs or tmp / "runs",
                name=f"run{k}",
                val_every=args.epochs,
                seed=args.seed,
            )
            overrides = dict(item.split("=", 1) for item in args.hyp_set)
            hyp, why = run_hyperparameters(
                recipe,
                data=data,
                epochs=args.epochs,
                pretrained=args.weights is not None,
                overrides=overrides,
            )
            result = train(cfg, hyp, log=print).last_epoch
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
