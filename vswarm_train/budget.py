"""`vswarm train --time MINUTES`: a run that fits the time a user has, not a number of epochs.

The schedule runs on the clock: the cosine's position is the share of the budget spent, and the
warm-up ends after its batches or ``warmup_max_fraction`` of the budget, whichever comes first,
so both fit the budget however the speed turns out. What must be known in epochs or updates
(the EMA's ramp and window, the epochs that close mosaic, the recipe ``auto`` picks) comes from
an estimate: a probe of the first batches' speed before the run, corrected from each finished
epoch's measured time. The run stops at the first batch past the budget, minus a reserve kept
for the last validation and checkpoints, validates and saves as a last epoch does.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import torch

from .data import collate, to_input

PROBE_BATCHES = 2  # timed forward-backward passes, after one untimed (allocation, autotune)
SAVE_SECONDS = 2.0  # kept for writing the checkpoints and plots after the last validation


@dataclass
class TimeBudget:
    """The run's time: ``seconds`` in all, ``spent`` before this process (a resumed run's
    results.csv times), ``reserve`` kept for the last validation and the checkpoints."""

    seconds: float
    spent: float = 0.0
    reserve: float = 0.0
    started: float = field(default_factory=time.monotonic)

    def elapsed(self) -> float:
        return self.spent + time.monotonic() - self.started

    def progress(self) -> float:
        """Share of the training time (``seconds - reserve``) used, from 0 to 1."""
        return min(1.0, self.elapsed() / max(self.seconds - self.reserve, 1e-9))

    def over(self) -> bool:
        return self.progress() >= 1.0


@dataclass(frozen=True)
class Speed:
    """Seconds per training batch (forward, backward) and for the validation of one epoch."""

    batch_seconds: float
    val_seconds: float


def affordable_epochs(budget: TimeBudget, epoch_seconds: float, epochs_done: float) -> float:
    """Epochs in all (``epochs_done`` plus those the time left affords) at ``epoch_seconds``
    each, validation included: (seconds - reserve - elapsed) / epoch_seconds more.

    E.g. a 20 min budget, 30 s reserved, 300 s spent on 2 epochs of 150 s:
    2 + (1200 - 30 - 300) / 150 = 7.8."""
    left = budget.seconds - budget.reserve - budget.elapsed()
    return epochs_done + max(0.0, left) / max(epoch_seconds, 1e-9)


def planned_epochs(affordable: float, epochs_done: int) -> int:
    """The whole epochs a loop runs for ``affordable`` epochs: the last one is cut short by the
    clock, so round up; at least one more than those done (the loop ends on the clock)."""
    return max(math.ceil(affordable - 1e-6), epochs_done + 1)


@torch.no_grad()
def _forward(model, x):
    return model(x)


def probe_speed(model, loss_fn, train_ds, val_ds, batch: int, device) -> Speed:
    """Time one training batch (forward and backward on a copy of ``model``, so the run's
    weights, BN statistics and gradients stay as they were) and one validation batch, each
    after an untimed pass; the validation of an epoch is that times its batches."""
    probe = copy.deepcopy(model).to(device).train()
    n = min(batch, len(train_ds))
    images, targets, _, _ = collate([train_ds[i] for i in range(n)])
    x = to_input(images, device)
    times = []
    for _ in range(PROBE_BATCHES + 1):
        t0 = time.perf_counter()
        heads = probe(x)
        loss_fn([h.float() for h in heads], targets.to(device), 1.0).total.backward()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t0)
    batch_seconds = sum(times[1:]) / PROBE_BATCHES * batch / n
    val_seconds = 0.0
    if len(val_ds):
        m = min(batch, len(val_ds))
        v = to_input(collate([val_ds[i] for i in range(m)])[0], device)
        probe.eval()
        _forward(probe, v)
        t0 = time.perf_counter()
        _forward(probe, v)
        val_seconds = (time.perf_counter() - t0) * math.ceil(len(val_ds) / m)
    return Speed(batch_seconds, val_seconds)
