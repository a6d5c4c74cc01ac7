"""The review queue: per flight, the labelled frames whose label is most suspect, and the K frames
whose correction teaches the size map most, each written as a LabelMe document to correct.

Everything comes from what the labeller already wrote (``report/<flight>.csv``: every frame's
decision, its label box and the raw box before the size map), and with ``--weights`` from a
detector as a second opinion. The signals of a labelled frame, each 0 when nothing is odd and 1
where a person would look twice (``SCALES``):

- ``jump``: its centre's distance from the median centre of the labelled frames around it
  (``WINDOW`` on each side), in box diagonals: a label that left the drone's track;
- ``size``: |log| of its area over the median area around it: a box that grew or shrank alone;
- ``raw_ratio``: |log| of its label-to-raw area ratio over the flight's median ratio: where
  the size map (or the widening over faint rotor pixels) moved this box more than the others,
  as a map's offset does to a small raw blob, whose label is the least sure;
- ``border``: the box within ``BORDER_SIDES`` of its own size of the image edge: cut off;
- ``isolated``: a labelled frame whose decided neighbours (the report's rows before and after
  it, ``every`` frames apart) were both skipped: the labeller doubted the
  frames around it, where it is at its margins (``jump``, ``size_change``, ``ambiguous``);
- ``detector`` (``--weights``): how far the detector's most confident box is from the label,
  ``0.5 - IoU`` (0 from IoU 0.5 on): three units (the cap) where it finds nothing or puts the
  drone elsewhere, one at IoU 1/3. Its most confident box and not its best match: on the 81
  Halmstad clips the label's IoU with any of the detector's boxes hardly told bad labels
  (the detector, trained on autolabels, repeats their sizes), its top box elsewhere did (26 %
  of those labels bad, 2.8x the share): the queue's top 10 % held 3.23x the bad share with
  it, 2.24x with "no box at IoU >= 0.5 plus one where a confident box is elsewhere"
  (bench/review_quality.py --weights, each fold's detector one that never saw its clips).

The suspect score is their sum, each capped at 3 so no one signal swamps the others. The
calibration frames are chosen among those the track does not doubt (the score without
``raw_ratio`` below 1: a box the map moves most is one its correction teaches most about):
``per_flight`` strata
of equal count in raw-size order, from each the frame farthest in time from those already
chosen: spread over box sizes (which a linear map needs) and over the flight (whose early
frames are not like its late ones).
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..boxes import BoxXYXY
from ..errors import VswarmError
from ..files import atomic_write_text
from ..formats import FormatError, read_data_yaml, read_json, write_json
from ..settings import check_settings, setting

SIGNALS = ("jump", "size", "raw_ratio", "border", "isolated", "detector")
# What one unit of each signal is: the value at which a person would look twice.
SCALES = {
    "jump": 0.5,  # half a box diagonal off the track around it
    "size": math.log(1.5),  # area 1.5x (or 1 / 1.5) that of the frames around it
    # label / raw area twice the flight's usual: at 1.3x it flagged 43 % of the 81 Halmstad
    # clips' labels, bad ones hardly more often than good (1.14x), and ruled the score
    "raw_ratio": math.log(2.0),
    "border": 1.0,
    "isolated": 1.0,
    "detector": 0.5 / 3,  # IoU 1/3 with the detector's most confident box: 3 units at none
}
CAP = 3.0  # no signal counts for more than three units
WINDOW = 5  # labelled frames on each side that make the track around a frame
BORDER_SIDES = 0.25  # the box closer to the edge than this share of its side
# det_*: the detector's most confident box (--weights), drawn on the page beside the label
DETECTION_COLUMNS = ("det_x1", "det_y1", "det_x2", "det_y2", "det_score")
QUEUE_COLUMNS = (
    "flight",
    "frame",
    "purpose",
    "rank",
    "score",
    *SIGNALS,
    "json_sha256",
    *DETECTION_COLUMNS,
)


class ReviewError(VswarmError, ValueError):
    """A dataset that cannot be reviewed as asked."""


@dataclass(frozen=True)
class ReviewConfig:
    """What ``vswarm review`` queues."""

    per_flight: int = setting(5, "calibration frames per flight: those whose fix teaches most")
    suspects: int = setting(20, "most suspect frames queued per flight (score >= 1)")
    weights: Path | None = setting(None, "a detector (.pt) as a second opinion on each label")
    conf: float = setting(0.1, "--weights: the detector's confidence floor")
    overwrite: bool = setting(False, "rebuild an existing queue (its answers are kept in log)")

    def __post_init__(self) -> None:
        check_settings(
            "review settings",
            self,
            at_least_one=("per_flight",),
            non_negative=("suspects",),
            probability=("conf",),
        )


@dataclass(frozen=True)
class ReportRow:
    """One frame of ``report/<flight>.csv``."""

    index: int
    status: str
    reason: str
    box: BoxXYXY | None
    raw: BoxXYXY | None

    @property
    def stem(self) -> str:
        return f"frame_{self.index:06d}"


@dataclass
class QueueItem:
    """One queued frame, a row of ``review/queue.csv``."""

    flight: str
    frame: str  # the dataset image's stem, frame_<index:06d>
    purpose: str  # "calibrate" or "suspect"
    rank: int  # 1 = worst (suspect) or first to correct (calibrate), per flight
    score: float
    signals: dict[str, float] = field(default_factory=dict)
    json_sha256: str = ""  # of the LabelMe document as written: changed = reviewed
    detection: tuple[float, ...] = ()  # the detector's best [x1, y1, x2, y2, score], or none

    def row(self) -> dict[str, str]:
        out = {
            "flight": self.flight,
            "frame": self.frame,
            "purpose": self.purpose,
            "rank": str(self.rank),
            "score": f"{self.score:.4f}",
            "json_sha256": self.json_sha256,
        }
        out.update({k: f"{self.signals.get(k, 0.0):.4f}" for k in SIGNALS})
        values = [f"{v:.2f}" for v in self.detection] or [""] * len(DETECTION_COLUMNS)
        out.update(zip(DETECTION_COLUMNS, values, strict=True))
        return out


def review_folder(root: Path) -> Path:
    return Path(root) / "review"


def item_paths(root: Path, item: QueueItem) -> tuple[Path, Path]:
    """(the LabelMe JSON, the image copy) of a queued frame."""
    folder = review_folder(root) / item.flight
    return folder / f"{item.frame}.json", folder / f"{item.frame}.png"


def report_box(row: dict, prefix: str = "") -> BoxXYXY | None:
    """The box of a report CSV row (``x1``..``y2``, or ``raw_x1``.. with ``prefix`` raw_)."""
    values = [row.get(f"{prefix}{k}", "") for k in ("x1", "y1", "x2", "y2")]
    return BoxXYXY(*map(float, values)) if all(values) else None


def read_report(path: Path) -> list[ReportRow]:
    """The rows of a flight's ``report/<flight>.csv``."""
    try:
        with Path(path).open(newline="") as f:
            return [
                ReportRow(
                    int(r["index"]), r["status"], r["reason"], report_box(r), report_box(r, "raw_")
                )
                for r in csv.DictReader(f)
            ]
    except (KeyError, ValueError, TypeError) as e:
        raise FormatError(f"{path}: not a vswarm label report ({e!r})") from e


