"""Detections from decoded rows (NMS), AP@0.5 and AP@.5:.95 by pycocotools, P/R at deployment.

Decoded rows are the model's eval output [cx, cy, w, h in input px, obj, cls]; detections are
(k, 5) float arrays [x1, y1, x2, y2 in *original image* px, score], score = obj * cls.
"""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from .darknet import load_model
from .data import (
    collate,
    into_padded,
    load_split,
    pad_to_stride,
    read_gray,
    stride_multiple,
    to_input,
)
from .formats import BoxXYXY, FormatError, atomic_write_text, coco_document, next_free, write_json

EVAL_CONF = 0.001  # reference §6
EVAL_IOU = 0.6
DEPLOY_CONF = 0.5  # the paper's deployment thresholds
DEPLOY_IOU = 0.6


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou: float) -> torch.Tensor:
    """Greedy non-maximum suppression of pixel xyxy ``boxes``; indices kept, best first."""
    order = scores.argsort(descending=True)
    boxes = boxes[order]
    area = (boxes[:, 2] - boxes[:, 0]).clamp(0) * (boxes[:, 3] - boxes[:, 1]).clamp(0)
    lt = torch.max(boxes[:, None, :2], boxes[None, :, :2])
    rb = torch.min(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(0).prod(2)
    overlap = inter / (area[:, None] + area[None] - inter + 1e-9)
    suppressed = torch.zeros(len(boxes), dtype=torch.bool)
    keep = []
    overlap = overlap.cpu()
    for k in range(len(boxes)):
        if suppressed[k]:
            continue
        keep.append(k)
        suppressed |= overlap[k] > iou
    return order[torch.tensor(keep, dtype=torch.long, device=order.device)]


def postprocess(
    rows: torch.Tensor, conf: float, iou: float, max_det: int = 300
) -> list[torch.Tensor]:
    """Per image: (k, 5) [x1, y1, x2, y2 (input px), score] after thresholding and NMS."""
    out = []
    for r in rows:
        score = r[:, 4] * r[:, 5:].max(1).values
        r, score = r[score > conf], score[score > conf]
        xyxy = torch.cat((r[:, :2] - r[:, 2:4] / 2, r[:, :2] + r[:, 2:4] / 2), 1)
        if len(r) > 3000:  # bound the quadratic NMS on an untrained model
            top = score.topk(3000).indices
            xyxy, score = xyxy[top], score[top]
        keep = nms(xyxy, score, iou)[:max_det] if len(r) else torch.zeros(0, dtype=torch.long)
        out.append(torch.cat((xyxy[keep], score[keep, None]), 1))
    return out


@dataclass
class Metrics:
    ap50: float
    ap: float  # AP@.5:.95
    precision: float  # at the deployment thresholds
    recall: float
    images: int
    boxes: int

    def as_dict(self) -> dict:
        return {
            "AP50": self.ap50,
            "AP50-95": self.ap,
            "P": self.precision,
            "R": self.recall,
            "images": self.images,
            "boxes": self.boxes,
        }


def coco_ap(
    truth: Sequence[Sequence[BoxXYXY]],
    detections: Sequence[np.ndarray],
    sizes: Sequence[tuple[int, int]],
) -> tuple[float, float]:
    """(AP@0.5, AP@.5:.95) by pycocotools; 0 for no detections (pycocotools raises on them).

    ``truth`` per image: pixel boxes; ``detections`` per image: (k, 5) [x1, y1, x2, y2, score];
    ``sizes`` per image: (height, width).
    """
    gt = COCO()
    gt.dataset = coco_document(
        [(f"{i}", w, h, boxes) for i, (boxes, (h, w)) in enumerate(zip(truth, sizes, strict=True))]
    )
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
    results = [
        {
            "image_id": i + 1,
            "category_id": 0,
            "bbox": [float(d[0]), float(d[1]), float(d[2] - d[0]), float(d[3] - d[1])],
            "score": float(d[4]),
        }
        for i, dets in enumerate(detections)
        for d in dets
    ]
    if not results or not gt.getAnnIds():
        return 0.0, 0.0
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[1]), float(ev.stats[0])


