"""The model's input sizes: letterbox, plain resize (as onboard), multiples of the stride,
the multi-scale sizes and the one meaning of ``--img`` (``fit_long_side``)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import torch
from torch.nn import functional as F

PAD_VALUE = 114  # mosaic canvas and letterbox fill (the authors' grey)


def resize_long_side(image: np.ndarray, size: int) -> np.ndarray:
    """``image`` with its long side ``size``, aspect kept: INTER_AREA where it shrinks,
    bilinear where it grows.

    Training resamples so (letterbox, mosaic tiles; ``augment.paste_drones`` likewise) though
    the flight stack resamples bilinear (``flight_input``): training on bilinear pixels too
    lowered recall at 0.5 on all six folds of the Halmstad cross-validation (README, "How far
    a figure carries") and gained no AP on either split, so training keeps INTER_AREA."""
    h, w = image.shape[:2]
    scale = size / max(h, w)
    if scale == 1:
        return image
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(
        image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=interp
    )


LONG_SIDE_HELP = (
    "px, the input's long side: the other keeps the data's aspect, rounded to a multiple of 32 "
    "(in place of width and height)"
)


def fit_long_side(long_side: int, width: int, height: int, stride: int = 32) -> tuple[int, int]:
    """(W, H) of an input whose long side is ``long_side`` and whose short side keeps the
    aspect of a ``width`` x ``height`` frame, rounded to a multiple of ``stride`` (at least
    one): 416 for 720x540 frames gives 416x320 (312 rounded), 512 gives 512x384."""
    short = min(width, height) * long_side / max(width, height)
    short = max(stride, round(short / stride) * stride)
    return (long_side, short) if width >= height else (short, long_side)


def with_input_of(cfg, width: int, height: int):
    """A config with ``width``, ``height`` and ``long_side`` fields, its input fitted to a
    ``width`` x ``height`` frame (``fit_long_side``) when it names a long side; else itself."""
    if cfg.long_side is None:
        return cfg
    w, h = fit_long_side(cfg.long_side, width, height)
    return dataclasses.replace(cfg, width=w, height=h, long_side=None)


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


def flight_input(gray: np.ndarray, width: int, height: int) -> np.ndarray:
    """A gray frame stretched to (``width``, ``height``) as the flight stack feeds its model,
    padded right and bottom to multiples of 32 (320x240 runs as 320x256).

    Bilinear, because the flight stack's ``YoloDetector.detect_multi`` calls ``cv.resize``
    with OpenCV's default interpolation: the pixels scored here are the ones flown with.
    """
    return pad_to_stride(cv2.resize(gray, (width, height), interpolation=cv2.INTER_LINEAR))