def dataset_flights(root: Path) -> list[str]:
    """The flights of a dataset's ``data.yaml`` that have a labeller report."""
    data = Path(root) / "data.yaml"
    if not data.exists():
        raise ReviewError(f"{root}: no data.yaml (not a dataset `vswarm label` wrote)")
    doc = read_data_yaml(data)
    entries = [e for split in ("train", "val") for e in doc.get(split) or []]
    names = [Path(e).name for e in entries if str(e).startswith("images/")]
    return [n for n in names if (Path(root) / "report" / f"{n}.csv").exists()]


def image_size(root: Path, flight: str) -> tuple[int, int]:
    """(width, height) of a flight's frames, from its COCO file."""
    doc = read_json(Path(root) / "annotations" / f"{flight}.json")
    if not doc.get("images"):
        raise ReviewError(f"{root}: flight {flight} has no labelled image")
    first = doc["images"][0]
    return int(first["width"]), int(first["height"])


def frame_signals(
    rows: Sequence[ReportRow], width: int, height: int
) -> dict[int, dict[str, float]]:
    """The labeller's signals (all but ``detector``) of each labelled frame, by frame index."""
    labelled = [r for r in rows if r.status == "labelled" and r.box is not None]
    if not labelled:
        return {}
    # the decided frames before and after each (with `every` n, n frames apart)
    neighbours = {
        r.index: (
            rows[k - 1].status if k else None,
            rows[k + 1].status if k + 1 < len(rows) else None,
        )
        for k, r in enumerate(rows)
    }
    centres = np.array([r.box.center for r in labelled])
    areas = np.array([max(r.box.area, 1e-9) for r in labelled])
    ratios = np.log([r.box.area / max(r.raw.area, 1e-9) if r.raw else 1.0 for r in labelled])
    usual_ratio = float(np.median(ratios))
    out = {}
    for k, r in enumerate(labelled):
        near = [j for j in range(max(0, k - WINDOW), min(len(labelled), k + WINDOW + 1)) if j != k]
        b = r.box
        diagonal = math.hypot(b.width, b.height)
        if near:
            centre = np.median(centres[near], axis=0)
            jump = float(np.hypot(*(centres[k] - centre))) / max(diagonal, 1e-9)
            size = abs(math.log(areas[k] / float(np.median(areas[near]))))
        else:
            jump = size = 0.0
        edge = min(b.x1, b.y1, width - b.x2, height - b.y2)
        border = 1.0 if edge < BORDER_SIDES * min(b.width, b.height) else 0.0
        before, after = neighbours.get(r.index, (None, None))
        isolated = 1.0 if before == "skipped" and after == "skipped" else 0.0
        out[r.index] = {
            "jump": jump,
            "size": size,
            "raw_ratio": abs(float(ratios[k]) - usual_ratio),
            "border": border,
            "isolated": isolated,
            "detector": 0.0,
        }
    return out


