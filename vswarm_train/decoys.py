"""Decoys mined from a detector (``vswarm dataset decoys``): what a trained detector takes for a
drone on a dataset's background images, written as their decoys files (``data.decoy_path``).

A background image (an empty label file: ``vswarm label --background``, footage of the sky with
no drone) holds no drone, so every detection on it is something that is not one: the bird, the
airplane or the street lamp that the flight stack would take for a neighbour. Training pastes
those boxes into its samples with no label (``AugmentConfig.decoys``), as it would hand boxes
of them; the detector's own detections need no hand. Only background images are mined: on an
image with drones a detection may be a drone.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .boxes import BoxXYXY
from .data import decoy_path, images_under, label_path, read_gray
from .detect import detect_frames
from .errors import OutputExistsError
from .formats import FormatError, read_yolo, write_yolo
from .runtime import make_predictor
from .sizes import fit_long_side
from .thresholds import DEPLOY_IOU

# What counts as taken for a drone: under the flight stack's 0.5, so that what the detector
# half takes for one is taught too (README section 2 measured decoys mined at it)
MINE_CONF = 0.25
MINE_BATCH = 8


@dataclass
class MineSummary:
    images: int = 0  # background images read
    boxes: int = 0  # decoy boxes written
    skipped: int = 0  # unreadable images, skipped with a warning
    written: set[Path] = field(default_factory=set, repr=False)  # the decoys files written

    @property
    def with_decoys(self) -> int:
        """The background images given a decoys file."""
        return len(self.written)

    def line(self) -> str:
        return (
            f"decoys: {self.boxes} boxes that the detector takes for a drone in "
            f"{self.with_decoys} of {self.images} background images"
            + (f" ({self.skipped} unreadable, skipped)" if self.skipped else "")
        )


def background_images(folders: Sequence[Path]) -> list[Path]:
    """The images under ``folders`` (recursively, sorted) whose label file exists and is
    empty: the dataset's background images."""
    found = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise FormatError(f"{folder}: not a folder of a dataset's images")
        for image in images_under(folder):
            labels = label_path(image)
            if labels.is_file() and not read_yolo(labels):
                found.append(image)
    return found


def mine_folders(
    folders: Sequence[Path],
    weights: Path,
    cfg: Path,
    long_side: int,
    conf: float = MINE_CONF,
    overwrite: bool = False,
    device: str = "cpu",
    warn: Callable[[str], None] = print,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> MineSummary:
    """``vswarm dataset decoys``: ``mine_decoys`` with ``weights`` on the background images
    under ``folders``; raises FormatError where they hold none."""
    images = background_images(folders)
    if not images:
        raise FormatError(
            f"{folders[0]}: no background image (an image whose label file is empty) to mine"
        )
    with tempfile.TemporaryDirectory() as tmp:
        predict = make_predictor(
            weights, cfg, width=long_side, height=long_side, tmp=Path(tmp), device=device
        )
        return mine_decoys(images, predict, long_side, conf, overwrite, warn, on_progress)


def mine_decoys(
    images: Sequence[Path],
    predict,
    long_side: int,
    conf: float = MINE_CONF,
    overwrite: bool = False,
    warn: Callable[[str], None] = print,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> MineSummary:
    """Run ``predict`` (``runtime.make_predictor``) on each of ``images`` at an input of
    ``long_side`` (the aspect kept) and write its detections at ``conf`` or more as the
    image's decoys file (atomically); an image with none gets no file. An existing decoys file
    raises OutputExistsError before anything is written, unless ``overwrite``: then each is
    replaced, and removed once the run is through where its image gets none (a run stopped
    half-way leaves the old ones of the images it did not reach).
    ``on_progress("decoys", done, total)`` after each batch."""
    existing = [decoy_path(p) for p in images if decoy_path(p).exists()]
    if existing and not overwrite:
        raise OutputExistsError(
            f"{existing[0]}: {len(existing)} decoys files exist; --overwrite replaces them"
        )
    summary = MineSummary()
    frames: list[tuple[Path, np.ndarray]] = []
    for image in images:
        try:
            frames.append((image, read_gray(image)))
        except FormatError as e:
            warn(f"{e}: skipped")
            summary.skipped += 1
        if len(frames) == MINE_BATCH:
            _write(frames, predict, long_side, conf, summary)
            frames = []
            if on_progress:
                on_progress("decoys", summary.images + summary.skipped, len(images))
    _write(frames, predict, long_side, conf, summary)
    for path in existing:
        if path not in summary.written:
            path.unlink()
    if on_progress:
        on_progress("decoys", len(images), len(images))
    return summary


def _write(frames, predict, long_side: int, conf: float, summary: MineSummary) -> None:
    # one forward pass per frame size, since a batch has one input size
    by_shape: dict[tuple[int, int], list[tuple[Path, np.ndarray]]] = {}
    for image, frame in frames:
        by_shape.setdefault(frame.shape, []).append((image, frame))
    for (h, w), group in by_shape.items():
        width, height = fit_long_side(long_side, w, h)
        dets = detect_frames(predict, [f for _, f in group], width, height, conf, DEPLOY_IOU)
        for (image, _), d in zip(group, dets, strict=True):
            summary.images += 1
            if len(d):
                write_yolo(decoy_path(image), [BoxXYXY(*b[:4]) for b in d.tolist()], w, h)
                summary.written.add(decoy_path(image))
                summary.boxes += len(d)
