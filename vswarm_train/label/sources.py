"""Frames from a video file, a folder of images, or a ROS1/ROS2 bag, as grayscale uint8.

Every source yields ``Frame(index, time, image)``: ``index`` is the 0-based position of the frame
in the source (so ``frame_<index>.png`` finds the same frame again), ``time`` is seconds from the
first frame (bag: ``header.stamp``; video: index / fps; folder: index / ``fps``).

Errors name the file: ``SourceError`` for a source that cannot be read at all; a single corrupt
frame is skipped, counted in ``source.corrupt_frames`` and reported through ``on_warning``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import VswarmError
from ..formats import IMAGE_SUFFIXES

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
IMAGE_MSGTYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


class SourceError(VswarmError, RuntimeError):
    """A source that cannot be read; the message names the file and the problem."""


@dataclass
class Frame:
    index: int  # 0-based position in the source
    time: float  # seconds since the first frame
    image: np.ndarray  # H x W uint8 grayscale


def natural_key(path: Path) -> list:
    """Sort key so that frame2.png comes before frame10.png."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image if image.dtype == np.uint8 else _to_uint8(image)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _to_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    return np.clip(image, 0, 255).astype(np.uint8)


def check_size(gray: np.ndarray, shape: tuple | None, what: str, earlier: str) -> tuple:
    """Raise SourceError when ``gray`` differs in size from earlier frames; returns its shape."""
    if shape is not None and gray.shape != shape:
        raise SourceError(
            f"{what} is {gray.shape[1]}x{gray.shape[0]}, {earlier} {shape[1]}x{shape[0]}"
        )
    return gray.shape


class FrameSource:
    """Base: ``name`` (the flight), ``path``, ``fps`` (None if unknown), ``frames()``."""

    def __init__(self, path: Path, name: str | None = None):
        self.path = Path(path)
        self.name = name or self.path.stem
        self.fps: float | None = None
        self.corrupt_frames = 0
        self.on_warning: Callable[[str], None] = lambda msg: None

    def __len__(self) -> int:  # frames expected, 0 when unknown
        return 0

    def frames(self) -> Iterator[Frame]:
        raise NotImplementedError

    def _corrupt(self, where: str) -> None:
        self.corrupt_frames += 1
        self.on_warning(f"{self.path}: {where}: corrupt frame skipped")


class VideoSource(FrameSource):
    """Any file OpenCV decodes."""

    MAX_CONSECUTIVE_FAILURES = 5

    def __init__(self, path: Path, name: str | None = None):
        super().__init__(path, name)
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise SourceError(f"{self.path}: cannot open as a video (unknown format or corrupt)")
        self.count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else None
        ok, _ = cap.read()
        cap.release()
        if not ok:
            raise SourceError(f"{self.path}: no frame could be decoded")

    def __len__(self) -> int:
        return self.count

    def frames(self) -> Iterator[Frame]:
        cap = cv2.VideoCapture(str(self.path))
        fps = self.fps or 30.0
        index, shape = 0, None
        failed: list[int] = []  # frames that did not decode since the last one that did
        try:
            while True:
                ok, image = cap.read()
                if not ok or image is None:
                    # A read fails at the end, and also on a corrupt frame in the middle: keep
                    # trying while the container says frames remain. Failures that no good
                    # frame follows are the video's end: cut short if before its frame count.
                    if index >= self.count - 1 or len(failed) >= self.MAX_CONSECUTIVE_FAILURES:
                        start = failed[0] if failed else index
                        if start < self.count - 1:
                            self.on_warning(
                                f"{self.path}: cut short: no frame decodes from frame {start} "
                                f"on ({self.count - start} of its {self.count} frames missing)"
                            )
                        return
                    failed.append(index)
                    index += 1
                    continue
                for k in failed:
                    self._corrupt(f"frame {k}")
                failed = []
                gray = to_gray(image)
                shape = check_size(gray, shape, f"{self.path}: frame {index}", "earlier frames")
                yield Frame(index, index / fps, gray)
                index += 1
        finally:
            cap.release()


