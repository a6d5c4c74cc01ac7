"""`vswarm train`: YOLOv3-tiny by the paper's recipe (reference §3-§5), resumable.

``train(cfg, hyp)`` sets up the run and loops over epochs; ``train_one_epoch`` is one pass over
the loader. Loop state lives in locals and the checkpoint dict (``checkpoint_state``), never on
an object. Run folder (Ultralytics layout): ``runs/train/<name>/{args.yaml, hyp.yaml,
results.csv, results.png, labels.png, weights/last.pt, weights/best.pt, train_batch0.jpg}``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import os
import random
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data.distributed import DistributedSampler

from .budget import SAVE_SECONDS, TimeBudget, affordable_epochs, planned_epochs, probe_speed
from .checkpoints import checkpoint_state, new_run_folder, restore, resume_state, save_checkpoint
from .darknet import TransferReport, build_model, load_head_rows, load_weights_into
from .data import (
    Split,
    YoloDataset,
    as_flown,
    collate,
    load_split,
    seed_worker,
    to_input,
    with_background_share,
)
from .errors import SettingsError
from .evaluate import evaluate
from .faults import kill_point
from .formats import FormatError
from .loss import YoloLoss
from .metrics import Metrics
from .plots import batch_sheet
from .results import (
    append_results,
    epoch_row,
    format_epoch,
    plot_labels,
    plot_results,
    read_results,
)
from .schedule import (
    ModelEMA,
    accumulation,
    ema_settings,
    group,
    heads_only,
    make_optimizer,
    mosaic_at,
    set_schedule,
    warmup_iterations,
)
from .sizes import multiscale_sizes, rescale_batch
from .train_config import Hyp, TrainConfig, resumed_config


@dataclass(frozen=True)
class Plan:
    """What every epoch of one run shares: its hyperparameters and length, the warm-up, the
    global batch, the base size, the processes, and where the updates go (EMA, AMP scaler)."""

    hyp: Hyp
    epochs: int
    warmup: int  # iterations (batches) of warm-up
    batch: int  # images per iteration over all processes
    size: int  # px, the base training size
    device: torch.device
    world: int = 1  # processes of a distributed run
    ema: ModelEMA | None = None  # on the main process only
    scaler: torch.amp.GradScaler | None = None  # CUDA mixed precision
    budget: TimeBudget | None = None  # a run for a time (``--time``): the schedule on its clock

    def position(self, epoch: int) -> tuple[float, float]:
        """(e, E) of the cosine: the epoch of ``epochs``, or the budget's share spent of 1."""
        return (epoch, self.epochs) if self.budget is None else (self.budget.progress(), 1.0)

    def warmed(self, iteration: int) -> float:
        """The warm-up's share done (over 1 once it is over): its iterations, or on a time
        budget also ``warmup_max_fraction`` of the budget, whichever ends first."""
        x = iteration / self.warmup
        if self.budget is None:
            return x
        return max(x, self.budget.progress() / self.hyp.warmup_max_fraction)


