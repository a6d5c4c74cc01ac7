"""File formats other tools open: YOLO txt, LabelMe JSON, COCO JSON, dataset YAML, JSON and YAML.

Boxes cross every boundary here, so the format is always named (``boxes`` holds the box type):

- ``BoxXYXY``: pixel corners ``(x1, y1, x2, y2)``, the package's own.
- YOLO txt: normalised ``cx cy w h`` in [0, 1] (``BoxXYXY.to_yolo`` / ``from_yolo``).
- COCO: pixel ``[x, y, w, h]`` of the top-left corner.
- LabelMe: pixel ``[[x1, y1], [x2, y2]]``.

Every writer is atomic (``files.atomic_write_bytes``), so an interrupted run never leaves a
half-written file behind.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .boxes import BoxXYXY
from .errors import VswarmError
from .files import atomic_write_text

DEFAULT_NAMES = {0: "drone"}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class FormatError(VswarmError, ValueError):
    """A file that does not hold what its format promises; the message names the file."""


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def read_json(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(f"{path}: not valid JSON ({e})") from e


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with ``yaml.safe_load`` (files from elsewhere are data, never code)."""
    try:
        return yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except yaml.YAMLError as e:
        raise FormatError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from e


def write_yaml(path: Path, obj: Any) -> None:
    atomic_write_text(path, yaml.safe_dump(obj, sort_keys=False))


# ---------------------------------------------------------------------------------------------
# YOLO txt


@dataclass(frozen=True)
class YoloLabel:
    """One line of a YOLO txt file: class id and normalised (cx, cy, w, h)."""

    class_id: int
    cx: float
    cy: float
    w: float
    h: float

    def to_box(self, image_w: int, image_h: int) -> BoxXYXY:
        return BoxXYXY.from_yolo(self.cx, self.cy, self.w, self.h, image_w, image_h)


def format_yolo_line(class_id: int, box: BoxXYXY, image_w: int, image_h: int) -> str:
    cx, cy, w, h = box.to_yolo(image_w, image_h)
    return f"{class_id} {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}"


def write_yolo(path: Path, boxes: Iterable[BoxXYXY], image_w: int, image_h: int, class_id=0):
    """Write pixel boxes as a YOLO txt (an empty file for a background image)."""
    lines = [format_yolo_line(class_id, b, image_w, image_h) for b in boxes]
    atomic_write_text(path, "".join(line + "\n" for line in lines))


def read_yolo(path: Path, with_score: bool = False) -> list[YoloLabel]:
    """Read a YOLO txt; a missing or empty file is a background image (no labels). CRLF line
    ends and a UTF-8 byte-order mark are read as they are meant. ``with_score`` also takes
    detections' lines, whose sixth column is the score (``vswarm detect``, Ultralytics'
    ``save_conf``); the score is not kept.

    Raises FormatError naming the file and line for a malformed line or a box outside [0, 1].
    """
    path = Path(path)
    if not path.exists():
        return []
    labels = []
    try:
        # utf-8-sig: a byte-order mark (Windows editors write one) is not part of the first line
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise FormatError(f"{path}: not a text file ({e.reason} at byte {e.start})") from None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 5 and not (with_score and len(parts) == 6):
            expected = "5 columns 'class cx cy w h'" + (" (and a score)" if with_score else "")
            raise FormatError(
                f"{path}:{lineno}: expected the {expected}, got {len(parts)}: {line!r}"
            )
        try:
            class_id = int(float(parts[0]))
            cx, cy, w, h = (float(p) for p in parts[1:5])
        except ValueError:
            raise FormatError(f"{path}:{lineno}: not numbers: {line!r}") from None
        values = (cx, cy, w, h)
        if not all(math.isfinite(v) for v in values) or class_id < 0:
            raise FormatError(f"{path}:{lineno}: invalid values: {line!r}")
        tol = 1e-6
        if not all(-tol <= v <= 1 + tol for v in values) or w <= 0 or h <= 0:
            raise FormatError(f"{path}:{lineno}: box outside [0, 1]: {line!r}")
        labels.append(YoloLabel(class_id, cx, cy, w, h))
    return labels


