"""Frames with no drone: false positives per frame (`vswarm eval --negatives`), and the
thresholds the weights recommend, scored on the split (metrics.json "recommended")."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from vswarm_train.negatives import (
    NegativesError,
    expected_frames,
    false_positives_per_frame,
    negative_frames,
    negative_media,
    still_count,
    still_flags,
)

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def _spread_scores_model():
    """A random model whose scores spread over about 0.43-0.71 on synthetic frames (a freshly
    initialised one scores every box 0.011): objectness bias 0, class bias 10 (class
    probability 1), head weights x 300."""
    from vswarm_train.darknet import build_model

    torch.manual_seed(0)
    model = build_model(CFG)
    state = model.state_dict()
    for key in [k for k in state if k.endswith("Conv2d.bias")]:  # the two heads' convs
        bias = state[key].view(3, -1)
        bias[:, 4], bias[:, 5:] = 0.0, 10.0
        state[key.replace("bias", "weight")] *= 300
    return state


def _row(cx, cy, w, h, score):
    return [cx, cy, w, h, score, 1.0]  # one class: score = objectness x class 1.0


def test_false_positives_per_frame_hand_worked():
    """Two frames, cuts at 0.5 and 0.25, NMS at IoU 0.6:
    frame 1: boxes 0.9 and 0.3 far apart -> above 0.5: 1, above 0.25: 2;
    frame 2: 0.6 and 0.55 on the same place (IoU 1: the 0.55 is suppressed) and 0.2 apart
    -> above 0.5: 1, above 0.25: 1.
    Per frame: 0.5 -> (1 + 1) / 2 = 1.0; 0.25 -> (2 + 1) / 2 = 1.5. A batch of 1 feeds the
    predictor twice; the predictor sees (N, 3, 64, 64) floats. The curve's cuts count alone:
    0.1 -> (2 + 2) / 2 = 2.0 (the 0.2 box passes), 0.8 -> (1 + 0) / 2 = 0.5, 0.95 -> 0; the
    worst frame's boxes stay those above the lowest of ``confidences`` (0.25), not 0.1."""
    rows = {
        0: [_row(10, 10, 8, 8, 0.9), _row(50, 50, 8, 8, 0.3), _row(0, 0, 1, 1, 0.0)],
        1: [_row(20, 20, 8, 8, 0.6), _row(20, 20, 8, 8, 0.55), _row(50, 10, 8, 8, 0.2)],
    }
    calls = []

    def predict(x):
        calls.append(tuple(x.shape))
        return torch.tensor([rows[len(calls) - 1]], dtype=torch.float32)

    frames = iter([("a", np.zeros((48, 64), np.uint8)), ("b", np.full((48, 64), 9, np.uint8))])
    curve = [0.1, 0.8, 0.95]
    found = false_positives_per_frame(
        predict, frames, (64, 64), 1, [0.5, 0.25], keep=1, curve=curve
    )
    assert found.frames == 2 and found.rates == [1.0, 1.5]
    assert found.curve_rates == [2.0, 0.5, 0.0]
    assert found.still_rates == [0.0, 0.0]  # a source of one frame shows nothing still
    assert calls == [(1, 3, 64, 64), (1, 3, 64, 64)]
    # keep=1: the frame of the most confident false positive (0.9, the first frame, the black one,
    # as the network saw it), with its boxes above the lowest cut (0.9 and 0.3, corners)
    ((score, image, boxes),) = found.worst
    assert score == pytest.approx(0.9) and image.shape == (64, 64) and image.max() == 0
    np.testing.assert_allclose(boxes, [[6, 6, 14, 14, 0.9], [46, 46, 54, 54, 0.3]], atol=1e-6)


def test_false_positives_keep_the_most_confident_frames_in_order():
    """Four frames whose best false positives score 0.3, 0.8, none, 0.6: keep=2 holds the
    frames of 0.8 and 0.6, in that order; keep=0 none."""
    best = [0.3, 0.8, None, 0.6]

    def predict(x):
        k = len(seen)
        seen.append(k)
        rows = [_row(30, 30, 8, 8, best[k] or 0.0)]
        return torch.tensor([rows], dtype=torch.float32)

    for keep, expected in ((2, [0.8, 0.6]), (0, [])):
        seen: list[int] = []
        frames = iter([("v", np.full((32, 32), v, np.uint8)) for v in (1, 2, 3, 4)])
        found = false_positives_per_frame(predict, frames, (32, 32), 1, [0.1], keep=keep)
        assert [round(s, 6) for s, _, _ in found.worst] == expected
        assert [int(im.max()) for _, im, _ in found.worst] == [2, 4][: len(expected)]
        # one box at one place in all four frames, above 0.1 in three (0.3, 0.8, 0.6): 3
        # frames of 4 >= half, so each of the three is still
        assert found.still_rates == [3 / 4]


def _box(x, score):
    return [x, 10, x + 10, 20, score]


