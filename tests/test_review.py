"""`vswarm review`: the queue's signals and picks by hand, the queue on a labelled flight, the
answers back into the dataset (twice changes nothing), the refit, and the server's guards
(token, loopback, paths, two answers at once)."""

from __future__ import annotations

import csv
import json
import math
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch
from pycocotools.coco import COCO
from typer.testing import CliRunner

from tests.conftest import video_of
from vswarm_train import cli
from vswarm_train.boxes import BoxXYXY
from vswarm_train.darknet import build_model
from vswarm_train.formats import read_json, read_labelme, read_yolo
from vswarm_train.label.autolabel import label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.size_map import SizeMap
from vswarm_train.review.apply import apply_review, read_answer
from vswarm_train.review.queue import (
    ReportRow,
    ReviewConfig,
    ReviewError,
    build_queue,
    calibration_picks,
    detector_opinion,
    detector_signal,
    frame_signals,
    item_paths,
    read_queue,
    read_report,
    suspect_score,
)
from vswarm_train.review.server import ReviewState, make_server, page_url

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def _row(index: int, cx: float, side: float = 10.0, status: str = "labelled", raw=None):
    box = BoxXYXY(cx - side / 2, 50 - side / 2, cx + side / 2, 50 + side / 2)
    return ReportRow(index, status, "", box if status == "labelled" else None, raw or box)


def test_signals_hand_worked():
    """Eleven 10 x 10 px boxes on a line at x = 100, 101, ... 110, but frame 5 at 130: its
    track (the median centre of the 10 frames around it, 5 each side: x 100-104 and 106-110)
    is at (104 + 106) / 2 = 105: jump = |130 - 105| / (10 sqrt 2) = 1.77 diagonals, in units
    of 0.5: 3.54, capped at 3. Frame 6 with skipped frames on both sides is isolated; a box 2 px
    from the 640 px edge (under a quarter of its 10 px side) is at the border."""
    rows = [_row(i, 100 + i) for i in range(11)]
    rows[5] = _row(5, 130)
    signals = frame_signals(rows, 640, 480)
    assert signals[5]["jump"] == pytest.approx(25 / (10 * math.sqrt(2)), abs=1e-6)
    assert signals[5]["size"] == 0 and signals[5]["raw_ratio"] == 0
    assert suspect_score(signals[5]) == pytest.approx(3.0)
    assert signals[0]["jump"] < 0.5 and suspect_score(signals[0]) < 1
    gaps = [_row(5, 100, status="skipped"), _row(6, 101), _row(7, 102, status="skipped")]
    assert frame_signals(gaps, 640, 480)[6]["isolated"] == 1.0
    every_third = [_row(3, 100, status="skipped"), _row(6, 101), _row(9, 102, status="skipped")]
    assert frame_signals(every_third, 640, 480)[6]["isolated"] == 1.0  # neighbours 3 apart
    edge = frame_signals([_row(0, 633)], 640, 480)[0]  # x2 = 638: 2 px < 2.5 px from the edge
    assert edge["border"] == 1.0 and frame_signals([_row(0, 630)], 640, 480)[0]["border"] == 0


def test_detector_signal_hand_worked():
    """Label (0, 0, 10, 10), signal 0.5 - IoU with the detector's most confident box, one
    unit 1/6: a top box at IoU 1 agrees (0); none is 0.5 (3 units); a top box (5, 0, 15, 10)
    at IoU 50 / 150 = 1/3 is 1/6 (one unit); a top box elsewhere (0.9) beside a weaker exact
    one (0.3) is 0.5: the detector's own opinion is elsewhere."""
    label = BoxXYXY(0, 0, 10, 10)
    assert detector_signal(label, np.array([[0, 0, 10, 10, 0.9]])) == 0
    assert detector_signal(label, np.zeros((0, 5))) == 0.5
    assert suspect_score({"detector": detector_signal(label, np.zeros((0, 5)))}) == 3
    half = detector_signal(label, np.array([[5, 0, 15, 10, 0.3]]))
    assert half == pytest.approx(1 / 6) and suspect_score({"detector": half}) == pytest.approx(1)
    both = np.array([[0, 0, 10, 10, 0.3], [100, 100, 110, 110, 0.9]])
    assert detector_signal(label, both) == 0.5
    assert detector_signal(label, both[::-1]) == 0.5  # in either order


