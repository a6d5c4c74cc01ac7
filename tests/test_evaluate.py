"""NMS and AP on hand-made cases whose answer is known."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from vswarm_train.formats import BoxXYXY
from vswarm_train.metrics import (
    F1_GRID,
    best_f1_point,
    coco_ap,
    coco_evaluation,
    match_detections,
    operating_point,
    pr_curve,
    precision_recall,
)
from vswarm_train.nms import nms, postprocess

TRUTH = [[BoxXYXY(10, 10, 50, 40)], [BoxXYXY(100, 100, 130, 120), BoxXYXY(5, 5, 25, 25)]]
SIZES = [(200, 300), (200, 300)]


def _dets(*per_image):
    return [np.array(d, np.float64).reshape(-1, 5) for d in per_image]


def test_nms_hand_worked():
    """Boxes A (0,0,10,10) 0.9, B (1,0,11,10) 0.8 (IoU with A 9/11 = 0.82), C (20,20,30,30)
    0.7: at IoU 0.6, B goes; at 0.9, all stay."""
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms(boxes, scores, 0.6).tolist() == [0, 2]
    assert nms(boxes, scores, 0.9).tolist() == [0, 1, 2]


def test_nms_with_a_cap_equals_the_full_greedy_pass():
    """Capped NMS tries only a prefix of the best boxes first; on 2,000 random boxes, crowded
    so that most suppress others, its answer is the first ``max_keep`` of the uncapped pass,
    for caps met by the first prefix, by a grown one, and never met."""
    gen = torch.Generator().manual_seed(0)
    xy = torch.rand(2000, 2, generator=gen) * 200
    boxes = torch.cat((xy, xy + 10 + torch.rand(2000, 2, generator=gen) * 30), 1)
    scores = torch.rand(2000, generator=gen)
    full = nms(boxes, scores, 0.5)
    assert 100 < len(full) < 2000
    for cap in (5, 60, len(full), len(full) + 50):
        assert nms(boxes, scores, 0.5, cap).tolist() == full[:cap].tolist()


def test_postprocess_scores_and_corners():
    """Row [cx 20, cy 30, w 10, h 20, obj 0.8, cls 1] -> [15, 20, 25, 40, 0.8]; obj 0.0005 goes."""
    rows = torch.tensor([[[20.0, 30, 10, 20, 0.8, 1.0], [50, 50, 10, 10, 0.0005, 1.0]]])
    (out,) = postprocess(rows, conf=0.001, iou=0.6)
    assert out.tolist() == [pytest.approx([15, 20, 25, 40, 0.8])]


def test_perfect_predictions_score_one():
    dets = _dets([10, 10, 50, 40, 0.9], [[100, 100, 130, 120, 0.8], [5, 5, 25, 25, 0.7]])
    ap50, ap = coco_ap(TRUTH, dets, SIZES)
    assert ap50 == pytest.approx(1.0) and ap == pytest.approx(1.0)
    assert precision_recall(TRUTH, dets) == (1.0, 1.0)


def test_empty_predictions_score_zero():
    assert coco_ap(TRUTH, _dets([], []), SIZES) == (0.0, 0.0)
    assert precision_recall(TRUTH, _dets([], [])) == (0.0, 0.0)


def test_best_f1_threshold_hand_worked():
    """Three true boxes. Detections: image 0's box at 0.9, a false alarm in image 0 at 0.6,
    image 1's two boxes at 0.4 and 0.3, another false alarm at 0.2.

    Thresholds 0.60-0.89 keep 1 detection, a hit: P 1, R 1/3, F1 0.5. 0.40-0.59 keep 2, 1
    hit: P 0.5, R 1/3, F1 0.4. 0.30-0.39: 2 hits of 3, P 2/3, R 2/3, F1 2/3. 0.20-0.29: 3 of
    4, P 3/4, R 1, F1 6/7 = 0.857, the best. 0.01-0.19: 3 of 5, P 0.6, R 1, F1 0.75. Of the
    tied thresholds 0.20-0.29 the highest wins: 0.29.
    """
    dets = _dets(
        [[10, 10, 50, 40, 0.9], [200, 150, 220, 170, 0.6]],
        [[100, 100, 130, 120, 0.4], [5, 5, 25, 25, 0.3], [250, 10, 270, 30, 0.2]],
    )
    scores, hits, n_true = match_detections(TRUTH, dets)
    assert n_true == 3 and hits.tolist() == [True, False, True, True, False]
    at_half = operating_point(scores, hits, n_true, 0.5)
    best = best_f1_point([operating_point(scores, hits, n_true, c) for c in F1_GRID], at_half)
    assert best.confidence == 0.29
    assert (best.precision, best.recall, best.f1) == pytest.approx((0.75, 1.0, 6 / 7))
    assert (at_half.precision, at_half.recall, at_half.f1) == pytest.approx((0.5, 1 / 3, 0.4))
    assert precision_recall(TRUTH, [d[d[:, 4] > 0.35] for d in dets]) == pytest.approx(
        (2 / 3, 2 / 3)
    )
    # a detector that finds no drone at any confidence is given the paper's 0.5, not 0.99
    missed = match_detections(TRUTH, _dets([[200, 150, 220, 170, 0.6]], []))
    points = [operating_point(*missed, c) for c in F1_GRID]
    assert best_f1_point(points, operating_point(*missed, 0.5)).confidence == 0.5


def test_half_missed_and_duplicates():
    """One of three boxes found, at the top score: recall 1/3 (AP@0.5 = 1/3 by COCO's
    101-point interpolation). A duplicate of it is a false positive: precision 1/2."""
    found = _dets([10, 10, 50, 40, 0.9], [])
    assert coco_ap(TRUTH, found, SIZES)[0] == pytest.approx(1 / 3, abs=0.01)
    duplicate = _dets([[10, 10, 50, 40, 0.9], [11, 10, 51, 40, 0.8]], [])
    assert precision_recall(TRUTH, duplicate) == (0.5, pytest.approx(1 / 3))


def test_pr_curve_hand_worked():
    """One of three boxes found, at the top score: precision 1 up to recall 1/3 (COCO's 101
    recall levels 0, 0.01, ..., 0.33: 34 levels), 0 beyond; the curve's mean is AP@0.5 =
    34 / 101."""
    curve = pr_curve(coco_evaluation(TRUTH, _dets([10, 10, 50, 40, 0.9], []), SIZES))
    assert curve.shape == (101, 2)
    assert curve[:34, 1] == pytest.approx(np.ones(34)) and (curve[34:, 1] == 0).all()
    assert curve[:, 1].mean() == pytest.approx(34 / 101)
    assert coco_ap(TRUTH, _dets([10, 10, 50, 40, 0.9], []), SIZES)[0] == pytest.approx(34 / 101)
    assert pr_curve(None).shape == (0, 2)


def test_coco_ap_equals_pycocotools_run_on_files(tmp_path):
    """Our in-memory evaluation against pycocotools reading a ground-truth file and a results
    file from disk, the way its own examples run it, on a mixed case: a hit, a loose box, a
    duplicate and a miss."""
    import contextlib
    import io
    import json

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    from vswarm_train.formats import coco_document

    dets = _dets(
        [[11, 10, 50, 41, 0.9], [12, 12, 52, 42, 0.3]],
        [[100, 104, 128, 124, 0.6], [200, 0, 220, 20, 0.5]],
    )
    doc = coco_document([(f"{i}", 300, 200, b) for i, b in enumerate(TRUTH)])
    (tmp_path / "gt.json").write_text(json.dumps(doc))
    results = [
        {
            "image_id": i + 1,
            "category_id": 0,
            "bbox": [d[0], d[1], d[2] - d[0], d[3] - d[1]],
            "score": d[4],
        }
        for i, image in enumerate(dets)
        for d in image.tolist()
    ]
    (tmp_path / "dt.json").write_text(json.dumps(results))
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(tmp_path / "gt.json"))
        ev = COCOeval(gt, gt.loadRes(str(tmp_path / "dt.json")), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    ap50, ap = coco_ap(TRUTH, dets, SIZES)
    assert 0 < ap50 < 1
    assert (ap50, ap) == (pytest.approx(ev.stats[1]), pytest.approx(ev.stats[0]))


def _random_checkpoint(path: Path) -> Path:
    from vswarm_train.darknet import build_model

    torch.manual_seed(0)
    torch.save({"model": build_model(CFG).state_dict()}, path)
    return path


CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"
QUIET = {"log": lambda _: None}


def test_eval_scores_every_exported_format_alike(tmp_path):
    """A checkpoint, its flight-stack .pt + .cfg, its Darknet .weights + .cfg and its ONNX file,
    and the checkpoint run through onnxruntime, scored on the same images: the same AP and the
    same predictions to 1e-3. sizes.csv has one row per size (320x240 runs padded to 320x256)."""
    import json

    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.export import ExportConfig, export
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 10, 4, FlightConfig(width=320, height=240))
    weights = _random_checkpoint(tmp_path / "w.pt")
    ecfg = ExportConfig(
        formats=("vswarm", "onnx", "darknet"), project=tmp_path, width=256, height=192
    )
    export(weights, CFG, ecfg, **QUIET)
    common = {"width": 256, "height": 192, "project": tmp_path / "ev", "batch": 4}
    source = run_eval(
        weights, data, CFG, EvalConfig(**common, sizes=((320, 240), (256, 192))), **QUIET
    )
    runs = [
        run_eval(tmp_path / "exp" / "yolov3_tiny.onnx", data, CFG, EvalConfig(**common), **QUIET),
        run_eval(
            tmp_path / "exp" / "yolov3_tiny.pt",
            data,
            tmp_path / "exp" / "yolov3_tiny.cfg",
            EvalConfig(**common),
            **QUIET,
        ),
        run_eval(
            tmp_path / "exp" / "yolov3_tiny.weights",
            data,
            tmp_path / "exp" / "yolov3_tiny.cfg",
            EvalConfig(**common),
            **QUIET,
        ),
        run_eval(weights, data, CFG, EvalConfig(**common, runtime="onnxruntime"), **QUIET),
    ]
    assert [r.metrics["runtime"] for r in runs] == [
        "onnxruntime",
        "pytorch",
        "pytorch",
        "onnxruntime",
    ]
    assert source.metrics["images"] == 2
    predictions = json.loads((source.run_dir / "predictions.json").read_text())
    assert predictions
    for run in runs:
        assert run.metrics["AP50"] == pytest.approx(source.metrics["AP50"], abs=1e-6)
        other = json.loads((run.run_dir / "predictions.json").read_text())
        assert len(other) == len(predictions)
        assert (
            max(abs(x["score"] - y["score"]) for x, y in zip(predictions, other, strict=True))
            < 1e-3
        )
    rows = (source.run_dir / "sizes.csv").read_text().splitlines()
    assert rows[0].startswith("size,AP50") and [r.split(",")[0] for r in rows[1:]] == [
        "320x240",
        "256x192",
    ]
    assert [
        r["size"] for r in json.loads((source.run_dir / "metrics.json").read_text())["sizes"]
    ] == ["320x240", "256x192"]


def test_eval_writes_curve_and_previews_with_true_boxes(tmp_path):
    """pr_curve.png and sizes.png open as images; val_batch0_pred.jpg is the first batch of 4
    at the input size (two tiles across) with the true boxes drawn in green where the labels
    put them."""
    import cv2

    from vswarm_train.data import load_split
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 20, 2, FlightConfig(width=320, height=240))
    r = run_eval(
        _random_checkpoint(tmp_path / "w.pt"),
        data,
        CFG,
        EvalConfig(width=320, height=256, project=tmp_path / "ev", sizes=((160, 128),), previews=1),
        **QUIET,
    )
    run = r.run_dir
    for name in ("pr_curve.png", "sizes.png"):
        assert cv2.imread(str(run / name)) is not None
    assert not (run / "val_batch1_pred.jpg").exists()
    sheet = cv2.imread(str(run / "val_batch0_pred.jpg"))
    assert sheet.shape == (256, 4 * 320, 3)
    labels = load_split(data, "val").labels[:4]
    k, row = next((k, lab[0]) for k, lab in enumerate(labels) if len(lab))
    _, cx, cy, w, _ = row
    x1 = int((cx - w / 2) * 320) + 320 * k
    y_mid = int(cy * 256)
    edge = sheet[max(y_mid - 1, 0) : y_mid + 2, max(x1 - 1, 0) : x1 + 2].reshape(-1, 3).astype(int)
    assert any(g > 150 and b < 100 and red < 100 for b, g, red in edge)  # JPEG: nearly green


def test_eval_rejects_bad_input_with_one_line(tmp_path):
    """A class id out of range names the label file and line; an ONNX file at another input
    size, a runtime we do not have and a missing weights file each say what is wrong."""
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.formats import FormatError
    from vswarm_train.runtime import EvalError
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    weights = _random_checkpoint(tmp_path / "w.pt")
    bad_label = sorted((tmp_path / "ds" / "labels" / "val").glob("*.txt"))[0]
    good = bad_label.read_text()
    bad_label.write_text("3 0.5 0.5 0.1 0.1\n")
    config = EvalConfig(width=160, height=128, project=tmp_path / "ev")
    with pytest.raises(FormatError, match=f"{bad_label}:1: class 3"):
        run_eval(weights, data, CFG, config, **QUIET)
    bad_label.write_text(good)
    with pytest.raises(EvalError, match="unknown runtime 'tensorrt'"):
        run_eval(weights, data, CFG, dataclasses.replace(config, runtime="tensorrt"), **QUIET)
    with pytest.raises(EvalError, match=r"nope\.pt: no such file"):
        run_eval(tmp_path / "nope.pt", data, CFG, config, **QUIET)
    from vswarm_train.export import ExportConfig, export

    export(
        weights,
        CFG,
        ExportConfig(formats=("onnx",), project=tmp_path, width=160, height=128),
        **QUIET,
    )
    onnx_file = tmp_path / "exp" / "yolov3_tiny.onnx"
    with pytest.raises(EvalError, match=r"cannot sweep 320x240; sweep with the \.pt"):
        run_eval(onnx_file, data, CFG, dataclasses.replace(config, sizes=((320, 240),)), **QUIET)
    with pytest.raises(EvalError, match="exported for 160x128 input, asked for 320x240"):
        run_eval(
            tmp_path / "exp" / "yolov3_tiny.onnx",
            data,
            CFG,
            dataclasses.replace(config, width=320, height=240),
            **QUIET,
        )


@pytest.mark.skipif(torch.cuda.is_available(), reason="the error is for machines without CUDA")
def test_eval_on_missing_cuda_says_so(tmp_path):
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.runtime import EvalError
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    config = EvalConfig(width=160, height=128, project=tmp_path / "ev", device="cuda:0")
    with pytest.raises(EvalError, match="cuda:0: CUDA is not available"):
        run_eval(_random_checkpoint(tmp_path / "w.pt"), data, CFG, config, **QUIET)


def test_eval_without_predictions_scores_zero(tmp_path):
    """A threshold no untrained detection reaches: AP 0, no crash, an empty predictions file;
    the synthetic val split holds background images without boxes."""
    import json

    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    r = run_eval(
        _random_checkpoint(tmp_path / "w.pt"),
        data,
        CFG,
        EvalConfig(conf=0.999, width=160, height=128, project=tmp_path / "ev"),
        **QUIET,
    )
    assert r.metrics["AP50"] == 0.0 and r.metrics["P"] == 0.0
    assert json.loads((r.run_dir / "predictions.json").read_text()) == []
