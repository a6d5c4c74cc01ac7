"""`vswarm export`: artefacts the Jetson flight stack and TensorRT load as they are (reference §7).

Formats, each written and then verified by loading it back with its own runtime and running a
fixed batch against the PyTorch model:

- ``vswarm``: ``yolov3_tiny.pt`` = ``{'model': state_dict}`` (float32, the 70 flight-stack keys,
  legacy non-zip format that torch 1.4-1.10 read) and the matching ``yolov3_tiny.cfg``.
- ``onnx``: legacy exporter at the requested opset; input ``images`` (N, 3, H, W) float32 in
  [0, 1], output ``detections`` (N, rows, 6) [cx, cy, w, h in input px, obj, cls].
- ``darknet``: ``yolov3_tiny.weights`` + ``.cfg``.
- ``torchscript``: traced; loads only in the same or a newer torch.

The run folder is assembled in a temporary folder and moved into place when every artefact has
passed, so a failed export leaves nothing half-written.
"""

from __future__ import annotations

import copy
import hashlib
import io
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from .darknet import (
    build_model,
    cfg_text,
    load_darknet_weights,
    load_model,
    parse_cfg,
    save_darknet_weights,
)
from .errors import VswarmError
from .files import atomic_write_bytes, atomic_write_text
from .formats import FormatError, write_json
from .runs import RunOutput, staged_folder
from .runtime import write_onnx
from .settings import check_settings, setting
from .sizes import LONG_SIDE_HELP, with_input_of
from .thresholds import recommended_thresholds

FORMATS = ("vswarm", "onnx", "darknet", "torchscript")
# What TensorRT 7/8 parse; the exported graph may hold nothing else. The shape operators
# (Shape, Gather, ConstantOfShape, ...) stay only in --half and --dynamic files, where the
# tracer's shape arithmetic is not folded (onnx-tensorrt lists them; not yet tried on a TX2).
TENSORRT_OPS = set(
    [
        "Conv",
        "LeakyRelu",
        "MaxPool",
        "Pad",
        "Resize",
        "Upsample",
        "Concat",
        "Sigmoid",
        "Exp",
        "Mul",
        "Add",
        "Sub",
        "Div",
        "Reshape",
        "Transpose",
        "Slice",
        "Gather",
        "Unsqueeze",
        "Squeeze",
        "Split",
        "Shape",
        "Constant",
        "ConstantOfShape",
        "Cast",
        "Identity",
    ]
)
FP32_TOLERANCE = 1e-4  # largest difference of decoded outputs (``output_difference``)
FP16_TOLERANCE = 1e-2  # the same, for --half


class ExportError(VswarmError, RuntimeError):
    """An export that cannot be made or did not verify; the message says which and why."""


@dataclass
class ExportConfig(RunOutput):
    TASK: ClassVar[str] = "export"

    formats: tuple[str, ...] = setting(FORMATS, "vswarm, onnx, darknet, torchscript")
    height: int = setting(384, "px, input height (flight stack: 384)")
    width: int = setting(512, "px, input width (flight stack: 512)")
    long_side: int | None = setting(None, LONG_SIDE_HELP)
    batch: int = setting(4, "fixed batch (one image per camera)")
    opset: int = setting(11, "ONNX opset (TensorRT 7 parses <= 11)")
    half: bool = setting(False, "ONNX with FP16 weights, FP32 input and output")
    dynamic: bool = setting(False, "ONNX with a dynamic batch")
    confidence: float | None = setting(
        None,
        "confidence_threshold to fly with (default: the F1-best one of the training run's "
        "validation, else 0.5)",
    )

    def __post_init__(self) -> None:
        check_settings(
            "export settings",
            self,
            at_least_one=("batch", "opset"),
            stride=("width", "height", "long_side"),
            problems=["confidence must lie in [0, 1]"]
            if self.confidence is not None and not 0 <= self.confidence <= 1
            else (),
        )


FLIGHT_STACK_ASPECT = (4, 3)  # its cameras' 512x384 input: the aspect `--img N` exports at


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def output_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max(1, |b|): absolute for scores, relative for pixel values, whose float32
    rounding grows with them (widths reach 1e5 px on noise input)."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    return float((np.abs(a - b) / np.maximum(1.0, np.abs(b))).max())


def detection_node_yaml(thresholds: dict) -> str:
    """object_detection_node.yaml: the flight stack's two detector parameters (reference §7),
    for ``rosparam load`` or dynamic_reconfigure."""
    return (
        f"# vswarm export: {thresholds['source']}\n"
        f"confidence_threshold: {thresholds['confidence']:g}\n"
        f"iou_threshold: {thresholds['nms_iou']:g}\n"
    )


@dataclass(frozen=True)
class ExportResult:
    """What ``export`` returns."""

    run_dir: Path  # runs/export/<name>
    manifest: dict  # as manifest.json: input, output, deploy thresholds, files with sha256


