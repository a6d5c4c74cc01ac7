"""`vswarm detect`: a detector run over footage, as the flight stack would see it.

Sources are the ones ``vswarm label`` reads (videos, image folders or single images, ROS1/ROS2
bags). Frames go in batches through the same input preparation as ``vswarm eval`` (gray, plain
resize, [0, 1]) and the deployment thresholds. The run folder ``runs/detect/<name>/`` holds:

- ``<source>.mp4`` (a video or a bag; MJPG ``.avi`` without an mp4 encoder) or
  ``<source>/frame_<index:06d>.jpg`` (images): each frame with its boxes and scores;
- ``labels/<source>/frame_<index:06d>.txt``: YOLO lines ``class cx cy w h score``, normalised
  to the original frame (an empty file: nothing detected);
- ``detections.jsonl``: one line per frame ``{source, frame, time, boxes_xyxy_px, scores}``,
  boxes in original pixels; with a camera, per box also ``range_m``, ``azimuth_deg``,
  ``elevation_deg`` and ``position_m`` (camera frame, metres) by ``ranging.localize_boxes``.

The folder is assembled in a ``runs.staged_folder`` (so files inside are written plainly) and
moved into place when every source is done.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import torch

from .boxes import BoxXYXY
from .camera import Camera
from .data import to_input
from .formats import FormatError, format_yolo_line
from .label.sources import FolderSource, Frame, FrameSource, open_source
from .media import encode_image, open_video_writer
from .nms import postprocess
from .plots import draw_scored_boxes
from .ranging import RANGE_MODELS, localization_fields, localize_boxes
from .runs import RunOutput, staged_folder
from .runtime import make_predictor
from .settings import check_settings, setting
from .sizes import LONG_SIDE_HELP, flight_input, with_input_of
from .thresholds import DEPLOY_CONF, DEPLOY_IOU


@dataclass
class DetectConfig(RunOutput):
    TASK: ClassVar[str] = "detect"

    conf: float = setting(DEPLOY_CONF, "confidence threshold (deployment: 0.5)")
    iou: float = setting(DEPLOY_IOU, "NMS IoU (deployment: 0.6)")
    width: int = setting(512, "px, input width (plain resize, as onboard)")
    height: int = setting(384, "px, input height")
    long_side: int | None = setting(None, LONG_SIDE_HELP)
    batch: int = setting(4, "frames per forward pass (one per camera onboard)")
    device: str = setting("cpu", "cpu, cuda or cuda:N")
    runtime: str = setting("pytorch", "pytorch or onnxruntime (a .pt is exported to ONNX first)")
    topic: str | None = setting(None, "image topic of a ROS bag")
    save_media: bool = setting(
        True, "write annotated images or video (labels and JSON lines always)"
    )
    camera: Path | None = setting(
        None, "Kalibr camera.yaml of the footage: adds range and bearing to each detection"
    )
    drone_size: float = setting(
        0.5, "m, side of the cube holding the drone (flight stack: object_width)"
    )
    range_model: str = setting(
        "flightstack",
        "flightstack (the drone's code: width, no depth term), paper (+ half the drone's "
        "depth) or cube (a camera-aligned cube at the box's bearing)",
    )

    def __post_init__(self) -> None:
        check_settings(
            "detection settings",
            self,
            at_least_one=("batch", "width", "height"),
            stride=("long_side",),
            probability=("conf",),
            unit=("iou",),
            positive=("drone_size",),
            problems=[f"range_model must be one of {RANGE_MODELS}"]
            if self.range_model not in RANGE_MODELS
            else (),
        )


@dataclass
class SourceSummary:
    name: str
    frames: int = 0
    frames_with_detections: int = 0
    detections: int = 0
    corrupt_frames: int = 0
    seconds: float = 0.0  # wall clock, reading to writing
    detect_seconds: float = 0.0  # resizing, the forward passes and NMS alone
    outputs: list[str] = field(default_factory=list)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds else 0.0


@torch.no_grad()
def detect_frames(
    predict, frames: Sequence[np.ndarray], width: int, height: int, conf: float, iou: float
) -> list[np.ndarray]:
    """Per gray frame: (k, 5) [x1, y1, x2, y2 in the frame's pixels, score], clipped to it."""
    inputs = np.stack([flight_input(f, width, height) for f in frames])[:, None]
    rows = predict(to_input(torch.from_numpy(inputs), "cpu")).float().cpu()
    out = []
    for frame, d in zip(frames, postprocess(rows, conf, iou), strict=True):
        h, w = frame.shape
        d = d.numpy().astype(np.float64)
        d[:, [0, 2]] = np.clip(d[:, [0, 2]] * (w / width), 0, w)
        d[:, [1, 3]] = np.clip(d[:, [1, 3]] * (h / height), 0, h)
        out.append(d[(d[:, 2] > d[:, 0]) & (d[:, 3] > d[:, 1])])
    return out


def yolo_lines(dets: np.ndarray, width: int, height: int) -> str:
    """Detections as YOLO txt with a score column: ``0 cx cy w h score``, normalised."""
    return "".join(
        f"{format_yolo_line(0, BoxXYXY(*box), width, height)} {score:.5f}\n"
        for *box, score in dets.tolist()
    )


def annotate(frame: np.ndarray, dets: np.ndarray) -> np.ndarray:
    """The gray frame in colour with each box and its score."""
    out = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    draw_scored_boxes(out, dets, thickness=2, prefix="drone ")
    return out


def _rate(frames: Sequence[Frame], default: float = 10.0) -> float:
    """Frames per second from the time stamps (a bag has no nominal rate)."""
    span = frames[-1].time - frames[0].time if len(frames) > 1 else 0.0
    return (len(frames) - 1) / span if span > 0 else default


def _batches(frames: Iterator[Frame], size: int) -> Iterator[list[Frame]]:
    batch: list[Frame] = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def detect_source(
    source: FrameSource,
    predict,
    dcfg: DetectConfig,
    out: Path,
    jsonl,
    on_frames: Callable[[str, int, int], None] | None = None,
    camera: Camera | None = None,
) -> SourceSummary:
    """Run ``predict`` over every frame of ``source``, writing into ``out`` (see the module);
    with ``camera``, each detection is localised too."""
    summary = SourceSummary(source.name)
    labels = out / "labels" / source.name
    labels.mkdir(parents=True)
    as_video = not isinstance(source, FolderSource)
    if dcfg.save_media and not as_video:
        (out / source.name).mkdir()
    writer = None
    t0 = time.perf_counter()
    try:
        for batch in _batches(source.frames(), dcfg.batch):
            t_detect = time.perf_counter()
            dets = detect_frames(
                predict, [f.image for f in batch], dcfg.width, dcfg.height, dcfg.conf, dcfg.iou
            )
            summary.detect_seconds += time.perf_counter() - t_detect
            for frame, d in zip(batch, dets, strict=True):
                h, w = frame.image.shape
                stem = f"frame_{frame.index:06d}"
                (labels / f"{stem}.txt").write_text(yolo_lines(d, w, h))
                record = {
                    "source": source.name,
                    "frame": frame.index,
                    "time": round(frame.time, 6),
                    "boxes_xyxy_px": [[round(v, 2) for v in b[:4]] for b in d.tolist()],
                    "scores": [round(float(s), 5) for s in d[:, 4]],
                }
                if camera is not None:
                    check_camera_fits(camera, dcfg.camera, source.name, w, h)
                    loc = localize_boxes(d[:, :4], camera, dcfg.drone_size, dcfg.range_model)
                    record.update(localization_fields(loc))
                jsonl.write(json.dumps(record) + "\n")
                summary.frames += 1
                summary.detections += len(d)
                summary.frames_with_detections += bool(len(d))
                if not dcfg.save_media:
                    continue
                picture = annotate(frame.image, d)
                if not as_video:
                    (out / source.name / f"{stem}.jpg").write_bytes(encode_image(picture, ".jpg"))
                    continue
                if writer is None:
                    fps = source.fps or _rate(batch)
                    writer, video = open_video_writer(out, fps, (w, h), source.name)
                    summary.outputs.append(video.name)
                writer.write(picture)
            if on_frames:
                on_frames(source.name, summary.frames, len(source))
    finally:
        if writer is not None:
            writer.release()
    summary.seconds = time.perf_counter() - t0
    summary.corrupt_frames = source.corrupt_frames
    if dcfg.save_media and not as_video:
        summary.outputs.append(f"{source.name}/")
    return summary


def detector(weights: Path, cfg: Path, dcfg: DetectConfig, tmp: Path):
    """``weights`` as a batch -> decoded rows function at the detection settings' size, runtime,
    device and batch (a temporary ONNX file, for onnxruntime, goes in ``tmp``)."""
    return make_predictor(
        weights,
        cfg,
        width=dcfg.width,
        height=dcfg.height,
        tmp=tmp,
        runtime=dcfg.runtime,
        device=dcfg.device,
        batch=dcfg.batch,
    )


def check_camera_fits(camera: Camera, path: Path | None, source: str, width: int, height: int):
    """A camera calibrated at another resolution would give wrong bearings: refuse it."""
    if (camera.width, camera.height) != (width, height):
        raise FormatError(
            f"{path}: calibrated at {camera.width}x{camera.height}, but {source}'s frames are "
            f"{width}x{height}"
        )


def detect_source_boxes(
    source: Path,
    weights: Path,
    cfg: Path,
    dcfg: DetectConfig,
    on_frames: Callable[[str, int, int], None] | None = None,
) -> dict[int, np.ndarray]:
    """Per frame index of one source, its (k, 5) detections [x1, y1, x2, y2 px, score], kept in
    memory (nothing written): what ``vswarm localize --weights`` measures."""
    opened = open_source(Path(source), topic=dcfg.topic, same_size=False)
    dcfg = sized_to_source(dcfg, opened)
    out: dict[int, np.ndarray] = {}
    with tempfile.TemporaryDirectory(prefix="vswarm-detect-") as tmp:
        predict = detector(weights, cfg, dcfg, Path(tmp))
        for batch in _batches(opened.frames(), dcfg.batch):
            images = [f.image for f in batch]
            dets = detect_frames(predict, images, dcfg.width, dcfg.height, dcfg.conf, dcfg.iou)
            out.update((f.index, d) for f, d in zip(batch, dets, strict=True))
            if on_frames:
                on_frames(opened.name, len(out), len(opened))
    return out


def sized_to_source(dcfg: DetectConfig, source) -> DetectConfig:
    """``dcfg`` with its input fitted to the source's first frame where it names a long side
    (``data.with_input_of``)."""
    if dcfg.long_side is None:
        return dcfg
    first = next(iter(source.frames()), None)
    if first is None:
        raise FormatError(f"{source.path}: no frame to take the input's aspect from")
    h, w = first.image.shape[:2]
    return with_input_of(dcfg, w, h)


@dataclass(frozen=True)
class DetectResult:
    """What ``run_detect`` returns."""

    run_dir: Path  # runs/detect/<name>
    sources: list[SourceSummary]  # one per source, in order
    input_size: tuple[int, int]  # (width, height) of the model's input


def run_detect(
    sources: Sequence[Path],
    weights: Path,
    cfg: Path,
    dcfg: DetectConfig,
    *,
    source_names: Sequence[str] | None = None,
    on_frames: Callable[[str, int, int], None] | None = None,
    on_warning: Callable[[str], None] = lambda msg: None,
) -> DetectResult:
    """Detect in every source; returns the run folder and a summary per source. Outputs are
    named after each source's file stem, or after ``source_names`` (one per source).

    Every source is opened (and so checked) before any frame is processed; a source that
    cannot be read raises SourceError naming it, an existing run folder FormatError.
    """
    if source_names and len(source_names) != len(sources):
        raise FormatError(f"{len(source_names)} `source_names` for {len(sources)} sources")
    opened = [
        open_source(
            Path(s),
            topic=dcfg.topic,
            name=source_names[k] if source_names else None,
            same_size=False,
        )
        for k, s in enumerate(sources)
    ]
    taken = [s.name for s in opened]
    repeated = sorted({n for n in taken if taken.count(n) > 1})
    if repeated:
        raise FormatError(
            f"two sources are both named {repeated[0]!r}: give each its own (`source_names`)"
        )
    for source in opened:
        source.on_warning = on_warning
    camera = Camera.load(dcfg.camera) if dcfg.camera is not None else None
    dcfg = sized_to_source(dcfg, opened[0])  # one model input for every source
    final = dcfg.run_dir()
    with staged_folder(final) as tmp:
        predict = detector(weights, cfg, dcfg, tmp)
        with open(tmp / "detections.jsonl", "w") as jsonl:
            summaries = [
                detect_source(s, predict, dcfg, tmp, jsonl, on_frames, camera) for s in opened
            ]
        for leftover in tmp.glob("*.onnx"):  # the runtime's temporary export
            leftover.unlink()
    return DetectResult(final, summaries, (dcfg.width, dcfg.height))
