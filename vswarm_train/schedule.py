"""How the weights move: the schedule's settings, the optimiser and its named parameter groups,
the one learning-rate function of an iteration (warm-up, then cosine), the model EMA and the epoch
at which mosaic stops (reference §3-§4)."""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import nn

from .augment import AugmentConfig
from .settings import check_settings, setting

OPTIMIZERS = ("sgd", "adamw")
GROUPS = ("bn", "weights", "biases")  # the optimiser's parameter groups, by name


@dataclass
class ScheduleConfig:
    """The optimiser, learning rate, warm-up and EMA; the defaults are the paper's
    (``configs/paper.yaml`` states them, a test holds the two equal)."""

    optimizer: str = setting(
        "sgd", "sgd (paper: Nesterov) or adamw (beta1 = momentum; try lr0 0.002, momentum 0.9)"
    )
    lr0: float = setting(0.01, "initial learning rate (paper: 0.01, SGD)")
    lrf: float = setting(
        0.05, "final learning rate as a share of lr0, cosine per epoch (paper: 0.0005 / 0.01)"
    )
    momentum: float = setting(0.937, "SGD Nesterov momentum, or AdamW's beta1 (paper: 0.937)")
    weight_decay: float = setting(
        5e-4, "on convolution weights only (paper: 5e-4; the authors' code had 4.84e-4)"
    )
    warmup_epochs: float = setting(
        3.0, "epochs: warm-up lasts max(warmup_epochs, warmup_iterations) batches (paper: 3)"
    )
    warmup_iterations: int = setting(500, "batches: the warm-up's least length (paper: 500)")
    warmup_max_fraction: float = setting(
        0.1, "but at most this share of the run: short runs on small sets still learn"
    )
    warmup_bias_lr: float = setting(
        0.1, "the bias group's learning rate at the warm-up's start; the others start at 0"
    )
    warmup_momentum: float = setting(0.9, "SGD momentum at the warm-up's start, rising to momentum")
    nominal_batch: int = setting(
        64, "images: gradients accumulate to this many per optimiser step (paper: 64)"
    )
    heads_first: float = setting(
        0.0,
        "share of the run at its start in which only the detection heads (the convolution "
        "before each [yolo] layer) step, the rest held at the weights it started from: new "
        "heads settle before their gradients reach pretrained features (paper: 0, none)",
    )
    heads_from_weights: bool = setting(
        False,
        "with --weights whose heads answer for other classes (the COCO file's 80): each "
        "anchor's box and objectness filters start from the file's, not random (paper: false, "
        "random with objectness bias -4.5)",
    )
    ema_decay: float = setting(0.9999, "EMA decay d(u) = ema_decay (1 - exp(-u / ramp))")
    ema_ramp: float = setting(
        2000.0, "updates: the EMA's ramp, at most ema_ramp_max_fraction of the run's updates"
    )
    ema_ramp_max_fraction: float = setting(
        0.17, "= 2000 / ~11,900 updates of the paper's run, which it leaves unchanged"
    )
    ema_window_max_fraction: float = setting(
        0.05, "the EMA averages over at most this share of the run: short runs still learn"
    )

    def rules(self) -> dict:
        """This concern's range checks, as ``check_settings`` takes them."""
        bad = self.optimizer not in OPTIMIZERS
        return {
            "at_least_one": ("nominal_batch",),
            "positive": ("lr0", "ema_ramp"),
            "non_negative": (
                "weight_decay",
                "warmup_epochs",
                "warmup_iterations",
                "warmup_bias_lr",
            ),
            "unit": ("lrf", "ema_ramp_max_fraction", "ema_window_max_fraction"),
            "probability": (
                "momentum",
                "warmup_momentum",
                "warmup_max_fraction",
                "heads_first",
                "ema_decay",
            ),
            "problems": [f"optimizer must be one of {OPTIMIZERS}"] if bad else [],
        }

    def __post_init__(self) -> None:
        check_settings("schedule settings", self, **self.rules())


def cosine_lr_factor(epoch: float, epochs: float, lrf: float) -> float:
    """lr(e) / lr0 = f + (1 - f) (1 + cos(pi e / E)) / 2 (reference §5). A run on a time
    budget passes the share of its budget spent as e, and E = 1."""
    return lrf + (1 - lrf) * (1 + math.cos(math.pi * epoch / epochs)) / 2


