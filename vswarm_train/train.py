"""`vswarm train`: YOLOv3-tiny by the paper's recipe (reference §3-§5), resumable.

``train(cfg, hyp)`` sets up the run and loops over epochs; ``train_one_epoch`` is one pass over
the loader. Loop state lives in locals and the checkpoint dict (``checkpoint_state``), never on
an object. Run folder (Ultralytics layout): ``runs/train/<name>/{args.yaml, hyp.yaml,
results.csv, results.png, labels.png, weights/last.pt, weights/best.pt, train_batch0.jpg}``.
"""

from __future__ import annotations

import csv
import io
import math
import os
import random
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data.distributed import DistributedSampler

from .checkpoints import checkpoint_state, new_run_folder, restore, resume_state, save_checkpoint
from .darknet import build_model, load_weights_into
from .data import (
    AugmentConfig,
    YoloDataset,
    collate,
    load_split,
    multiscale_sizes,
    rescale_batch,
    seed_worker,
    to_input,
)
from .errors import SettingsError
from .evaluate import evaluate
from .faults import kill_point
from .formats import (
    FormatError,
    atomic_write_bytes,
)
from .loss import build_targets, compute_loss
from .metrics import Metrics
from .plots import batch_sheet, histogram_panels, line_panels
from .schedule import (
    ModelEMA,
    cosine_lr_factor,
    ema_settings,
    make_optimizer,
    mosaic_at,
    warmup_iterations,
)
from .train_config import Hyp, TrainConfig, resumed_config

RESULTS_COLUMNS = [
    "epoch",
    "time",
    "train/giou_loss",
    "train/obj_loss",
    "lr",
    "val/AP50",
    "val/AP50-95",
    "val/P",
    "val/R",
]


# ---------------------------------------------------------------------------------------------
# Schedule, optimiser, EMA


# ---------------------------------------------------------------------------------------------
# One epoch