def train_one_epoch(
    model: nn.Module,
    loss_fn: YoloLoss,
    optimizer: torch.optim.Optimizer,
    loader,
    epoch: int,
    iteration: int,
    plan: Plan,
    on_batch: Callable[[int, int, float, float], None] | None = None,
    stop: Callable[[], object] = lambda: False,
) -> dict:
    """One pass from global ``iteration``; returns mean losses, learning rate, images/s, the
    share of time spent waiting for data and the next iteration. ``model`` may be wrapped in
    DistributedDataParallel; ``on_batch(done, total, box, obj)`` reports progress; the pass
    ends early once ``stop()`` is true (a signal asked the run to stop, or its time is up)."""
    model.train()
    core = model.module if hasattr(model, "module") else model
    hyp, device, scaler = plan.hyp, plan.device, plan.scaler
    sizes, size_rng, size = multiscale_sizes(plan.size), random.Random(epoch), plan.size
    body = core.body_parameters() if hyp.heads_first else []
    totals, count, seen, waited = np.zeros(2), 0, 0, 0.0
    t0 = fetched = time.perf_counter()
    optimizer.zero_grad()
    for images, targets, _, _ in loader:
        waited += time.perf_counter() - fetched
        warmed = plan.warmed(iteration)
        set_schedule(optimizer, warmed, *plan.position(epoch), hyp)
        accumulate = accumulation(warmed, hyp.nominal_batch, plan.batch)
        x = to_input(images, device)
        x = rescale_batch(x, size) if hyp.multiscale else x
        with torch.autocast(device.type, dtype=torch.float16, enabled=scaler is not None):
            heads = model(x)
        parts = loss_fn([h.float() for h in heads], targets.to(device), min(1.0, warmed))
        if not torch.isfinite(parts.total):
            raise FloatingPointError(  # counted from 1, as the log and the progress bar
                f"epoch {epoch + 1}/{plan.epochs}, batch {count + 1}/{len(loader)}: loss is "
                f"{float(parts.total.detach())}; try a lower lr0 (--hyp-set lr0=...)"
            )
        # DDP averages gradients over processes: scale by the global share of the nominal batch.
        scaled = parts.total * len(images) * plan.world / hyp.nominal_batch
        (scaler.scale(scaled) if scaler else scaled).backward()
        iteration += 1
        if iteration % accumulate == 0:
            if heads_only(*plan.position(epoch), hyp):
                for p in body:  # SGD and AdamW skip a parameter with no gradient: no step or decay
                    p.grad = None
            if scaler:
                scaler.step(optimizer)
                scaler.update()
            else:
                optimizer.step()
            optimizer.zero_grad()
            if plan.ema is not None:
                plan.ema.update(core)
            size = size_rng.choice(sizes) if hyp.multiscale else size
        totals += (parts.box, parts.obj)
        count, seen = count + 1, seen + len(images)
        if on_batch:
            on_batch(count, len(loader), totals[0] / count, totals[1] / count)
        kill_point("train.batch")
        fetched = time.perf_counter()
        if stop():
            break
    wall = max(time.perf_counter() - t0, 1e-9)
    return {
        "box": totals[0] / max(count, 1),
        "obj": totals[1] / max(count, 1),
        "lr": group(optimizer, "weights")["lr"],
        "images_per_s": seen / wall,
        "data_share": waited / wall,
        "iteration": iteration,
    }


