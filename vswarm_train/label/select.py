"""`vswarm label --select N`: at most N labelled frames of each flight, spread over it, with
near-duplicates left out.

A tripod flight of a minute at 30 fps holds 1,800 labelled frames, most of them the drone a few
pixels from where it was the frame before: training on all of them costs time and teaches little
more than a spread of them does. The labelled frames, in order, are cut into N strata of equal
count (spread over the flight's labelled time, not its skipped stretches); from each stratum the
frame nearest its middle is kept unless its box is a near-duplicate of one kept before (the
drone within ``duplicate_shift`` of its size, in position and in size), else the next nearest.
A stratum with only near-duplicates keeps nothing: a flight that hovers in one place gives fewer
than N frames. Frames left out are reported ``unselected`` with their box (the labeller's
decision, for ``calibrate`` and review), and get no image or label file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import numpy as np

from ..boxes import BoxXYXY
from .config import Decision, LabelConfig
from .report import FlightResult
from .sources import Frame, FrameSource, SourceError


def near_duplicates(box: BoxXYXY, kept: np.ndarray, shift: float) -> bool:
    """Whether ``box`` is a near-duplicate of any row of ``kept`` (K x 4 pixel xyxy): centres
    closer than ``shift`` of the pair's mean width (x) and height (y), and width and height
    differing by less than as much.

    E.g. shift 0.25, a 40 x 20 px box at centre (100, 50) and one of 44 x 20 at (108, 52):
    mean size 42 x 20, |dx| 8 < 10.5, |dy| 2 < 5, |dw| 4 < 10.5, |dh| 0 < 5: a duplicate.
    """
    if not len(kept):
        return False
    x1, y1, x2, y2 = box.as_list()
    w, h = x2 - x1, y2 - y1
    kw, kh = kept[:, 2] - kept[:, 0], kept[:, 3] - kept[:, 1]
    mean_w, mean_h = (w + kw) / 2, (h + kh) / 2
    dx = np.abs((x1 + x2) / 2 - (kept[:, 0] + kept[:, 2]) / 2)
    dy = np.abs((y1 + y2) / 2 - (kept[:, 1] + kept[:, 3]) / 2)
    same = (
        (dx < shift * mean_w)
        & (dy < shift * mean_h)
        & (np.abs(w - kw) < shift * mean_w)
        & (np.abs(h - kh) < shift * mean_h)
    )
    return bool(same.any())


def select_spread(labelled: Sequence[tuple[int, BoxXYXY]], n: int, shift: float) -> list[int]:
    """The frame indices kept of ``labelled`` ((frame index, label box), in frame order): at
    most ``n``, one per stratum of equal count, the one nearest the stratum's middle that is
    not a near-duplicate (``near_duplicates``) of one kept before; in frame order.

    E.g. labelled frames 0-9, n 2: strata 0-4 and 5-9, middles 2 and 7: frames 2 and 7, unless
    7's box repeats 2's; then 6 (distance 1, the earlier of 6 and 8), 8, 5, 9."""
    if n <= 0:
        raise ValueError(f"select must be positive, got {n}")
    kept: list[int] = []
    kept_boxes = np.zeros((0, 4))
    count = len(labelled)
    for s in range(min(n, count)):
        lo, hi = s * count // min(n, count), (s + 1) * count // min(n, count)
        middle = (lo + hi - 1) / 2
        for i in sorted(range(lo, hi), key=lambda j: (abs(j - middle), j)):
            index, box = labelled[i]
            if not near_duplicates(box, kept_boxes, shift):
                kept.append(index)
                kept_boxes = np.vstack([kept_boxes, np.asarray(box.as_list())])
                break
    return sorted(kept)


def selected_frames(
    source: FrameSource,
    decided: Iterator[tuple[Frame, Decision]],
    cfg: LabelConfig,
    result: FlightResult,
) -> Iterator[tuple[Frame, Decision]]:
    """The ``cfg.select`` frames that ``select_spread`` keeps of ``decided`` (the
    labeller's decisions over the whole flight, which it needs first), with the skipped
    frames' decisions; the labelled frames left out become ``unselected`` in ``result``. The
    images are not held meanwhile: the kept frames are read from the source a second time
    (its corrupt frames were warned about and counted the first)."""
    verdicts = [(frame.index, decision) for frame, decision in decided]
    labelled = [(i, d.box) for i, d in verdicts if d.labelled]
    kept = set(select_spread(labelled, cfg.select, cfg.duplicate_shift))
    for k, (index, t, d) in enumerate(result.decisions):
        if d.labelled and index not in kept:
            result.decisions[k] = (index, t, dataclasses.replace(d, status="unselected"))
    wanted = {i: d for i, d in verdicts if not d.labelled or i in kept}  # skipped: the sheet
    missing, last = set(kept), max(wanted, default=-1)
    corrupt, warn = source.corrupt_frames, source.on_warning
    source.on_warning = lambda _: None
    try:
        for frame in source.frames():
            if frame.index > last:
                break
            if frame.index in wanted:
                missing.discard(frame.index)
                yield frame, wanted[frame.index]
    finally:
        source.corrupt_frames, source.on_warning = corrupt, warn
    if missing:
        raise SourceError(
            f"{source.path}: frame {min(missing)} decoded once but not a second time (--select)"
        )
