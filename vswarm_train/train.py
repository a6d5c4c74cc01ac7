"""`vswarm train`: YOLOv3-tiny by the paper's recipe (reference §3-§5), resumable.

``train(cfg, hyp)`` sets up the run and loops over epochs; ``train_one_epoch`` is one pass over
the loader. Loop state lives in locals and the checkpoint dict (``checkpoint_state``), never on
an object. Run folder (Ultralytics layout): ``runs/train/<name>/{args.yaml, hyp.yaml,
results.csv, results.png, labels.png, weights/last.pt, weights/best.pt, train_batch0.jpg}``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import math
import os
import random
import shutil
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
import yaml
from torch import distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data.distributed import DistributedSampler

from .darknet import build_model, load_tensor_file, load_weights_into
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
from .evaluate import Metrics, evaluate
from .faults import kill_point
from .formats import (
    FormatError,
    atomic_write_bytes,
    read_yaml,
    remove_stale_temporaries,
    write_yaml,
)
from .loss import build_targets, compute_loss
from .plots import batch_sheet, histogram_panels, line_panels
from .runs import run_folder
from .settings import check_settings, setting
from .shipped import MODEL_CFG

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


OPTIMIZERS = ("sgd", "adamw")
OBJ_TARGETS = ("giou", "one")  # objectness target at positives: the box's GIoU (paper), or 1


@dataclass
class Hyp:
    """Hyperparameters; ``configs/paper.yaml`` documents each with the paper's value,
    ``configs/short.yaml`` with the short-run recipe's (``recipes``)."""

    lr0: float = 0.01
    lrf: float = 0.05
    momentum: float = 0.937
    weight_decay: float = 5e-4
    warmup_epochs: float = 3.0
    warmup_iterations: int = 500
    warmup_max_fraction: float = 0.1
    warmup_bias_lr: float = 0.1
    warmup_momentum: float = 0.9
    giou: float = 3.54
    obj: float = 64.3
    anchor_iou: float = 0.2
    nominal_batch: int = 64
    ema_decay: float = 0.9999
    ema_ramp: float = 2000.0
    ema_ramp_max_fraction: float = 0.17
    ema_window_max_fraction: float = 0.05
    mosaic: bool = True
    close_mosaic: int = 0
    brightness: float = 0.36
    flip_lr: float = 0.5
    multiscale: bool = True
    optimizer: str = "sgd"
    obj_target: str = "giou"
    obj_fine: float = 1.0

    def __post_init__(self) -> None:
        check_settings(
            "hyperparameters",
            self,
            at_least_one=("nominal_batch",),
            positive=("lr0", "ema_ramp"),
            non_negative=("weight_decay", "warmup_epochs", "warmup_iterations", "warmup_bias_lr",
                          "giou", "obj", "brightness", "close_mosaic", "obj_fine"),
            unit=("lrf", "anchor_iou", "ema_ramp_max_fraction", "ema_window_max_fraction"),
            probability=("momentum", "warmup_momentum", "warmup_max_fraction", "ema_decay",
                         "flip_lr"),
            problems=[
                *([f"optimizer must be one of {OPTIMIZERS}"]
                  if self.optimizer not in OPTIMIZERS else []),
                *([f"obj_target must be one of {OBJ_TARGETS}"]
                  if self.obj_target not in OBJ_TARGETS else []),
            ],
        )  # fmt: skip

    @classmethod
    def load(cls, path: Path | None, overrides: dict[str, str] | None = None) -> Hyp:
        """From a YAML file, then ``overrides`` (command-line text, parsed as YAML scalars)."""
        doc = dict(read_yaml(path) or {}) if path else {}
        doc.update({k: yaml.safe_load(v) for k, v in (overrides or {}).items()})
        default = cls()
        unknown = set(doc) - set(default.__dict__)
        if unknown:
            raise FormatError(f"{path}: unknown hyperparameters {sorted(unknown)}")
        values = {}
        for key, value in doc.items():
            kind = type(getattr(default, key))
            if kind is bool and not isinstance(value, bool):
                raise FormatError(f"{path}: {key} must be true or false, got {value!r}")
            try:
                values[key] = kind(value)
            except (TypeError, ValueError):
                where = path or "hyperparameters"
                raise FormatError(
                    f"{where}: {key} must be a {kind.__name__}, got {value!r}"
                ) from None
        return cls(**values)


