"""Motion that persists in place (trees in the wind, compression shimmer), found and cleared.

A *clutter map* on a grid of CLUTTER_CELL px cells counts, over a window centred on each frame,
how often each cell turns busy (flicker) and for what share of the window it is busy; foreground
in clutter cells leaves the frame before blobs are formed, so swaying foliage cannot win
"largest blob" while a drone, which moves on, passes through. Because the window is centred, a
frame's clutter is known half a window after it arrived. A box cut where clutter was cleared
may grow back over the cleared pixels a drone could have left (``reclaim``).
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from ..boxes import BoxXYXY
from .blobs import touches, widen_to_contrast
from .config import LabelConfig

CLUTTER_CELL = 16  # px, side of a clutter-map cell
CLUTTER_BIN_SECONDS = 0.1  # time bins in which a cell's turning busy (onset) is counted


def cell_grid(h: int, w: int) -> tuple[int, int]:
    """(rows, columns) of the clutter grid of an h x w frame; the last row/column takes the
    remainder."""
    return max(1, h // CLUTTER_CELL), max(1, w // CLUTTER_CELL)


def cell_index(pixels: np.ndarray, n: int) -> np.ndarray:
    """Clutter-grid index of pixel coordinates along one axis of ``n`` cells."""
    return np.minimum(pixels // CLUTTER_CELL, n - 1)


def clutter_cells(onsets: np.ndarray, share: np.ndarray, cfg: LabelConfig) -> np.ndarray:
    """Clutter-grid cells (uint8 0/1) that hold motion persisting in place.

    ``onsets``: per cell, how often it turned busy in the window (flicker); ``share``: the share
    of the window it was busy. A cell is clutter at ``clutter_onsets`` onsets or above
    ``clutter_share``; a neighbour of a clutter cell that flickers at ``clutter_spill`` of the
    onset limit is too (hysteresis: foliage spills into the cells around it at a lower rate,
    while a drone passing by turns a cell busy once or twice). Spilling goes by flicker alone,
    not by busy share: a drone hovering beside foliage keeps its cells busy without flickering.
    """
    clutter = (onsets >= cfg.clutter_onsets) | (share > cfg.clutter_share)
    f = cfg.clutter_spill
    spill = onsets >= f * cfg.clutter_onsets
    near = cv2.dilate(clutter.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return (clutter | (near & spill)).astype(np.uint8)


def in_cells(shape: tuple[int, int], origin: tuple[int, int], cells: np.ndarray) -> np.ndarray:
    """Bool crop of ``shape`` (top-left pixel at ``origin`` in the frame): True inside the
    clutter-grid ``cells`` that are non-zero."""
    (x, y), (ny, nx), (ch, cw) = origin, cells.shape, shape
    return cells[np.ix_(cell_index(np.arange(ch) + y, ny), cell_index(np.arange(cw) + x, nx))] > 0


def clear_cells(crop: np.ndarray, origin: tuple[int, int], cells: np.ndarray) -> np.ndarray:
    """A copy of ``crop`` (top-left pixel at ``origin`` in the frame) zeroed in the clutter-grid
    ``cells`` that are non-zero."""
    out = crop.copy()
    out[in_cells(crop.shape, origin, cells)] = 0
    return out


def reclaim(
    box: BoxXYXY,
    origin: tuple[int, int],
    cleared: np.ndarray,
    pixel_share: np.ndarray,
    keep_below: float,
    block_above: float,
    reach: int,
) -> BoxXYXY | None:
    """``box`` grown over the cleared clutter pixels it was cut at, or None if it stays cut.

    A box touching cleared clutter may have lost part of the drone to it. Of the ``cleared``
    pixels (bool crop, top-left at ``origin``), those busy for at most ``keep_below`` of the
    window (``pixel_share``, per pixel) are the drone passing through, not foliage flickering
    in place: the box grows over those connected to it, at most ``reach`` px out. If it then
    still touches a pixel busier than ``block_above``, the cut may hide more drone: None.
    Pixels in between (a slow drone's own, busy longer than a passing one's, or the edge of
    foliage) neither grow the box nor stop it.
    """
    rare = cleared & (pixel_share <= keep_below)
    grown = widen_to_contrast(box, origin, rare, reach)
    return None if touches(grown, origin, cleared & (pixel_share > block_above)) else grown


def clear_clutter(
    mask: np.ndarray,
    origin: tuple[int, int],
    contrast: tuple[tuple[int, int], np.ndarray] | None,
    busy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, tuple[tuple[int, int], np.ndarray] | None]:
    """(mask, cleared, contrast) with the clutter ``busy`` cells cleared: from the foreground,
    the shadow pixels that widen a box and the faint pixels it grows over alike. ``cleared`` is
    the bool crop of the mask's pixels that were removed."""
    kept = clear_cells(mask, origin, busy)
    cleared = (mask > 0) & (kept == 0)
    if contrast is not None:
        contrast_origin, faint = contrast
        contrast = (contrast_origin, clear_cells(faint, contrast_origin, busy))
    return kept, cleared, contrast