def top_detection(detections: np.ndarray) -> tuple[float, ...]:
    """The most confident of ``detections`` ((k, 5) [x1, y1, x2, y2, score]; the first of
    equals), () with none."""
    if not len(detections):
        return ()
    return tuple(float(v) for v in detections[int(np.argmax(detections[:, 4]))])


def detector_signal(label: BoxXYXY, detections: np.ndarray) -> float:
    """``0.5 - IoU`` of ``label`` with ``top_detection(detections)``, 0 at IoU >= 0.5, 0.5
    with no detection."""
    top = top_detection(detections)
    return max(0.0, 0.5 - label.iou(BoxXYXY(*top[:4]))) if top else 0.5


def suspect_score(signals: dict[str, float], without: tuple[str, ...] = ()) -> float:
    """Sum over the signals (but those ``without``) of each in its unit (``SCALES``), capped
    at ``CAP``."""
    return float(
        sum(min(signals.get(k, 0.0) / SCALES[k], CAP) for k in SIGNALS if k not in without)
    )


def calibration_picks(rows: Sequence[ReportRow], scores: dict[int, float], k: int) -> list[int]:
    """The frame indices to correct first (``k`` at most): among the labelled frames whose
    ``scores`` are below 1, ``k`` strata of equal count in raw-area order; from each stratum
    the frame farthest in time from those chosen (the first: the stratum's frame nearest the
    flight's middle), ties to the earlier frame.

    E.g. raw areas 10, 20, ..., 60 at frames 0-5, k 2: strata {0, 1, 2} and {3, 4, 5}; the
    flight's middle is frame 2.5: frame 2 first, then of 3-5 the one farthest from 2: 5."""
    candidates = [
        r for r in rows if r.status == "labelled" and r.raw is not None and scores[r.index] < 1
    ]
    if not candidates:
        return []
    by_size = sorted(candidates, key=lambda r: (r.raw.area, r.index))
    strata = min(k, len(by_size))
    middle = (candidates[0].index + candidates[-1].index) / 2
    chosen: list[int] = []
    for s in range(strata):
        stratum = by_size[s * len(by_size) // strata : (s + 1) * len(by_size) // strata]
        if chosen:
            pick = max(stratum, key=lambda r: (min(abs(r.index - c) for c in chosen), -r.index))
        else:
            pick = min(stratum, key=lambda r: (abs(r.index - middle), r.index))
        chosen.append(pick.index)
    return chosen


def flight_queue(
    flight: str, rows: Sequence[ReportRow], signals: dict[int, dict[str, float]], cfg
) -> list[QueueItem]:
    """The calibration picks, then the most suspect others (score >= 1, worst first)."""
    scores = {i: suspect_score(s) for i, s in signals.items()}
    doubted = {i: suspect_score(s, without=("raw_ratio",)) for i, s in signals.items()}
    picks = calibration_picks(rows, doubted, cfg.per_flight)
    items = [
        QueueItem(flight, f"frame_{i:06d}", "calibrate", n, scores[i], signals[i])
        for n, i in enumerate(picks, start=1)
    ]
    odd = [i for i in scores if scores[i] >= 1 and i not in picks]
    suspects = sorted(odd, key=lambda i: (-scores[i], i))[: cfg.suspects]
    items += [
        QueueItem(flight, f"frame_{i:06d}", "suspect", n, scores[i], signals[i])
        for n, i in enumerate(suspects, start=1)
    ]
    return items


Detections = Callable[[list[Path]], list[np.ndarray]]


def detector_opinion(weights: Path, model_cfg: Path, conf: float, batch: int = 4) -> Detections:
    """Image paths -> their (k, 5) detections by ``weights`` (any format ``vswarm detect``
    reads), at the flight stack's input size and NMS."""
    import tempfile

    import cv2

    from ..detect import DetectConfig, detect_frames, detector

    dcfg = DetectConfig(conf=conf, batch=batch)

    def detect(images: list[Path]) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        with tempfile.TemporaryDirectory(prefix="vswarm-review-") as tmp:
            predict = detector(weights, model_cfg, dcfg, Path(tmp))
            for k in range(0, len(images), batch):
                frames = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in images[k : k + batch]]
                for path, frame in zip(images[k : k + batch], frames, strict=True):
                    if frame is None:
                        raise FormatError(f"{path}: cannot decode the image")
                out += detect_frames(predict, frames, dcfg.width, dcfg.height, conf, dcfg.iou)
        return out

    return detect


