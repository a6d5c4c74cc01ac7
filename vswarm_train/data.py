"""Datasets from a YOLO dataset YAML: label checks, mosaic, jitter, multi-scale, collate.

Reference §4. Images are read as grayscale (the flight stack replicates gray to 3 channels) and
kept uint8 with one channel through augmentation; ``to_input`` makes the float (N, 3, H, W)
tensor in [0, 1] on the device. Labels are rows [class, cx, cy, w, h], normalised cxcywh; a
batch's targets are rows [image index, class, cx, cy, w, h].
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import albumentations as A
import cv2
import numpy as np
import torch
from torch.nn import functional as F

from .formats import (
    IMAGE_SUFFIXES,
    BoxXYXY,
    FormatError,
    read_data_yaml,
    read_yolo,
    resolve_inside,
)

PAD_VALUE = 114  # mosaic canvas and letterbox fill (the authors' grey)


@dataclass
class AugmentConfig:
    """Training augmentation (reference §4); validation uses none."""

    mosaic: bool = True  # every training sample is a mosaic of four
    brightness: float = 0.36  # gain 1 + U(-b, b): the original HSV jitter on gray
    flip_lr: float = 0.5  # probability of a horizontal flip
    # each mosaic tile's long side is size * U(1 - scale, 1 + scale): drones at other sizes than
    # the frames hold (Ultralytics' scale); 0: every tile at the training size
    scale: float = 0.0
    # drones pasted into each sample, each cut out (its labelled box) of a random training image,
    # scaled as a mosaic tile would be, and put where it covers no other box: each drone seen
    # against the backgrounds of other clips; 0: none
    copy_paste: int = 0
    min_box_px: float = 4.0  # a mosaic box must stay wider and taller than this, px
    min_box_area_kept: float = 0.2  # and keep more than this share of its area
    max_box_aspect: float = 10.0  # and stay less elongated than this


@dataclass
class Split:
    """The images of one split and their labels."""

    images: list[Path]
    labels: list[np.ndarray]  # per image (n, 5) float32 [class, cx, cy, w, h]
    bad: list[str]  # "file:line: problem" for every label file skipped with skip_bad


def label_path(image: Path) -> Path:
    """``.../images/x/y.png`` -> ``.../labels/x/y.txt`` (the last ``images`` in the path)."""
    parts = list(image.parts)
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            break
    return Path(*parts).with_suffix(".txt")


def load_split(data_yaml: Path, split: str, skip_bad: bool = False, num_classes: int = 1) -> Split:
    """The images and validated labels of ``split`` ('train', 'val' or 'test').

    Entries are folders (searched recursively) or ``.txt`` lists of image paths, relative to
    the YAML's ``path``, which they may not leave. A malformed label line, a box outside [0, 1]
    or a class id >= ``num_classes`` raises FormatError naming the file and line, or with
    ``skip_bad`` drops that image and records why.
    """
    doc = read_data_yaml(data_yaml)
    root = Path(doc.get("path") or data_yaml.parent)
    if not root.is_absolute():
        root = (data_yaml.parent / root).resolve()
    images: list[Path] = []
    for entry in doc[split]:
        target = resolve_inside(root, entry, data_yaml)
        if target.is_dir():
            images += sorted(p for p in target.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        elif target.suffix == ".txt" and target.exists():
            for line in target.read_text().splitlines():
                if line.strip():
                    images.append(resolve_inside(root, line.strip(), target))
        else:
            raise FormatError(
                f"{data_yaml}: {split} entry {entry!r} is neither a folder nor a list"
            )
    out = Split([], [], [])
    for image in images:
        path = label_path(image)
        try:
            rows = read_yolo(path)
            for k, r in enumerate(rows, start=1):
                if r.class_id >= num_classes:
                    raise FormatError(f"{path}:{k}: class {r.class_id} >= {num_classes} classes")
        except FormatError as e:
            if not skip_bad:
                raise
            out.bad.append(str(e))
            continue
        out.images.append(image)
        out.labels.append(
            np.array([[r.class_id, r.cx, r.cy, r.w, r.h] for r in rows], np.float32).reshape(-1, 5)
        )
    return out


def read_gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FormatError(f"{path}: cannot decode the image")
    return image


def resize_long_side(image: np.ndarray, size: int) -> np.ndarray:
    h, w = image.shape[:2]
    scale = size / max(h, w)
    if scale == 1:
        return image
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(
        image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=interp
    )


def scale_jitter(rng: random.Random, scale: float) -> float:
    """The size factor U(1 - scale, 1 + scale) of a mosaic tile or a pasted drone; 1 (no draw)
    with scale 0."""
    return rng.uniform(1 - scale, 1 + scale) if scale else 1.0


def mosaic(
    images: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    size: int,
    rng: random.Random,
    cfg: AugmentConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Four images around a random centre on a 2s x 2s canvas; the central s x s is kept.

    Each image is resized so its long side is ``size`` (times U(1 - scale, 1 + scale) with
    ``cfg.scale``: a tile larger than the canvas quarter is cut) and placed top-left, top-right,
    bottom-left, bottom-right of the centre (xc, yc) ~ U[0.5 s, 1.5 s]. Boxes are moved with
    their image, clipped to the crop, and kept if wider and taller than ``min_box_px``, keeping
    more than ``min_box_area_kept`` of their area and an aspect ratio under ``max_box_aspect``.
    Returns the s x s image and its labels [class, cx, cy, w, h] normalised to it.
    """
    s = size
    canvas = np.full((2 * s, 2 * s), PAD_VALUE, np.uint8)
    xc, yc = (int(rng.uniform(0.5 * s, 1.5 * s)) for _ in range(2))
    boxes = []
    for k, (image, lab) in enumerate(zip(images, labels, strict=True)):
        side = round(s * scale_jitter(rng, cfg.scale))
        img = resize_long_side(image, min(max(side, 8), 2 * s))
        h, w = img.shape
        if k == 0:  # top-left: its bottom-right corner at the centre
            x1a, y1a, x2a, y2a = max(xc - w, 0), max(yc - h, 0), xc, yc
            x1b, y1b = w - (x2a - x1a), h - (y2a - y1a)
        elif k == 1:  # top-right
            x1a, y1a, x2a, y2a = xc, max(yc - h, 0), min(xc + w, 2 * s), yc
            x1b, y1b = 0, h - (y2a - y1a)
        elif k == 2:  # bottom-left
            x1a, y1a, x2a, y2a = max(xc - w, 0), yc, xc, min(2 * s, yc + h)
            x1b, y1b = w - (x2a - x1a), 0
        else:  # bottom-right
            x1a, y1a, x2a, y2a = xc, yc, min(xc + w, 2 * s), min(2 * s, yc + h)
            x1b, y1b = 0, 0
        canvas[y1a:y2a, x1a:x2a] = img[y1b : y1b + (y2a - y1a), x1b : x1b + (x2a - x1a)]
        if len(lab):
            dx, dy = x1a - x1b, y1a - y1b  # image pixel -> canvas pixel
            xyxy = np.stack(
                [
                    (lab[:, 1] - lab[:, 3] / 2) * w + dx,
                    (lab[:, 2] - lab[:, 4] / 2) * h + dy,
                    (lab[:, 1] + lab[:, 3] / 2) * w + dx,
                    (lab[:, 2] + lab[:, 4] / 2) * h + dy,
                ],
                1,
            )
            boxes.append(np.concatenate([lab[:, :1], xyxy], 1))
    off = s // 2
    out = canvas[off : off + s, off : off + s].copy()
    if not boxes:
        return out, np.zeros((0, 5), np.float32)
    b = np.concatenate(boxes)
    b[:, 1:] -= off
    before = (b[:, 3] - b[:, 1]) * (b[:, 4] - b[:, 2])
    b[:, 1:] = b[:, 1:].clip(0, s)
    w_, h_ = b[:, 3] - b[:, 1], b[:, 4] - b[:, 2]
    aspect = np.maximum(w_ / (h_ + 1e-16), h_ / (w_ + 1e-16))
    keep = (
        (w_ > cfg.min_box_px)
        & (h_ > cfg.min_box_px)
        & (w_ * h_ / (before + 1e-16) > cfg.min_box_area_kept)
        & (aspect < cfg.max_box_aspect)
    )
    b = b[keep]
    cxcywh = np.stack(
        [(b[:, 1] + b[:, 3]) / 2, (b[:, 2] + b[:, 4]) / 2, b[:, 3] - b[:, 1], b[:, 4] - b[:, 2]], 1
    )
    return out, np.concatenate([b[:, :1], cxcywh / s], 1).astype(np.float32)