# ---------------------------------------------------------------------------------------------
# LabelMe JSON


def labelme_rectangle(b: BoxXYXY, label: str = "drone") -> dict:
    """One LabelMe rectangle shape of a pixel box."""
    return {
        "label": label,
        "points": [[b.x1, b.y1], [b.x2, b.y2]],
        "group_id": None,
        "description": "",
        "shape_type": "rectangle",
        "flags": {},
        "mask": None,
    }


def labelme_document(
    image_relpath: str, image_w: int, image_h: int, boxes: Sequence[BoxXYXY], label="drone"
) -> dict:
    """A LabelMe document with one rectangle per box; ``imagePath`` relative to the JSON."""
    return {
        "version": "5.5.0",
        "flags": {},
        "shapes": [labelme_rectangle(b, label) for b in boxes],
        "imagePath": image_relpath,
        "imageData": None,
        "imageHeight": image_h,
        "imageWidth": image_w,
    }


def read_labelme(path: Path) -> tuple[list[BoxXYXY], int, int]:
    """Rectangles of a LabelMe JSON as pixel boxes, with the image width and height."""
    doc = read_json(path)
    try:
        boxes = []
        for shape in doc.get("shapes", []):
            if shape.get("shape_type", "rectangle") != "rectangle":
                continue
            (xa, ya), (xb, yb) = shape["points"][:2]
            boxes.append(BoxXYXY(min(xa, xb), min(ya, yb), max(xa, xb), max(ya, yb)))
        return boxes, int(doc["imageWidth"]), int(doc["imageHeight"])
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(f"{path}: not a LabelMe rectangle file ({e!r})") from e


# ---------------------------------------------------------------------------------------------
# COCO JSON


def coco_document(
    images: Sequence[tuple[str, int, int, Sequence[BoxXYXY]]], names=DEFAULT_NAMES
) -> dict:
    """COCO detection JSON from (file_name, width, height, boxes) tuples; ids start at 1."""
    doc: dict[str, Any] = {
        "info": {"description": "vswarm-train"},
        "images": [],
        "annotations": [],
        "categories": [
            {"id": int(k), "name": v, "supercategory": "object"} for k, v in names.items()
        ],
    }
    ann_id = 1
    for image_id, (file_name, w, h, boxes) in enumerate(images, start=1):
        doc["images"].append({"id": image_id, "file_name": file_name, "width": w, "height": h})
        for b in boxes:
            doc["annotations"].append(
                {
                    "id": ann_id,
                    "image_id": image_id,
                    "category_id": 0,
                    "bbox": b.to_coco(),
                    "area": b.area,
                    "iscrowd": 0,
                }
            )
            ann_id += 1
    return doc


# ---------------------------------------------------------------------------------------------
# Dataset YAML (Ultralytics layout: path, train, val, optional test, names)


def write_data_yaml(
    path: Path, root: Path | str, train: list[str], val: list[str], names=DEFAULT_NAMES
) -> None:
    doc = {
        "path": str(root),
        "train": train,
        "val": val,
        "names": {int(k): v for k, v in names.items()},
    }
    atomic_write_text(path, yaml.safe_dump(doc, sort_keys=False))


def read_data_yaml(path: Path) -> dict:
    """Read a dataset YAML; ``train``/``val``/``test`` come back as lists of folders."""
    doc = read_yaml(path)
    if not isinstance(doc, dict) or "train" not in doc:
        raise FormatError(f"{path}: not a dataset YAML (needs at least 'train')")
    for key in ("train", "val", "test"):
        value = doc.get(key)
        if value is None:
            doc[key] = []
        elif isinstance(value, str):
            doc[key] = [value]
    return doc


def resolve_inside(root: Path, relative: str, source: Path) -> Path:
    """Join ``relative`` to ``root``; refuse a result outside ``root`` (error names ``source``)."""
    root = Path(root).resolve()
    target = (root / relative).resolve()
    if root != target and root not in target.parents:
        raise FormatError(f"{source}: path {relative!r} escapes its dataset folder {root}")
    return target
