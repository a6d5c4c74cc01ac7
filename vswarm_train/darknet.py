"""Darknet files: ``.cfg`` parse and write, ``.weights`` read and write.

``.cfg`` is a list of ``[section]`` blocks of ``key=value`` lines; the first is ``[net]``. A
parsed cfg is ``list[dict[str, str]]`` with the section name under ``"type"``.

``.weights`` (reference §7): a 20-byte header (int32 major, minor, revision; int64 images seen
when major * 10 + minor >= 2, else int32), then little-endian float32, for each convolution in
order: with batch norm, beta, gamma, running mean, running variance, then the weights (C order);
without, bias then weights.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .files import atomic_write_bytes
from .formats import FormatError
from .model import Darknet

Block = dict[str, str]


def parse_cfg_text(text: str, source: str = "<cfg>") -> list[Block]:
    blocks: list[Block] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                raise FormatError(f"{source}:{lineno}: unclosed section {line!r}")
            blocks.append({"type": line[1:-1].strip()})
            continue
        if "=" not in line or not blocks:
            raise FormatError(f"{source}:{lineno}: expected key=value inside a section: {line!r}")
        key, value = line.split("=", 1)
        blocks[-1][key.strip()] = value.strip()
    if not blocks or blocks[0]["type"] != "net":
        raise FormatError(f"{source}: a Darknet cfg starts with a [net] section")
    return blocks


def parse_cfg(path: Path) -> list[Block]:
    """Parse a Darknet ``.cfg`` file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    return parse_cfg_text(text, str(path))


def cfg_text(blocks: list[Block]) -> str:
    out = []
    for block in blocks:
        out.append(f"[{block['type']}]")
        out += [f"{k}={v}" for k, v in block.items() if k != "type"]
        out.append("")
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# .weights


@dataclass(frozen=True)
class ConvSpec:
    """What a convolution stores in a ``.weights`` file."""

    index: int  # module index in the cfg (without [net])
    in_channels: int
    out_channels: int
    kernel: int
    batch_norm: bool

    @property
    def floats(self) -> int:
        weights = self.out_channels * self.in_channels * self.kernel * self.kernel
        return weights + (4 if self.batch_norm else 1) * self.out_channels


@dataclass
class WeightsFile:
    """A parsed ``.weights`` header and its float32 payload."""

    version: tuple[int, int, int]
    seen: int
    values: np.ndarray  # float32, flat


def read_weights(path: Path) -> WeightsFile:
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    if len(data) < 16:
        raise FormatError(f"{path}: too short for a Darknet .weights header ({len(data)} bytes)")
    major, minor, revision = struct.unpack_from("<3i", data, 0)
    if major * 10 + minor >= 2 and major < 1000 and minor < 1000:
        (seen,) = struct.unpack_from("<q", data, 12)
        offset = 20
    else:
        (seen,) = struct.unpack_from("<i", data, 12)
        offset = 16
    if (len(data) - offset) % 4:
        raise FormatError(f"{path}: payload of {len(data) - offset} bytes is not float32s")
    values = np.frombuffer(data, dtype="<f4", offset=offset)
    return WeightsFile((major, minor, revision), seen, values)


def write_weights(path: Path, arrays: list[np.ndarray], seen: int = 0) -> None:
    """Write float32 ``arrays`` (already in Darknet order) under a 0.2.5 header."""
    header = struct.pack("<3iq", 0, 2, 5, seen)
    body = b"".join(np.ascontiguousarray(a, dtype="<f4").tobytes() for a in arrays)
    atomic_write_bytes(path, header + body)


@dataclass
class TransferReport:
    """What a weights file filled: from our ``.pt``, every tensor (``tensors``); from a Darknet
    file, the convolutions of the cfg's shape, not those of another (the heads of another
    class count: skipped, their floats kept for ``load_head_rows``) nor those past its end."""

    source_out_channels: dict[int, int] = field(default_factory=dict)  # head index -> file's
    loaded: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    absent: list[int] = field(default_factory=list)  # past the end of a truncated file
    # index -> the file's floats of each skipped convolution (bias, then weight: no BN)
    skipped_floats: dict[int, np.ndarray] = field(default_factory=dict, repr=False)
    tensors: int = 0  # from a .pt checkpoint: all of them

    def summary(self) -> str:
        if self.tensors:
            return f"all {self.tensors} tensors"
        parts = [f"loaded {len(self.loaded)} convolutions"]
        if self.skipped:
            shapes = ", ".join(
                f"{i} ({self.source_out_channels[i]} filters in the file)" for i in self.skipped
            )
            parts.append(f"skipped by shape: {shapes}")
        if self.absent:
            parts.append(f"not in the file (left as initialised): {self.absent}")
        return "; ".join(parts)