def train_one_epoch(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    loader,
    *,
    ema: ModelEMA | None,
    device: torch.device,
    epoch: int,
    epochs: int,
    hyp: Hyp,
    base_size: int,
    iteration0: int,
    warmup_iters: int,
    stop: Callable[[], bool] = lambda: False,
    world: int = 1,
    scaler: torch.amp.GradScaler | None = None,
    on_batch: Callable[[int, int, float, float], None] | None = None,
) -> dict:
    """One pass; returns mean losses, learning rate, images/s and the next global iteration.

    ``model`` may be wrapped in DistributedDataParallel (``world`` processes, each with its own
    share of the batch; ``ema`` is None but on rank 0); ``scaler`` turns on CUDA mixed precision;
    ``on_batch(done, total, giou, obj)`` reports progress.
    """
    model.train()
    core = model.module if hasattr(model, "module") else model
    batch_size = loader.batch_size * world  # the global batch
    accumulate = max(round(hyp.nominal_batch / batch_size), 1)
    sizes = multiscale_sizes(base_size)
    size_rng = random.Random(epoch)
    size = base_size
    lr_now = hyp.lr0 * cosine_lr_factor(epoch, epochs, hyp.lrf)
    totals, count, seen, t0 = np.zeros(2), 0, 0, time.perf_counter()
    ni = iteration0
    optimizer.zero_grad()
    waited, fetched = 0.0, time.perf_counter()  # time spent waiting for the loader
    for images, targets, _, _ in loader:
        waited += time.perf_counter() - fetched
        if ni <= warmup_iters:  # linear warm-up of lr, momentum and accumulation
            x = ni / warmup_iters
            accumulate = max(1, round(1 + x * (hyp.nominal_batch / batch_size - 1)))
            for j, g in enumerate(optimizer.param_groups):
                start = hyp.warmup_bias_lr if j == 2 else 0.0
                g["lr"] = start + x * (lr_now - start)
                if "momentum" in g:  # SGD; AdamW keeps its betas
                    g["momentum"] = hyp.warmup_momentum + x * (hyp.momentum - hyp.warmup_momentum)
        x_in = to_input(images, device)
        if hyp.multiscale:
            x_in = rescale_batch(x_in, size)
        with torch.autocast(device.type, dtype=torch.float16, enabled=scaler is not None):
            heads = model(x_in)
        heads = [h.float() for h in heads]
        layers = core.yolo_layers
        lt = build_targets(
            targets.to(device),
            [h.shape[2:4] for h in heads],
            [y.anchors for y in layers],
            [y.stride for y in layers],
            hyp.anchor_iou,
            hyp.near_cells,
        )
        # The GIoU objectness target ramps in from 1 over the warm-up; "one" keeps it at 1.
        ratio = min(1.0, ni / warmup_iters) if hyp.obj_target == "giou" else 0.0
        finest = min(y.stride for y in layers)
        balance = [hyp.obj_fine if y.stride == finest else 1.0 for y in layers]
        parts = compute_loss(
            heads, lt, hyp.giou, hyp.obj, giou_ratio=ratio, obj_balance=balance,
            ignore_iou=hyp.obj_ignore, box_loss=hyp.box_loss,
        )  # fmt: skip
        if not torch.isfinite(parts.total):
            raise FloatingPointError(f"epoch {epoch}, iteration {ni}: loss is {float(parts.total)}")
        # DDP averages gradients over processes: scale by the global share of the nominal batch.
        scaled = parts.total * len(images) * world / hyp.nominal_batch
        (scaler.scale(scaled) if scaler else scaled).backward()
        ni += 1
        if ni % accumulate == 0:
            if scaler:
                scaler.step(optimizer)
                scaler.update()
            else:
                optimizer.step()
            optimizer.zero_grad()
            if ema is not None:
                ema.update(core)
            if hyp.multiscale:
                size = size_rng.choice(sizes)
        totals += (parts.giou, parts.obj)
        count += 1
        seen += len(images)
        if on_batch:
            on_batch(count, len(loader), totals[0] / count, totals[1] / count)
        kill_point("train.batch")
        fetched = time.perf_counter()
        if stop():
            break
    return {
        "giou": totals[0] / max(count, 1),
        "obj": totals[1] / max(count, 1),
        "lr": optimizer.param_groups[1]["lr"],
        "images_per_s": seen / (time.perf_counter() - t0),
        "data_share": waited / max(time.perf_counter() - t0, 1e-9),
        "iteration": ni,
    }


# ---------------------------------------------------------------------------------------------
# Checkpoints


# ---------------------------------------------------------------------------------------------
# The run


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


def make_datasets(
    cfg: TrainConfig, hyp: Hyp, classes: int, log: Callable[[str], None]
) -> tuple[YoloDataset, YoloDataset]:
    """Training (augmented) and validation (letterboxed) datasets, labels checked (each label
    file skipped with ``skip_bad`` is logged)."""
    train_split = load_split(Path(cfg.data), "train", cfg.skip_bad, classes)
    val_split = load_split(Path(cfg.data), "val", cfg.skip_bad, classes)
    for problem in train_split.bad + val_split.bad:
        log(f"warning: skipped {problem}")
    if not train_split.images:
        raise FormatError(f"{cfg.data}: the train split holds no images")
    augment = AugmentConfig(
        mosaic=hyp.mosaic,
        brightness=hyp.brightness,
        flip_lr=hyp.flip_lr,
        scale=hyp.scale,
        copy_paste=hyp.copy_paste,
    )
    return YoloDataset(train_split, cfg.img, augment, cfg.cache), YoloDataset(
        val_split, cfg.img, None, cfg.cache
    )


def epoch_row(epoch: int, seconds: float, stats: dict, m: Metrics | None) -> dict:
    row = {
        "epoch": epoch,
        "time": round(seconds, 2),
        "train/giou_loss": stats["giou"],
        "train/obj_loss": stats["obj"],
        "lr": stats["lr"],
    }
    if m:
        row.update(
            {"val/AP50": m.ap50, "val/AP50-95": m.ap, "val/P": m.precision, "val/R": m.recall}
        )
    return row


