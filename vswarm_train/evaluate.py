"""`vswarm eval`: a detector scored on a dataset split (``metrics``), at one input size or a
sweep of them, with its PR and F1 curves and preview sheets in ``runs/eval/<name>/``; also the
validation ``train`` runs after each epoch (``evaluate``)."""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from .boxes import BoxXYXY
from .data import PlainResize, Split, collate, frame_size, load_split, to_input
from .files import atomic_write_text
from .formats import write_json
from .metrics import (
    F1_GRID,
    OFF_IOU,
    Metrics,
    OperatingPoint,
    ap_of,
    best_f1_point,
    coco_evaluation,
    match_detections,
    miss_kinds,
    operating_point,
    pr_curve,
)
from .negatives import (
    NEGATIVES_CURVE,
    NEGATIVES_SHEET,
    negatives_curve,
    negatives_sheet,
    score_negatives,
    within_line,
)
from .nms import COCO_MAX_DETS, postprocess
from .plots import batch_sheet, xy_chart
from .runs import RunOutput, staged_folder
from .runtime import EvalError, latency_ms, make_predictor
from .settings import check_settings, setting
from .sizes import LONG_SIDE_HELP, stride_multiple, with_input_of
from .thresholds import (
    DEPLOY_CONF,
    DEPLOY_IOU,
    EVAL_CONF,
    EVAL_IOU,
    PREVIEW_CONF,
    recommended_thresholds,
)


@torch.no_grad()
def evaluate(
    model: torch.nn.Module, loader, device, conf: float = EVAL_CONF, iou: float = EVAL_IOU
) -> Metrics:
    """AP of ``model`` over a validation loader (``data.as_flown``'s batches), in original
    pixels."""
    was_training = model.training
    model.eval()
    scores = evaluate_split(lambda x: model(x.to(device)), loader, conf, iou)
    model.train(was_training)
    return scores.metrics


# ---------------------------------------------------------------------------------------------
# `vswarm eval`: a weights file on a dataset split, as the flight stack feeds it


@dataclass
class SplitScores:
    metrics: Metrics
    results: list[dict]  # COCO results, "file_name" instead of an id, bbox pixel xywh original
    curve: np.ndarray  # (101, 2) [recall, precision] at IoU 0.5
    points: list[OperatingPoint]  # P, R, F1 at each confidence of F1_GRID
    previews: list[tuple[np.ndarray, np.ndarray, list[np.ndarray]]]  # see evaluate_split
    matched: tuple[np.ndarray, np.ndarray, int]  # match_detections: scores, hits, true boxes
    boxes: tuple[list, list]  # per image: true boxes and detections, original px (miss_kinds)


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
        ap50,
        ap,
        deploy.precision,
        deploy.recall,
        len(truth),
        matched[2],
        best_f1_point(points, deploy),
    )
    return SplitScores(metrics, results, pr_curve(ev), points, kept, matched, (truth, dets))


@dataclass
class EvalConfig(RunOutput):
    TASK: ClassVar[str] = "eval"

    split: str = setting("val", "val or test")
    width: int = setting(512, "px, input width (plain resize; the flight stack: 512)")
    height: int = setting(384, "px, input height (the flight stack: 384)")
    long_side: int | None = setting(None, LONG_SIDE_HELP)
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
    negatives: Path | None = setting(
        None,
        "folder of frames or videos with no drone (birds, aircraft, empty sky): false "
        "positives per frame at the recommended confidence, at the paper's and at the best F1",
    )
    negatives_every: int = setting(10, "of each video in `negatives`, score every n-th frame")
    max_false_positives: float = setting(
        0.02,
        "with `negatives`: the false positives per frame to stay within; eval names the lowest "
        "confidence that does and P / R there (`vswarm export --conf` flies with it)",
    )

    def __post_init__(self) -> None:
        bad = any(w < 1 or h < 1 for w, h in self.sizes)
        check_settings(
            "evaluation settings",
            self,
            at_least_one=("batch", "width", "height", "negatives_every"),
            stride=("long_side",),
            probability=("conf",),
            unit=("iou",),
            non_negative=("previews", "max_false_positives"),
            problems=["sizes must be positive (width, height) pairs"] if bad else (),
        )


