"""`vswarm dataset compare`: how well one set of labels matches another.

Both sides are read into ``{frame stem: [boxes]}`` in *normalised xyxy* (corners divided by the
image size), so YOLO folders, LabelMe folders and ``truth.json`` files compare directly: IoU does
not change when both axes are scaled.

A frame that PRED has no file for was not labelled (the labeller skipped it); an empty file
claims no drone. Recall counts REF boxes matched by a PRED box at IoU >= ``iou``; precision
counts PRED boxes that match a REF box; both over the frames REF holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..boxes import BoxXYXY
from ..formats import FormatError, read_json, read_labelme, read_yolo

Labels = dict[str, list[BoxXYXY]]  # frame stem -> normalised xyxy boxes


def load_labels(path: Path, in_view_only: bool = False) -> Labels:
    """Labels from a YOLO folder (``vswarm detect``'s, with scores, too), a LabelMe folder
    (``*.json``) or a synthetic ``truth.json``.

    Folders are searched recursively; ``frame_000012.txt`` and ``frame_000012.json`` share the
    key ``frame_000012``. With ``in_view_only``, truth frames where the drone is cut by the
    image border are left out.
    """
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    if path.is_file():
        if path.suffix == ".json" and "frames" in (doc := read_json(path)):
            return _truth_labels(path, doc, in_view_only)
        raise FormatError(f"{path}: expected a label folder or a truth.json")
    txts = sorted(p for p in path.rglob("*.txt") if p.name != "classes.txt")
    jsons = sorted(path.rglob("*.json"))
    if txts:
        return {p.stem: [_yolo_norm(lab) for lab in read_yolo(p, with_score=True)] for p in txts}
    if jsons:
        out: Labels = {}
        for p in jsons:
            boxes, w, h = read_labelme(p)
            out[p.stem] = [BoxXYXY(b.x1 / w, b.y1 / h, b.x2 / w, b.y2 / h) for b in boxes]
        return out
    raise FormatError(f"{path}: holds no YOLO .txt or LabelMe .json files")


def _yolo_norm(lab) -> BoxXYXY:
    return BoxXYXY.from_yolo(lab.cx, lab.cy, lab.w, lab.h, 1, 1)


def _truth_labels(path: Path, doc: dict, in_view_only: bool) -> Labels:
    try:
        w, h = float(doc["width"]), float(doc["height"])
        out: Labels = {}
        for fr in doc["frames"]:
            box = fr.get("box_xyxy")
            if in_view_only and box and not fr.get("in_view", True):
                continue
            b = [BoxXYXY(box[0] / w, box[1] / h, box[2] / w, box[3] / h)] if box else []
            out[f"frame_{int(fr['index']):06d}"] = b
        return out
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(f"{path}: not a truth.json ({e!r})") from e


@dataclass
class Comparison:
    """Counts and scores of PRED against REF; ``worst`` lists (frame, IoU) of the worst labels."""

    ref_frames: int = 0
    ref_boxes: int = 0
    pred_boxes: int = 0
    matched: int = 0  # PRED-REF pairs at IoU >= threshold
    unlabelled_frames: int = 0  # REF frames PRED has no file for
    ious: list[float] = field(default_factory=list)  # per PRED box: best IoU with a REF box
    worst: list[tuple[str, float]] = field(default_factory=list)

    @property
    def recall(self) -> float:
        return self.matched / self.ref_boxes if self.ref_boxes else float("nan")

    @property
    def precision(self) -> float:
        return self.matched / self.pred_boxes if self.pred_boxes else float("nan")

    @property
    def mean_iou(self) -> float:
        return sum(self.ious) / len(self.ious) if self.ious else float("nan")

    def as_dict(self) -> dict:
        return {
            "ref_frames": self.ref_frames,
            "ref_boxes": self.ref_boxes,
            "pred_boxes": self.pred_boxes,
            "matched": self.matched,
            "unlabelled_frames": self.unlabelled_frames,
            "recall": self.recall,
            "precision": self.precision,
            "mean_iou": self.mean_iou,
        }


def compare_labels(pred: Labels, ref: Labels, iou: float = 0.5, worst: int = 10) -> Comparison:
    """Greedy one-to-one matching by IoU per frame, over the frames ``ref`` holds."""
    c = Comparison()
    per_box: list[tuple[float, str]] = []
    for stem, ref_boxes in ref.items():
        c.ref_frames += 1
        c.ref_boxes += len(ref_boxes)
        if stem not in pred:
            c.unlabelled_frames += 1
            continue
        pred_boxes = pred[stem]
        c.pred_boxes += len(pred_boxes)
        pairs = sorted(
            ((p.iou(r), i, j) for i, p in enumerate(pred_boxes) for j, r in enumerate(ref_boxes)),
            reverse=True,
        )
        used_p, used_r = set(), set()
        for value, i, j in pairs:
            if value < iou or i in used_p or j in used_r:
                continue
            used_p.add(i)
            used_r.add(j)
            c.matched += 1
        for p in pred_boxes:
            best = max((p.iou(r) for r in ref_boxes), default=0.0)
            c.ious.append(best)
            per_box.append((best, stem))
    c.worst = [(stem, value) for value, stem in sorted(per_box)[:worst]]
    return c