@dataclass(frozen=True)
class TrainResult:
    """What ``train`` returns."""

    run_dir: Path | None  # runs/train/<name>; None on the other processes of a distributed run
    last_epoch: dict  # the last row of results.csv (epoch, losses, val/AP50, ...); {}: none ran


def train(
    cfg: TrainConfig,
    hyp: Hyp,
    *,
    log: Callable[[str], None] | None = None,
    on_batch: Callable[[int, int, int, float, float], None] | None = None,
) -> TrainResult:
    """Train; returns the run folder and the last epoch's row of results.csv.

    ``log`` gets each line a run reports (the epochs, warnings; None: nothing); ``on_batch``
    (epoch, batches done, batches in the epoch, mean giou, mean obj) drives a progress bar.
    Under ``torchrun`` every process runs this; ``cfg.batch`` is the global batch, and only
    rank 0 logs, validates and writes files.
    """
    if cfg.resume:
        cfg = resumed_config(cfg)
    rank, world, device = distributed_setup(cfg.device)
    main = rank == 0
    log = log if log is not None and main else (lambda _: None)
    if cfg.batch % world:
        raise SettingsError(f"`batch` {cfg.batch} does not divide over {world} processes")
    torch.manual_seed(cfg.seed)
    resumed, hyp = resume_state(cfg, main, log) if cfg.resume else (None, hyp)
    model = build_model(cfg.cfg).to(device)
    if cfg.weights and not resumed:
        log(f"weights: {cfg.weights}: {load_weights_into(model, Path(cfg.weights), str(cfg.cfg))}")
    train_ds, val_ds = make_datasets(cfg, hyp, model.yolo_layers[0].no - 5, log)
    if cfg.resume:
        run_dir: Path | None = Path(cfg.resume)
    else:  # only the main process of a distributed run writes
        run_dir = new_run_folder(cfg, hyp, log) if main else None
    loader_args = {
        "batch_size": cfg.batch // world,
        "num_workers": cfg.workers,
        "collate_fn": collate,
        "worker_init_fn": seed_worker,
    }
    val_loader = torch.utils.data.DataLoader(val_ds, shuffle=False, **loader_args)
    optimizer = make_optimizer(model, hyp)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda e: cosine_lr_factor(e, cfg.epochs, hyp.lrf)
    )
    batches = math.ceil(len(train_ds) / cfg.batch)
    updates = batches * cfg.epochs / max(round(hyp.nominal_batch / cfg.batch), 1)
    ema = ModelEMA(model, hyp.ema_decay, *ema_settings(hyp, updates)) if main else None
    warmup = warmup_iterations(hyp, batches, cfg.epochs)
    start, iteration, best = 0, 0, -1.0
    if resumed:
        start, iteration, best = restore(resumed, model, ema, optimizer, scheduler)
        log(f"resuming {run_dir} at epoch {start + 1}")
    net = (
        DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
        if world > 1
        else model
    )
    sampler = (
        DistributedSampler(train_ds, world, rank, shuffle=True, seed=cfg.seed)
        if world > 1
        else None
    )
    scaler = torch.amp.GradScaler("cuda") if device.type == "cuda" else None
    interrupted: list[int] = []  # signal handlers append; the loop stops at the next batch
    previous = {
        s: signal.signal(s, lambda *_: interrupted.append(1))
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    row: dict = {}
    try:
        for epoch in range(start, cfg.epochs):
            if interrupted:  # between epochs: last.pt already holds the finished one
                break
            train_ds.set_epoch(epoch)
            train_ds.augment = mosaic_at(train_ds.augment, hyp, epoch, cfg.epochs)
            if sampler:
                sampler.set_epoch(epoch)
                loader = torch.utils.data.DataLoader(train_ds, sampler=sampler, **loader_args)
            else:
                generator = torch.Generator().manual_seed(cfg.seed * 1000 + epoch)
                loader = torch.utils.data.DataLoader(
                    train_ds, shuffle=True, generator=generator, **loader_args
                )
            t0 = time.time()
            stats = train_one_epoch(
                net,
                optimizer,
                loader,
                ema=ema,
                device=device,
                epoch=epoch,
                epochs=cfg.epochs,
                hyp=hyp,
                base_size=cfg.img,
                iteration0=iteration,
                warmup_iters=warmup,
                stop=lambda: bool(interrupted),
                world=world,
                scaler=scaler,
                on_batch=partial(on_batch, epoch) if on_batch and main else None,
            )
            iteration = stats["iteration"]
            scheduler.step()
            if not main:
                continue
            if epoch == 0:
                images, targets, _, _ = next(iter(loader))
                batch_sheet(run_dir / "train_batch0.jpg", images.numpy(), targets.numpy())
                plot_labels(run_dir / "labels.png", train_ds.split.labels)
            last = epoch + 1 == cfg.epochs
            validate = (
                not interrupted and len(val_ds) and (last or (epoch + 1) % cfg.val_every == 0)
            )
            m = evaluate(ema.model, val_loader, device) if validate else None
            row = epoch_row(epoch, time.time() - t0, stats, m)
            if not interrupted:
                append_results(run_dir / "results.csv", row)
                plot_results(run_dir / "results.csv", run_dir / "results.png")
            fitness = m.ap50 if m else -1.0
            state = checkpoint_state(
                epoch, model, ema, optimizer, scheduler, iteration, max(best, fitness), hyp, cfg
            )
            if m:  # vswarm export recommends this threshold for the weights it validated
                state["best_f1"] = m.best_f1.as_dict()
            # best.pt first: a run killed between the two resumes from the last.pt before, whose
            # best fitness does not yet count this epoch, so best.pt is never owed.
            if fitness > best:
                best = fitness
                save_checkpoint(run_dir / "weights" / "best.pt", state)
            save_checkpoint(run_dir / "weights" / "last.pt", state, keep_previous=True)
            log(format_epoch(row, cfg.epochs, stats["images_per_s"] * world, stats["data_share"]))
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if world > 1:
            dist.destroy_process_group()
    if interrupted:
        log(f"interrupted: last.pt holds the state; continue with `resume` {run_dir}")
    return TrainResult(run_dir, row)


def format_epoch(m: dict, epochs: int, images_per_s: float, data_share: float = 0.0) -> str:
    val = (
        f"  AP50 {m['val/AP50']:.3f}  AP {m['val/AP50-95']:.3f}"
        f"  P {m['val/P']:.3f}  R {m['val/R']:.3f}"
        if "val/AP50" in m
        else ""
    )
    return (
        f"epoch {m['epoch'] + 1}/{epochs}  giou {m['train/giou_loss']:.4f}  "
        f"obj {m['train/obj_loss']:.4f}  "
        f"lr {m['lr']:.5f}  {images_per_s:.1f} img/s  waiting for data {data_share:.0%}{val}"
    )


def append_results(path: Path, row: dict) -> None:
    """Append one row to results.csv (header on first write), atomically rewritten."""
    rows = list(csv.DictReader(path.open())) if path.exists() else []
    rows = [r for r in rows if int(r["epoch"]) < row["epoch"]]  # a resume rewrites later rows
    rows.append({k: row.get(k, "") for k in RESULTS_COLUMNS})
    out = io.StringIO()
    writer = csv.DictWriter(out, RESULTS_COLUMNS)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_bytes(path, out.getvalue().encode())


def plot_results(csv_path: Path, png_path: Path) -> None:
    """results.png: one panel per results.csv column against the epoch."""
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    epochs = [int(r["epoch"]) + 1 for r in rows]
    series = {k: [float(r[k]) if r[k] else None for r in rows] for k in RESULTS_COLUMNS[2:]}
    line_panels(png_path, epochs, series)


def plot_labels(path: Path, labels: list[np.ndarray]) -> None:
    """labels.png: histograms of the training boxes' centre and size (normalised)."""
    boxes = np.concatenate([lab for lab in labels if len(lab)] or [np.zeros((0, 5))])
    histogram_panels(
        path,
        {
            "x centre": boxes[:, 1],
            "y centre": boxes[:, 2],
            "width": boxes[:, 3],
            "height": boxes[:, 4],
        },
    )