def sized_to_data(ecfg: EvalConfig, split: Split) -> tuple[EvalConfig, str | None]:
    """``ecfg`` with its input fitted to the aspect of the split's first image where it names a
    long side (``sizes.with_input_of``), and how the size was found (None: as given)."""
    if ecfg.long_side is None:
        return ecfg, None
    w, h = frame_size(split)
    return with_input_of(ecfg, w, h), f"long side {ecfg.long_side} at the data's {w}x{h}"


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
    split = load_split(Path(data), ecfg.split, num_classes=1)
    if not split.images:
        raise EvalError(f"{data}: the {ecfg.split} split has no images")
    ecfg, sized_from = sized_to_data(ecfg, split)
    _check_sweep(weights, ecfg)
    out = ecfg.run_dir()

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
        report = {
            **m.as_dict(),
            "F1": f1,
            "runtime": runtime,
            "device": ecfg.device,
            "weights": str(weights),
            "split": ecfg.split,
            "input": f"{ecfg.width}x{ecfg.height}",
            **({"input_from": sized_from} if sized_from else {}),
            "conf": ecfg.conf,
            "nms_iou": ecfg.iou,
            "deploy": {"confidence": DEPLOY_CONF, "nms_iou": DEPLOY_IOU},
            "recommended": recommended_point(weights, scores),
        }
        report["misses"] = miss_kinds(*scores.boxes, report["recommended"]["confidence"]).as_dict()
        worst = []  # the negatives' most confident false positives, for negatives.jpg
        if ecfg.negatives:
            report["negatives"], worst = score_negatives(
                main_predict, ecfg, report, scores.points, on_batch
            )
        rows = []
        for w, h in ecfg.sizes:  # the main size is scored once, not again in the sweep
            is_main = (w, h) == (ecfg.width, ecfg.height)
            predict, sized = (main_predict, scores) if is_main else score(w, h, Path(tmp))
            rows.append(_sweep_row(w, h, predict, sized.metrics.ap50, ecfg))
    with staged_folder(out) as tmp:
        write_json(tmp / "predictions.json", scores.results)
        _write_figures(tmp, scores, m)
        if worst:
            rec = report["recommended"]["confidence"]
            negatives_sheet(tmp / NEGATIVES_SHEET, worst, rec)
            report["negatives"]["sheet"] = NEGATIVES_SHEET
        if ecfg.negatives:
            negatives_curve(tmp / NEGATIVES_CURVE, report)
            report["negatives"]["curve_plot"] = NEGATIVES_CURVE
        if rows:
            report["sizes"] = rows
            _write_sizes(tmp, rows, ecfg)
        write_json(tmp / "metrics.json", report)
    for line in summary_lines(report):
        log(line)
    return EvalReport(out, report)


def _check_sweep(weights: Path, ecfg: EvalConfig) -> None:
    """An ONNX file runs at the one input size it was exported for: no sweep of others."""
    main_input = (stride_multiple(ecfg.height), stride_multiple(ecfg.width))
    for w, h in ecfg.sizes if weights.suffix == ".onnx" else ():
        if (stride_multiple(h), stride_multiple(w)) != main_input:
            raise EvalError(
                f"{weights}: an ONNX file has one input size, so it cannot sweep {w}x{h}; "
                "sweep with the .pt and `runtime` onnxruntime"
            )


def summary_lines(r: dict) -> list[str]:
    """What ``run_eval`` logs, from its metrics.json: AP and P / R at the paper's confidence,
    the best F1, and the recommended confidence (with the false positives on negatives)."""
    best, rec = r["best_f1"], r["recommended"]
    fp, still = rec.get("false_positives_per_frame"), rec.get("still_false_positives_per_frame")
    lines = [
        f"{r['split']}: {r['images']} images, {r['boxes']} boxes: AP50 {r['AP50']:.4f}  AP50-95 "
        f"{r['AP50-95']:.4f}  P {r['P']:.3f}  R {r['R']:.3f}  F1 {r['F1']:.3f} (P/R at "
        f"confidence {DEPLOY_CONF}, NMS {DEPLOY_IOU}; {r['runtime']} on {r['device']})",
        f"best F1 {best['F1']:.3f} at confidence {best['confidence']:.2f}: P {best['P']:.3f}  "
        f"R {best['R']:.3f}",
        f"recommended confidence {rec['confidence']:.2f} ({rec['source']}; vswarm export writes "
        f"it into object_detection_node.yaml): P {rec['P']:.3f}  R {rec['R']:.3f}"
        + (
            f", {fp:.4f} false positives per frame with no drone ({still:.4f} still: at one "
            "place in half its video's frames)"
            if fp is not None
            else ""
        ),
    ]
    if "negatives" in r:
        lines.append(within_line(r["negatives"]["within"]))
    if "misses" in r:
        lines.append(misses_line(r["misses"]))
    return lines


def misses_line(m: dict) -> str:
    """Where the drones went at the recommended confidence (``metrics.miss_kinds``)."""
    ratio = m["side_ratio"]
    margin = f"; label side / detected side, median {ratio:.2f}" if ratio is not None else ""
    return (
        f"of {m['boxes']} drones at confidence {m['confidence']:.2f}: {m['found']} found, "
        f"{m['off']} seen with a box drawn otherwise (IoU {OFF_IOU}-0.5{margin}), "
        f"{m['below']} found only below it, {m['missed']} not found"
    )


def recommended_point(weights: Path, scores: SplitScores) -> dict:
    """The thresholds ``weights`` recommend flying with (``recommended_thresholds``: the
    F1-best confidence of their training run, else the paper's) and P / R / F1 on this split
    at that confidence."""
    thresholds = recommended_thresholds(weights, None)
    q = operating_point(*scores.matched, thresholds["confidence"])
    return {**thresholds, "P": q.precision, "R": q.recall, "F1": q.f1}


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
        [(q.confidence, q.f1) for q in scores.points],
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