def precision_recall(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], iou: float = 0.5
) -> tuple[float, float]:
    """Greedy one-to-one matching at ``iou``; detections already thresholded."""
    tp = n_det = n_gt = 0
    for boxes, dets in zip(truth, detections, strict=True):
        n_gt += len(boxes)
        n_det += len(dets)
        used = set()
        for d in sorted(dets, key=lambda d: -d[4]):
            det = BoxXYXY(*d[:4])
            best = max(
                ((det.iou(b), j) for j, b in enumerate(boxes) if j not in used), default=(0, -1)
            )
            if best[0] >= iou:
                used.add(best[1])
                tp += 1
    return (tp / n_det if n_det else 0.0), (tp / n_gt if n_gt else 0.0)


@torch.no_grad()
def evaluate(
    model: torch.nn.Module, loader, device, conf: float = EVAL_CONF, iou: float = EVAL_IOU
) -> Metrics:
    """AP of ``model`` over a validation loader (letterboxed batches), in original pixels."""
    was_training = model.training
    model.eval()
    metrics, _ = evaluate_split(lambda x: model(x.to(device)), loader, conf, iou)
    model.train(was_training)
    return metrics


# ---------------------------------------------------------------------------------------------
# `vswarm eval`: a weights file on a dataset split, as the flight stack feeds it


class PlainResize(torch.utils.data.Dataset):
    """Images stretched to (width, height) like the flight stack's input; labels unchanged
    (normalised cxcywh survives a stretch)."""

    def __init__(self, split, width: int, height: int):
        self.split, self.width, self.height = split, width, height

    def __len__(self) -> int:
        return len(self.split.images)

    def __getitem__(self, i: int):
        original = read_gray(self.split.images[i])
        img = cv2.resize(original, (self.width, self.height), interpolation=cv2.INTER_AREA)
        # Sides that are not multiples of 32 are padded: 320x240 runs as 320x256.
        img = pad_to_stride(img)
        labels = into_padded(self.split.labels[i], (self.height, self.width), img.shape)
        return img, labels, str(self.split.images[i]), original.shape

    def input_to_original(self, height: int, width: int) -> tuple[float, float]:
        """(x, y) factors from input pixels to those of an original (height, width) image."""
        return width / self.width, height / self.height