def test_still_false_positives_hand_worked():
    """One video's four frames: a lamp at x 0-10 scoring 0.9, 0.8, 0.3 and absent, and a
    bird at x 100, 200, 300, 400 (one frame each), 0.95. At 0.5: the lamp above it in frames
    0 and 1, 2 of 4 >= half: 2 still; the birds, each 1 of 4 at its place: none. At 0.25:
    the lamp in 3 of 4: 3 still. A lamp at x 0 and 2 in turn (IoU 8 / 12 = 0.67 >= 0.5) is
    one place: 4 still; at x 0 and 6 in turn (IoU 4 / 16 = 0.25) two places, each in half the
    frames: 4 still; moving 6 px a frame, each box at its place once: 0. Three frames (fewer
    than STILL_MIN_FRAMES): 0."""
    lamp = [_box(0, 0.9), _box(0, 0.8), _box(0, 0.3), None]
    frames = [
        np.array([b for b in (lamp[k], _box(100 * (k + 1), 0.95)) if b is not None])
        for k in range(4)
    ]
    assert still_count(frames, 0.5) == 2 and still_count(frames, 0.25) == 3
    # which ones, frame by frame, of each frame's detections above 0.5 (lamp first, then bird)
    flags = [f.tolist() for f in still_flags(frames, 0.5)]
    assert flags == [[True, False], [True, False], [False], [False]]
    near = [np.array([_box(2 * (k % 2), 0.9)]) for k in range(4)]
    far = [np.array([_box(6 * (k % 2), 0.9)]) for k in range(4)]
    assert still_count(near, 0.5) == 4 and still_count(far, 0.5) == 4
    far3 = [np.array([_box(6 * k, 0.9)]) for k in range(4)]
    assert still_count(far3, 0.5) == 0 and still_count(frames[:3], 0.25) == 0


