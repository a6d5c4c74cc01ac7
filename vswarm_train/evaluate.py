"""Detections from decoded rows (NMS), AP@0.5 and AP@.5:.95 by pycocotools, P/R at deployment.

Decoded rows are the model's eval output [cx, cy, w, h in input px, obj, cls]; detections are
(k, 5) float arrays [x1, y1, x2, y2 in *original image* px, score], score = obj * cls.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from .data import (
    collate,
    into_padded,
    load_split,
    pad_to_stride,
    read_gray,
    stride_multiple,
    to_input,
)
from .formats import BoxXYXY, atomic_write_text, coco_document, write_json
from .plots import batch_sheet, xy_chart
from .runs import run_folder, staged_folder
from .runtime import EvalError, latency_ms, make_predictor
from .settings import check_settings, setting
from .thresholds import DEPLOY_CONF, DEPLOY_IOU, EVAL_CONF, EVAL_IOU, PREVIEW_CONF

COCO_MAX_DETS = 100  # pycocotools scores AP on the 100 best detections per image: keep no more
F1_GRID = tuple(round(0.01 * k, 2) for k in range(1, 100))  # confidences the best F1 is sought at


def nms(
    boxes: torch.Tensor, scores: torch.Tensor, iou: float, max_keep: int | None = None
) -> torch.Tensor:
    """Greedy non-maximum suppression of pixel xyxy ``boxes``: indices kept, best first, at
    most ``max_keep``."""
    keep = _nms(boxes.detach().cpu().numpy(), scores.detach().cpu().numpy(), iou, max_keep)
    return torch.as_tensor(keep, device=boxes.device)


def _nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_keep: int | None) -> np.ndarray:
    """Greedy NMS, exact, with two economies.

    Whether a box survives depends only on the boxes scored above it, so with ``max_keep`` the
    best ``4 * max_keep`` boxes are tried first: if they yield ``max_keep`` survivors, those are
    the answer; else the prefix grows fourfold. And each step compares the best remaining box
    with views of one (6, n) table [x1, y1, x2, y2, area, index] and compresses it once.
    """
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes[order].astype(np.float64).T
    area = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    table = np.stack((x1, y1, x2, y2, area, order.astype(np.float64)))
    n = table.shape[1]
    prefix = n if max_keep is None else min(n, 4 * max_keep)
    while True:
        keep = _greedy(table[:, :prefix], iou, max_keep)
        if prefix == n or len(keep) == max_keep:
            return keep
        prefix = min(n, 4 * prefix)


def _greedy(table: np.ndarray, iou: float, max_keep: int | None) -> np.ndarray:
    keep = []
    while table.shape[1] and (max_keep is None or len(keep) < max_keep):
        best, rest = table[:, 0], table[:, 1:]
        keep.append(int(best[5]))
        w = np.minimum(best[2], rest[2]) - np.maximum(best[0], rest[0])
        h = np.minimum(best[3], rest[3]) - np.maximum(best[1], rest[1])
        inter = np.maximum(w, 0) * np.maximum(h, 0)
        table = rest[:, inter <= iou * (best[4] + rest[4] - inter + 1e-9)]  # IoU <= iou
    return np.array(keep, np.int64)


PRE_NMS_LIMIT = 3000  # an untrained model passes most rows at 0.001: bound the NMS work


def postprocess(
    rows: torch.Tensor, conf: float, iou: float, max_det: int = 300
) -> list[torch.Tensor]:
    """Per image: (k, 5) [x1, y1, x2, y2 (input px), score] after thresholding and NMS, best
    first. (Numpy inside: on a few thousand rows its per-call cost is far below torch's.)"""
    rows = rows.detach().cpu().float().numpy()
    scores = rows[..., 4] * rows[..., 5:].max(-1)
    centre, size = rows[..., :2], rows[..., 2:4]
    xyxy = np.concatenate((centre - size / 2, centre + size / 2), -1)
    out = []
    for boxes, score in zip(xyxy, scores, strict=True):
        passing = np.flatnonzero(score > conf)
        if len(passing) > PRE_NMS_LIMIT:
            passing = passing[np.argpartition(-score[passing], PRE_NMS_LIMIT)[:PRE_NMS_LIMIT]]
        boxes, score = boxes[passing], score[passing]
        keep = _nms(boxes, score, iou, max_det)
        out.append(torch.from_numpy(np.concatenate((boxes[keep], score[keep, None]), 1)))
    return out


@dataclass(frozen=True)
class OperatingPoint:
    """Precision, recall and F1 of the detections scoring above ``confidence``."""

    confidence: float
    precision: float
    recall: float
    f1: float

    def as_dict(self) -> dict:
        return {"confidence": self.confidence, "P": self.precision, "R": self.recall,
                "F1": self.f1}  # fmt: skip


@dataclass
class Metrics:
    ap50: float
    ap: float  # AP@.5:.95
    precision: float  # at the deployment thresholds
    recall: float
    images: int
    boxes: int
    best_f1: OperatingPoint = OperatingPoint(DEPLOY_CONF, 0.0, 0.0, 0.0)  # the F1-best confidence

    def as_dict(self) -> dict:
        return {
            "AP50": self.ap50,
            "AP50-95": self.ap,
            "P": self.precision,
            "R": self.recall,
            "images": self.images,
            "boxes": self.boxes,
            "best_f1": self.best_f1.as_dict(),
        }


def coco_evaluation(
    truth: Sequence[Sequence[BoxXYXY]],
    detections: Sequence[np.ndarray],
    sizes: Sequence[tuple[int, int]],
) -> COCOeval | None:
    """pycocotools' accumulated evaluation, or None where it cannot run (no detections or no
    true boxes: pycocotools raises on an empty result list).

    ``truth`` per image: pixel xyxy boxes; ``detections`` per image: (k, 5) [x1, y1, x2, y2 in
    pixels, score]; ``sizes`` per image: (height, width).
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
        return None
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        # Only the "all" area range: stats[0] and stats[1] use nothing else, and the small /
        # medium / large ranges would triple pycocotools' per-image matching (they read -1).
        ev.params.areaRng, ev.params.areaRngLbl = [[0, 1e10]], ["all"]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev


def coco_ap(
    truth: Sequence[Sequence[BoxXYXY]],
    detections: Sequence[np.ndarray],
    sizes: Sequence[tuple[int, int]],
) -> tuple[float, float]:
    """(AP@0.5, AP@.5:.95) of the detections; 0 for none."""
    return ap_of(coco_evaluation(truth, detections, sizes))


def ap_of(ev: COCOeval | None) -> tuple[float, float]:
    """(AP@0.5 = ``stats[1]``, AP@.5:.95 = ``stats[0]``) of an evaluation; 0 without one."""
    return (0.0, 0.0) if ev is None else (float(ev.stats[1]), float(ev.stats[0]))


def pr_curve(ev: COCOeval | None) -> np.ndarray:
    """(101, 2) [recall, precision] at IoU 0.5, all areas, 100 detections per image: the curve
    whose mean is AP@0.5. Recall levels never reached have precision 0 (COCO stores -1)."""
    if ev is None:
        return np.zeros((0, 2))
    precision = ev.eval["precision"][0, :, 0, 0, -1]  # [IoU, recall, class, area, max dets]
    return np.stack([ev.params.recThrs, np.clip(precision, 0, None)], 1)


def match_detections(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], iou: float = 0.5
) -> tuple[np.ndarray, np.ndarray, int]:
    """(scores, hits, true boxes): every detection's score and whether it matches a true box.

    Greedy one-to-one matching at ``iou``, best score first within each image. The detections
    above any confidence then match exactly as they would on their own, so one matching gives
    precision and recall at every threshold.
    """
    scores, hits, n_true = [], [], 0
    for boxes, dets in zip(truth, detections, strict=True):
        n_true += len(boxes)
        used: set[int] = set()
        for d in sorted(dets, key=lambda d: -d[4]):
            det = BoxXYXY(*d[:4])
            best = max(
                ((det.iou(b), j) for j, b in enumerate(boxes) if j not in used), default=(0, -1)
            )
            hit = best[0] >= iou
            if hit:
                used.add(best[1])
            scores.append(float(d[4]))
            hits.append(hit)
    return np.array(scores, np.float64), np.array(hits, bool), n_true


def operating_point(
    scores: np.ndarray, hits: np.ndarray, n_true: int, confidence: float
) -> OperatingPoint:
    """P, R and F1 of the matched detections (``match_detections``) above ``confidence``."""
    above = scores > confidence
    tp, kept = int(hits[above].sum()), int(above.sum())
    p = tp / kept if kept else 0.0
    r = tp / n_true if n_true else 0.0
    return OperatingPoint(confidence, p, r, 2 * p * r / (p + r) if p + r else 0.0)


def best_f1_point(points: Sequence[OperatingPoint], default: OperatingPoint) -> OperatingPoint:
    """The point of highest F1 (e.g. over ``F1_GRID``); a tie goes to the higher confidence
    (as many drones found, fewer false alarms). Where no confidence finds a drone (F1 0
    everywhere) there is nothing to choose by: ``default`` (the paper's ``DEPLOY_CONF``)."""
    best = max(points, key=lambda q: (round(q.f1, 9), q.confidence))
    return best if best.f1 > 0 else default


def precision_recall(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], iou: float = 0.5
) -> tuple[float, float]:
    """Greedy one-to-one matching at ``iou``; detections already thresholded."""
    q = operating_point(*match_detections(truth, detections, iou), confidence=-np.inf)
    return q.precision, q.recall


@torch.no_grad()
def evaluate(
    model: torch.nn.Module, loader, device, conf: float = EVAL_CONF, iou: float = EVAL_IOU
) -> Metrics:
    """AP of ``model`` over a validation loader (letterboxed batches), in original pixels."""
    was_training = model.training
    model.eval()
    scores = evaluate_split(lambda x: model(x.to(device)), loader, conf, iou)
    model.train(was_training)
    return scores.metrics


# ---------------------------------------------------------------------------------------------
# `vswarm eval`: a weights file on a dataset split, as the flight stack feeds it


def flight_input(gray: np.ndarray, width: int, height: int) -> np.ndarray:
    """A gray frame stretched to (``width``, ``height``) as the flight stack feeds its model,
    padded right and bottom to multiples of 32 (320x240 runs as 320x256).

    Bilinear, because the flight stack's ``YoloDetector.detect_multi`` calls ``cv.resize``
    with OpenCV's default interpolation: the pixels scored here are the ones flown with.
    """
    return pad_to_stride(cv2.resize(gray, (width, height), interpolation=cv2.INTER_LINEAR))


class PlainResize(torch.utils.data.Dataset):
    """Images stretched to (width, height) like the flight stack's input; labels unchanged
    (normalised cxcywh survives a stretch)."""

    def __init__(self, split, width: int, height: int):
        self.split, self.width, self.height = split, width, height

    def __len__(self) -> int:
        return len(self.split.images)

    def __getitem__(self, i: int):
        original = read_gray(self.split.images[i])
        img = flight_input(original, self.width, self.height)
        labels = into_padded(self.split.labels[i], (self.height, self.width), img.shape)
        return img, labels, str(self.split.images[i]), original.shape

    def input_to_original(self, height: int, width: int) -> tuple[float, float]:
        """(x, y) factors from input pixels to those of an original (height, width) image."""
        return width / self.width, height / self.height


@dataclass
class SplitScores:
    metrics: Metrics
    results: list[dict]  # COCO results, "file_name" instead of an id, bbox pixel xywh original
    curve: np.ndarray  # (101, 2) [recall, precision] at IoU 0.5
    f1_curve: np.ndarray  # (len(F1_GRID), 2) [confidence, F1]
    previews: list[tuple[np.ndarray, np.ndarray, list[np.ndarray]]]  # see evaluate_split


@torch.no_grad()
def evaluate_split(
    predict,
    loader,
    conf: float = EVAL_CONF,
    iou: float = EVAL_IOU,
    previews: int = 0,
    on_batch: Callable[[int, int], None] | None = None,
) -> SplitScores:
    """Score ``predict`` over a loader whose dataset maps input pixels back to original ones
    (``input_to_original``): labels and detections are scored in original pixels.

    The first ``previews`` batches are kept as (images (N, 1, H, W) uint8, targets (M, 6)
    normalised to the input, detections per image (k, 5) in input px above PREVIEW_CONF).
    ``on_batch(done, total)`` reports progress.
    """
    truth, dets, sizes, results, kept = [], [], [], [], []
    for step, (images, targets, paths, shapes) in enumerate(loader, start=1):
        rows = predict(to_input(images, "cpu")).float().cpu()
        ph, pw = images.shape[-2:]
        batch_dets = postprocess(rows, conf, iou, COCO_MAX_DETS)
        if step <= previews:
            shown = [d[d[:, 4] > PREVIEW_CONF].numpy() for d in batch_dets]
            kept.append((images.numpy(), targets.numpy(), shown))
        for k, ((h, w), d) in enumerate(zip(shapes, batch_dets, strict=True)):
            sx, sy = loader.dataset.input_to_original(h, w)
            lab = targets[targets[:, 0] == k, 2:].numpy() * [pw * sx, ph * sy, pw * sx, ph * sy]
            truth.append([BoxXYXY.from_center_size(*row) for row in lab.tolist()])
            sizes.append((h, w))
            d = d.numpy().copy()
            d[:, [0, 2]] *= sx
            d[:, [1, 3]] *= sy
            dets.append(d)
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
        if on_batch:
            on_batch(step, len(loader))
    ev = coco_evaluation(truth, dets, sizes)
    ap50, ap = ap_of(ev)
    matched = match_detections(truth, dets)
    deploy = operating_point(*matched, DEPLOY_CONF)
    points = [operating_point(*matched, c) for c in F1_GRID]
    metrics = Metrics(
        ap50, ap, deploy.precision, deploy.recall, len(truth), matched[2],
        best_f1_point(points, deploy),
    )  # fmt: skip
    f1_curve = np.array([(q.confidence, q.f1) for q in points])
    return SplitScores(metrics, results, pr_curve(ev), f1_curve, kept)


@dataclass
class EvalConfig:
    split: str = setting("val", "val or test")
    width: int = setting(512, "px, input width (plain resize; the flight stack: 512)")
    height: int = setting(384, "px, input height (the flight stack: 384)")
    batch: int = setting(4, "images per batch (one per camera onboard)")
    conf: float = setting(EVAL_CONF, "confidence threshold for AP")
    iou: float = setting(EVAL_IOU, "NMS IoU for AP")
    sizes: tuple[tuple[int, int], ...] = setting(
        (), "(width, height) pairs of the speed/accuracy sweep"
    )
    device: str = setting("cpu", "cpu, cuda or cuda:N")
    runtime: str = setting(
        "pytorch", "pytorch or onnxruntime (a .pt is exported to ONNX for each input size)"
    )
    previews: int = setting(3, "val_batch<k>_pred.jpg sheets to draw")
    project: Path = setting(Path("runs/eval"), "folder of the runs")
    name: str = setting("exp", "run folder under the project")
    exist_ok: bool = setting(
        False, "write into an existing NAME, replacing it, instead of NAME2, NAME3..."
    )

    def __post_init__(self) -> None:
        bad = any(w < 1 or h < 1 for w, h in self.sizes)
        check_settings(
            "evaluation settings",
            self,
            at_least_one=("batch", "width", "height"),
            probability=("conf",),
            unit=("iou",),
            non_negative=("previews",),
            problems=["sizes must be positive (width, height) pairs"] if bad else (),
        )


@dataclass(frozen=True)
class EvalReport:
    """What ``run_eval`` returns: its folder and what its ``metrics.json`` holds."""

    run_dir: Path  # runs/eval/<name>
    # AP50, AP50-95, P, R, F1 (at the deployment thresholds), best_f1, images, boxes, input,
    # runtime, device, ...; with a size sweep, "sizes": one row per input size
    metrics: dict


def run_eval(
    weights: Path,
    data: Path,
    cfg: Path,
    ecfg: EvalConfig,
    *,
    log: Callable[[str], None] | None = None,
    on_batch: Callable[[str, int, int], None] | None = None,
) -> EvalReport:
    """Score ``weights`` (our .pt, the flight-stack .pt, Darknet .weights or .onnx) on a split.

    Writes ``metrics.json`` (with the F1-best confidence), ``predictions.json`` (COCO
    results), ``pr_curve.png``, ``f1_curve.png`` and ``val_batch<k>_pred.jpg``; with ``sizes``
    also ``sizes.csv`` and ``sizes.png``. ``log`` gets the summary lines (None: nothing);
    ``on_batch(task, done, total)`` reports progress per scored size.
    """
    log = log or (lambda _: None)
    weights = Path(weights)
    runtime = "onnxruntime" if weights.suffix == ".onnx" else ecfg.runtime
    ecfg = dataclasses.replace(ecfg, runtime=runtime)
    main_input = (stride_multiple(ecfg.height), stride_multiple(ecfg.width))
    for w, h in ecfg.sizes if weights.suffix == ".onnx" else ():
        if (stride_multiple(h), stride_multiple(w)) != main_input:
            raise EvalError(
                f"{weights}: an ONNX file has one input size, so it cannot sweep {w}x{h}; "
                "sweep with the .pt and --runtime onnxruntime"
            )
    split = load_split(Path(data), ecfg.split, num_classes=1)
    if not split.images:
        raise EvalError(f"{data}: the {ecfg.split} split has no images")
    out = run_folder(ecfg.project, ecfg.name, ecfg.exist_ok)

    def score(width: int, height: int, tmp: Path, previews: int = 0):
        predict = make_predictor(
            weights,
            cfg,
            width=width,
            height=height,
            tmp=tmp,
            runtime=ecfg.runtime,
            device=ecfg.device,
            batch=ecfg.batch,
        )
        loader = torch.utils.data.DataLoader(
            PlainResize(split, width, height), batch_size=ecfg.batch, collate_fn=collate
        )
        task = f"{ecfg.split} {width}x{height}"
        progress = (lambda done, total: on_batch(task, done, total)) if on_batch else None
        with torch.no_grad():
            return predict, evaluate_split(predict, loader, ecfg.conf, ecfg.iou, previews, progress)

    with tempfile.TemporaryDirectory() as tmp:
        main_predict, scores = score(ecfg.width, ecfg.height, Path(tmp), ecfg.previews)
        m = scores.metrics
        f1 = 2 * m.precision * m.recall / max(m.precision + m.recall, 1e-9)
        best = m.best_f1
        report = {
            **m.as_dict(),
            "F1": f1,
            "runtime": runtime,
            "device": ecfg.device,
            "weights": str(weights),
            "split": ecfg.split,
            "input": f"{ecfg.width}x{ecfg.height}",
            "conf": ecfg.conf,
            "nms_iou": ecfg.iou,
            "deploy": {"confidence": DEPLOY_CONF, "nms_iou": DEPLOY_IOU},
        }
        rows = []
        for w, h in ecfg.sizes:  # the main size is scored once, not again in the sweep
            is_main = (w, h) == (ecfg.width, ecfg.height)
            predict, sized = (main_predict, scores) if is_main else score(w, h, Path(tmp))
            rows.append(_sweep_row(w, h, predict, sized.metrics.ap50, ecfg))
    with staged_folder(out) as tmp:
        write_json(tmp / "predictions.json", scores.results)
        _write_figures(tmp, scores, m)
        if rows:
            report["sizes"] = rows
            _write_sizes(tmp, rows, ecfg)
        write_json(tmp / "metrics.json", report)
    log(
        f"{ecfg.split}: {m.images} images, {m.boxes} boxes: AP50 {m.ap50:.4f}  AP50-95 "
        f"{m.ap:.4f}  P {m.precision:.3f}  R {m.recall:.3f}  F1 {f1:.3f} (P/R at confidence "
        f"{DEPLOY_CONF}, NMS {DEPLOY_IOU}; {runtime} on {ecfg.device})"
    )
    log(
        f"best F1 {best.f1:.3f} at confidence {best.confidence:.2f}: P {best.precision:.3f}  "
        f"R {best.recall:.3f} (vswarm export writes it into object_detection_node.yaml)"
    )
    return EvalReport(out, report)


def _sweep_row(width: int, height: int, predict, ap50: float, ecfg: EvalConfig) -> dict:
    """AP@0.5 and latency per batch at one input size of the speed/accuracy study."""
    with torch.no_grad():
        times = sorted(
            latency_ms(predict, ecfg.batch, stride_multiple(width), stride_multiple(height))
        )
    median, p90 = times[len(times) // 2], times[int(0.9 * (len(times) - 1))]
    return {
        "size": f"{width}x{height}",
        "AP50": ap50,
        "median_ms": median,
        "p90_ms": p90,
        "images_per_s": 1000 * ecfg.batch / median,
    }


def _write_figures(out: Path, scores: SplitScores, m: Metrics) -> None:
    xy_chart(
        out / "pr_curve.png",
        f"PR at IoU 0.5: AP50 {m.ap50:.3f}; o = conf {DEPLOY_CONF} (P {m.precision:.2f}, "
        f"R {m.recall:.2f})",
        ("recall", "precision"),
        [tuple(p) for p in scores.curve.tolist()],
        limits=(0, 1, 0, 1.02),
        marker=(m.recall, m.precision),
    )
    best = m.best_f1
    xy_chart(
        out / "f1_curve.png",
        f"F1 at IoU 0.5 against confidence; o = best, {best.f1:.2f} at {best.confidence:.2f}",
        ("confidence", "F1"),
        [tuple(p) for p in scores.f1_curve.tolist()],
        limits=(0, 1, 0, 1.02),
        marker=(best.confidence, best.f1),
        marker_label="best F1",
    )
    for k, (images, targets, dets) in enumerate(scores.previews):
        batch_sheet(out / f"val_batch{k}_pred.jpg", images, targets, dets, strong=DEPLOY_CONF)


def _write_sizes(out: Path, rows: list[dict], ecfg: EvalConfig) -> None:
    text = "size,AP50,median_ms,p90_ms,images_per_s\n" + "".join(
        f"{r['size']},{r['AP50']:.5f},{r['median_ms']:.2f},{r['p90_ms']:.2f},"
        f"{r['images_per_s']:.2f}\n"
        for r in rows
    )
    atomic_write_text(out / "sizes.csv", text)
    xy_chart(
        out / "sizes.png",
        f"AP50 vs latency per batch of {ecfg.batch} ({ecfg.runtime}, {ecfg.device})",
        ("median ms per batch", "AP50"),
        [(r["median_ms"], r["AP50"]) for r in rows],
        labels=[r["size"] for r in rows],
    )
