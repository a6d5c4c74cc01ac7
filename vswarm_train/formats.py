"""File formats other tools open: YOLO txt, LabelMe JSON, COCO JSON, dataset YAML, ``truth.json``.

Boxes cross every boundary here, so the format is always named:

- ``BoxXYXY``: pixel corners ``(x1, y1, x2, y2)``, 0-based, x2/y2 exclusive edges (a box covering
  pixel columns 10..19 has x1 = 10, x2 = 20). Used inside the package.
- YOLO txt: normalised ``cx cy w h`` in [0, 1] (``to_yolo`` / ``from_yolo``).
- COCO: pixel ``[x, y, w, h]`` of the top-left corner.
- LabelMe: pixel ``[[x1, y1], [x2, y2]]``.

Every writer is atomic (temporary file in the same folder, then rename), so an interrupted run
never leaves a half-written file behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import struct
import tempfile
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from isal import isal_zlib

from .errors import VswarmError
from .faults import kill_point

DEFAULT_NAMES = {0: "drone"}
_UMASK = os.umask(0o022)  # read once at import (os.umask can only be read by setting it)
os.umask(_UMASK)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class FormatError(VswarmError, ValueError):
    """A file that does not hold what its format promises; the message names the file."""


@dataclass(frozen=True)
class BoxXYXY:
    """Axis-aligned box in pixel corners (x1, y1, x2, y2); see the module docstring."""

    x1: float
    y1: float
    x2: float
    y2: float

    @property
    def width(self) -> float:
        return self.x2 - self.x1

    @property
    def height(self) -> float:
        return self.y2 - self.y1

    @property
    def area(self) -> float:
        return max(0.0, self.width) * max(0.0, self.height)

    @property
    def center(self) -> tuple[float, float]:
        return (self.x1 + self.x2) / 2, (self.y1 + self.y2) / 2

    def to_yolo(self, image_w: int, image_h: int) -> tuple[float, float, float, float]:
        """Normalised (cx, cy, w, h), clipped to the image first."""
        c = self.clip(image_w, image_h)
        cx, cy = c.center
        return cx / image_w, cy / image_h, c.width / image_w, c.height / image_h

    @classmethod
    def from_yolo(cls, cx: float, cy: float, w: float, h: float, image_w: int, image_h: int):
        """From normalised (cx, cy, w, h) to pixel corners."""
        return cls(
            (cx - w / 2) * image_w,
            (cy - h / 2) * image_h,
            (cx + w / 2) * image_w,
            (cy + h / 2) * image_h,
        )

    @classmethod
    def from_center_size(cls, cx: float, cy: float, w: float, h: float) -> BoxXYXY:
        return cls(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)

    def to_coco(self) -> list[float]:
        """COCO pixel [x, y, w, h]."""
        return [self.x1, self.y1, self.width, self.height]

    def clip(self, image_w: int, image_h: int) -> BoxXYXY:
        return BoxXYXY(
            min(max(self.x1, 0.0), image_w),
            min(max(self.y1, 0.0), image_h),
            min(max(self.x2, 0.0), image_w),
            min(max(self.y2, 0.0), image_h),
        )

    def iou(self, other: BoxXYXY) -> float:
        iw = min(self.x2, other.x2) - max(self.x1, other.x1)
        ih = min(self.y2, other.y2) - max(self.y1, other.y1)
        inter = max(0.0, iw) * max(0.0, ih)
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0

    def as_list(self) -> list[float]:
        return [self.x1, self.y1, self.x2, self.y2]


# ---------------------------------------------------------------------------------------------
# Atomic writes


@contextlib.contextmanager
def naming_os_errors(path: Path) -> Iterator[None]:
    """An OSError without a file name (a write that finds the disk full) gets ``path``'s, so
    the one-line error says which file could not be written."""
    try:
        yield
    except OSError as e:
        if e.filename is None:
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise


def write_file(path: Path, data: bytes) -> None:
    """A plain write (inside a folder that is moved into place whole) naming ``path`` in an
    OSError."""
    with naming_os_errors(path):
        Path(path).write_bytes(data)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    The temporary file is ``.<name>.<pid>.<random>.tmp``: a process killed before the rename
    leaves it behind, and ``remove_stale_temporaries`` knows from the pid that it is litter.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp"
    )
    try:
        with naming_os_errors(path), os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual file mode
        kill_point(f"replace:{path.name}")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# Temporaries named with the pid of the process that made them: atomic writes' files, and the
# folders a flight or a run is assembled in before it is moved into place.
_TEMPORARY_FILE = re.compile(r"^\..+\.(?P<pid>\d+)\.[^.]+\.tmp$")
_TEMPORARY_FOLDER = re.compile(r"^\.tmp-.+-(?P<pid>\d+)$")


def process_alive(pid: int) -> bool:
    """Whether a process of that id runs on this machine (signal 0 tests without sending)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def stale_temporaries(folder: Path) -> list[Path]:
    """Temporary files and folders in ``folder`` whose process is gone, by name."""
    if not Path(folder).is_dir():
        return []
    found = []
    for entry in sorted(Path(folder).iterdir()):
        pattern = _TEMPORARY_FOLDER if entry.is_dir() else _TEMPORARY_FILE
        match = pattern.match(entry.name)
        if match and int(match["pid"]) != os.getpid() and not process_alive(int(match["pid"])):
            found.append(entry)
    return found


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporaries a killed process left in ``folder``; returns what was removed."""
    removed = stale_temporaries(folder)
    for entry in removed:
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink(missing_ok=True)
    return removed


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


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
# PNG


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png_gray(image: np.ndarray) -> bytes:
    """An 8-bit grayscale PNG of ``image`` (H x W uint8), for the labeller's hot path.

    Every row uses PNG's "Up" filter and the stream is deflated by ISA-L at level 1: on 720x540
    frames about a third of the time of OpenCV's PNG writer at equal size (bench/label_speed.py).
    Any PNG reader opens it; the pixels read back exactly.
    """
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError(f"expected an H x W uint8 image, got {image.dtype} {image.shape}")
    h, w = image.shape
    rows = np.empty((h, w + 1), np.uint8)
    rows[:, 0] = 2  # filter type Up: each byte minus the byte above, mod 256
    rows[0, 1:] = image[0]
    np.subtract(image[1:], image[:-1], out=rows[1:, 1:])
    header = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)  # 8 bit, gray, deflate, no interlace
    return b"".join(
        (
            b"\x89PNG\r\n\x1a\n",
            _png_chunk(b"IHDR", header),
            _png_chunk(b"IDAT", isal_zlib.compress(rows.tobytes(), 1)),
            _png_chunk(b"IEND", b""),
        )
    )


def encode_image(image: np.ndarray, suffix: str = ".png") -> bytes:
    """Encoded bytes of ``image`` for a file ending in ``suffix``: gray PNGs by
    ``encode_png_gray``, everything else by OpenCV."""
    if suffix.lower() == ".png" and image.ndim == 2 and image.dtype == np.uint8:
        return encode_png_gray(image)
    ok, data = cv2.imencode(suffix, image)
    if not ok:
        raise ValueError(f"OpenCV cannot encode a {image.dtype} {image.shape} image as {suffix}")
    return data.tobytes()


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


def labelme_document(
    image_relpath: str, image_w: int, image_h: int, boxes: Sequence[BoxXYXY], label="drone"
) -> dict:
    """A LabelMe document with one rectangle per box; ``imagePath`` relative to the JSON."""
    return {
        "version": "5.5.0",
        "flags": {},
        "shapes": [
            {
                "label": label,
                "points": [[b.x1, b.y1], [b.x2, b.y2]],
                "group_id": None,
                "description": "",
                "shape_type": "rectangle",
                "flags": {},
                "mask": None,
            }
            for b in boxes
        ],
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


def open_video_writer(
    folder: Path, fps: float, size: tuple[int, int], stem: str = "flight"
) -> tuple[cv2.VideoWriter, Path]:
    """A ``<stem>.mp4`` writer of (width, height) ``size`` frames, or MJPG ``<stem>.avi`` where
    this OpenCV has no mp4 encoder."""
    for suffix, fourcc in ((".mp4", "mp4v"), (".avi", "MJPG")):
        path = folder / f"{stem}{suffix}"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
        if writer.isOpened():
            return writer, path
        writer.release()
        path.unlink(missing_ok=True)
    raise RuntimeError(f"{folder}: OpenCV can write neither mp4 nor MJPG video")
