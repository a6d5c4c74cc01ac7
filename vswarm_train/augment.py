"""Training augmentation (reference §4): mosaic with scale jitter, drones pasted in from other
frames, brightness, flip and blur. Images are uint8 gray, labels rows [class, cx, cy, w, h]
normalised; every draw comes from the ``random.Random`` the dataset seeds per (epoch, index)."""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass

import albumentations as A
import cv2
import numpy as np

from .boxes import BoxXYXY, cxcywh_to_xyxy, xyxy_to_cxcywh
from .settings import check_settings, setting
from .sizes import PAD_VALUE, resize_long_side

# A mosaic box must stay wider and taller than MIN_BOX_PX, keep more than MIN_BOX_AREA_KEPT of
# its area once cut by the crop, and stay less elongated than MAX_BOX_ASPECT: a sliver at the
# crop's edge shows no drone to learn from.
MIN_BOX_PX = 4.0
MIN_BOX_AREA_KEPT = 0.2
MAX_BOX_ASPECT = 10.0

# A blurred sample's Gaussian sigma, px at the training size, is drawn from BLUR_SIGMA: from a
# soft focus to the smudge a far drone is in the footage (at 416 px these drones are 9-49 px).
BLUR_SIGMA = (0.5, 1.5)


@dataclass
class AugmentConfig:
    """Training augmentation (reference §4); validation uses none. The defaults are the
    paper's (``configs/paper.yaml`` states them, a test holds the two equal)."""

    mosaic: bool = setting(True, "every training sample is a mosaic of four (paper: true)")
    close_mosaic: int = setting(
        0, "epochs at the end trained on whole frames (Ultralytics' close_mosaic; paper: 0)"
    )
    brightness: float = setting(0.36, "gain 1 + U(-b, b): the original HSV jitter on gray")
    flip_lr: float = setting(0.5, "probability of a horizontal flip (paper: 0.5)")
    blur: float = setting(
        0.0,
        f"probability of a Gaussian blur, sigma U{BLUR_SIGMA} px: drones out of focus or far "
        "(paper: 0, none)",
    )
    scale: float = setting(
        0.0,
        "each mosaic tile's long side is the size x U(1 - scale, 1 + scale): drones at other "
        "sizes than the frames hold (Ultralytics' scale; paper: 0, none)",
    )
    copy_paste: int = setting(
        0,
        "drones pasted into each sample, each cut out of a random training image and put where "
        "it covers no other box: each drone against other clips' backgrounds (paper: none)",
    )
    decoys: int = setting(
        0,
        "objects that are not drones (birds, aircraft) pasted into each sample with no label, "
        "each cut out of a training image by its decoys file (decoys/ beside labels/, "
        "data.decoy_path), as copy_paste pastes drones; none where the dataset has no decoys "
        "(paper: none)",
    )
    multiscale: bool = setting(
        True, "each optimiser step draws a size: multiples of 32 in [S / 1.5, 1.5 S] (paper)"
    )

    def rules(self) -> dict:
        """This concern's range checks, as ``check_settings`` takes them."""
        return {
            "non_negative": ("brightness", "close_mosaic", "copy_paste", "decoys"),
            "probability": ("flip_lr", "scale", "blur"),
        }

    def __post_init__(self) -> None:
        check_settings("augmentation settings", self, **self.rules())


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
    their image, clipped to the crop, and kept if wider and taller than ``MIN_BOX_PX``, keeping
    more than ``MIN_BOX_AREA_KEPT`` of their area and an aspect ratio under ``MAX_BOX_ASPECT``.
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
            scale = np.asarray((w, h, w, h), lab.dtype)  # keeps float32 labels float32
            xyxy = cxcywh_to_xyxy(lab[:, 1:5]) * scale + np.asarray((dx, dy, dx, dy), lab.dtype)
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
        (w_ > MIN_BOX_PX)
        & (h_ > MIN_BOX_PX)
        & (w_ * h_ / (before + 1e-16) > MIN_BOX_AREA_KEPT)
        & (aspect < MAX_BOX_ASPECT)
    )
    b = b[keep]
    return out, np.concatenate([b[:, :1], xyxy_to_cxcywh(b[:, 1:]) / s], 1).astype(np.float32)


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
    (``drone_mask``) blended in. Boxes narrower or lower than ``MIN_BOX_PX`` once resized, and
    boxes with no pixel fully drone, are left out. Returns a new image; ``image`` is left as it
    is. ``YoloDataset.paste_decoys`` pastes what is not a drone so, and drops the boxes.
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
        if pw <= MIN_BOX_PX or ph <= MIN_BOX_PX or pw >= w or ph >= h:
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
    """Brightness gain 1 + U(-b, b), a horizontal flip (boxes follow) and a Gaussian blur, via
    albumentations. The blur comes last, so a recipe without it draws the others as before."""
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
            A.GaussianBlur(blur_limit=0, sigma_limit=BLUR_SIGMA, p=cfg.blur),
        ],
        bbox_params=A.BboxParams(format="yolo", label_fields=["classes"], clip=True),
    )