def build_queue(
    root: Path,
    cfg: ReviewConfig,
    detections: Detections | None = None,
    log: Callable[[str], None] = lambda _: None,
) -> list[QueueItem]:
    """Queue the frames of every flight of the dataset at ``root`` and write
    ``review/queue.csv`` and, per queued frame, ``review/<flight>/<frame>.json`` (LabelMe, the
    autolabel as the rectangle to correct) beside a copy of the image. ``detections`` maps image
    paths to their (k, 5) detections (``--weights``). An existing queue is kept (its answers
    too) unless ``cfg.overwrite``."""
    root = Path(root)
    folder = review_folder(root)
    if (folder / "queue.csv").exists() and not cfg.overwrite:
        raise ReviewError(
            f"{folder / 'queue.csv'}: a queue exists (pass `overwrite=True` to rebuild it)"
        )
    items: list[QueueItem] = []
    for flight in dataset_flights(root):
        rows = read_report(root / "report" / f"{flight}.csv")
        if not any(r.status == "labelled" for r in rows):  # e.g. every frame rejected before
            log(f"{flight}: no labelled frame, nothing to review")
            continue
        width, height = image_size(root, flight)
        signals = frame_signals(rows, width, height)
        best: dict[int, tuple[float, ...]] = {}
        if detections is not None and signals:
            stems = sorted(signals)
            images = [root / "images" / flight / f"frame_{i:06d}.png" for i in stems]
            boxes = {r.index: r.box for r in rows}
            for i, dets in zip(stems, detections(images), strict=True):
                signals[i]["detector"] = detector_signal(boxes[i], dets)
                best[i] = top_detection(dets)
        queued = flight_queue(flight, rows, signals, cfg)
        for item in queued:
            item.detection = best.get(int(item.frame.split("_")[1]), ())
        log(f"{flight}: {len(signals)} labelled frames, {len(queued)} queued")
        items += queued
    if not items:
        raise ReviewError(f"{root}: no labelled frame to review")
    for item in items:
        write_item(root, item)
    write_queue(folder / "queue.csv", items)
    return items


def write_item(root: Path, item: QueueItem) -> None:
    """The image copy and the LabelMe document of a queued frame (its autolabel the one
    rectangle); records the document's hash in ``item``."""
    json_path, png = item_paths(root, item)
    png.parent.mkdir(parents=True, exist_ok=True)
    source = root / "images" / item.flight / f"{item.frame}.png"
    shutil.copyfile(source, png)
    labelme = root / "labelme" / item.flight / f"{item.frame}.json"
    doc = read_json(labelme)
    doc["imagePath"] = png.name
    doc["flags"] = {}
    write_json(json_path, doc)
    item.json_sha256 = file_sha256(json_path)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_queue(path: Path, items: Sequence[QueueItem]) -> None:
    out = io.StringIO()
    w = csv.DictWriter(out, QUEUE_COLUMNS)
    w.writeheader()
    for item in items:
        w.writerow(item.row())
    atomic_write_text(path, out.getvalue())


def read_queue(root: Path) -> list[QueueItem]:
    """The queue ``build_queue`` wrote."""
    path = review_folder(root) / "queue.csv"
    if not path.exists():
        raise ReviewError(f"{path}: no review queue (run `vswarm review {root} --no-serve`)")
    with path.open(newline="") as f:
        try:
            return [
                QueueItem(
                    r["flight"],
                    r["frame"],
                    r["purpose"],
                    int(r["rank"]),
                    float(r["score"]),
                    {k: float(r[k]) for k in SIGNALS},
                    r["json_sha256"],
                    tuple(float(r[k]) for k in DETECTION_COLUMNS) if r.get("det_x1") else (),
                )
                for r in csv.DictReader(f)
            ]
        except (KeyError, ValueError) as e:
            raise FormatError(f"{path}: not a review queue ({e!r})") from e