def get_lr(group: str, warmed: float, epoch: float, epochs: float, cfg) -> float:
    """The learning rate of parameter group ``group``, the one place the learning rate is set:
    lr0 x ``cosine_lr_factor`` (per epoch, or on the clock for a time budget); while the
    warm-up runs (``warmed``, its share done, at most 1: iterations / warm-up iterations) a
    linear ramp to it, from ``warmup_bias_lr`` for the biases and from 0 for the others."""
    lr = cfg.lr0 * cosine_lr_factor(epoch, epochs, cfg.lrf)
    if warmed > 1:
        return lr
    start = cfg.warmup_bias_lr if group == "biases" else 0.0
    return start + warmed * (lr - start)


def heads_only(epoch: float, epochs: float, cfg) -> bool:
    """Whether only the heads step now (``heads_first``): while e / E, the run's share done
    (per epoch, or on the clock for a time budget, as ``get_lr`` reads it), is under it."""
    return epoch / epochs < cfg.heads_first


def get_momentum(warmed: float, cfg) -> float:
    """SGD momentum: from ``warmup_momentum`` to ``momentum`` over the warm-up, then held."""
    x = min(warmed, 1.0)
    return cfg.warmup_momentum + x * (cfg.momentum - cfg.warmup_momentum)


def accumulation(warmed: float, nominal_batch: int, batch: int) -> int:
    """Batches summed into one optimiser step: ``nominal_batch / batch``, rising linearly from
    1 over the warm-up (short first steps while the heads settle)."""
    x = min(warmed, 1.0)
    return max(1, round(1 + x * (nominal_batch / batch - 1)))


def set_schedule(optimizer, warmed: float, epoch: float, epochs: float, cfg) -> None:
    """Each group's learning rate (``get_lr``) and, for SGD, momentum at this iteration."""
    for g in optimizer.param_groups:
        g["lr"] = get_lr(g["name"], warmed, epoch, epochs, cfg)
        if "momentum" in g and warmed <= 1:  # SGD; AdamW keeps its betas
            g["momentum"] = get_momentum(warmed, cfg)


def make_optimizer(model: nn.Module, cfg: ScheduleConfig) -> torch.optim.Optimizer:
    """Three groups, named ``GROUPS``: BN weights (no decay), conv weights (decay), biases.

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
    groups = [
        {"params": bn, "name": "bn", "weight_decay": 0.0},
        {"params": weights, "name": "weights", "weight_decay": cfg.weight_decay},
        {"params": biases, "name": "biases", "weight_decay": 0.0},
    ]
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(groups, lr=cfg.lr0, betas=(cfg.momentum, 0.999), weight_decay=0.0)
    return torch.optim.SGD(groups, lr=cfg.lr0, momentum=cfg.momentum, nesterov=True)


def group(optimizer: torch.optim.Optimizer, name: str) -> dict:
    """The parameter group called ``name`` (one of ``GROUPS``)."""
    return next(g for g in optimizer.param_groups if g["name"] == name)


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


def ema_settings(cfg: ScheduleConfig, updates: float) -> tuple[float, float]:
    """(ramp, max_decay) for a run of ``updates`` optimiser steps.

    The paper's run (about 11,900 updates) keeps ramp 2000 and is never capped; a run of a few
    hundred updates gets a ramp of ``ema_ramp_max_fraction`` of them and averages over at most
    ``ema_window_max_fraction`` of them, so its EMA follows the training instead of staying
    near the initial weights.
    """
    ramp = max(1.0, min(cfg.ema_ramp, cfg.ema_ramp_max_fraction * updates))
    window = max(2.0, cfg.ema_window_max_fraction * updates)
    return ramp, 1.0 - 1.0 / window


def mosaic_at(augment: AugmentConfig, epoch: int, epochs: int) -> AugmentConfig:
    """``augment`` with mosaic on for ``epoch`` (0-based) unless it is one of the last
    ``close_mosaic`` epochs, which see whole frames as the validation does (Ultralytics)."""
    return dataclasses.replace(
        augment, mosaic=augment.mosaic and epoch < epochs - augment.close_mosaic
    )


def warmup_iterations(cfg: ScheduleConfig, batches_per_epoch: int, epochs: int) -> int:
    """max(warmup_epochs x batches, warmup_iterations), bounded to a share of the run."""
    nominal = max(round(cfg.warmup_epochs * batches_per_epoch), cfg.warmup_iterations)
    return max(1, min(nominal, round(cfg.warmup_max_fraction * batches_per_epoch * epochs)))
