"""`vswarm review apply DATASET [--refit]`: the reviewed frames back into the dataset.

A queued frame is reviewed once the page answered it (``flags.vswarm`` of its LabelMe document:
accept, fix, reject) or its document changed since ``vswarm review`` wrote it (a save in
LabelMe: its rectangles are the answer; none is a reject). Accepted and fixed frames take the
reviewed boxes into their YOLO, LabelMe and COCO labels and become ``reviewed`` in the report;
rejected frames leave the dataset (image and labels removed, ``rejected`` in the report).

``refit`` fits the size map again from the reviewed frames (raw box of the report against the
reviewed box): one map per flight with at least ``MIN_FLIGHT_PAIRS`` of them, the map of every
flight's pairs together otherwise; each fit is checked leaving one pair out at a time (the mean
IoU with the reviewed box of the map fitted without it, against that of the label before). The
flight is then relabelled: the labeller applies the size map last, to the raw box it decided on
(``label.labeller.finalise``), so the report's raw boxes relabel it exactly as a new run of the
labeller over its source would; the reviewed frames keep their reviewed boxes. Running it
twice changes nothing the second time: every file is written only where its bytes differ.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..boxes import BoxXYXY
from ..files import atomic_write_bytes
from ..formats import format_yolo_line, labelme_document, read_json, read_labelme, write_json
from ..label.config import LabelConfig, labelled_fps
from ..label.size_map import SizeMap, fit_size_map
from .queue import (
    QueueItem,
    ReviewError,
    file_sha256,
    image_size,
    item_paths,
    read_queue,
    report_box,
)

MIN_FLIGHT_PAIRS = 4  # reviewed boxes a flight needs for a map of its own (and one to leave out)
ANSWERS = ("accept", "fix", "reject")


@dataclass(frozen=True)
class Answer:
    """What the review said of one frame: ``accept``, ``fix`` (``boxes`` the reviewed ones) or
    ``reject``; ``how``: the page, or an edit of the document (LabelMe)."""

    item: QueueItem
    answer: str
    boxes: tuple[BoxXYXY, ...]
    how: str


def read_answer(root: Path, item: QueueItem) -> Answer | None:
    """The answer of a queued frame, or None while it is not reviewed."""
    json_path, _ = item_paths(root, item)
    if not json_path.exists():
        return None
    doc = read_json(json_path)
    boxes, _, _ = read_labelme(json_path)
    flag = (doc.get("flags") or {}).get("vswarm") if isinstance(doc, dict) else None
    if isinstance(flag, dict) and flag.get("answer") in ANSWERS:
        answer = flag["answer"]
        return Answer(item, answer, () if answer == "reject" else tuple(boxes), "page")
    if file_sha256(json_path) == item.json_sha256:
        return None
    return Answer(item, "fix" if boxes else "reject", tuple(boxes), "edited")


@dataclass
class FlightChange:
    """What ``apply_review`` did to one flight."""

    flight: str
    reviewed: int = 0
    rejected: int = 0
    labels_changed: int = 0  # label files whose boxes changed (reviewed and relabelled)
    size_map: SizeMap | None = None  # the map the flight was relabelled with (refit)
    map_from: str = ""  # "flight" or "dataset"
    loo_iou_before: float | None = None  # mean IoU with the reviewed boxes: the labels before
    loo_iou_after: float | None = None  # ... and each refitted without its own pair
    pairs: int = 0


@dataclass
class ApplyResult:
    flights: list[FlightChange] = field(default_factory=list)
    pending: int = 0  # queued frames not reviewed yet


def _read_rows(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _write_if_changed(path: Path, data: bytes) -> bool:
    if path.exists() and path.read_bytes() == data:
        return False
    atomic_write_bytes(path, data)
    return True


def _set_box(row: dict, box: BoxXYXY | None) -> None:
    for k, v in zip(("x1", "y1", "x2", "y2"), box.as_list() if box else [None] * 4, strict=True):
        row[k] = f"{v:.1f}" if v is not None else ""


def leave_one_out_iou(raw: Sequence[BoxXYXY], reviewed: Sequence[BoxXYXY]) -> float | None:
    """Mean IoU of each reviewed box with its raw box mapped by the size map fitted on the
    other pairs; None with fewer than 3 pairs (two are needed to fit)."""
    if len(raw) < 3:
        return None
    ious = []
    for i in range(len(raw)):
        rest = [k for k in range(len(raw)) if k != i]
        m = fit_size_map([raw[k] for k in rest], [reviewed[k] for k in rest])
        ious.append(m.apply(raw[i]).iou(reviewed[i]))
    return float(np.mean(ious))


def apply_review(
    root: Path, refit: bool = False, log: Callable[[str], None] = lambda _: None
) -> ApplyResult:
    """Write the reviewed boxes into the dataset at ``root`` (and with ``refit`` relabel each
    flight from a size map fitted on them); returns what changed per flight."""
    root = Path(root)
    items = read_queue(root)
    answers: dict[str, dict[str, Answer]] = {}
    result = ApplyResult()
    for item in items:
        a = read_answer(root, item)
        if a is None:
            result.pending += 1
        else:
            answers.setdefault(item.flight, {})[item.frame] = a
    if not answers:
        raise ReviewError(f"{root}: no queued frame is reviewed yet (nothing to apply)")
    flights = sorted({item.flight for item in items})
    pairs = {f: _pairs(root, f, answers.get(f, {})) for f in flights}
    everyone = [p for f in flights for p in pairs[f]]
    for flight in flights:
        change = FlightChange(flight)
        size_map = None
        if refit:
            own = pairs[flight]
            chosen = own if len(own) >= MIN_FLIGHT_PAIRS else everyone
            if len(chosen) >= 2:
                change.map_from = "flight" if chosen is own else "dataset"
                size_map = fit_size_map([r for r, _, _ in chosen], [b for _, b, _ in chosen])
                change.pairs = len(own)
                if own:
                    change.loo_iou_before = float(np.mean([lab.iou(b) for _, b, lab in own]))
                    change.loo_iou_after = _loo_for(own, chosen)
        change.size_map = size_map
        _apply_flight(root, flight, answers.get(flight, {}), size_map, change)
        result.flights.append(change)
        log(_summary(change))
    return result


def _loo_for(own: list, chosen: list) -> float | None:
    """Leave-one-out IoU over the flight's own pairs: each left out of the fit (of the flight's
    pairs, or of the dataset's when the flight has too few)."""
    if chosen is own:
        return leave_one_out_iou([r for r, _, _ in own], [b for _, b, _ in own])
    ious = []
    for r, b, _ in own:
        rest = [(rr, bb) for rr, bb, _ in chosen if rr is not r]
        if len(rest) < 2:
            return None
        m = fit_size_map([x for x, _ in rest], [y for _, y in rest])
        ious.append(m.apply(r).iou(b))
    return float(np.mean(ious)) if ious else None


