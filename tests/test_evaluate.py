"""NMS and AP on hand-made cases whose answer is known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from vswarm_train.evaluate import coco_ap, nms, postprocess, precision_recall
from vswarm_train.formats import BoxXYXY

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


def test_half_missed_and_duplicates():
    """One of three boxes found, at the top score: recall 1/3 (AP@0.5 = 1/3 by COCO's
    101-point interpolation). A duplicate of it is a false positive: precision 1/2."""
    found = _dets([10, 10, 50, 40, 0.9], [])
    assert coco_ap(TRUTH, found, SIZES)[0] == pytest.approx(1 / 3, abs=0.01)
    duplicate = _dets([[10, 10, 50, 40, 0.9], [11, 10, 51, 40, 0.8]], [])
    assert precision_recall(TRUTH, duplicate) == (0.5, pytest.approx(1 / 3))


def test_eval_pt_and_its_onnx_agree(tmp_path):
    """A checkpoint and its ONNX export scored on the same images: the same AP and the same
    predictions to 1e-3; sizes.csv has one row per size (320x240 runs padded to 320x256)."""
    import json

    from vswarm_train.darknet import build_model
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.export import ExportConfig, export
    from vswarm_train.synth import FlightConfig, write_dataset

    cfg = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"
    data = write_dataset(tmp_path / "ds", 10, 4, FlightConfig(width=320, height=240))
    torch.manual_seed(0)
    torch.save({"model": build_model(cfg).state_dict()}, tmp_path / "w.pt")
    export(
        tmp_path / "w.pt",
        cfg,
        ExportConfig(formats=("onnx",), project=tmp_path, width=256, height=192),
        log=lambda _: None,
    )
    common = {"width": 256, "height": 192, "project": tmp_path / "ev", "batch": 4}
    a = run_eval(
        tmp_path / "w.pt",
        data,
        cfg,
        EvalConfig(**common, sizes=((320, 240), (256, 192))),
        log=lambda _: None,
    )
    b = run_eval(
        tmp_path / "exp" / "yolov3_tiny.onnx", data, cfg, EvalConfig(**common), log=lambda _: None
    )
    assert a["AP50"] == pytest.approx(b["AP50"], abs=1e-6) and a["images"] == 2
    pa = json.loads((Path(a["run_dir"]) / "predictions.json").read_text())
    pb = json.loads((Path(b["run_dir"]) / "predictions.json").read_text())
    assert len(pa) == len(pb) > 0
    assert max(abs(x["score"] - y["score"]) for x, y in zip(pa, pb, strict=True)) < 1e-3
    rows = (Path(a["run_dir"]) / "sizes.csv").read_text().splitlines()
    assert rows[0].startswith("size,AP50") and [r.split(",")[0] for r in rows[1:]] == [
        "320x240",
        "256x192",
    ]


def test_eval_without_predictions_scores_zero(tmp_path):
    from vswarm_train.darknet import build_model
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    cfg = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"
    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    torch.save({"model": build_model(cfg).state_dict()}, tmp_path / "w.pt")
    r = run_eval(
        tmp_path / "w.pt",
        data,
        cfg,
        EvalConfig(conf=0.999, width=160, height=128, project=tmp_path / "ev"),
        log=lambda _: None,
    )
    assert r["AP50"] == 0.0 and r["P"] == 0.0