def test_calibration_picks_hand_worked():
    """Raw areas 10, 20, ..., 60 px^2 at frames 0-5, k 2: strata {0, 1, 2} and {3, 4, 5} by
    size; the flight's middle is 2.5: frame 2 first (the nearest in its stratum), then of 3-5
    the farthest from 2: 5. A suspect frame (score >= 1) is never picked."""
    rows = []
    for i in range(6):
        side = math.sqrt(10 * (i + 1))
        rows.append(_row(i, 100 + i, side))
    scores = dict.fromkeys(range(6), 0.0)
    assert calibration_picks(rows, scores, 2) == [2, 5]
    # frame 5 suspect: strata {0, 1} and {2, 3, 4}, middle 2: frame 1, then 4
    assert calibration_picks(rows, {**scores, 5: 1.5}, 2) == [1, 4]
    assert sorted(calibration_picks(rows, scores, 10)) == list(range(6))  # one stratum each


@pytest.fixture()
def dataset(synthetic_flight, tmp_path):
    out = tmp_path / "ds"
    label_dataset([video_of(synthetic_flight)], out, LabelConfig(), names=["f0"])
    return out


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_queue_on_a_labelled_flight(dataset):
    """5 calibration frames and the suspects (score >= 1, worst first) of the flight, each a
    LabelMe document holding the autolabel beside a copy of the dataset's image; a second
    `build_queue` refuses without overwrite."""
    items = build_queue(dataset, ReviewConfig())
    calibrate = [i for i in items if i.purpose == "calibrate"]
    suspects = [i for i in items if i.purpose == "suspect"]
    assert len(calibrate) == 5 and [i.rank for i in calibrate] == [1, 2, 3, 4, 5]
    assert all(i.score < 1 for i in calibrate) and all(i.score >= 1 for i in suspects)
    assert [i.score for i in suspects] == sorted((i.score for i in suspects), reverse=True)
    for item in items:
        json_path, png = item_paths(dataset, item)
        assert png.read_bytes() == (dataset / "images/f0" / f"{item.frame}.png").read_bytes()
        boxes, _, _ = read_labelme(json_path)
        assert boxes == read_labelme(dataset / "labelme/f0" / f"{item.frame}.json")[0]
        assert read_json(json_path)["imagePath"] == png.name
        assert read_answer(dataset, item) is None
    rows = list(csv.DictReader((dataset / "review" / "queue.csv").open()))
    assert len(rows) == len(items) and {"jump", "detector", "json_sha256"} <= set(rows[0])
    again = read_queue(dataset)
    key = [(i.flight, i.frame, i.purpose, i.rank, i.json_sha256) for i in items]
    assert [(i.flight, i.frame, i.purpose, i.rank, i.json_sha256) for i in again] == key
    assert [i.score for i in again] == pytest.approx([i.score for i in items], abs=1e-4)
    with pytest.raises(ReviewError, match="a queue exists"):
        build_queue(dataset, ReviewConfig())