def _pairs(root: Path, flight: str, answers: dict[str, Answer]) -> list:
    """(raw box, reviewed box, label box before) of the flight's accepted and fixed frames with
    one reviewed box and a raw box in the report."""
    _, rows = _read_rows(root / "report" / f"{flight}.csv")
    out = []
    for row in rows:
        a = answers.get(f"frame_{int(row['index']):06d}")
        raw = report_box(row, "raw_")
        if a is None or a.answer == "reject" or len(a.boxes) != 1 or raw is None:
            continue
        out.append((raw, a.boxes[0], report_box(row) or raw))
    return out


def _apply_flight(
    root: Path,
    flight: str,
    answers: dict[str, Answer],
    size_map: SizeMap | None,
    change: FlightChange,
) -> None:
    """Rewrite one flight's labels, report and COCO file for its answers (and ``size_map``)."""
    report = root / "report" / f"{flight}.csv"
    columns, rows = _read_rows(report)
    width, height = image_size(root, flight)
    new_boxes: dict[str, list[BoxXYXY] | None] = {}  # COCO file name -> boxes; None: removed
    for row in rows:
        stem = f"frame_{int(row['index']):06d}"
        a, raw = answers.get(stem), report_box(row, "raw_")
        if a is not None and a.answer == "reject":
            change.rejected += 1
            row["status"], row["reason"] = "rejected", "review"
            for path in (
                root / "images" / flight / f"{stem}.png",
                root / "labels" / flight / f"{stem}.txt",
                root / "labelme" / flight / f"{stem}.json",
            ):
                path.unlink(missing_ok=True)
            new_boxes[f"images/{flight}/{stem}.png"] = None
            continue
        if a is not None:
            boxes = list(a.boxes)
            row["status"], row["reason"] = "reviewed", ""
            change.reviewed += 1
        elif row["status"] == "labelled" and size_map is not None and raw is not None:
            boxes = [size_map.apply(raw).clip(width, height)]
        else:
            continue  # untouched: its files stay as they are
        _set_box(row, boxes[0] if boxes else None)
        if _write_labels(root, flight, stem, boxes, width, height):
            change.labels_changed += 1
        new_boxes[f"images/{flight}/{stem}.png"] = boxes
    out = io.StringIO()
    w = csv.DictWriter(out, columns)
    w.writeheader()
    w.writerows(rows)
    _write_if_changed(report, out.getvalue().encode())
    coco_path = root / "annotations" / f"{flight}.json"
    coco = read_json(coco_path)
    if edit_coco(coco, new_boxes):
        write_json(coco_path, coco)
    if size_map is not None:
        settings = root / "report" / f"{flight}.yaml"
        cfg = LabelConfig.load(settings) if settings.exists() else LabelConfig()
        fps = labelled_fps(settings) if settings.exists() else None
        cfg.save(settings, size_map, fps=fps)  # the same bytes when the map is the last one