def onnx_predictor(path) -> Callable[[torch.Tensor], torch.Tensor]:
    """A function from an input batch to decoded rows, running ``path`` with onnxruntime."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    fixed = session.get_inputs()[0].shape[0]  # an int for a fixed-batch file

    def predict(x: torch.Tensor) -> torch.Tensor:
        n = len(x)
        if isinstance(fixed, int) and n < fixed:  # a short last batch: pad, then drop the pad
            x = torch.cat([x, x[-1:].expand(fixed - n, -1, -1, -1)])
        return torch.from_numpy(session.run(None, {"images": x.cpu().numpy()})[0][:n])

    return predict


@torch.no_grad()
def evaluate_split(predict, loader, conf: float = EVAL_CONF, iou: float = EVAL_IOU):
    """(Metrics, COCO results with file names) of ``predict`` over a loader whose dataset maps
    input pixels back to original ones (``input_to_original``): labels and detections are
    scored in original pixels."""
    truth, dets, deploy, sizes, results = [], [], [], [], []
    for images, targets, paths, shapes in loader:
        rows = predict(to_input(images, "cpu")).float().cpu()
        ph, pw = images.shape[-2:]
        for k, ((h, w), d) in enumerate(zip(shapes, postprocess(rows, conf, iou), strict=True)):
            sx, sy = loader.dataset.input_to_original(h, w)
            lab = targets[targets[:, 0] == k, 2:].numpy() * [pw * sx, ph * sy, pw * sx, ph * sy]
            truth.append([BoxXYXY.from_center_size(*row) for row in lab.tolist()])
            sizes.append((h, w))
            d = d.numpy().copy()
            d[:, [0, 2]] *= sx
            d[:, [1, 3]] *= sy
            dets.append(d)
            deploy.append(d[d[:, 4] > DEPLOY_CONF])
            results += [
                {
                    "file_name": paths[k],
                    "category_id": 0,
                    "bbox": [
                        round(float(b[0]), 2),
                        round(float(b[1]), 2),
                        round(float(b[2] - b[0]), 2),
                        round(float(b[3] - b[1]), 2),
                    ],
                    "score": round(float(b[4]), 5),
                }
                for b in d
            ]
    ap50, ap = coco_ap(truth, dets, sizes)
    p, r = precision_recall(truth, deploy)
    return Metrics(ap50, ap, p, r, len(truth), sum(len(t) for t in truth)), results


@dataclass
class EvalConfig:
    split: str = "val"
    width: int = 512  # px, the flight stack's input
    height: int = 384
    batch: int = 4  # one image per camera
    conf: float = EVAL_CONF
    iou: float = EVAL_IOU
    sizes: tuple[tuple[int, int], ...] = ()  # (width, height) for the speed/accuracy sweep
    project: Path = Path("runs/eval")
    name: str = "exp"


def latency_ms(predict, batch: int, width: int, height: int, repeats: int = 10) -> list[float]:
    """Per-batch latencies (ms) of ``predict`` on random input, after two warm-up runs."""
    x = torch.rand(batch, 3, height, width)
    for _ in range(2):
        predict(x)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        predict(x)
        out.append((time.perf_counter() - t0) * 1000)
    return out


def run_eval(weights: Path, data: Path, cfg: Path, ecfg: EvalConfig, log=print) -> dict:
    """Score ``weights`` (our .pt, Darknet .weights or .onnx) on a split; write metrics.json,
    predictions.json and, with ``sizes``, sizes.csv. Returns the metrics."""
    weights = Path(weights)
    if weights.suffix == ".onnx":
        if ecfg.sizes:
            raise FormatError(f"{weights}: an ONNX file has one input size; sweep sizes with a .pt")
        predict, runtime = onnx_predictor(weights), "onnxruntime"
    else:
        model = load_model(weights, cfg).fuse()
        predict, runtime = model, "pytorch"
    split = load_split(Path(data), ecfg.split, num_classes=1)
    out = next_free(ecfg.project / ecfg.name)  # runs/eval/exp, exp2, ...

    def score(width: int, height: int):
        loader = torch.utils.data.DataLoader(
            PlainResize(split, width, height), batch_size=ecfg.batch, collate_fn=collate
        )
        with torch.no_grad():
            return evaluate_split(predict, loader, ecfg.conf, ecfg.iou)

    metrics, results = score(ecfg.width, ecfg.height)
    f1 = 2 * metrics.precision * metrics.recall / max(metrics.precision + metrics.recall, 1e-9)
    report = {
        **metrics.as_dict(),
        "F1": f1,
        "runtime": runtime,
        "weights": str(weights),
        "input": f"{ecfg.width}x{ecfg.height}",
        "conf": ecfg.conf,
        "nms_iou": ecfg.iou,
    }
    out.mkdir(parents=True)
    write_json(out / "metrics.json", report)
    write_json(out / "predictions.json", results)
    log(
        f"{ecfg.split}: {metrics.images} images, {metrics.boxes} boxes: AP50 {metrics.ap50:.4f}  "
        f"AP50-95 {metrics.ap:.4f}  P {metrics.precision:.3f}  R {metrics.recall:.3f}  F1 {f1:.3f} "
        f"(P/R at confidence {DEPLOY_CONF}, NMS {DEPLOY_IOU})"
    )
    if ecfg.sizes:
        rows = []
        for w, h in ecfg.sizes:
            m, _ = score(w, h)
            with torch.no_grad():
                times = sorted(
                    latency_ms(predict, ecfg.batch, stride_multiple(w), stride_multiple(h))
                )
            med, p90 = times[len(times) // 2], times[int(0.9 * (len(times) - 1))]
            rows.append(
                {
                    "size": f"{w}x{h}",
                    "AP50": m.ap50,
                    "median_ms": med,
                    "p90_ms": p90,
                    "images_per_s": 1000 * ecfg.batch / med,
                }
            )
            log(
                f"{w}x{h}: AP50 {m.ap50:.4f}  {med:.1f} ms median, {p90:.1f} ms p90 per batch of "
                f"{ecfg.batch}, {1000 * ecfg.batch / med:.1f} img/s ({runtime}, cpu)"
            )
        text = "size,AP50,median_ms,p90_ms,images_per_s\n" + "".join(
            f"{r['size']},{r['AP50']:.5f},{r['median_ms']:.2f},{r['p90_ms']:.2f},{r['images_per_s']:.2f}\n"
            for r in rows
        )
        atomic_write_text(out / "sizes.csv", text)
        report["sizes"] = rows
    return {**report, "run_dir": str(out)}
