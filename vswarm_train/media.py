"""Image and video files the package writes: a fast grayscale PNG encoder for the labeller's
hot path, any other image through OpenCV, and a video writer that falls back to MJPG."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
from isal import isal_zlib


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