# A pasted box brings only its drone: the pixels that differ from the box's own background (the
# median of its border) by more than PASTE_LOW grey levels, fully from PASTE_HIGH; the rest shows
# the sample through, so no rectangle of another clip's sky marks where a drone was put. A box
# none of whose pixels is fully drone is not pasted (a label on nothing to see). On the Halmstad
# hand boxes, drawn loose around the drone, these weights cover a median 7 % of a box (10 and 30
# grey levels, 5 %: more of the drones' fainter pixels left behind).
PASTE_LOW, PASTE_HIGH = 6.0, 18.0


def drone_mask(patch: np.ndarray) -> np.ndarray:
    """(h, w) float weights in [0, 1]: how much of each pixel of ``patch`` is drone."""
    ring = np.concatenate([patch[0], patch[-1], patch[:, 0], patch[:, -1]]).astype(np.float32)
    away = np.abs(patch.astype(np.float32) - np.median(ring))
    return np.clip((away - PASTE_LOW) / (PASTE_HIGH - PASTE_LOW), 0.0, 1.0)


def paste_drones(
    image: np.ndarray,
    labels: np.ndarray,
    donors: Sequence[tuple[np.ndarray, np.ndarray]],
    size: int,
    rng: random.Random,
    cfg: AugmentConfig,
    tries: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """``image`` with one drone of each donor (image, labels [class, cx, cy, w, h] normalised)
    pasted in, and ``labels`` (normalised to ``image``) with their boxes appended.

    The donor's box (a random one of its labels; a donor without any gives nothing) is cut out,
    resized by the factor that makes the donor's long side ``size`` times U(1 - scale,
    1 + scale) (as ``mosaic`` resizes a tile), and put at a random place where it overlaps no
    box of ``image``, old or pasted (``tries`` draws, else left out), its drone's pixels
    (``drone_mask``) blended in. Boxes narrower or lower than ``min_box_px`` once resized, and
    boxes with no pixel fully drone, are left out. Returns a new image; ``image`` is left as it
    is.
    """
    out, h, w = image.copy(), *image.shape
    boxes = [BoxXYXY.from_yolo(*lab[1:5], w, h) for lab in labels]  # pixel corners
    added = []
    for donor, donor_labels in donors:
        if not len(donor_labels):
            continue
        cls, *cxcywh = donor_labels[rng.randrange(len(donor_labels))]
        dh, dw = donor.shape
        cut = BoxXYXY.from_yolo(*cxcywh, dw, dh).clip(dw, dh)
        x1, y1, x2, y2 = int(cut.x1), int(cut.y1), math.ceil(cut.x2), math.ceil(cut.y2)
        factor = size / max(dh, dw) * scale_jitter(rng, cfg.scale)
        pw, ph = round((x2 - x1) * factor), round((y2 - y1) * factor)
        if pw <= cfg.min_box_px or ph <= cfg.min_box_px or pw >= w or ph >= h:
            continue
        for _ in range(tries):
            px, py = rng.randrange(w - pw + 1), rng.randrange(h - ph + 1)
            box = BoxXYXY(px, py, px + pw, py + ph)
            if all(box.iou(b) == 0 for b in boxes):
                break
        else:
            continue
        interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
        patch = cv2.resize(donor[y1:y2, x1:x2], (pw, ph), interpolation=interp)
        alpha = drone_mask(patch)
        if alpha.max() < 1:
            continue
        region = out[py : py + ph, px : px + pw]
        region[:] = np.rint(alpha * patch + (1 - alpha) * region).astype(np.uint8)
        boxes.append(box)
        added.append([cls, (px + pw / 2) / w, (py + ph / 2) / h, pw / w, ph / h])
    if not added:
        return out, labels
    return out, np.concatenate([labels, np.asarray(added, np.float32)]).astype(np.float32)


def photometric(cfg: AugmentConfig) -> A.Compose:
    """Brightness gain 1 + U(-b, b) and a horizontal flip (boxes follow), via albumentations."""
    return A.Compose(
        [
            A.HorizontalFlip(p=cfg.flip_lr),
            A.ColorJitter(
                brightness=(1 - cfg.brightness, 1 + cfg.brightness),
                contrast=(1, 1),
                saturation=(1, 1),
                hue=(0, 0),
                p=1.0,
            ),
        ],
        bbox_params=A.BboxParams(format="yolo", label_fields=["classes"], clip=True),
    )


def stride_multiple(side: int, stride: int = 32) -> int:
    """The smallest multiple of ``stride`` >= ``side``: YOLOv3-tiny's two scales only align
    at the route when the input is a multiple of 32."""
    return math.ceil(side / stride) * stride


def pad_to_stride(image: np.ndarray, stride: int = 32) -> np.ndarray:
    """Pad right and bottom with ``PAD_VALUE`` to multiples of ``stride``."""
    h, w = image.shape
    out = np.full((stride_multiple(h, stride), stride_multiple(w, stride)), PAD_VALUE, np.uint8)
    out[:h, :w] = image
    return out


def into_padded(labels: np.ndarray, inner: tuple[int, int], outer: tuple[int, int]) -> np.ndarray:
    """Labels normalised to an image of (h, w) ``inner`` that fills the top-left corner of one of
    ``outer``, normalised to ``outer`` instead."""
    lab = labels.copy()
    lab[:, [1, 3]] *= inner[1] / outer[1]
    lab[:, [2, 4]] *= inner[0] / outer[0]
    return lab


def letterbox(image: np.ndarray, size: int, stride: int = 32) -> tuple[np.ndarray, tuple[int, int]]:
    """Resize the long side to ``size``, pad right and bottom to multiples of ``stride``.

    Returns the padded image and the (height, width) of the resized image inside it.
    """
    img = resize_long_side(image, size)
    return pad_to_stride(img, stride), img.shape


class YoloDataset(torch.utils.data.Dataset):
    """Training samples (mosaic + jitter, s x s) or validation samples (letterboxed)."""

    def __init__(self, split: Split, size: int, augment: AugmentConfig | None, cache: bool = False):
        self.split = split
        self.size = size
        self.augment = augment
        self.transform = photometric(augment) if augment else None
        self.cache: dict[int, np.ndarray] | None = {} if cache else None
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.split.images)

    def image(self, i: int) -> np.ndarray:
        if self.cache is not None and i in self.cache:
            return self.cache[i]
        img = read_gray(self.split.images[i])
        if self.cache is not None:
            self.cache[i] = img
        return img

    def letterboxed(self, i: int, original: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The image letterboxed (aspect kept) and its labels normalised to the padded size."""
        img, inner = letterbox(original, self.size)
        return img, into_padded(self.split.labels[i], inner, img.shape)

    def input_to_original(self, height: int, width: int) -> tuple[float, float]:
        """(x, y) factors from input pixels to those of an original (height, width) image."""
        s = self.size / max(height, width)  # the long side was resized to ``size``
        return 1 / s, 1 / s

    def set_epoch(self, epoch: int) -> None:
        """Augmentation draws depend on (epoch, index) only: the same with any worker count,
        and again after a resume."""
        self.epoch = epoch

    def __getitem__(self, i: int):
        """(gray uint8 image, labels [class, cx, cy, w, h] normalised to it, path, (h, w) of
        the original image)."""
        original = self.image(i)
        if self.augment is None:
            img, lab = self.letterboxed(i, original)
            return img, lab, str(self.split.images[i]), original.shape
        rng = random.Random(self.epoch * 1_000_003 + i)
        if self.augment.mosaic:
            picks = [i] + [rng.randrange(len(self)) for _ in range(3)]
            img, lab = mosaic(
                [self.image(k) for k in picks],
                [self.split.labels[k] for k in picks],
                self.size,
                rng,
                self.augment,
            )
        else:
            img, lab = self.letterboxed(i, original)
        if self.augment.copy_paste:
            picks = [rng.randrange(len(self)) for _ in range(self.augment.copy_paste)]
            # a frame without a drone gives nothing to paste: not read at all
            donors = [
                (self.image(k), self.split.labels[k]) for k in picks if len(self.split.labels[k])
            ]
            img, lab = paste_drones(img, lab, donors, self.size, rng, self.augment)
        self.transform.set_random_seed(rng.randrange(1 << 31))
        out = self.transform(image=img, bboxes=lab[:, 1:], classes=lab[:, 0])
        boxes = np.asarray(out["bboxes"], np.float32).reshape(-1, 4)
        classes = np.asarray(out["classes"], np.float32).reshape(-1, 1)
        return (
            out["image"],
            np.concatenate([classes, boxes], 1),
            str(self.split.images[i]),
            original.shape,
        )


def collate(batch):
    """Stack images (N, 1, H, W) uint8; targets (M, 6) [image index, class, cx, cy, w, h]."""
    images, labels, paths, shapes = zip(*batch, strict=True)
    h = max(im.shape[0] for im in images)
    w = max(im.shape[1] for im in images)
    stacked = np.full((len(images), 1, h, w), PAD_VALUE, np.uint8)
    for k, im in enumerate(images):
        stacked[k, 0, : im.shape[0], : im.shape[1]] = im
    targets = [
        np.concatenate([np.full((len(lab), 1), k, np.float32), lab], 1)
        for k, lab in enumerate(labels)
    ]
    return (
        torch.from_numpy(stacked),
        torch.from_numpy(np.concatenate(targets).reshape(-1, 6)),
        list(paths),
        list(shapes),
    )


def to_input(images: torch.Tensor, device: torch.device | str) -> torch.Tensor:
    """uint8 (N, 1, H, W) -> float (N, 3, H, W) in [0, 1]: gray replicated, no mean/std."""
    x = images.to(device, non_blocking=True).float().div_(255)
    return x.expand(-1, 3, -1, -1).contiguous()


def multiscale_sizes(base: int, stride: int = 32, factor: float = 1.5) -> list[int]:
    """Multiples of ``stride`` in [base / factor, base * factor] (reference §4)."""
    lo, hi = math.ceil(base / factor / stride), math.floor(base * factor / stride)
    return [k * stride for k in range(max(1, lo), hi + 1)]


def rescale_batch(x: torch.Tensor, size: int, stride: int = 32) -> torch.Tensor:
    """Resize a batch so its long side is ``size``, aspect kept (bilinear), both sides rounded
    to multiples of ``stride``; normalised labels need no change."""
    h, w = x.shape[-2:]
    scale = size / max(h, w)
    new = (
        max(stride, round(h * scale / stride) * stride),
        max(stride, round(w * scale / stride) * stride),
    )
    if new == (h, w):
        return x
    return F.interpolate(x, size=new, mode="bilinear", align_corners=False)


def seed_worker(worker_id: int) -> None:
    """DataLoader worker seeding: each worker's numpy/random streams from torch's seed."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


def flight_input(gray: np.ndarray, width: int, height: int) -> np.ndarray:
    """A gray frame stretched to (``width``, ``height``) as the flight stack feeds its model,
    padded right and bottom to multiples of 32 (320x240 runs as 320x256).

    Bilinear, because the flight stack's ``YoloDetector.detect_multi`` calls ``cv.resize``
    with OpenCV's default interpolation: the pixels scored here are the ones flown with.
    """
    return pad_to_stride(cv2.resize(gray, (width, height), interpolation=cv2.INTER_LINEAR))


class PlainResize(torch.utils.data.Dataset):
    """Images stretched to (width, height) like the flight stack's input; labels unchanged
    (normalised cxcywh survives a stretch)."""

    def __init__(self, split, width: int, height: int):
        self.split, self.width, self.height = split, width, height

    def __len__(self) -> int:
        return len(self.split.images)

    def __getitem__(self, i: int):
        original = read_gray(self.split.images[i])
        img = flight_input(original, self.width, self.height)
        labels = into_padded(self.split.labels[i], (self.height, self.width), img.shape)
        return img, labels, str(self.split.images[i]), original.shape

    def input_to_original(self, height: int, width: int) -> tuple[float, float]:
        """(x, y) factors from input pixels to those of an original (height, width) image."""
        return width / self.width, height / self.height
