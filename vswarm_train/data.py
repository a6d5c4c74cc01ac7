"""Datasets from a YOLO dataset YAML: splits and their label checks, the training and
validation datasets, collate.

Reference §4. Images are read as grayscale (the flight stack replicates gray to 3 channels) and
kept uint8 with one channel through augmentation (``augment``); ``to_input`` makes the float
(N, 3, H, W) tensor in [0, 1] on the device. Labels are rows [class, cx, cy, w, h], normalised
cxcywh; a batch's targets are rows [image index, class, cx, cy, w, h].
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from .augment import AugmentConfig, mosaic, paste_drones, photometric
from .formats import IMAGE_SUFFIXES, FormatError, read_data_yaml, read_yolo, resolve_inside
from .sizes import PAD_VALUE, fit_long_side, flight_input, into_padded, letterbox


@dataclass
class Split:
    """The images of one split and their labels."""

    images: list[Path]
    labels: list[np.ndarray]  # per image (n, 5) float32 [class, cx, cy, w, h]
    bad: list[str]  # "file:line: problem" for every label file skipped with skip_bad
    # the images with a decoys file (``decoy_path``) and its boxes, (n, 5) as labels
    decoys: list[tuple[Path, np.ndarray]] = field(default_factory=list)


def beside(image: Path, folder: str) -> Path:
    """``.../images/x/y.png`` -> ``.../<folder>/x/y.txt`` (the last ``images`` in the path)."""
    parts = list(image.parts)
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] == "images":
            parts[i] = folder
            break
    return Path(*parts).with_suffix(".txt")


def label_path(image: Path) -> Path:
    """``.../images/x/y.png`` -> ``.../labels/x/y.txt``: the image's drones."""
    return beside(image, "labels")


def decoy_path(image: Path) -> Path:
    """``.../images/x/y.png`` -> ``.../decoys/x/y.txt``: YOLO rows boxing what in the image is
    not a drone (a bird, an airplane, a helicopter) and that training pastes into samples with
    no label (``AugmentConfig.decoys``); the class column is not read. Most images have none;
    a background image (an empty label file) of footage of the sky without a drone may."""
    return beside(image, "decoys")


def as_rows(labels) -> np.ndarray:
    """``read_yolo``'s labels as (n, 5) float32 rows [class, cx, cy, w, h]."""
    return np.array([[r.class_id, r.cx, r.cy, r.w, r.h] for r in labels], np.float32).reshape(-1, 5)


def images_under(folder: Path) -> list[Path]:
    """The images under ``folder``, recursively, sorted by path."""
    return sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)


def load_split(data_yaml: Path, split: str, skip_bad: bool = False, num_classes: int = 1) -> Split:
    """The images and validated labels of ``split`` ('train', 'val' or 'test').

    Entries are folders (searched recursively) or ``.txt`` lists of image paths, relative to
    the YAML's ``path``, which they may not leave. A malformed label line, a box outside [0, 1]
    or a class id >= ``num_classes`` raises FormatError naming the file and line, or with
    ``skip_bad`` drops that image and records why; so does a malformed decoys file.
    """
    doc = read_data_yaml(data_yaml)
    root = Path(doc.get("path") or data_yaml.parent)
    if not root.is_absolute():
        root = (data_yaml.parent / root).resolve()
    images: list[Path] = []
    for entry in doc[split]:
        target = resolve_inside(root, entry, data_yaml)
        if target.is_dir():
            images += images_under(target)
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
            decoys = read_yolo(decoy_path(image))
        except FormatError as e:
            if not skip_bad:
                raise
            out.bad.append(str(e))
            continue
        out.images.append(image)
        out.labels.append(as_rows(rows))
        if decoys:
            out.decoys.append((image, as_rows(decoys)))
    return out


