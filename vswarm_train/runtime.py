"""Runtimes for a trained detector: the ONNX writer, and functions from an input batch to decoded
rows (N, rows, 6) [cx, cy, w, h in input px, obj, cls] run by PyTorch or onnxruntime. Evaluation,
detection and export use them alike."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from .darknet import load_model
from .errors import VswarmError
from .sizes import stride_multiple


class EvalError(VswarmError, RuntimeError):
    """Weights, runtime or device that cannot be evaluated; the message names the problem."""


def write_onnx(
    net: nn.Module, x: torch.Tensor, path: Path, opset: int = 11, dynamic_batch: bool = False
) -> None:
    """``net`` traced on ``x`` by the legacy exporter (TensorRT-friendly): input ``images``,
    output ``detections``, a fixed spatial size (the decode grids are constants)."""
    dynamic = {"images": {0: "batch"}, "detections": {0: "batch"}} if dynamic_batch else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            net,
            (x,),
            str(path),
            opset_version=opset,
            input_names=["images"],
            output_names=["detections"],
            dynamic_axes=dynamic,
            dynamo=False,
        )


def onnx_predictor(path: Path, device: str = "cpu") -> Callable[[torch.Tensor], torch.Tensor]:
    """A function from an input batch to decoded rows, running ``path`` with onnxruntime
    (CUDAExecutionProvider for a ``cuda`` device)."""
    import onnxruntime

    provider = "CUDAExecutionProvider" if device.startswith("cuda") else "CPUExecutionProvider"
    if provider not in onnxruntime.get_available_providers():
        raise EvalError(f"{path}: onnxruntime here has no {provider} (device {device})")
    try:
        session = onnxruntime.InferenceSession(str(path), providers=[provider])
    except Exception as e:  # onnxruntime raises its own exception types for a bad file
        raise EvalError(f"{path}: onnxruntime cannot load it ({e})") from e
    fixed = session.get_inputs()[0].shape[0]  # an int for a fixed-batch file

    def predict(x: torch.Tensor) -> torch.Tensor:
        n = len(x)
        if isinstance(fixed, int) and n < fixed:  # a short last batch: pad, then drop the pad
            x = torch.cat([x, x[-1:].expand(fixed - n, -1, -1, -1)])
        return torch.from_numpy(session.run(None, {"images": x.cpu().numpy()})[0][:n])

    predict.input_shape = tuple(session.get_inputs()[0].shape)
    return predict


RUNTIMES = ("pytorch", "onnxruntime")


def latency_ms(
    predict, batch: int, width: int, height: int, repeats: int = 20, warmup: int = 5
) -> list[float]:
    """Per-batch latencies (ms) of ``predict`` on random input, after ``warmup`` runs (a fresh
    onnxruntime session is slow on its first few); the output is copied to the host, so a CUDA
    run is timed to its end."""
    x = torch.rand(batch, 3, height, width)
    for _ in range(warmup):
        predict(x).cpu()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        predict(x).cpu()
        out.append((time.perf_counter() - t0) * 1000)
    return out


def torch_device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise EvalError(f"`device` {name!r}: {e}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise EvalError(f"`device` {name}: CUDA is not available (torch {torch.__version__})")
    return device


def make_predictor(
    weights: Path,
    cfg: Path,
    *,
    width: int,
    height: int,
    tmp: Path,
    runtime: str = "pytorch",
    device: str = "cpu",
    batch: int = 4,
):
    """A batch -> decoded rows function for ``weights`` on ``device`` and ``runtime``.

    ``.onnx`` runs with onnxruntime and must have been exported at the padded input size; any
    other file is loaded into a fused model and run by PyTorch, or exported to a temporary ONNX
    file at (``width``, ``height``) with a fixed ``batch`` in ``tmp`` for onnxruntime.
    """
    weights = Path(weights)
    if runtime not in RUNTIMES:
        raise EvalError(f"unknown runtime {runtime!r} (choose from {', '.join(RUNTIMES)})")
    if not weights.exists():
        raise EvalError(f"{weights}: no such file")
    padded = (stride_multiple(height), stride_multiple(width))
    if weights.suffix == ".onnx":
        predict = onnx_predictor(weights, device)
        if tuple(predict.input_shape[2:]) != padded:
            h, w = predict.input_shape[2:]
            raise EvalError(
                f"{weights}: exported for {w}x{h} input, asked for {width}x{height} (runs as "
                f"{padded[1]}x{padded[0]}); an ONNX file has one input size"
            )
        return predict
    model = load_model(weights, cfg).fuse()
    if runtime == "onnxruntime":
        path = tmp / f"{weights.stem}_{padded[1]}x{padded[0]}.onnx"
        write_onnx(model, torch.rand(batch, 3, *padded), path)
        return onnx_predictor(path, device)
    target = torch_device(device)
    model.to(target)
    return lambda x: model(x.to(target))