@dataclass
class TrainConfig:
    """What to train on and where to write; no hyperparameters here (see ``Hyp``)."""

    data: Path | None = setting(None, "dataset YAML (path/train/val/names); a resume keeps its own")
    cfg: Path = setting(MODEL_CFG, "Darknet model cfg")
    weights: Path | None = setting(
        None, "start from our .pt or Darknet .weights / .conv.15 (e.g. COCO yolov3-tiny.weights)"
    )
    epochs: int = setting(77, "epochs (paper: 77)")
    batch: int = setting(64, "images per iteration, accumulated to the recipe's nominal batch")
    img: int = setting(512, "px, base training size (square mosaics) and validation long side")
    device: str = setting("cpu", "cpu, cuda or cuda:N")
    workers: int = setting(2, "data-loading worker processes")
    cache: bool = setting(False, "keep decoded images in RAM")
    project: Path = setting(Path("runs/train"), "folder of the runs")
    name: str = setting("exp", "run folder under the project")
    exist_ok: bool = setting(False, "reuse an existing NAME instead of NAME2, NAME3...")
    resume: Path | None = setting(
        None, "a run folder to continue from weights/last.pt, with its own settings (args.yaml)"
    )
    val_every: int = setting(1, "epochs between validations (the last epoch always validates)")
    skip_bad: bool = setting(False, "train on the rest when some label files are malformed")
    seed: int = setting(0, "random seed")

    def __post_init__(self) -> None:
        check_settings(
            "training settings",
            self,
            at_least_one=("epochs", "batch", "val_every"),
            non_negative=("workers",),
            stride=("img",),
            problems=["data must be given unless resuming"]
            if self.data is None and self.resume is None
            else (),
        )


# What a resumed run takes from its caller rather than from its args.yaml: where it runs and
# how it reports. Everything else (data, epochs, batch, size, ...) is the run's own, so the
# schedule and the results.csv rows match an uninterrupted run.
RESUME_FROM_CALLER = ("device", "workers")
PATH_SETTINGS = ("data", "cfg", "weights", "project", "resume")


def resumed_config(cfg: TrainConfig) -> TrainConfig:
    """The settings of the run in ``cfg.resume`` (its args.yaml), with the caller's
    ``RESUME_FROM_CALLER``."""
    run_dir = Path(cfg.resume)
    doc = read_yaml(run_dir / "args.yaml")
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    if not isinstance(doc, dict) or not set(doc) <= names:
        raise FormatError(f"{run_dir / 'args.yaml'}: not the args.yaml of a vswarm training run")
    values = {k: Path(v) if k in PATH_SETTINGS and v is not None else v for k, v in doc.items()}
    values.update({k: getattr(cfg, k) for k in RESUME_FROM_CALLER}, resume=run_dir)
    return TrainConfig(**values)


# ---------------------------------------------------------------------------------------------
# Schedule, optimiser, EMA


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
        )
        # The GIoU objectness target ramps in from 1 over the warm-up; "one" keeps it at 1.
        ratio = min(1.0, ni / warmup_iters) if hyp.obj_target == "giou" else 0.0
        finest = min(y.stride for y in layers)
        balance = [hyp.obj_fine if y.stride == finest else 1.0 for y in layers]
        parts = compute_loss(heads, lt, hyp.giou, hyp.obj, giou_ratio=ratio, obj_balance=balance)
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


def checkpoint_state(epoch, model, ema, optimizer, scheduler, iteration, best, hyp, cfg) -> dict:
    """Everything a resume needs; tensors and plain types only (loads with weights_only)."""
    return {
        "epoch": epoch,  # last completed epoch
        "iteration": iteration,
        "best_fitness": best,
        "model": model.state_dict(),
        "ema": ema.model.state_dict(),
        "ema_updates": ema.updates,
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "hyp": dataclasses.asdict(hyp),
        "cfg": str(cfg.cfg),
    }