def edit_coco(doc: dict, new_boxes: dict[str, list[BoxXYXY] | None]) -> bool:
    """Edit a COCO document in place: each named image's annotations replaced by its boxes
    (None: the image and its annotations removed), the others left as they are (ids too);
    whether anything changed."""
    ids = {img["file_name"]: img["id"] for img in doc["images"]}
    changed = False
    next_id = max((a["id"] for a in doc["annotations"]), default=0) + 1
    for name, boxes in new_boxes.items():
        image_id = ids.get(name)
        if image_id is None:
            continue
        if boxes is None:
            doc["images"] = [img for img in doc["images"] if img["id"] != image_id]
            doc["annotations"] = [a for a in doc["annotations"] if a["image_id"] != image_id]
            changed = True
            continue
        current = [a for a in doc["annotations"] if a["image_id"] == image_id]
        want = [[round(v, 3) for v in b.to_coco()] for b in boxes]
        if [[round(v, 3) for v in a["bbox"]] for a in current] == want:
            continue
        doc["annotations"] = [a for a in doc["annotations"] if a["image_id"] != image_id]
        for b in boxes:
            doc["annotations"].append(
                {
                    "id": next_id,
                    "image_id": image_id,
                    "category_id": 0,
                    "bbox": b.to_coco(),
                    "area": b.area,
                    "iscrowd": 0,
                }
            )
            next_id += 1
        changed = True
    return changed


def _write_labels(
    root: Path, flight: str, stem: str, boxes: list[BoxXYXY], width: int, height: int
) -> bool:
    """The frame's YOLO and LabelMe files for ``boxes``; whether the YOLO file changed."""
    yolo = "".join(format_yolo_line(0, b, width, height) + "\n" for b in boxes)
    changed = _write_if_changed(root / "labels" / flight / f"{stem}.txt", yolo.encode())
    doc = labelme_document(f"../../images/{flight}/{stem}.png", width, height, boxes)
    labelme = (json.dumps(doc, indent=2) + "\n").encode()
    _write_if_changed(root / "labelme" / flight / f"{stem}.json", labelme)
    return changed


def _summary(c: FlightChange) -> str:
    text = (
        f"{c.flight}: {c.reviewed} reviewed, {c.rejected} rejected, {c.labels_changed} labels "
        "changed"
    )
    if c.size_map is not None:
        before = "-" if c.loo_iou_before is None else f"{c.loo_iou_before:.3f}"
        after = "-" if c.loo_iou_after is None else f"{c.loo_iou_after:.3f}"
        text += (
            f"; refitted ({c.map_from} map, {c.pairs} reviewed boxes): IoU with the reviewed "
            f"boxes {before} (the labels before) -> {after} (the refit, each left out)"
        )
    return text