def plan_layout(specs: list[ConvSpec], total: int, path: Path) -> list[ConvSpec | None]:
    """The convolutions as the file stores them.

    The file may come from the same cfg (every shape equal), from one with another class count
    (the linear heads before each [yolo] differ in out channels: solved from the file size), or
    be truncated after some layer (``yolov3-tiny.conv.15``). Returns, per spec, the file's spec
    or None when the file ends before it.
    """
    heads = [s for s in specs if not s.batch_norm]
    body = sum(s.floats for s in specs if s.batch_norm)
    if total == sum(s.floats for s in specs):
        return list(specs)
    per_filter = sum(s.in_channels * s.kernel * s.kernel + 1 for s in heads)
    if heads and (total - body) > 0 and (total - body) % per_filter == 0:
        filters = (total - body) // per_filter
        return [
            s if s.batch_norm else ConvSpec(s.index, s.in_channels, filters, s.kernel, False)
            for s in specs
        ]
    layout: list[ConvSpec | None] = []
    used = 0
    for s in specs:
        if used + s.floats <= total:
            layout.append(s)
            used += s.floats
        else:
            layout.append(None)
    if used != total:
        raise FormatError(
            f"{path}: {total} float32 values match neither this cfg "
            f"({sum(s.floats for s in specs)}) nor it with other head sizes nor a truncation"
        )
    return layout


# ---------------------------------------------------------------------------------------------
# Between a model and a .weights file


def build_model(cfg: Path) -> Darknet:
    """A ``model.Darknet`` from a ``.cfg`` file."""
    try:
        return Darknet(parse_cfg(cfg))
    except (KeyError, ValueError) as e:
        raise FormatError(f"{cfg}: cannot build the network ({e})") from e


def conv_specs(model: Darknet) -> list[ConvSpec]:
    specs = []
    for i, module in enumerate(model.module_list):
        if isinstance(module, nn.Sequential) and hasattr(module, "Conv2d"):
            conv = module.Conv2d
            specs.append(
                ConvSpec(
                    i,
                    conv.in_channels,
                    conv.out_channels,
                    conv.kernel_size[0],
                    hasattr(module, "BatchNorm2d"),
                )
            )
    return specs


def load_darknet_weights(model: Darknet, path: Path) -> TransferReport:
    """Fill ``model`` from a Darknet ``.weights`` file; convolutions whose shape differs in the
    file (the heads of an 80-class file in a 1-class model) are skipped, by shape, not streamed
    into the wrong layers. Returns what was loaded and skipped."""
    report = TransferReport()
    with torch.no_grad():
        for spec, stored, chunk in file_convolutions(model, path):
            if stored is None:
                report.absent.append(spec.index)
                continue
            if stored != spec:
                report.source_out_channels[spec.index] = stored.out_channels
                report.skipped.append(spec.index)
                # a copy: a view would keep the whole file's floats alive with the report
                report.skipped_floats[spec.index] = chunk.copy()
                continue
            module = model.module_list[spec.index]
            tensors = _darknet_order(module)
            start = 0
            for t in tensors:
                n = t.numel()
                t.copy_(torch.from_numpy(chunk[start : start + n].copy()).view_as(t))
                start += n
            report.loaded.append(spec.index)
    if report.skipped:
        model.initialise_heads()
    return report


def file_convolutions(model: Darknet, path: Path):
    """Per convolution of ``model``, in order: (its spec, the file's spec for it or None where
    the file ends before it, the file's floats for it or None), as ``plan_layout`` reads
    ``path``."""
    wf = read_weights(path)
    specs = conv_specs(model)
    offset = 0
    for spec, stored in zip(specs, plan_layout(specs, len(wf.values), path), strict=True):
        if stored is None:
            yield spec, None, None
            continue
        yield spec, stored, wf.values[offset : offset + stored.floats]
        offset += stored.floats


