"""`dataset compare` on hand-made label sets whose answer is known."""

from __future__ import annotations

import pytest

from vswarm_train.boxes import BoxXYXY
from vswarm_train.formats import labelme_document, write_json, write_yolo
from vswarm_train.label.compare import compare_labels, load_labels


def test_hand_worked_counts(tmp_path):
    """REF: 3 frames with one box. PRED: frame 0 exact, frame 1 shifted by half its width
    (IoU 1/3, a miss), frame 2 not labelled. Recall 1/3, precision 1/2, mean IoU (1 + 1/3) / 2."""
    box = BoxXYXY(10, 10, 30, 30)
    for i in range(3):
        write_yolo(tmp_path / "ref" / f"frame_{i:06d}.txt", [box], 100, 100)
    write_yolo(tmp_path / "pred" / "frame_000000.txt", [box], 100, 100)
    write_yolo(tmp_path / "pred" / "frame_000001.txt", [BoxXYXY(20, 10, 40, 30)], 100, 100)
    c = compare_labels(load_labels(tmp_path / "pred"), load_labels(tmp_path / "ref"))
    assert (c.ref_boxes, c.pred_boxes, c.matched, c.unlabelled_frames) == (3, 2, 1, 1)
    assert c.recall == pytest.approx(1 / 3) and c.precision == pytest.approx(0.5)
    assert c.mean_iou == pytest.approx((1 + 1 / 3) / 2)
    assert c.worst[0] == ("frame_000001", pytest.approx(1 / 3))


def test_detections_with_scores_against_labels(tmp_path):
    """vswarm detect's label files carry a sixth column, the score: compare reads them (a
    training label file with six columns stays an error, tests/test_formats.py)."""
    write_yolo(tmp_path / "ref" / "frame_000003.txt", [BoxXYXY(10, 10, 30, 30)], 100, 100)
    (tmp_path / "det").mkdir()
    (tmp_path / "det" / "frame_000003.txt").write_text("0 0.2 0.2 0.2 0.2 0.87\n")
    c = compare_labels(load_labels(tmp_path / "det"), load_labels(tmp_path / "ref"))
    assert (c.matched, c.pred_boxes) == (1, 1) and c.mean_iou == pytest.approx(1.0)


def test_labelme_against_yolo(tmp_path):
    write_yolo(tmp_path / "y" / "frame_000005.txt", [BoxXYXY(64, 48, 128, 96)], 640, 480)
    doc = labelme_document("x.png", 640, 480, [BoxXYXY(64, 48, 128, 96)])
    write_json(tmp_path / "m" / "frame_000005.json", doc)
    c = compare_labels(load_labels(tmp_path / "m"), load_labels(tmp_path / "y"))
    assert c.matched == 1 and c.mean_iou == pytest.approx(1.0)


def test_truth_json_in_view_only(tmp_path):
    write_json(
        tmp_path / "truth.json",
        {
            "width": 100,
            "height": 100,
            "frames": [
                {"index": 0, "box_xyxy": [0, 0, 10, 10], "in_view": False},
                {"index": 1, "box_xyxy": [20, 20, 30, 30], "in_view": True},
                {"index": 2, "box_xyxy": None, "in_view": False},
            ],
        },
    )
    assert set(load_labels(tmp_path / "truth.json")) == {
        "frame_000000",
        "frame_000001",
        "frame_000002",
    }
    assert set(load_labels(tmp_path / "truth.json", in_view_only=True)) == {
        "frame_000001",
        "frame_000002",
    }
