"""How the weights move: the optimiser and its parameter groups, the cosine learning rate, the
warm-up, the model EMA and the epoch at which mosaic stops (reference §3-§4)."""

from __future__ import annotations

import copy
import dataclasses
import math

import torch
from torch import nn

from .data import AugmentConfig
from .train_config import Hyp


def cosine_lr_factor(epoch: float, epochs: int, lrf: float) -> float:
    """lr(e) / lr0 = f + (1 - f) (1 + cos(pi e / E)) / 2 (reference §5)."""
    return lrf + (1 - lrf) * (1 + math.cos(math.pi * epoch / epochs)) / 2


def make_optimizer(model: nn.Module, hyp: Hyp) -> torch.optim.Optimizer:
    """Three groups: BN weights (no decay), conv weights (decay), biases.

    SGD Nesterov (the paper), or AdamW with beta1 = ``momentum`` (Ultralytics' choice for
    short runs, where a few dozen SGD steps barely move the weights).
    """
    bn, weights, biases = [], [], []
    for name, p in model.named_parameters():
        if name.endswith(".bias"):
            biases.append(p)
        elif "BatchNorm2d" in name:
            bn.append(p)
        else:
            weights.append(p)
    if hyp.optimizer == "adamw":
        opt = torch.optim.AdamW(bn, lr=hyp.lr0, betas=(hyp.momentum, 0.999), weight_decay=0.0)
    else:
        opt = torch.optim.SGD(bn, lr=hyp.lr0, momentum=hyp.momentum, nesterov=True)
    opt.add_param_group({"params": weights, "weight_decay": hyp.weight_decay})
    opt.add_param_group({"params": biases})
    return opt


class ModelEMA:
    """Exponential moving average of all float state.

    d(u) = min(decay (1 - exp(-u / ramp)), max_decay), u = updates so far (reference §5);
    ``max_decay`` bounds the averaging window 1 / (1 - d) for short runs (``ema_settings``).
    """

    def __init__(
        self, model: nn.Module, decay: float, ramp: float, max_decay: float = 1.0, updates: int = 0
    ):
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.decay, self.ramp, self.max_decay, self.updates = decay, ramp, max_decay, updates

    def decay_at(self, updates: int) -> float:
        return min(self.decay * (1 - math.exp(-updates / self.ramp)), self.max_decay)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay_at(self.updates)
        current = model.state_dict()
        for k, v in self.model.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(current[k].detach(), alpha=1 - d)
            else:
                v.copy_(current[k])


def ema_settings(hyp: Hyp, updates: float) -> tuple[float, float]:
    """(ramp, max_decay) for a run of ``updates`` optimiser steps.

    The paper's run (about 11,900 updates) keeps ramp 2000 and is never capped; a run of a few
    hundred updates gets a ramp of ``ema_ramp_max_fraction`` of them and averages over at most
    ``ema_window_max_fraction`` of them, so its EMA follows the training instead of staying
    near the initial weights.
    """
    ramp = max(1.0, min(hyp.ema_ramp, hyp.ema_ramp_max_fraction * updates))
    window = max(2.0, hyp.ema_window_max_fraction * updates)
    return ramp, 1.0 - 1.0 / window


def mosaic_at(augment: AugmentConfig, hyp: Hyp, epoch: int, epochs: int) -> AugmentConfig:
    """``augment`` with mosaic on for ``epoch`` (0-based) unless it is one of the last
    ``close_mosaic`` epochs, which see whole frames as the validation does (Ultralytics)."""
    return dataclasses.replace(augment, mosaic=hyp.mosaic and epoch < epochs - hyp.close_mosaic)


def warmup_iterations(hyp: Hyp, batches_per_epoch: int, epochs: int) -> int:
    """max(warmup_epochs x batches, warmup_iterations), bounded to a share of the run."""
    nominal = max(round(hyp.warmup_epochs * batches_per_epoch), hyp.warmup_iterations)
    return max(1, min(nominal, round(hyp.warmup_max_fraction * batches_per_epoch * epochs)))