def load_head_rows(model: Darknet, report: TransferReport) -> str | None:
    """Start each head (the convolution before a [yolo] layer) that a Darknet file held for
    another class count (the COCO file's 255 = 3 anchors x (5 + 80) filters; ``report``, from
    ``load_darknet_weights``, kept its floats) from the file's box and objectness filters: per
    anchor, tx, ty, tw, th and obj, weights and bias, into channels a * (5 + C) + k, k < 5
    (reference §2's layout); the class filters stay as ``initialise_heads`` set them
    (probability 1). Filter a goes to anchor a of the cfg's mask, whatever anchor the file was
    trained for: the COCO file's stride-16 head was trained with mask 1,2,3
    (ultralytics/yolov3#421), ours has the paper's 0,1,2, so its tw, th start that head's boxes
    at 10/23, 23/37 and 37/81 of the file's sizes; the short recipe's gain (README section 5)
    was measured so. Returns one line saying what it filled; None where nothing was (a ``.pt``
    checkpoint, whose heads ``load_weights_into`` loads whole or refuses; a file of the cfg's
    own heads)."""
    yolo_of = dict(zip(model.head_indices(), model.yolo_layers, strict=True))
    filled = []
    with torch.no_grad():
        for index in report.skipped:
            if index not in yolo_of:
                continue
            na = yolo_of[index].na
            n = report.source_out_channels[index]
            conv = model.module_list[index].Conv2d
            theirs, ours = n // na, conv.out_channels // na
            if n % na or theirs < 5:
                continue
            chunk = report.skipped_floats[index]
            bias = torch.from_numpy(chunk[:n]).view(na, theirs)
            weight = torch.from_numpy(chunk[n:]).view(na, theirs, -1)
            conv.bias.view(na, ours)[:, :5].copy_(bias[:, :5])
            conv.weight.view(na, ours, -1)[:, :5].copy_(weight[:, :5])
            filled.append(f"{index} ({theirs} filters an anchor in the file)")
    if not filled:
        return None
    return (
        f"heads {', '.join(filled)}: box and objectness filters from the file, class filters "
        "initialised"
    )


def _darknet_order(module: nn.Sequential) -> list[torch.Tensor]:
    conv = module.Conv2d
    if hasattr(module, "BatchNorm2d"):
        bn = module.BatchNorm2d
        return [bn.bias, bn.weight, bn.running_mean, bn.running_var, conv.weight]
    return [conv.bias, conv.weight]


def save_darknet_weights(model: Darknet, path: Path, seen: int = 0) -> None:
    """Write ``model`` as a Darknet ``.weights`` file (header 0.2.5, ``seen`` images)."""
    arrays = []
    for spec in conv_specs(model):
        for t in _darknet_order(model.module_list[spec.index]):
            arrays.append(t.detach().float().cpu().numpy().ravel())
    write_weights(path, arrays, seen)


_TORCH_BOILERPLATE = ("Weights only load failed", "Please file an issue", "Check the documentation")


def load_tensor_file(path: Path) -> Any:
    """``torch.load`` with ``weights_only=True``: tensors and plain types, never code. A file
    that is no checkpoint, or whose pickle asks to call something outside torch's allow-list
    (``os.system`` and the like), is refused with a FormatError naming it and the reason."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except Exception as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        reason = [
            line.removeprefix("WeightsUnpickler error: ")
            for line in lines
            if not line.startswith(_TORCH_BOILERPLATE)
        ]
        detail = "; ".join(r for r in reason if r) or type(e).__name__
        raise FormatError(
            f"{path}: not a checkpoint of plain tensors, not loaded ({detail})"
        ) from e


def load_weights_into(model: Darknet, weights: Path, cfg_name: str = "the cfg") -> TransferReport:
    """Fill ``model`` from our ``.pt`` (EMA weights when present, float32) or any other file as
    Darknet ``.weights`` (``.weights``, ``.conv.15``...); returns what was loaded.

    A checkpoint that does not match names the first mismatched tensor.
    """
    weights = Path(weights)
    if not weights.exists():
        raise FormatError(f"{weights}: weights file not found")
    if weights.suffix != ".pt":
        return load_darknet_weights(model, weights)
    state = load_tensor_file(weights)
    sd = (state.get("ema") or state.get("model")) if isinstance(state, dict) else None
    if not isinstance(sd, dict):
        raise FormatError(f"{weights}: holds no 'model' or 'ema' state dict")
    expected = model.state_dict()
    for key, tensor in expected.items():
        if key not in sd:
            raise FormatError(f"{weights}: does not match {cfg_name}: {key} is missing")
        if tuple(sd[key].shape) != tuple(tensor.shape):
            raise FormatError(
                f"{weights}: does not match {cfg_name}: {key} is {tuple(sd[key].shape)} "
                f"in the file, {tuple(tensor.shape)} in the cfg"
            )
    extra = sorted(set(sd) - set(expected))
    if extra:
        raise FormatError(f"{weights}: does not match {cfg_name}: unexpected {extra[0]}")
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd.items()})
    return TransferReport(tensors=len(sd))


def load_model(weights: Path, cfg: Path) -> Darknet:
    """A float32 eval model built from ``cfg`` and filled by ``load_weights_into``."""
    model = build_model(cfg)
    load_weights_into(model, weights, str(cfg))
    return model.eval()