def export(
    weights: Path, cfg: Path, ecfg: ExportConfig, *, log: Callable[[str], None] | None = None
) -> ExportResult:
    """Write and verify the requested artefacts, and ``object_detection_node.yaml`` with the
    thresholds to fly with (``recommended_thresholds``). ``log`` gets a line per file verified
    (None: nothing)."""
    log = log or (lambda _: None)
    if ecfg.long_side is not None:
        ecfg = with_input_of(ecfg, *FLIGHT_STACK_ASPECT)
        log(f"input {ecfg.width}x{ecfg.height}: the long side at the flight stack's aspect, 4:3")
    unknown = [f for f in ecfg.formats if f not in FORMATS]
    if unknown:
        raise ExportError(f"unknown format {unknown[0]!r} (choose from {', '.join(FORMATS)})")
    if not 7 <= ecfg.opset <= 17:
        raise ExportError(f"opset {ecfg.opset} cannot be honoured by the legacy exporter (7-17)")
    try:
        model = load_model(weights, cfg)
        thresholds = recommended_thresholds(weights, ecfg.confidence)
    except FormatError as e:
        raise ExportError(str(e)) from e
    blocks = parse_cfg(cfg)
    x = torch.rand(
        ecfg.batch, 3, ecfg.height, ecfg.width, generator=torch.Generator().manual_seed(0)
    )
    with torch.no_grad():
        reference = model(x).numpy()
    fused = load_model(weights, cfg).fuse()
    with torch.no_grad():
        reference_fused = fused(x).numpy()
    manifest: dict = {
        "source": str(weights),
        "input": {
            "name": "images",
            "shape": [ecfg.batch, 3, ecfg.height, ecfg.width],
            "layout": "NCHW float32 in [0, 1], gray replicated to 3 channels",
        },
        "output": {
            "name": "detections",
            "shape": list(reference.shape),
            "layout": "[cx, cy, w, h in input px, obj, cls]; score = obj * cls",
        },
        "deploy": thresholds,
        "files": [],
    }
    final = ecfg.run_dir()
    with staged_folder(final) as tmp:
        for fmt in ecfg.formats:
            job = ExportJob(model, fused, blocks, x, reference, reference_fused, tmp, ecfg)
            entries = EXPORTERS[fmt](job)
            for e in entries:
                log(f"{fmt}: {e['file']} verified, largest difference {e['max_difference']:.2e}")
            if fmt == "torchscript":
                log(f"warning: the TorchScript file needs torch {torch.__version__} or newer")
            manifest["files"] += entries
        for e in manifest["files"]:
            e["sha256"] = _sha256(tmp / e["file"])
        atomic_write_text(tmp / "object_detection_node.yaml", detection_node_yaml(thresholds))
        log(
            f"object_detection_node.yaml: confidence_threshold {thresholds['confidence']:g}, "
            f"iou_threshold {thresholds['nms_iou']:g} ({thresholds['source']})"
        )
        write_json(tmp / "manifest.json", manifest)
    return ExportResult(final, manifest)


@dataclass(frozen=True)
class ExportJob:
    """What every exporter works from: the model as loaded and BN-fused, its cfg blocks, the
    check input and both models' outputs on it, the folder to write into and the settings."""

    model: nn.Module
    fused: nn.Module
    blocks: list
    x: torch.Tensor  # the check input, (batch, 3, height, width)
    reference: np.ndarray  # model(x)
    reference_fused: np.ndarray  # fused(x)
    folder: Path
    settings: ExportConfig


def _check(fmt: str, diff: float, limit: float) -> None:
    if not diff < limit:
        raise ExportError(f"{fmt}: outputs differ from PyTorch by {diff:.3g} (limit {limit:g})")


def _vswarm(job: ExportJob) -> list[dict]:
    model, blocks, x, reference_fused, tmp = (
        job.model,
        job.blocks,
        job.x,
        job.reference_fused,
        job.folder,
    )
    state = {
        k: v.detach().float() if v.is_floating_point() else v for k, v in model.state_dict().items()
    }
    buffer = io.BytesIO()
    torch.save({"model": state}, buffer, _use_new_zipfile_serialization=False)
    atomic_write_bytes(tmp / "yolov3_tiny.pt", buffer.getvalue())
    atomic_write_text(tmp / "yolov3_tiny.cfg", cfg_text(blocks))
    # The flight stack's loader: Darknet(cfg), strict load_state_dict, fuse.
    loaded = torch.load(tmp / "yolov3_tiny.pt", map_location="cpu", weights_only=True)["model"]
    check = build_model(tmp / "yolov3_tiny.cfg")
    check.load_state_dict(loaded, strict=True)
    check.eval().fuse()
    with torch.no_grad():
        diff = output_difference(check(x).numpy(), reference_fused)
    _check("vswarm", diff, FP32_TOLERANCE)
    return [
        {"format": "vswarm", "file": "yolov3_tiny.pt", "max_difference": diff},
        {"format": "vswarm", "file": "yolov3_tiny.cfg", "max_difference": diff},
    ]