def test_negative_frames_read_images_and_every_nth_video_frame(tmp_path):
    """A folder with a README (skipped), two images (one corrupt: a warning names it, the
    other is read), and a 7-frame video read every 3rd frame (0, 3, 6): 1 + 3 frames;
    expected_frames says 2 + ceil(7 / 3) = 5 before reading (the corrupt image counts)."""
    (tmp_path / "README.md").write_text("birds")
    cv2.imwrite(str(tmp_path / "a.png"), np.full((40, 60), 7, np.uint8))
    (tmp_path / "b.png").write_bytes(b"not a png")
    sub = tmp_path / "clips"
    sub.mkdir()
    writer = cv2.VideoWriter(str(sub / "c.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for k in range(7):
        writer.write(np.full((24, 32, 3), 30 * k, np.uint8))
    writer.release()
    media = negative_media(tmp_path)
    assert [p.name for p in media] == ["a.png", "b.png", "c.avi"]
    assert expected_frames(media, 3) == 5
    warnings: list[str] = []
    frames = list(negative_frames(media, 3, warnings.append))
    assert [f.shape for _, f in frames] == [(40, 60)] + [(24, 32)] * 3
    assert [int(f.mean()) for _, f in frames[1:]] == pytest.approx([0, 90, 180], abs=6)
    assert [s for s, _ in frames] == [str(tmp_path)] + [str(sub / "c.avi")] * 3
    assert len(warnings) == 1 and "b.png" in warnings[0]


def test_negatives_folder_without_media_says_so(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(NegativesError, match="holds no image"):
        negative_media(tmp_path)
    with pytest.raises(NegativesError, match="not a folder"):
        negative_media(tmp_path / "missing")


def test_eval_recommends_the_checkpoints_threshold_and_counts_negatives(tmp_path):
    """A checkpoint whose training found its best F1 at confidence 0.6: metrics.json's
    "recommended" holds 0.6, its source, and P / R at 0.6 on the split that agree with the
    detections predictions.json keeps above 0.6. The negatives are
    the val images themselves: every detection above a cut on them is counted, so the false
    positives per frame at each confidence equal predictions.json's detections above it per
    image (same NMS, same resize)."""
    from vswarm_train.data import load_split
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 10, 3, FlightConfig(width=160, height=120))
    best = {"confidence": 0.6, "P": 0.5, "R": 0.5, "F1": 0.5}
    weights = tmp_path / "w.pt"
    torch.save({"model": _spread_scores_model(), "best_f1": best}, weights)
    val = load_split(data, "val")
    negatives = tmp_path / "neg"
    negatives.mkdir()
    for image in val.images:
        (negatives / image.name).write_bytes(image.read_bytes())
    # the budget: as many false positives a frame as the val images hold above 0.6, so the
    # lowest confidence within it is 0.6 or below
    scored = run_eval(
        weights,
        data,
        CFG,
        EvalConfig(width=160, height=128, previews=0, project=tmp_path / "first"),
    )
    first = json.loads((scored.run_dir / "predictions.json").read_text())
    budget = sum(p["score"] > 0.6 for p in first) / len(val.images)
    ecfg = EvalConfig(
        width=160,
        height=128,
        project=tmp_path / "ev",
        previews=0,
        negatives=negatives,
        max_false_positives=budget,
    )
    lines: list[str] = []
    r = run_eval(weights, data, CFG, ecfg, log=lines.append)
    m = json.loads((r.run_dir / "metrics.json").read_text())
    rec = m["recommended"]
    assert rec["confidence"] == 0.6 and rec["source"].startswith("best F1")
    neg = m["negatives"]
    assert neg["frames"] == len(val.images) and neg["warnings"] == []
    predictions = json.loads((r.run_dir / "predictions.json").read_text())
    for key, point in neg["false_positives_per_frame"].items():
        above = sum(p["score"] > point["confidence"] for p in predictions)
        assert point["rate"] == pytest.approx(above / len(val.images)), key
    rates = {k: p["rate"] for k, p in neg["false_positives_per_frame"].items()}
    # the picture of the worst: one tile per frame with a false positive, 16 at most
    sheet = cv2.imread(str(r.run_dir / neg["sheet"]))
    assert neg["sheet"] == "negatives.jpg" and sheet.shape[1] == 160 * min(len(val.images), 4)
    assert rates["deploy"] > rates["recommended"] > 0  # 0.5 keeps more than 0.6, and some
    assert (
        rec["false_positives_per_frame"] == neg["false_positives_per_frame"]["recommended"]["rate"]
    )
    # P = TP / kept and R = TP / boxes: both give the same whole number of true positives,
    # kept counted from predictions.json; and a lower cut finds at least the drones 0.5 finds.
    kept = sum(p["score"] > 0.6 for p in predictions)
    boxes = sum(len(lab) for lab in val.labels)
    tp = rec["R"] * boxes
    assert tp == pytest.approx(round(tp)) and rec["P"] * kept == pytest.approx(tp)
    assert rec["R"] >= m["R"] and m["deploy"]["confidence"] == 0.5
    assert lines[2].startswith("recommended confidence 0.60 (best F1")
    assert f"{rates['recommended']:.4f} false positives per frame" in lines[2]
    # the trade-off: at each grid confidence the same count as predictions.json above it, P / R
    # as the split's own operating point; the lowest confidence within the budget is the first
    # whose rate is at most it (the one before it is over), at or below 0.6
    curve = {round(p["confidence"], 2): p for p in neg["curve"]}
    assert sorted(curve) == [round(0.01 * k, 2) for k in range(1, 100)]
    for c in (0.3, 0.5, 0.6, 0.7):
        above = sum(p["score"] > c for p in predictions)
        assert curve[c]["rate"] == pytest.approx(above / len(val.images)), c
    assert (curve[0.6]["P"], curve[0.6]["R"]) == pytest.approx((rec["P"], rec["R"]))
    within = neg["within"]
    assert within["max_false_positives"] == budget and within["rate"] <= budget
    c = round(within["confidence"], 2)
    assert c <= 0.6 and (c == 0.01 or curve[round(c - 0.01, 2)]["rate"] > budget)
    assert (within["P"], within["R"]) == (curve[c]["P"], curve[c]["R"])
    assert (
        lines[3].startswith(f"at most {budget:g} false positives per frame")
        and f"{c:.2f}" in lines[3]
    )
    plot = cv2.imread(str(r.run_dir / neg["curve_plot"]))
    assert neg["curve_plot"] == "negatives_curve.png" and plot is not None
    # the val images are different scenes: nothing stays at one place in half of them
    still = neg["false_positives_per_frame"]["recommended"]["still"]
    assert rec["still_false_positives_per_frame"] == still and 0 <= still <= rates["recommended"]


def test_eval_without_a_recorded_threshold_recommends_the_papers(tmp_path):
    """No best_f1 in the checkpoint: the paper's 0.5, whose P / R are the top-level ones."""
    from vswarm_train.darknet import build_model
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    torch.manual_seed(0)
    torch.save({"model": build_model(CFG).state_dict()}, tmp_path / "w.pt")
    ecfg = EvalConfig(width=160, height=128, project=tmp_path / "ev", previews=0)
    r = run_eval(tmp_path / "w.pt", data, CFG, ecfg)
    m = r.metrics
    rec = m["recommended"]
    assert (rec["confidence"], rec["source"]) == (0.5, "paper")
    assert (rec["P"], rec["R"]) == (m["P"], m["R"])
    assert "negatives" not in m and "false_positives_per_frame" not in rec
    assert list(r.run_dir.glob("negatives*")) == []  # no sheet, no curve


def test_within_line_says_when_no_confidence_keeps_to_the_budget():
    from vswarm_train.negatives import within_line

    none = within_line({"max_false_positives": 0.02, "confidence": None})
    assert (
        none
        == "no confidence up to 0.99 keeps to at most 0.02 false positives per frame with no drone"
    )
    point = {"max_false_positives": 0.02, "confidence": 0.9, "P": 1.0, "R": 0.25, "rate": 0.0125}
    line = within_line(point)
    assert "from confidence 0.90: P 1.000  R 0.250 (0.0125;" in line
    assert "vswarm export --conf 0.90" in line
