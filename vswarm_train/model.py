"""YOLOv3-tiny (and the Darknet layer types it needs) as the vswarm flight stack names it.

Built from parsed Darknet cfg blocks (``darknet.parse_cfg``). Module and parameter names follow
ultralytics/yolov3 v7 ``models.py``, which the flight stack vendors, so a state dict saved here
loads there with a strict ``load_state_dict``: ``module_list.N.Conv2d.weight``,
``module_list.N.BatchNorm2d.{weight,bias,running_mean,running_var,num_batches_tracked}`` and, for
the linear heads, ``module_list.N.Conv2d.{weight,bias}`` (reference §7).

Layer types: convolutional, maxpool, route, upsample, yolo, and shortcut (for ``yolov3.cfg``).

Head layout: channel ``a * (5 + classes) + k``, k in [tx, ty, tw, th, obj, cls...]. Training
mode returns the raw head outputs, one (N, anchors, H, W, 5 + classes) tensor per [yolo] layer;
eval mode returns (N, rows, 5 + classes) decoded rows [cx, cy, w, h in input pixels, obj, cls],
layer by layer, anchor-major (2880 rows at 384x512).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

Block = dict[str, str]

CLASS_BIAS = 20.0  # sigmoid(20) == 1.0 in float32: with one class, score = objectness
OBJECTNESS_BIAS = -4.5  # initial objectness logit (reference §2)


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.replace(" ", "").split(",") if v]


class Route(nn.Module):
    """Concatenate the outputs of earlier layers along channels."""

    def __init__(self, layers: Sequence[int]):
        super().__init__()
        self.layers = list(layers)

    def forward(self, x: torch.Tensor, outputs: list[torch.Tensor]) -> torch.Tensor:
        parts = [outputs[i] for i in self.layers]
        return parts[0] if len(parts) == 1 else torch.cat(parts, 1)


class Shortcut(nn.Module):
    """Add the output of an earlier layer (residual), as in yolov3.cfg."""

    def __init__(self, source: int):
        super().__init__()
        self.source = source

    def forward(self, x: torch.Tensor, outputs: list[torch.Tensor]) -> torch.Tensor:
        return x + outputs[self.source]


class YoloLayer(nn.Module):
    """Reshape a head's output; in eval mode also decode it to boxes in input pixels."""

    def __init__(self, anchors: Sequence[tuple[float, float]], classes: int, stride: int):
        super().__init__()
        self.register_buffer(
            "anchors", torch.tensor(anchors, dtype=torch.float32), persistent=False
        )
        self.na = len(anchors)
        self.no = 5 + classes
        self.stride = stride

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        n, _, ny, nx = p.shape
        p = p.view(n, self.na, self.no, ny, nx).permute(0, 1, 3, 4, 2).contiguous()
        if self.training:
            return p
        return decode(p, self.anchors, self.stride).view(n, -1, self.no)


def decode(p: torch.Tensor, anchors_px: torch.Tensor, stride: int) -> torch.Tensor:
    """Raw (N, A, H, W, 5 + C) head output to [cx, cy, w, h (input px), obj, cls...].

    xy = (sigmoid(t_xy) + cell) * stride; wh = exp(t_wh) * anchor; obj and cls sigmoid.
    """
    _, _, ny, nx, _ = p.shape
    # Built in numpy so that an exported graph holds the grid as a constant (TensorRT 7 parses
    # no Range/Expand); the batch size stays free.
    xs, ys = np.meshgrid(np.arange(int(nx), dtype=np.float32), np.arange(int(ny), dtype=np.float32))
    grid = torch.from_numpy(np.stack((xs, ys), -1)[None, None]).to(p.device, p.dtype)
    xy = (torch.sigmoid(p[..., :2]) + grid) * stride
    wh = torch.exp(p[..., 2:4]) * anchors_px.to(p.dtype).view(1, -1, 1, 1, 2)
    return torch.cat((xy, wh, torch.sigmoid(p[..., 4:])), -1)