class _Half(nn.Module):
    """FP16 weights behind FP32 inputs and outputs."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model.half()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x.half()).float()


def fold_shape_arithmetic(path: Path):
    """Rewrite the ONNX file ``path`` with onnxruntime's basic optimisations, which apply to every
    runtime and keep to standard operators, and return the rewritten graph: the shape arithmetic
    the tracer records even at fixed shapes (Shape, Gather, Unsqueeze, Cast, and ConstantOfShape
    for ZeroPad2d's pads at opset 11) folds into constants, leaving a static graph for TensorRT's
    parser."""
    import onnx
    import onnxruntime

    folded = path.with_name(path.stem + ".folded.onnx")
    options = onnxruntime.SessionOptions()
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_BASIC
    options.optimized_model_filepath = str(folded)
    onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    graph = onnx.load(str(folded))
    folded.unlink()
    # onnxruntime declares its own operator domains too; no node uses them
    standard = [o for o in graph.opset_import if o.domain in ("", "ai.onnx")]
    del graph.opset_import[:]
    graph.opset_import.extend(standard)
    onnx.save(graph, str(path))
    return graph


def _onnx(job: ExportJob) -> list[dict]:
    import onnx
    import onnxruntime

    fused, x, reference_fused, ecfg = job.fused, job.x, job.reference_fused, job.settings
    path = job.folder / "yolov3_tiny.onnx"
    net = _Half(copy.deepcopy(fused)) if ecfg.half else fused
    write_onnx(net, x, path, ecfg.opset, ecfg.dynamic)
    # Not for --half: folding would cast the FP16 weights back to FP32 constants.
    graph = onnx.load(str(path)) if ecfg.half else fold_shape_arithmetic(path)
    onnx.checker.check_model(graph)
    opset = max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx"))
    if opset != ecfg.opset:
        raise ExportError(f"onnx: the file declares opset {opset}, {ecfg.opset} was asked for")
    ops = sorted({n.op_type for n in graph.graph.node})
    foreign = [o for o in ops if o not in TENSORRT_OPS]
    if foreign:
        raise ExportError(f"onnx: operators TensorRT 7/8 do not parse: {foreign}")
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = session.run(["detections"], {"images": x.numpy()})[0]
    diff = output_difference(out, reference_fused)
    _check(
        "onnx (fp16)" if ecfg.half else "onnx",
        diff,
        FP16_TOLERANCE if ecfg.half else FP32_TOLERANCE,
    )
    return [
        {
            "format": "onnx",
            "file": path.name,
            "opset": opset,
            "operators": ops,
            "dynamic_batch": ecfg.dynamic,
            "half": ecfg.half,
            "max_difference": diff,
        }
    ]


def _darknet(job: ExportJob) -> list[dict]:
    model, blocks, x, reference, tmp = job.model, job.blocks, job.x, job.reference, job.folder
    save_darknet_weights(model, tmp / "yolov3_tiny.weights")
    cfg_path = tmp / "yolov3_tiny.cfg"
    if not cfg_path.exists():
        atomic_write_text(cfg_path, cfg_text(blocks))
    check = build_model(cfg_path)
    report = load_darknet_weights(check, tmp / "yolov3_tiny.weights")
    if report.skipped or report.absent:
        raise ExportError(f"darknet: the written file did not load whole ({report.summary()})")
    with torch.no_grad():
        diff = output_difference(check.eval()(x).numpy(), reference)
    _check("darknet", diff, FP32_TOLERANCE)
    entries = [{"format": "darknet", "file": "yolov3_tiny.weights", "max_difference": diff}]
    if "vswarm" not in job.settings.formats:
        entries.append({"format": "darknet", "file": "yolov3_tiny.cfg", "max_difference": diff})
    return entries


def _torchscript(job: ExportJob) -> list[dict]:
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(job.fused, job.x)
    path = job.folder / "yolov3_tiny.torchscript"
    traced.save(str(path))
    with torch.no_grad():
        diff = output_difference(torch.jit.load(str(path))(job.x).numpy(), job.reference_fused)
    _check("torchscript", diff, FP32_TOLERANCE)
    return [
        {
            "format": "torchscript",
            "file": path.name,
            "torch": torch.__version__,
            "max_difference": diff,
        }
    ]


EXPORTERS = {"vswarm": _vswarm, "onnx": _onnx, "darknet": _darknet, "torchscript": _torchscript}


def check_formats(names: str) -> tuple[str, ...]:
    formats = tuple(n.strip() for n in names.split(",") if n.strip())
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ExportError(f"unknown format {unknown[0]!r} (choose from {', '.join(FORMATS)})")
    return formats
