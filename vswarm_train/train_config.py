"""The settings of a training run: hyperparameters (``Hyp``, the recipe files in ``configs/``)
and what to train on and where (``TrainConfig``), and what a resumed run takes from its own."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from .formats import (
    FormatError,
    read_yaml,
)
from .loss import BOX_LOSSES
from .settings import check_settings, load_settings, setting
from .shipped import MODEL_CFG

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
    scale: float = 0.0
    multiscale: bool = True
    optimizer: str = "sgd"
    obj_target: str = "giou"
    obj_fine: float = 1.0
    obj_ignore: float = 1.0
    near_cells: float = 0.0
    copy_paste: int = 0
    box_loss: str = "giou"

    def __post_init__(self) -> None:
        check_settings(
            "hyperparameters",
            self,
            at_least_one=("nominal_batch",),
            positive=("lr0", "ema_ramp"),
            non_negative=("weight_decay", "warmup_epochs", "warmup_iterations", "warmup_bias_lr",
                          "giou", "obj", "brightness", "close_mosaic", "obj_fine", "copy_paste"),
            unit=("lrf", "anchor_iou", "obj_ignore", "ema_ramp_max_fraction",
                  "ema_window_max_fraction"),
            probability=("momentum", "warmup_momentum", "warmup_max_fraction", "ema_decay",
                         "flip_lr", "scale"),
            problems=[
                *([f"optimizer must be one of {OPTIMIZERS}"]
                  if self.optimizer not in OPTIMIZERS else []),
                *([f"obj_target must be one of {OBJ_TARGETS}"]
                  if self.obj_target not in OBJ_TARGETS else []),
                *([f"box_loss must be one of {BOX_LOSSES}"]
                  if self.box_loss not in BOX_LOSSES else []),
                *(["near_cells must be in [0, 0.5]"]
                  if not 0 <= self.near_cells <= 0.5 else []),
            ],
        )  # fmt: skip

    @classmethod
    def load(cls, path: Path | None, overrides: dict[str, str] | None = None) -> Hyp:
        """From a YAML file (None: the defaults), then ``overrides`` (``KEY=VALUE`` text)."""
        return load_settings(cls, path, overrides, what="hyperparameters")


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