def test_weights_give_a_second_opinion(dataset, tmp_path):
    """A detector that finds each label exactly (score 0.9) but on one frame, where it finds
    nothing: that frame alone gets the detector signal (3 units, a suspect), and every queued frame
    carries its detection for the page. `detector_opinion` runs a real .pt (random weights:
    any boxes, (k, 5) each) over image files."""
    report = {r.index: r for r in read_report(dataset / "report" / "f0.csv")}
    labelled = sorted(i for i, r in report.items() if r.status == "labelled")
    blind = labelled[len(labelled) // 2]

    def detections(images: list[Path]) -> list[np.ndarray]:
        out = []
        for path in images:
            i = int(path.stem.split("_")[1])
            box = report[i].box
            out.append(np.zeros((0, 5)) if i == blind else np.array([[*box.as_list(), 0.9]]))
        return out

    items = build_queue(dataset, ReviewConfig(), detections)
    flagged = [i for i in items if i.signals["detector"] > 0]
    assert [i.frame for i in flagged] == [f"frame_{blind:06d}"] and flagged[0].score >= 1
    assert flagged[0].purpose == "suspect" and flagged[0].detection == ()
    other = next(i for i in items if i.purpose == "calibrate")
    box = report[int(other.frame.split("_")[1])].box
    assert read_queue(dataset)[items.index(other)].detection == pytest.approx(
        (*box.as_list(), 0.9), abs=0.01
    )
    torch.manual_seed(0)
    weights = tmp_path / "w.pt"
    torch.save({"model": build_model(CFG).state_dict()}, weights)
    images = sorted((dataset / "images" / "f0").glob("*.png"))[:2]
    found = detector_opinion(weights, CFG, 0.001)(images)
    assert len(found) == 2 and all(d.ndim == 2 and d.shape[1] == 5 for d in found)


def test_a_flight_with_no_labelled_frame_is_passed_over(dataset, synthetic_flight):
    """A flight of the dataset with no labelled frame left (here every one rejected in an
    earlier review, so its COCO file holds no image) has nothing to review: the queue holds
    the other flight's frames and says so of this one."""
    label_dataset([video_of(synthetic_flight)], dataset, LabelConfig(max_frames=40), names=["e"])
    report = dataset / "report" / "e.csv"
    report.write_text(report.read_text().replace(",labelled,", ",rejected,"))
    coco = read_json(dataset / "annotations" / "e.json")
    coco["images"], coco["annotations"] = [], []
    (dataset / "annotations" / "e.json").write_text(json.dumps(coco))
    lines: list[str] = []
    items = build_queue(dataset, ReviewConfig(), log=lines.append)
    assert {i.flight for i in items} == {"f0"}
    assert "e: no labelled frame, nothing to review" in lines


def _edit(json_path: Path, boxes: list[BoxXYXY]) -> None:
    """What a save in LabelMe does: the rectangles replaced."""
    doc = read_json(json_path)
    doc["shapes"] = [
        {"label": "drone", "points": [[b.x1, b.y1], [b.x2, b.y2]], "shape_type": "rectangle"}
        for b in boxes
    ]
    json_path.write_text(json.dumps(doc))


def test_apply_writes_the_answers_and_twice_changes_nothing(dataset):
    """A document edited as LabelMe would (a fixed box), one rejected on the page (its flag),
    one edited to no box (a reject): the fixed frame's YOLO, LabelMe and COCO labels hold the
    new box and the report says `reviewed`; the rejected frames' files are gone and COCO lost
    them; frames not reviewed are untouched; a second apply changes no byte."""
    items = build_queue(dataset, ReviewConfig())
    fixed, rejected, emptied = items[0], items[1], items[2]
    before = _tree(dataset)
    new = BoxXYXY(100, 100, 140, 130)
    _edit(item_paths(dataset, fixed)[0], [new])
    doc = read_json(item_paths(dataset, rejected)[0])
    doc["flags"] = {"vswarm": {"answer": "reject", "reason": "no drone"}}
    item_paths(dataset, rejected)[0].write_text(json.dumps(doc))
    _edit(item_paths(dataset, emptied)[0], [])
    result = apply_review(dataset)
    (change,) = result.flights
    assert (change.reviewed, change.rejected, change.labels_changed) == (1, 2, 1)
    assert result.pending == len(items) - 3
    (label,) = read_yolo(dataset / "labels/f0" / f"{fixed.frame}.txt")
    assert label.cx == pytest.approx(120 / 720, abs=1e-6) and label.w == pytest.approx(
        40 / 720, abs=1e-6
    )
    assert read_labelme(dataset / "labelme/f0" / f"{fixed.frame}.json")[0] == [new]
    for gone in (rejected, emptied):
        for sub in (f"images/f0/{gone.frame}.png", f"labels/f0/{gone.frame}.txt"):
            assert not (dataset / sub).exists()
    coco = COCO(str(dataset / "annotations" / "f0.json"))
    names = {img["file_name"]: img["id"] for img in coco.loadImgs(coco.getImgIds())}
    assert f"images/f0/{rejected.frame}.png" not in names
    (ann,) = coco.loadAnns(coco.getAnnIds(imgIds=names[f"images/f0/{fixed.frame}.png"]))
    assert ann["bbox"] == pytest.approx([100, 100, 40, 30])
    status = {r["index"]: r["status"] for r in csv.DictReader((dataset / "report/f0.csv").open())}
    assert status[str(int(fixed.frame[6:]))] == "reviewed"
    assert status[str(int(rejected.frame[6:]))] == "rejected"
    after = _tree(dataset)
    untouched = items[3]
    key = f"labels/f0/{untouched.frame}.txt"
    assert after[key] == before[key]
    apply_review(dataset)
    assert _tree(dataset) == after


def test_refit_fits_the_reviewed_boxes_and_relabels_the_rest(dataset):
    """Every calibration frame corrected to its autolabel grown by 6 px a side (a hand that
    boxes looser): the flight's own map (5 pairs) widens every other labelled frame by the same
    6 px each side, the report's settings record the map, the leave-one-out IoU rises from
    the labels' to 1, and a second apply --refit changes nothing."""
    items = build_queue(dataset, ReviewConfig())
    for item in items:
        if item.purpose == "calibrate":
            json_path = item_paths(dataset, item)[0]
            (b,) = read_labelme(json_path)[0]
            _edit(json_path, [BoxXYXY(b.x1 - 6, b.y1 - 6, b.x2 + 6, b.y2 + 6)])
    rows = {r["index"]: r for r in csv.DictReader((dataset / "report/f0.csv").open())}
    result = apply_review(dataset, refit=True)
    (change,) = result.flights
    assert change.map_from == "flight" and change.pairs == 5
    assert change.loo_iou_before < 0.9 and change.loo_iou_after == pytest.approx(1, abs=0.02)
    m = SizeMap.load(dataset / "report" / "f0.yaml")
    assert m.w_scale == pytest.approx(1, abs=0.05) and m.w_offset == pytest.approx(12, abs=1)
    queued = {int(i.frame[6:]) for i in items if i.purpose == "calibrate"}
    other = next(
        int(k) for k, r in rows.items() if r["status"] == "labelled" and int(k) not in queued
    )
    raw = BoxXYXY(*(float(rows[str(other)][f"raw_{k}"]) for k in ("x1", "y1", "x2", "y2")))
    (label,) = read_yolo(dataset / "labels/f0" / f"frame_{other:06d}.txt")
    assert label.w * 720 == pytest.approx(min(raw.width + 12, 720), abs=1)
    after = _tree(dataset)
    apply_review(dataset, refit=True)
    assert _tree(dataset) == after


def test_cli_review_queues_without_serving_and_applies(dataset):
    runner = CliRunner()
    result = runner.invoke(cli.app, ["review", str(dataset), "--no-serve"])
    assert result.exit_code == 0, result.output
    assert (dataset / "review" / "queue.csv").exists() and "f0:" in result.output
    result = runner.invoke(cli.app, ["review", str(dataset), "--no-serve"])
    assert result.exit_code == 0 and "0 reviewed" in result.output  # kept, not rebuilt
    result = runner.invoke(cli.app, ["review", "apply", str(dataset)])
    assert result.exit_code == 1 and "no queued frame is reviewed yet" in result.output
    result = runner.invoke(cli.app, ["review", str(dataset / "nothing"), "--no-serve"])
    assert result.exit_code == 1 and "no data.yaml" in result.output


# ---------------------------------------------------------------------------------------------
# The server


@pytest.fixture()
def served(dataset):
    build_queue(dataset, ReviewConfig())
    state = ReviewState(dataset)
    server = make_server(state)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield state, server, page_url(server, state)
    server.shutdown()
    server.server_close()


def _get(url: str, token: str | None = None) -> tuple[int, bytes]:
    request = urllib.request.Request(url, headers={"X-Token": token} if token else {})
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _post(base: str, token: str, k: int, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(
        f"{base}/api/answer/{k}",
        data=json.dumps(body).encode(),
        headers={"X-Token": token, "Content-Type": "application/json"},
        method="POST",
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_server_needs_the_token_and_binds_loopback(served):
    state, server, url = served
    base = url.split("/?")[0]
    assert server.server_address[0] == "127.0.0.1"
    assert _get(url)[0] == 200 and b"review.js" in _get(url)[1]
    assert _get(f"{base}/")[0] == 403
    assert _get(f"{base}/?token=wrong")[0] == 403
    assert _get(f"{base}/api/queue", "wrong")[0] == 403
    status, body = _get(f"{base}/api/queue", state.token)
    assert status == 200 and len(json.loads(body)) == len(state.items)
    assert _post(base, "wrong", 0, {"answer": "accept"})[0] == 403


def test_server_serves_no_path_outside_the_queue(served, tmp_path):
    """Paths are never read from the request: /../, encoded and absolute paths are not found;
    a queued image replaced by a symlink to a file outside the dataset is refused."""
    state, _, url = served
    base = url.split("/?")[0]
    for path in (
        "/../data.yaml",
        "/api/image/../../data.yaml",
        "/api/image/..%2f..%2fdata.yaml",
        "/api/image//etc/passwd",
        "/etc/passwd",
        "/api/image/-1",
        f"/api/image/{len(state.items)}",
        "/review.html",
    ):
        assert _get(base + path, state.token)[0] == 404, path
    assert _get(f"{base}/api/image/0", state.token)[0] == 200
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"not yours")
    png = item_paths(state.root, state.items[0])[1]
    png.unlink()
    png.symlink_to(secret)
    assert _get(f"{base}/api/image/0", state.token)[0] == 403


def test_answers_at_once_never_interleave(served):
    """Twenty answers from ten threads at once, two per frame: every document stays valid
    JSON holding one of its answers, and log.jsonl has the twenty lines whole."""
    state, _, url = served
    base = url.split("/?")[0]
    n = min(10, len(state.items))
    results = []

    def answer(k: int, side: float) -> None:
        body = {"answer": "fix", "boxes": [[10, 10, 10 + side, 10 + side]]}
        results.append(_post(base, state.token, k, body)[0])

    threads = [threading.Thread(target=answer, args=(k % n, 20 + k)) for k in range(2 * n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [200] * (2 * n)
    for k in range(n):
        (box,) = read_labelme(item_paths(state.root, state.items[k])[0])[0]
        assert box.width in (20 + k, 20 + k + n)
    lines = (state.root / "review" / "log.jsonl").read_text().splitlines()
    assert len(lines) == 2 * n and all(json.loads(line)["answer"] == "fix" for line in lines)
    status, body = _post(base, state.token, 0, {"answer": "maybe"})
    assert status == 400 and "answer must be one of" in body["error"]