class ClutterWindow:
    """Per-cell and per-pixel busy counts over the frames of a window centred on a frame.

    ``add`` takes each frame as it arrives; ``cells(index)``, called once the window has
    filled ``lookahead`` frames beyond ``index``, gives that frame's clutter cells and drops the
    frames that have left its window; ``pixel_share`` then gives the share of that window each
    pixel was busy.
    """

    def __init__(self, cfg: LabelConfig, fps: float, lookahead: int):
        self.cfg = cfg
        self.lookahead = lookahead
        self.frames_per_bin = max(1, round(CLUTTER_BIN_SECONDS * fps))
        # per frame: (index, per cell [turned busy, is busy], flat indices of its busy pixels)
        self.frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self.sums: np.ndarray | None = None
        self.pixel_busy: np.ndarray | None = None  # per pixel, frames of the window it was busy
        self.previous_active: np.ndarray | None = None  # busy cells of the last complete bin
        self.bin_active: np.ndarray | None = None  # busy cells of the bin being filled
        self.added = 0

    def add(self, index: int, frame_px: int, active: np.ndarray, busy_px: np.ndarray) -> None:
        """Frame ``index`` (of ``frame_px`` pixels) with its ``active`` cells (bool grid) and
        the flat indices of its busy pixels (each once)."""
        self.added += 1
        if self.pixel_busy is None:
            self.pixel_busy = np.zeros(frame_px, np.uint32)
        self.pixel_busy[busy_px] += 1
        # Onsets are counted between bins of CLUTTER_BIN_SECONDS, whatever the frame rate, so
        # a drone's mask flickering from frame to frame at 30 fps does not count as foliage.
        self.bin_active = active if self.bin_active is None else self.bin_active | active
        onsets = np.zeros_like(active)
        if self.added % self.frames_per_bin == 0:
            if self.previous_active is not None:
                onsets = self.bin_active & ~self.previous_active
            self.previous_active, self.bin_active = self.bin_active, None
        counts = np.stack([onsets, active]).astype(np.float32)
        self.frames.append((index, counts, busy_px))
        self.sums = counts.copy() if self.sums is None else self.sums + counts

    def cells(self, index: int) -> np.ndarray:
        """Clutter cells (``clutter_cells``) of the window around frame ``index``.

        Near the end of a flight the window keeps its full length and ends at the last frame;
        near the start it is cut short, and its counts are scaled to a full window.
        """
        full = 2 * self.lookahead + 1
        while (
            self.frames and self.frames[0][0] < index - self.lookahead and len(self.frames) > full
        ):
            _, counts, busy_px = self.frames.popleft()
            self.sums -= counts
            self.pixel_busy[busy_px] -= 1
        n = len(self.frames)
        onsets = self.sums[0] * (full / n)
        return clutter_cells(onsets, self.sums[1] / n, self.cfg)

    def pixel_share(self, origin: tuple[int, int], shape: tuple[int, int], width: int):
        """Per pixel of the crop of ``shape`` at ``origin`` (in a frame ``width`` px wide), the
        share of the current window it was busy."""
        (x, y), (ch, cw) = origin, shape
        rows = self.pixel_busy.reshape(-1, width)[y : y + ch, x : x + cw]
        return rows / len(self.frames)
