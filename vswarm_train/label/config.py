"""The labeller's settings, its skip reasons and its per-frame decision.

Each setting's help is written once, on its field (``setting``): `vswarm label run --help` and
`vswarm label settings` print it from here. Defaults follow the paper where it gives one; the
rules behind the others, with the measurements that set them, are in ``docs/labeller.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from ..boxes import BoxXYXY
from ..formats import FormatError, read_yaml, write_yaml
from ..settings import check_settings, load_settings, setting
from .size_map import SizeMap


class Skip(str, Enum):
    """Why a frame got no label; the value is what the report CSV and the summary table say
    (a str, equal to its value; ``enum.StrEnum`` needs Python 3.11)."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    WARMUP = "warmup"
    FLOOD = "foreground_flood"
    NO_BLOB = "no_blob"
    TOO_SMALL = "too_small"
    TOO_LARGE = "too_large"
    AMBIGUOUS = "ambiguous"
    SCATTERED = "scattered"
    UPRIGHT = "upright"
    BORDER = "border"
    CLUTTER = "touches_clutter"
    JUMP = "jump"
    SIZE_CHANGE = "size_change"
    UNCONFIRMED = "unconfirmed"


REASONS = tuple(Skip)  # in the order of the summary table's columns


@dataclass
class LabelConfig:
    """Every parameter of the labeller."""

    history: int = setting(10, "frames in the KNN background model (paper: 10)")
    history_seconds: float | None = setting(
        None, "s; alternative to `history`, converted with the source's frame rate"
    )
    dist2_threshold: float = setting(500.0, "KNN squared-distance threshold (paper: 500)")
    shadow_threshold: float = setting(
        0.9,
        "KNN's shadow ratio tau: on gray frames, darker than the background by at most 1/tau is "
        "shadow; OpenCV's 0.5 makes a small dark drone against the sky shadow, 0.9 keeps a 10 % "
        "dimming",
    )
    dilate_iterations: int = setting(
        20, "3x3 ellipse dilations joining arms and rotors into one blob (paper: 20)"
    )
    min_area: float = setting(0.001, "smallest dilated blob, fraction of the frame (paper: 0.1 %)")
    max_area: float = setting(0.9, "largest dilated blob, fraction of the frame (paper: 90 %)")
    min_foreground_px: int = setting(3, "px; a blob with fewer undilated pixels is noise")
    extent_threshold: float = setting(
        12.0, "gray levels off the slow background that widen a box over faint pixels; 0: off"
    )
    min_box_px: float = setting(3.0, "px; a drone box's longer side at least (2 lets noise in)")
    max_height_ratio: float = setting(
        2.0, "height / width above which a blob is upright (a walker is ~3x; a drone is wider)"
    )
    min_fill: float = setting(
        0.02, "foreground px per box px; specks joined by the dilation are not a drone"
    )
    warmup_frames: int | None = setting(
        None, "frames skipped while the model fills; empty: the history"
    )
    every: int = setting(1, "label every n-th frame (the subtractor still sees every frame)")
    max_frames: int | None = setting(None, "stop after this many source frames")
    select: int | None = setting(
        None,
        "keep at most this many labelled frames per flight, spread over it, near-duplicates "
        "left out (the others are reported `unselected`); empty: every labelled frame",
    )
    duplicate_shift: float = setting(
        0.25,
        "--select: a box within this share of its size of a kept one, in position and size, "
        "is a near-duplicate",
    )
    prime_seconds: float = setting(
        5.0,
        "s of first frames whose per-pixel median starts the slow background (they wait in "
        "memory until then); 0: each pixel starts where KNN first sees background",
    )
    border_margin: int = setting(2, "px; a box this close to the image edge may be cut off")
    ambiguity_ratio: float = setting(
        0.5, "a second blob this share of the largest (area and pixels) makes the frame ambiguous"
    )
    max_jump: float = setting(
        1.5, "largest centre move from the previous frame's blob, in its diagonals (+10 px)"
    )
    max_size_change: float = setting(1.8, "largest width or height ratio to the previous blob")
    size_slack_px: float = setting(
        4.0, "px added to both sides of the size ratios: small masks flicker"
    )
    confirm_track: bool = setting(True, "label only blobs on a track of three frames")
    track_gap_frames: int = setting(
        3, "frames after which the previous blob is too old to compare with"
    )
    max_foreground: float = setting(
        0.05, "foreground share of the frame above which it is a flood (lighting change, bump)"
    )
    clutter_seconds: float = setting(
        10.0, "s; clutter window centred on each frame (decisions come out half a window later)"
    )
    clutter_onsets: float = setting(
        7.0, "a cell turning busy this often per window is clutter (flicker)"
    )
    clutter_share: float = setting(
        0.5, "so is a cell busy for more than this share of the window (>1: off)"
    )
    clutter_spill: float = setting(
        0.5, "a clutter cell's neighbour flickering at this share of the onsets is clutter too"
    )
    clutter_pixel_share: float = setting(
        0.1,
        "a box cut by cleared clutter grows back over cleared pixels busy for at most this share "
        "of the window (a drone passes a pixel, foliage keeps flickering); 0: never",
    )
    clutter_pixel_block: float = setting(
        0.2,
        "... and the frame is skipped where the cut borders a cleared pixel busier than this",
    )

    def __post_init__(self) -> None:
        check_settings(
            "labeller settings",
            self,
            at_least_one=(
                "history",
                "every",
                "min_foreground_px",
                "track_gap_frames",
                "max_size_change",
                "max_frames",
                "select",
            ),
            positive=(
                "dist2_threshold",
                "max_height_ratio",
                "max_jump",
                "clutter_onsets",
                "clutter_share",
                "history_seconds",
                "duplicate_shift",
            ),
            non_negative=(
                "dilate_iterations",
                "min_area",
                "extent_threshold",
                "min_box_px",
                "min_fill",
                "border_margin",
                "size_slack_px",
                "clutter_seconds",
                "warmup_frames",
                "prime_seconds",
            ),
            probability=("clutter_pixel_share", "clutter_pixel_block"),
            unit=(
                "shadow_threshold",
                "max_area",
                "ambiguity_ratio",
                "max_foreground",
                "clutter_spill",
            ),
            problems=[
                *(["min_area must be below max_area"] if self.min_area >= self.max_area else ()),
                *(
                    ["clutter_pixel_block must be at least clutter_pixel_share"]
                    if self.clutter_pixel_block < self.clutter_pixel_share
                    else ()
                ),
            ],
        )

    def save(self, path, size_map: SizeMap | None = None, fps: float | None = None) -> None:
        """Write every setting (and the size map, if one was applied) as YAML, with ``fps``, the
        source's frame rate where it has one (``labelled_fps`` reads it back)."""
        doc: dict[str, Any] = {"label_settings": dataclasses.asdict(self)}
        if size_map is not None:  # as `SizeMap.save` writes it: --size-map reads this file too
            doc["size_map"] = size_map.as_yaml()
        if fps is not None:  # the windows in seconds were converted to frames with it
            doc["fps"] = float(fps)
        write_yaml(path, doc)

    @classmethod
    def load(cls, path: Path | None, overrides: dict[str, str] | None = None) -> LabelConfig:
        """The settings of a ``save``d file (e.g. ``DATASET/report/<flight>.yaml``; None: the
        defaults), then ``overrides`` (``KEY=VALUE`` text)."""
        return load_settings(cls, path, overrides, section="label_settings", what="label settings")

    def resolved_history(self, fps: float | None) -> int:
        if self.history_seconds is not None:
            return max(1, round(self.history_seconds * (fps or 30.0)))
        return self.history

    def resolved_warmup(self, fps: float | None) -> int:
        return self.resolved_history(fps) if self.warmup_frames is None else self.warmup_frames


def labelled_fps(path) -> float | None:
    """The frame rate a ``LabelConfig.save``d file records (an image folder labelled with
    ``--fps``, a video at its own), or None where the source had none."""
    doc = read_yaml(path)
    fps = doc.get("fps") if isinstance(doc, dict) else None
    if fps is None:
        return None
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not fps > 0:
        raise FormatError(f"{path}: fps must be a positive number, got {fps!r}")
    return float(fps)


@dataclass(frozen=True)
class Decision:
    """What the labeller did with one frame."""

    # "labelled", "skipped", "background", or "unselected": labelled, left out by `select`
    status: str
    reason: str  # "" when labelled, else a Skip
    box: BoxXYXY | None  # the label (after the size map), pixel xyxy
    raw_box: BoxXYXY | None = None  # the undilated extent before the size map, pixel xyxy

    @property
    def labelled(self) -> bool:
        return self.status == "labelled"
