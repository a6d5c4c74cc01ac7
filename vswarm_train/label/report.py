"""What a labelled flight reports: every frame's decision (``FlightResult``), the report CSV with
the stage that skipped each frame, the contact sheet, and the summary table's rows."""

from __future__ import annotations

import csv
import io
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from .config import REASONS, Decision
from .labeller import STAGE_OF_SKIP
from .sources import Frame


@dataclass
class FlightResult:
    """What happened to one flight: per-frame decisions and the counts of the end-of-run table."""

    name: str
    decisions: list[tuple[int, float, Decision]] = field(default_factory=list)
    corrupt_frames: int = 0
    frames_read: int = 0
    image_size: tuple[int, int] | None = None  # (width, height) of the frames, px

    @property
    def labelled(self) -> int:
        return sum(d.labelled for _, _, d in self.decisions)

    @property
    def background(self) -> int:
        """Frames written as background images (``vswarm label --background``)."""
        return sum(d.status == "background" for _, _, d in self.decisions)

    @property
    def unselected(self) -> int:
        """Labelled frames that ``select`` left out (no files written)."""
        return sum(d.status == "unselected" for _, _, d in self.decisions)

    def skipped_by_reason(self) -> Counter:
        return Counter(d.reason for _, _, d in self.decisions if d.status == "skipped")


def report_csv(result: FlightResult) -> str:
    """Every decided frame: index, time, status, the skip reason and the stage that gave it
    (``labeller.STAGE_OF_SKIP``), label box and raw box (pixel xyxy)."""
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(
        [
            "index",
            "time_s",
            "status",
            "reason",
            "stage",
            "x1",
            "y1",
            "x2",
            "y2",
            "raw_x1",
            "raw_y1",
            "raw_x2",
            "raw_y2",
        ]
    )
    for index, t, d in result.decisions:
        box = [f"{v:.1f}" for v in d.box.as_list()] if d.box else [""] * 4
        raw = [f"{v:.1f}" for v in d.raw_box.as_list()] if d.raw_box else [""] * 4
        stage = STAGE_OF_SKIP.get(d.reason, "")
        w.writerow([index, f"{t:.4f}", d.status, d.reason, stage, *box, *raw])
    return out.getvalue()


class ContactSheet:
    """A grid of evenly spread thumbnails: accepted boxes in green, skipped frames marked red.

    Keeps at most ``2 * cells`` thumbnails while streaming and thins them to every other one when
    full, so memory stays bounded for any flight length.
    """

    def __init__(self, cells: int = 48, thumb_width: int = 240):
        self.cells = cells
        self.thumb_width = thumb_width
        self.stride = 1
        self.seen = 0
        self.thumbs: list[np.ndarray] = []

    def offer(self, frame: Frame, decision: Decision) -> None:
        self.seen += 1
        if (self.seen - 1) % self.stride:
            return
        h, w = frame.image.shape
        s = self.thumb_width / w
        thumb = cv2.cvtColor(
            cv2.resize(frame.image, (self.thumb_width, round(h * s))), cv2.COLOR_GRAY2BGR
        )
        if decision.labelled and decision.box is not None:
            b = decision.box
            p1, p2 = (round(b.x1 * s), round(b.y1 * s)), (round(b.x2 * s), round(b.y2 * s))
            cv2.rectangle(thumb, p1, p2, (0, 220, 0), 1)
            text, colour = f"{frame.index}", (0, 220, 0)
        else:
            cv2.line(thumb, (0, 0), (thumb.shape[1] - 1, thumb.shape[0] - 1), (0, 0, 255), 1)
            text, colour = f"{frame.index} {decision.reason}", (0, 0, 255)
        cv2.putText(thumb, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
        self.thumbs.append(thumb)
        if len(self.thumbs) >= 2 * self.cells:
            self.thumbs = self.thumbs[::2]
            self.stride *= 2

    def render(self, columns: int = 8) -> np.ndarray:
        thumbs = self.thumbs
        if len(thumbs) > self.cells:
            step = len(thumbs) / self.cells
            thumbs = [thumbs[int(i * step)] for i in range(self.cells)]
        if not thumbs:
            return np.zeros((32, 32, 3), np.uint8)
        th, tw = thumbs[0].shape[:2]
        rows = (len(thumbs) + columns - 1) // columns
        sheet = np.full((rows * (th + 4), min(columns, len(thumbs)) * (tw + 4), 3), 40, np.uint8)
        for k, t in enumerate(thumbs):
            r, c = divmod(k, columns)
            sheet[r * (th + 4) : r * (th + 4) + th, c * (tw + 4) : c * (tw + 4) + tw] = t
        return sheet


def summary_rows(results: Sequence[FlightResult]) -> list[dict]:
    """One row per flight for the end-of-run table: read, labelled, skipped per reason, corrupt."""
    rows = []
    for r in results:
        skipped = r.skipped_by_reason()
        row = {"flight": r.name, "read": r.frames_read, "labelled": r.labelled}
        row["background"] = r.background
        row["unselected"] = r.unselected
        row.update({reason: skipped.get(reason, 0) for reason in REASONS})
        row["corrupt"] = r.corrupt_frames
        rows.append(row)
    return rows