def distributed_setup(requested: str) -> tuple[int, int, torch.device]:
    """(rank, world size, device): under ``torchrun`` one process per GPU (NCCL) or CPU worker
    (gloo, with the cores shared out), else (0, 1, the requested device)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    device = torch.device(requested)
    if world > 1:
        if device.type == "cuda":
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        else:
            per_node = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
            torch.set_num_threads(max(1, (os.cpu_count() or 1) // per_node))
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, world, device


def load_splits(cfg: TrainConfig, classes: int, log: Callable[[str], None]) -> tuple[Split, Split]:
    """The training and validation splits, labels checked (each label file skipped with
    ``skip_bad`` is logged)."""
    listed = load_split(Path(cfg.data), "train", cfg.skip_bad, classes)
    val_split = load_split(Path(cfg.data), "val", cfg.skip_bad, classes)
    for problem in listed.bad + val_split.bad:
        log(f"warning: skipped {problem}")
    if not listed.images:
        raise FormatError(f"{cfg.data}: the train split holds no images")
    train_split = with_background_share(listed, cfg.background_share)
    if train_split is not listed:
        backgrounds = sum(len(labels) == 0 for labels in listed.labels)
        shown = len(train_split.images) - len(listed.images) + backgrounds
        log(
            f"background share {cfg.background_share:g}: {backgrounds} background images of "
            f"{len(listed.images)}, each {shown // backgrounds} times an epoch: {shown} of "
            f"{len(train_split.images)} ({shown / len(train_split.images):.3f})"
        )
    return train_split, val_split


def load_model(
    cfg: TrainConfig, resuming: bool, device: torch.device, log
) -> tuple[nn.Module, TransferReport | None]:
    """The network of ``cfg.cfg`` on ``device``, from ``cfg.weights`` unless resuming (the
    checkpoint then fills it), and what the weights filled (None where none did)."""
    model = build_model(cfg.cfg).to(device)
    if not cfg.weights or resuming:
        return model, None
    report = load_weights_into(model, Path(cfg.weights), str(cfg.cfg))
    log(f"weights: {cfg.weights}: {report.summary()}")
    return model, report


def make_plan(cfg: TrainConfig, hyp: Hyp, model, images, world, device, main, epochs, budget):
    """The run's warm-up length, EMA (its ramp fitted to the run's updates) and AMP scaler,
    for ``epochs`` (``cfg.epochs``, or what the ``budget`` of a run for a time affords)."""
    batches = math.ceil(images / cfg.batch)
    updates = batches * epochs / max(round(hyp.nominal_batch / cfg.batch), 1)
    ema = ModelEMA(model, hyp.ema_decay, *ema_settings(hyp, updates)) if main else None
    scaler = torch.amp.GradScaler("cuda") if device.type == "cuda" else None
    whole = planned_epochs(epochs, 0)
    warmup = warmup_iterations(hyp, batches, whole)
    return Plan(hyp, whole, warmup, cfg.batch, cfg.img, device, world, ema, scaler, budget)


def start_budget(cfg: TrainConfig, model, train_split, val_ds, device, started, log):
    """(the run's ``TimeBudget`` of ``cfg.time`` minutes from ``started``, the epochs it
    affords): a resumed run's time so far (its results.csv) is spent already; an epoch's cost
    is probed (``budget.probe_speed``: the training images unaugmented, as big as augmented
    ones, and a loss of the default settings, since the run's hyperparameters may wait for
    these epochs), or, resuming, the mean of the epochs run so far."""
    rows = read_results(Path(cfg.resume) / "results.csv") if cfg.resume else []
    times = [float(r["time"]) for r in rows]
    budget = TimeBudget(cfg.time * 60, spent=sum(times), started=started)
    probe_sets = (YoloDataset(train_split, cfg.img, None), val_ds)  # validation as it runs
    speed = probe_speed(model, YoloLoss(model, Hyp()), *probe_sets, cfg.batch, device)
    budget.reserve = speed.val_seconds + SAVE_SECONDS
    batches = math.ceil(len(train_split.images) / cfg.batch)
    probed = batches * speed.batch_seconds + speed.val_seconds / cfg.val_every
    epoch_seconds = sum(times) / len(times) if times else probed
    epochs = affordable_epochs(budget, epoch_seconds, len(times))
    log(
        f"time {cfg.time:g} min: {speed.batch_seconds:.2f} s per batch of {cfg.batch} "
        f"(probed), {epoch_seconds:.0f} s per epoch with validation -> about {epochs:.1f} "
        "epochs; the learning rate follows the clock, the estimate is corrected each epoch"
    )
    return budget, epochs


def refit_to_budget(plan: Plan, epoch_seconds: float, epochs_done: int, batches: int) -> Plan:
    """``plan`` with the epochs that the time left affords at ``epoch_seconds`` each (the
    epochs this run measured), and its EMA fitted to the updates they make."""
    affordable = affordable_epochs(plan.budget, epoch_seconds, epochs_done)
    if plan.ema is not None:
        updates = batches * affordable / max(round(plan.hyp.nominal_batch / plan.batch), 1)
        plan.ema.ramp, plan.ema.max_decay = ema_settings(plan.hyp, updates)
    return dataclasses.replace(plan, epochs=planned_epochs(affordable, epochs_done))


def epoch_loader(train_ds: YoloDataset, cfg: TrainConfig, plan: Plan, epoch: int, rank):
    """The epoch's shuffled loader, its augmentation set for the epoch (mosaic closed for the
    last ``close_mosaic``): seeded by the run's seed and the epoch, so a resumed run sees the
    batches an uninterrupted one would; shared out over the processes of a distributed run."""
    train_ds.set_epoch(epoch)
    train_ds.augment = mosaic_at(plan.hyp, epoch, plan.epochs)
    world = plan.world
    args = loader_args(cfg, world)
    if world > 1:
        sampler = DistributedSampler(train_ds, world, rank, shuffle=True, seed=cfg.seed)
        sampler.set_epoch(epoch)
        return torch.utils.data.DataLoader(train_ds, sampler=sampler, **args)
    generator = torch.Generator().manual_seed(cfg.seed * 1000 + epoch)
    return torch.utils.data.DataLoader(train_ds, shuffle=True, generator=generator, **args)


def decoys_line(split: Split, per_sample: int) -> str | None:
    """What a run that pastes ``per_sample`` decoys says of them: how many it has, or, where
    the split has background images but no decoys files, the command that boxes them with this
    run's detector; None: nothing to say."""
    if split.decoys:
        boxes = sum(len(b) for _, b in split.decoys)
        return (
            f"decoys: {boxes} boxes of what is not a drone in {len(split.decoys)} training "
            f"images, {per_sample} pasted into each sample with no label"
        )
    # by path: a background image listed r times (``with_background_share``) is one image
    pairs = zip(split.images, split.labels, strict=True)
    backgrounds = {image for image, labels in pairs if len(labels) == 0}
    if not backgrounds:
        return None
    return (
        f"decoys: none for the {len(backgrounds)} background images; after this run, `vswarm "
        "dataset decoys` with its best.pt boxes what it takes for a drone in them, for the next "
        "run to paste in (README, section 2)"
    )


