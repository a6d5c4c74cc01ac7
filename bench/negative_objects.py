"""Where a detector's false positives on the negative clips fall: on the bird, airplane or
helicopter that the clip's labels box, still (at one place in half the clip's frames, as
`vswarm eval --negatives` counts them), or elsewhere.

    .venv/bin/python bench/negative_objects.py --weights RUN/weights/best.pt
        [--conf C ...] [--every 10] [--img 512]

`bench/footage_train.py` scores every detection on these clips as a false positive, since no
frame of them holds a drone (issue 27's bar: 0.02 a frame). This splits them by place on the
clips it scores (``footage_train.negative_halves``, the half it never trains on), every
``--every``-th frame (``vswarm eval --negatives``' default 10) at the long side ``--img``
(footage_train's 512), at each ``--conf`` (default: the confidence ``--weights`` recommend,
0.5 and 0.9). A detection is on the object where its box overlaps the object's labelled box
in that frame (``labels/<clip>.csv``, x and y 1-based). The objects are what a detector could
take for a drone (the flight stack would flock with a bird); the still ones are the scene (a
lamp, a roof's edge) that the tracker confirms frame after frame.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from footage_train import NEGATIVES, negative_halves, object_boxes  # bench/, beside this file

from vswarm_train.boxes import pairwise_iou
from vswarm_train.data import to_input
from vswarm_train.evaluate import EvalConfig
from vswarm_train.label.sources import VideoSource
from vswarm_train.negatives import still_flags
from vswarm_train.nms import COCO_MAX_DETS, postprocess
from vswarm_train.runtime import make_predictor
from vswarm_train.shipped import MODEL_CFG
from vswarm_train.sizes import fit_long_side, flight_input
from vswarm_train.thresholds import DEPLOY_CONF, DEPLOY_IOU, recommended_thresholds

PLACES = ("object", "still", "elsewhere")
HEADINGS = ("on the object", "still", "elsewhere")  # the table's, one per place


def places(
    detections: list[np.ndarray], objects: list[np.ndarray], confidence: float
) -> dict[str, int]:
    """Of one clip's detections above ``confidence`` (per frame (k, 5) [x1, y1, x2, y2,
    score] in frame pixels), how many overlap the frame's object box (``objects``, (m, 4),
    m = 0 where unlabelled), how many of the rest are still (``still_flags``), and the rest."""
    counts = dict.fromkeys(PLACES, 0)
    for d, still, obj in zip(detections, still_flags(detections, confidence), objects, strict=True):
        d = d[d[:, 4] > confidence, :4]
        on = (pairwise_iou(d, obj) > 0).any(1) if len(obj) else np.zeros(len(d), bool)
        counts["object"] += int(on.sum())
        counts["still"] += int((still & ~on).sum())
        counts["elsewhere"] += int((~still & ~on).sum())
    return counts


@torch.no_grad()
def clip_detections(predict, video: Path, every: int, size: tuple[int, int], floor: float):
    """(per scored frame its (k, 5) detections above ``floor`` in frame pixels, its object
    boxes) for every ``every``-th frame of ``video``, fed as the flight stack feeds them:
    stretched to ``size`` (width, height), the input ``predict`` was made for."""
    width, height = size
    labelled = object_boxes(video)
    detections, objects = [], []
    for frame in VideoSource(video).frames():
        if frame.index % every:
            continue
        h, w = frame.image.shape
        x = to_input(torch.from_numpy(flight_input(frame.image, width, height))[None, None], "cpu")
        (d,) = postprocess(predict(x).float(), floor, DEPLOY_IOU, COCO_MAX_DETS)
        d = d[:, :5].numpy().copy()
        d[:, [0, 2]] *= w / width
        d[:, [1, 3]] *= h / height
        detections.append(d)
        objects.append(labelled.get(frame.index, np.zeros((0, 4))))
    return detections, objects


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--conf", type=float, nargs="+", default=None)
    parser.add_argument("--every", type=int, default=EvalConfig.negatives_every)
    parser.add_argument("--img", type=int, default=512, help="the input's long side")
    args = parser.parse_args()
    recommended = recommended_thresholds(args.weights, None)["confidence"]
    confs = args.conf or sorted({recommended, DEPLOY_CONF, 0.9})
    _, scored = negative_halves()
    if not scored:
        parser.error(f"{NEGATIVES}: no negative clips")
    h, w = next(VideoSource(scored[0]).frames()).image.shape
    width, height = fit_long_side(args.img, w, h)
    with tempfile.TemporaryDirectory() as tmp:
        predict = make_predictor(args.weights, MODEL_CFG, width=width, height=height, tmp=Path(tmp))
        clips = {
            v.stem: clip_detections(predict, v, args.every, (width, height), min(confs))
            for v in scored
        }
    frames = sum(len(d) for d, _ in clips.values())
    print(
        f"{args.weights}: {len(clips)} negative clips, {frames} frames, recommended {recommended}"
    )
    print(f"| confidence | clip | frames | false positives a frame | {' | '.join(HEADINGS)} |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for c in confs:
        total = dict.fromkeys(PLACES, 0)
        for name, (dets, objs) in clips.items():
            n = places(dets, objs, c)
            total = {k: total[k] + n[k] for k in PLACES}
            row = " | ".join(f"{n[k] / len(dets):.3f}" for k in PLACES)
            print(f"| {c:.2f} | {name} | {len(dets)} | {sum(n.values()) / len(dets):.3f} | {row} |")
        row = " | ".join(f"{total[k] / frames:.3f}" for k in PLACES)
        print(f"| {c:.2f} | all | {frames} | {sum(total.values()) / frames:.3f} | {row} |")


if __name__ == "__main__":
    main()