def previous_checkpoint(path: Path) -> Path:
    """Where ``save_checkpoint(..., keep_previous=True)`` keeps the one before: last.prev.pt."""
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def save_checkpoint(path: Path, state: dict, keep_previous: bool = False) -> None:
    """Write ``state`` to ``path`` atomically; with ``keep_previous``, the checkpoint it
    replaces stays as ``last.prev.pt`` (a hard link, so no copy and no moment without either),
    for a resume to fall back on when ``last.pt`` is later found unreadable."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    previous = previous_checkpoint(path)
    # Already the same file where a run was killed between the two renames (a rename onto a
    # hard link of the same file does nothing and would leave the link behind).
    if keep_previous and path.exists() and not (previous.exists() and previous.samefile(path)):
        link = path.with_name(f".{previous.name}.{os.getpid()}.link.tmp")
        link.unlink(missing_ok=True)
        try:
            os.link(path, link)
        except OSError:  # a file system without hard links: copy
            shutil.copyfile(path, link)
        os.replace(link, previous)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path) -> dict:
    state = load_tensor_file(path)
    if not isinstance(state, dict) or "epoch" not in state:
        raise FormatError(f"{path}: not a vswarm training checkpoint (no 'epoch')")
    return state


def load_resume_checkpoint(run_dir: Path, log: Callable[[str], None]) -> dict | None:
    """``weights/last.pt`` of a run, or, when it cannot be read (cut short by a full disk or a
    copy), the checkpoint before it, ``last.prev.pt``, with a one-line warning; None for a run
    killed before its first checkpoint (it starts again from its first epoch)."""
    last = run_dir / "weights" / "last.pt"
    if not last.exists() and not previous_checkpoint(last).exists():
        if not (run_dir / "args.yaml").exists():
            raise FormatError(f"{last}: file not found")
        log(f"warning: {last}: no checkpoint yet; the run starts again from its first epoch")
        return None
    try:
        return load_checkpoint(last)
    except FormatError as e:
        previous = previous_checkpoint(last)
        if not previous.exists():
            raise
        state = load_checkpoint(previous)
        log(f"warning: {e}; resuming from {previous} (epoch {state['epoch'] + 1}) instead")
        return state


# ---------------------------------------------------------------------------------------------
# The run


def remove_run_litter(run_dir: Path, log: Callable[[str], None]) -> None:
    """Temporary files a killed run left in its folder (a checkpoint or results.csv cut off
    before its rename): removed, each named."""
    for folder in (run_dir, run_dir / "weights"):
        for path in remove_stale_temporaries(folder):
            log(f"removed {path}, left by a run that was killed")


def resume_state(
    cfg: TrainConfig, main: bool, log: Callable[[str], None]
) -> tuple[dict | None, Hyp]:
    """The checkpoint a resumed run continues from (None where it was killed before its
    first) and its own hyperparameters; the main process first clears the killed run's
    litter."""
    run_dir = Path(cfg.resume)
    if main:
        remove_run_litter(run_dir, log)
    state = load_resume_checkpoint(run_dir, log)
    if state is None:
        return None, Hyp.load(run_dir / "hyp.yaml")
    return state, Hyp(**state["hyp"])


def new_run_folder(cfg: TrainConfig, hyp: Hyp, log: Callable[[str], None]) -> Path:
    """``runs/train/<name>`` (``<name>2``... unless ``exist_ok``) with ``args.yaml`` and
    ``hyp.yaml``: made once the model, its weights and the data have loaded, so a bad input
    leaves no run behind."""
    run_dir = run_folder(cfg.project, cfg.name, cfg.exist_ok)
    remove_run_litter(run_dir, log)
    (run_dir / "weights").mkdir(parents=True, exist_ok=True)
    args = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    # Absolute paths: a resume may start from another working directory.
    write_yaml(
        run_dir / "args.yaml",
        {k: str(v.resolve()) if isinstance(v, Path) else v for k, v in args.items()},
    )
    write_yaml(run_dir / "hyp.yaml", dataclasses.asdict(hyp))
    return run_dir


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
    augment = AugmentConfig(mosaic=hyp.mosaic, brightness=hyp.brightness, flip_lr=hyp.flip_lr)
    return YoloDataset(train_split, cfg.img, augment, cfg.cache), YoloDataset(
        val_split, cfg.img, None, cfg.cache
    )


def restore(
    state: dict, model, ema: ModelEMA | None, optimizer, scheduler
) -> tuple[int, int, float]:
    """Load a checkpoint's full state; returns (first epoch to run, iteration, best AP@0.5)."""
    model.load_state_dict(state["model"])
    if ema is not None:
        ema.model.load_state_dict(state["ema"])
        ema.updates = state["ema_updates"]
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    return state["epoch"] + 1, state["iteration"], state["best_fitness"]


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

    @property
    def best_weights(self) -> Path | None:
        return self.run_dir / "weights" / "best.pt" if self.run_dir else None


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