def loader_args(cfg: TrainConfig, world: int) -> dict:
    return {
        "batch_size": cfg.batch // world,
        "num_workers": cfg.workers,
        "collate_fn": collate,
        "worker_init_fn": seed_worker,
    }


def save_epoch(run_dir: Path, state: dict, m: Metrics | None, improved: bool) -> None:
    """best.pt (when this epoch's AP@0.5 is the best yet) and last.pt of a finished epoch.

    best.pt first: a run killed between the two resumes from the last.pt before, whose best
    fitness does not yet count this epoch, so best.pt is never owed."""
    if m:  # vswarm export recommends this threshold for the weights it validated
        state["best_f1"] = m.best_f1.as_dict()
    if improved:
        save_checkpoint(run_dir / "weights" / "best.pt", state)
    save_checkpoint(run_dir / "weights" / "last.pt", state, keep_previous=True)


@dataclass(frozen=True)
class TrainResult:
    """What ``train`` returns."""

    run_dir: Path | None  # runs/train/<name>; None on the other processes of a distributed run
    last_epoch: dict  # the last row of results.csv (epoch, losses, val/AP50, ...); {}: none ran


def train(
    cfg: TrainConfig,
    hyp: Hyp | Callable[[float], Hyp] | None = None,
    *,
    log: Callable[[str], None] | None = None,
    on_batch: Callable[[int, int, int, float, float], None] | None = None,
) -> TrainResult:
    """Train; returns the run folder and the last epoch's row of results.csv.

    ``hyp``: the hyperparameters (a recipe's, ``Hyp.load``), or a function of the run's epochs
    that gives them (``--recipe auto`` for a ``time``: the epochs the run's own speed probe
    affords, the probe's time counted in the budget); a resumed run (``cfg.resume``) takes its
    own and must not be given any. ``log`` gets each line a run reports (the epochs,
    warnings; None: nothing); ``on_batch`` (epoch, batches done, batches in the epoch, mean box
    loss, mean obj loss) drives a progress bar. Under ``torchrun`` every process runs this;
    ``cfg.batch`` is the global batch, and only rank 0 logs, validates and writes files.
    """
    started = time.monotonic()  # a run for a `time` counts its set-up too
    if (hyp is None) == (cfg.resume is None):
        raise SettingsError("give hyperparameters, or `resume` a run (which has its own), not both")
    if cfg.resume:
        cfg = resumed_config(cfg)
    rank, world, device = distributed_setup(cfg.device)
    main = rank == 0
    log = log if log is not None and main else (lambda _: None)
    if cfg.batch % world:
        raise SettingsError(f"`batch` {cfg.batch} does not divide over {world} processes")
    if cfg.time and world > 1:  # each process would read its own clock and plan its own epochs
        raise SettingsError("`time` runs one process; under torchrun give `epochs`")
    torch.manual_seed(cfg.seed)
    resumed, hyp = resume_state(cfg, main, log) if cfg.resume else (None, hyp)
    model, transfer = load_model(cfg, resumed is not None, device, log)
    train_split, val_split = load_splits(cfg, model.yolo_layers[0].no - 5, log)
    val_ds = as_flown(val_split, cfg.img)  # scored as flown: it picks best.pt and the confidence
    budget, epochs = (
        start_budget(cfg, model, train_split, val_ds, device, started, log)
        if cfg.time
        else (None, cfg.epochs)
    )
    hyp = hyp(epochs) if callable(hyp) else hyp  # e.g. recipe auto, from the epochs affordable
    if hyp.heads_from_weights and transfer:  # the recipe's, known only now
        filled = load_head_rows(model, transfer)
        what = filled or "no head of another class count to start from (heads_from_weights)"
        log(f"weights: {cfg.weights}: {what}")
    if hyp.decoys and (said := decoys_line(train_split, hyp.decoys)):
        log(said)
    train_ds = YoloDataset(train_split, cfg.img, hyp, cfg.cache)
    if cfg.resume:
        run_dir: Path | None = Path(cfg.resume)
    else:  # only the main process of a distributed run writes
        run_dir = new_run_folder(cfg, hyp, log) if main else None
    val_loader = torch.utils.data.DataLoader(val_ds, shuffle=False, **loader_args(cfg, world))
    optimizer = make_optimizer(model, hyp)
    loss_fn = YoloLoss(model, hyp)
    plan = make_plan(cfg, hyp, model, len(train_ds), world, device, main, epochs, budget)
    start, iteration, best = 0, 0, -1.0
    if resumed:
        start, iteration, best = restore(resumed, model, plan.ema, optimizer)
        log(f"resuming {run_dir} at epoch {start + 1}")
    net = distributed(model, device, world)
    row: dict = {}
    spent: list[float] = []  # seconds of each epoch this process ran, all told
    with interruptible(world) as interrupted:
        for epoch in itertools.count(start):
            # After an epoch (last.pt holds it): planned epochs done, a signal, or time up.
            if epoch >= plan.epochs or interrupted or (budget and budget.over()):
                break
            loader = epoch_loader(train_ds, cfg, plan, epoch, rank)
            t0 = time.time()
            bar = partial(on_batch, epoch) if on_batch and main else None
            stop = lambda: bool(interrupted) or bool(budget and budget.over())  # noqa: E731
            stats = train_one_epoch(
                net, loss_fn, optimizer, loader, epoch, iteration, plan, bar, stop
            )
            iteration = stats["iteration"]
            if not main:
                continue
            if epoch == 0:
                draw_training_data(run_dir, loader, train_ds)
            last = epoch + 1 == plan.epochs or bool(budget and budget.over())
            validate = (
                not interrupted and len(val_ds) and (last or (epoch + 1) % cfg.val_every == 0)
            )
            m = evaluate(plan.ema.model, val_loader, device) if validate else None
            row = epoch_row(epoch, time.time() - t0, stats, m)
            if not interrupted:
                append_results(run_dir / "results.csv", row)
                plot_results(run_dir / "results.csv", run_dir / "results.png")
            fitness = m.ap50 if m else -1.0
            state = checkpoint_state(
                epoch, model, plan.ema, optimizer, iteration, max(best, fitness), hyp, cfg
            )
            save_epoch(run_dir, state, m, fitness > best)
            best = max(best, fitness)
            log(format_epoch(row, plan.epochs, stats["images_per_s"] * world, stats["data_share"]))
            spent.append(time.time() - t0)  # with the plots and checkpoints
            if budget and not last:  # the epochs left, from the time they have taken
                plan = refit_to_budget(plan, sum(spent) / len(spent), epoch + 1, len(loader))
    if interrupted:
        log(f"interrupted: last.pt holds the state; continue with `resume` {run_dir}")
    return TrainResult(run_dir, row)


def distributed(model: nn.Module, device: torch.device, world: int) -> nn.Module:
    """``model`` wrapped in DistributedDataParallel under ``torchrun``, else itself."""
    if world == 1:
        return model
    return DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None
    )


@contextlib.contextmanager
def interruptible(world: int) -> Iterator[list[int]]:
    """A list that SIGINT and SIGTERM append to while the block runs (the loop stops at the next
    batch, with its state saved); afterwards the handlers are restored and a distributed run's
    process group is closed."""
    interrupted: list[int] = []
    previous = {
        s: signal.signal(s, lambda *_: interrupted.append(1))
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield interrupted
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if world > 1:
            dist.destroy_process_group()


def draw_training_data(run_dir: Path, loader, train_ds: YoloDataset) -> None:
    """train_batch0.jpg (a batch as the network sees it) and labels.png (the boxes' spread)."""
    images, targets, _, _ = next(iter(loader))
    batch_sheet(run_dir / "train_batch0.jpg", images.numpy(), targets.numpy())
    plot_labels(run_dir / "labels.png", train_ds.split.labels)