class FolderSource(FrameSource):
    """A folder of images in natural sort order, or one image file. Frames must share one size
    (a flight) unless ``same_size`` is False."""

    def __init__(
        self,
        path: Path,
        name: str | None = None,
        fps: float | None = None,
        same_size: bool = True,
    ):
        super().__init__(path, name)
        self.fps = fps
        self.same_size = same_size
        if self.path.is_file():
            if cv2.imread(str(self.path), cv2.IMREAD_UNCHANGED) is None:
                raise SourceError(f"{self.path}: not an image OpenCV can decode")
            self.files = [self.path]
        else:
            self.files = sorted(
                (p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                key=natural_key,
            )
        if not self.files:
            raise SourceError(f"{self.path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")

    def __len__(self) -> int:
        return len(self.files)

    def frames(self) -> Iterator[Frame]:
        shape = None
        fps = self.fps or 1.0
        for index, file in enumerate(self.files):
            image = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
            if image is None:
                self._corrupt(file.name)
                continue
            gray = to_gray(image)
            if self.same_size:
                shape = check_size(gray, shape, f"{file}: image", "earlier images")
            yield Frame(index, index / fps, gray)


def decode_image_message(msg, msgtype: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` (mono8, mono16, bgr8, rgb8, bgra8, rgba8) or ``CompressedImage``."""
    if msgtype.endswith("CompressedImage"):
        image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"compressed image ({msg.format}) does not decode")
        return to_gray(image)
    enc = msg.encoding.lower()
    data = np.frombuffer(bytes(msg.data), np.uint8)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if enc in ("mono8", "8uc1"):
        return data.reshape(h, step)[:, :w].copy()
    if enc in ("mono16", "16uc1"):
        dtype = ">u2" if msg.is_bigendian else "<u2"
        return _to_uint8(data.view(dtype).reshape(h, step // 2)[:, :w].astype(np.uint16))
    channels = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}.get(enc)
    if channels is None:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    image = data.reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    code = {
        "bgr8": cv2.COLOR_BGR2GRAY,
        "rgb8": cv2.COLOR_RGB2GRAY,
        "bgra8": cv2.COLOR_BGRA2GRAY,
        "rgba8": cv2.COLOR_RGBA2GRAY,
    }[enc]
    return cv2.cvtColor(image, code)


class BagSource(FrameSource):
    """A ROS1 ``.bag`` or ROS2 bag (folder with ``metadata.yaml``, or ``.db3``/``.mcap``)."""

    def __init__(self, path: Path, topic: str | None = None, name: str | None = None):
        super().__init__(path, name)
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self._reader_cls = AnyReader
        self._typestore = get_typestore(Stores.ROS1_NOETIC)
        bag_path = self.path.parent if self.path.suffix in (".db3", ".mcap") else self.path
        self._bag_path = bag_path
        if self.path.suffix in (".db3", ".mcap") and name is None:
            self.name = bag_path.name
        try:
            with self._open() as reader:
                image_topics = {
                    c.topic: c.msgcount for c in reader.connections if c.msgtype in IMAGE_MSGTYPES
                }
        except SourceError:
            raise
        except Exception as e:
            raise SourceError(f"{self.path}: cannot read as a ROS bag ({e})") from e
        if topic is None:
            if len(image_topics) != 1:
                found = ", ".join(sorted(image_topics)) or "none"
                raise SourceError(f"{self.path}: pass a `topic`; image topics in the bag: {found}")
            topic = next(iter(image_topics))
        if topic not in image_topics:
            found = ", ".join(sorted(image_topics)) or "none"
            raise SourceError(f"{self.path}: no image topic {topic!r} (image topics: {found})")
        self.topic = topic
        self.count = image_topics[topic]

    def _open(self):
        return self._reader_cls([self._bag_path], default_typestore=self._typestore)

    def __len__(self) -> int:
        return self.count

    def frames(self) -> Iterator[Frame]:
        t0, shape = None, None
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic == self.topic]
            for index, (conn, timestamp, raw) in enumerate(reader.messages(connections=conns)):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                    gray = decode_image_message(msg, conn.msgtype)
                except Exception as e:
                    self._corrupt(f"message {index} on {self.topic} ({e})")
                    continue
                stamp = msg.header.stamp
                t = (
                    stamp.sec + stamp.nanosec * 1e-9
                    if stamp.sec or stamp.nanosec
                    else timestamp * 1e-9
                )
                t0 = t if t0 is None else t0
                shape = check_size(gray, shape, f"{self.path}: message {index}", "earlier ones")
                yield Frame(index, t - t0, gray)


def open_source(
    path: Path,
    topic: str | None = None,
    name: str | None = None,
    fps: float | None = None,
    same_size: bool = True,
) -> FrameSource:
    """Pick the reader for ``path``: a folder of images (or one image), a ROS bag, or a video
    file. ``same_size`` False lets a folder's images differ in size."""
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return BagSource(path, topic, name)
        return FolderSource(path, name, fps, same_size)
    if path.suffix.lower() in BAG_SUFFIXES:
        return BagSource(path, topic, name)
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return FolderSource(path, name, fps, same_size)
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror})") from e
    return VideoSource(path, name)