def with_background_share(split: Split, share: float) -> Split:
    """``split`` with each background image (no labels) listed r times, the least r that makes
    them ``share`` of its images or more; ``split`` itself where they are that already, where it
    has none, or where ``share`` is 0.

    A run on every frame that ``vswarm label`` keeps sees a fraction of an epoch of thousands of
    drone frames, and so a few dozen of a few hundred background images: too few to learn what
    is not a drone. E.g. 13,700 drone frames and 515 background images, share 0.2: r = ceil(0.2
    x 13,700 / (0.8 x 515)) = ceil(6.65) = 7, so 3,605 of 17,305 images (0.208)."""
    backgrounds = [k for k, labels in enumerate(split.labels) if len(labels) == 0]
    drones = len(split.images) - len(backgrounds)
    if not backgrounds or len(backgrounds) >= share * len(split.images):
        return split
    # less 1e-9: a float's last bit (0.2 x 12 / 0.8 = 3.0000000000000004) must not add a repeat
    repeats = math.ceil(share * drones / ((1 - share) * len(backgrounds)) - 1e-9)
    extra = [k for k in backgrounds for _ in range(repeats - 1)]
    return Split(
        split.images + [split.images[k] for k in extra],
        split.labels + [split.labels[k] for k in extra],
        split.bad,
        split.decoys,
    )


def read_gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FormatError(f"{path}: cannot decode the image")
    return image


DECOY_STREAM = 0xDEC0  # xor-ed into a sample's seed for the decoys' draws


class YoloDataset(torch.utils.data.Dataset):
    """Training samples (mosaic + jitter, s x s); with no ``augment``, each image letterboxed
    (the speed probe's). Validation scores ``as_flown`` instead, as the flight stack feeds it."""

    def __init__(self, split: Split, size: int, augment: AugmentConfig | None, cache: bool = False):
        self.split = split
        self.size = size
        self.augment = augment
        self.transform = photometric(augment) if augment else None
        # by path: a background image listed r times (``with_background_share``) is kept once
        self.cache: dict[Path, np.ndarray] | None = {} if cache else None
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.split.images)

    def image(self, i: int) -> np.ndarray:
        return self.read(self.split.images[i])

    def read(self, path: Path) -> np.ndarray:
        if self.cache is not None and path in self.cache:
            return self.cache[path]
        img = read_gray(path)
        if self.cache is not None:
            self.cache[path] = img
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
        if self.augment.decoys and self.split.decoys:
            img = self.paste_decoys(img, lab, i)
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

    def paste_decoys(self, image: np.ndarray, labels: np.ndarray, i: int) -> np.ndarray:
        """``image`` with ``augment.decoys`` boxes of the split's decoys pasted in as drones are
        (``paste_drones``: over no drone, blended by their own pixels) and given no label: what
        is not a drone, against the backgrounds drones are seen on. Drawn from a stream of its
        own, so that every other draw of the sample is the same with decoys as without."""
        rng = random.Random((self.epoch * 1_000_003 + i) ^ DECOY_STREAM)
        decoys = self.split.decoys
        picks = [decoys[rng.randrange(len(decoys))] for _ in range(self.augment.decoys)]
        donors = [(self.read(path), boxes) for path, boxes in picks]
        pasted, _ = paste_drones(image, labels, donors, self.size, rng, self.augment)
        return pasted  # their boxes dropped: a decoy is background to learn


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


def seed_worker(worker_id: int) -> None:
    """DataLoader worker seeding: each worker's numpy/random streams from torch's seed."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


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


def as_flown(split: Split, long_side: int) -> PlainResize:
    """``split`` as `vswarm eval --long-side` and the flight stack feed it: every image
    stretched, bilinear, to the input whose long side is ``long_side`` at the aspect of the
    split's first image (``sizes.fit_long_side``).

    Training validates on this, since its best F1 is the confidence `vswarm export` writes
    for flight: a letterbox resampled with INTER_AREA moves low-confidence scores enough to
    move that point (one fold of the Halmstad clips: precision 0.84 letterboxed, 0.63 as
    flown at the 0.12 it picked, where as flown the best F1 lies at 0.43)."""
    if not split.images:
        return PlainResize(split, long_side, long_side)
    return PlainResize(split, *fit_long_side(long_side, *frame_size(split)))


def frame_size(split: Split) -> tuple[int, int]:
    """(width, height) of the split's first image: the aspect its input is fitted to wherever
    a long side is named (``as_flown``, `vswarm eval --long-side`), as the flight stack fits
    its camera's."""
    height, width = read_gray(split.images[0]).shape
    return width, height