class Darknet(nn.Module):
    """A network from Darknet cfg blocks (the first is [net])."""

    def __init__(self, blocks: Sequence[Block], in_channels: int = 3):
        super().__init__()
        self.blocks = [dict(b) for b in blocks]
        self.module_list = nn.ModuleList()
        self.yolo_indices: list[int] = []
        self.routes: set[int] = set()  # layers whose outputs later layers read
        channels = [in_channels]  # channels[i + 1] = output channels of layer i
        stride, strides = 1, [1]
        for i, block in enumerate(self.blocks[1:]):
            kind = block["type"]
            out_ch = channels[-1]
            if kind == "convolutional":
                bn = int(block.get("batch_normalize", 0)) == 1
                out_ch, k = int(block["filters"]), int(block["size"])
                s = int(block.get("stride", 1))
                pad = k // 2 if int(block.get("pad", 0)) else 0
                module = nn.Sequential()
                module.add_module("Conv2d", nn.Conv2d(channels[-1], out_ch, k, s, pad, bias=not bn))
                if bn:
                    module.add_module(
                        "BatchNorm2d", nn.BatchNorm2d(out_ch, momentum=0.03, eps=1e-4)
                    )
                activation = block.get("activation", "linear")
                if activation == "leaky":
                    module.add_module("activation", nn.LeakyReLU(0.1, inplace=True))
                elif activation != "linear":
                    raise ValueError(f"layer {i}: activation {activation!r} is not supported")
                stride *= s
            elif kind == "maxpool":
                k, s = int(block["size"]), int(block["stride"])
                pool = nn.MaxPool2d(kernel_size=k, stride=s, padding=(k - 1) // 2)
                if k == 2 and s == 1:  # keep the size: pad right and bottom by one
                    module = nn.Sequential()
                    module.add_module("ZeroPad2d", nn.ZeroPad2d((0, 1, 0, 1)))
                    module.add_module("MaxPool2d", pool)
                else:
                    module = pool
                stride *= s
            elif kind == "upsample":
                module = nn.Upsample(scale_factor=int(block["stride"]), mode="nearest")
                stride //= int(block["stride"])
            elif kind == "route":
                layers = [j if j >= 0 else i + j for j in _ints(block["layers"])]
                module = Route(layers)
                self.routes.update(layers)
                out_ch = sum(channels[j + 1] for j in layers)
                stride = strides[layers[0] + 1]
            elif kind == "shortcut":
                source = int(block["from"])
                source = source if source >= 0 else i + source
                module = Shortcut(source)
                self.routes.add(source)
            elif kind == "yolo":
                mask = _ints(block["mask"])
                pairs = _ints(block["anchors"])
                anchors = [(float(pairs[2 * m]), float(pairs[2 * m + 1])) for m in mask]
                module = YoloLayer(anchors, int(block["classes"]), stride)
                self.yolo_indices.append(i)
            else:
                raise ValueError(f"layer {i}: Darknet layer type [{kind}] is not supported")
            self.module_list.append(module)
            channels.append(out_ch)
            strides.append(stride)
        self.initialise_heads()

    @property
    def yolo_layers(self) -> list[YoloLayer]:
        return [self.module_list[i] for i in self.yolo_indices]

    def head_indices(self) -> list[int]:
        """The linear convolutions right before each [yolo] layer."""
        return [i - 1 for i in self.yolo_indices]

    def body_parameters(self) -> list[nn.Parameter]:
        """Every parameter but the heads' (``head_indices``): what ``heads_first`` holds still."""
        heads = {id(p) for i in self.head_indices() for p in self.module_list[i].parameters()}
        return [p for p in self.parameters() if id(p) not in heads]

    @torch.no_grad()
    def initialise_heads(self) -> None:
        """Objectness bias -4.5; with one class, class weights 0 and bias 20 (probability 1).

        Done under no_grad on the parameters themselves (the original's in-place edit of a
        view silently does nothing on torch >= 1.8).
        """
        for head, yolo in zip(self.head_indices(), self.yolo_layers, strict=True):
            conv = self.module_list[head].Conv2d
            b = conv.bias.view(yolo.na, yolo.no)
            b[:, 4] = OBJECTNESS_BIAS
            if yolo.no == 6:
                w = conv.weight.view(yolo.na, yolo.no, -1)
                w[:, 5] = 0.0
                b[:, 5] = CLASS_BIAS

    def forward(self, x: torch.Tensor):
        outputs: list[torch.Tensor | None] = []
        heads = []
        for i, module in enumerate(self.module_list):
            x = module(x, outputs) if isinstance(module, Route | Shortcut) else module(x)
            if isinstance(module, YoloLayer):
                heads.append(x)
            outputs.append(x if i in self.routes else None)  # keep only what routes read
        if self.training:
            return heads
        return torch.cat(heads, 1)

    @torch.no_grad()
    def fuse(self) -> Darknet:
        """Fold every BatchNorm into its convolution, in place (inference only); returns self."""
        for i, module in enumerate(self.module_list):
            if isinstance(module, nn.Sequential) and hasattr(module, "BatchNorm2d"):
                conv, bn = module.Conv2d, module.BatchNorm2d
                fused = nn.Conv2d(
                    conv.in_channels,
                    conv.out_channels,
                    conv.kernel_size,
                    conv.stride,
                    conv.padding,
                    bias=True,
                ).to(conv.weight.device)
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
                fused.bias.copy_(bn.bias - bn.running_mean * scale)
                new = nn.Sequential()
                new.add_module("Conv2d", fused)
                if hasattr(module, "activation"):
                    new.add_module("activation", module.activation)
                self.module_list[i] = new
        return self


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def flops_per_image(model: Darknet, height: int, width: int) -> float:
    """Multiply-adds x 2 of the convolutions for one (height, width) input."""
    total = 0.0
    hooks = []

    def hook(module: nn.Conv2d, _inputs, output: torch.Tensor) -> None:
        nonlocal total
        k = module.kernel_size[0] * module.kernel_size[1]
        total += 2.0 * output.numel() / output.shape[0] * module.in_channels * k

    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(hook))
    was_training = model.training
    model.eval()
    with torch.no_grad():
        model(torch.zeros(1, 3, height, width))
    model.train(was_training)
    for h in hooks:
        h.remove()
    return total


def output_rows(model: Darknet, height: int, width: int) -> int:
    """Decoded rows per image: anchors x cells summed over the [yolo] layers."""
    return sum(
        y.na * math.ceil(height / y.stride) * math.ceil(width / y.stride) for y in model.yolo_layers
    )
