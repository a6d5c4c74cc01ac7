"""The settings of a training run: hyperparameters (``Hyp``, the recipe files in ``configs/``)
and what to train on and where (``TrainConfig``), and what a resumed run takes from its own."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from .augment import AugmentConfig
from .formats import FormatError, read_yaml
from .loss import LossConfig
from .runs import RunOutput
from .schedule import ScheduleConfig
from .settings import check_settings, load_settings, merge_rules, setting
from .shipped import MODEL_CFG

# Hyperparameters renamed since a run wrote its hyp.yaml: a resume reads the old name as the new.
RENAMED = {"giou": "box"}


@dataclass
class Hyp(AugmentConfig, LossConfig, ScheduleConfig):
    """Hyperparameters: the schedule's, the loss's and the augmentation's settings in one flat
    set of keys (a recipe file, ``--hyp-set KEY=VALUE``), each field written once in its
    concern's dataclass with default and help; the defaults are the paper's. ``vswarm train
    settings`` lists them; ``configs/<recipe>.yaml`` sets them (``recipes``)."""

    def __post_init__(self) -> None:
        rules = merge_rules(c.rules(self) for c in (ScheduleConfig, LossConfig, AugmentConfig))
        check_settings("hyperparameters", self, **rules)

    @classmethod
    def load(cls, path: Path | None, overrides: dict[str, str] | None = None) -> Hyp:
        """From a YAML file (None: the defaults), then ``overrides`` (``KEY=VALUE`` text)."""
        return load_settings(cls, path, overrides, what="hyperparameters", renamed=RENAMED)

    @classmethod
    def from_saved(cls, values: dict) -> Hyp:
        """The hyperparameters a checkpoint recorded (``dataclasses.asdict``), old names too."""
        return cls(**{RENAMED.get(k, k): v for k, v in values.items()})


@dataclass
class TrainConfig(RunOutput):
    """What to train on and where to write; no hyperparameters here (see ``Hyp``)."""

    TASK: ClassVar[str] = "train"

    data: Path | None = setting(None, "dataset YAML (path/train/val/names); a resume keeps its own")
    cfg: Path = setting(MODEL_CFG, "Darknet model cfg")
    weights: Path | None = setting(
        None, "start from our .pt or Darknet .weights / .conv.15 (e.g. COCO yolov3-tiny.weights)"
    )
    epochs: int = setting(77, "epochs (paper: 77); a run for a `time` plans its own")
    time: float | None = setting(
        None,
        "minutes: train for this long instead of `epochs` (the schedule fits the time, "
        "from the first batches' speed, corrected each epoch; stops on time)",
    )
    batch: int = setting(
        8,
        "images per iteration, accumulated to the recipe's nominal batch (the short recipes' "
        "8: an update a batch; the paper's 64: every 8, or --batch 64 where memory allows)",
    )
    img: int = setting(
        512,
        "px, the long side: base training size (square mosaics) and validation long side "
        "(WIDTHxHEIGHT: its long side)",
    )
    device: str = setting("cpu", "cpu, cuda or cuda:N")
    workers: int = setting(2, "data-loading worker processes")
    cache: bool = setting(False, "keep decoded training images in RAM")
    resume: Path | None = setting(
        None, "a run folder to continue from weights/last.pt, with its own settings (args.yaml)"
    )
    val_every: int = setting(1, "epochs between validations (the last epoch always validates)")
    background_share: float = setting(
        0.0,
        "the least share of an epoch's images that are background images (empty label files, "
        "`vswarm label --background`), each listed as often as that takes; 0: each once. 0.2 "
        "on every labelled frame: false positives 1.9-2.6 times fewer (README section 5)",
    )
    skip_bad: bool = setting(False, "train on the rest when some label files are malformed")
    seed: int = setting(0, "random seed")

    def __post_init__(self) -> None:
        no_data = self.data is None and self.resume is None
        bad_time = self.time is not None and not self.time > 0
        bad_share = not 0 <= self.background_share < 1
        check_settings(
            "training settings",
            self,
            at_least_one=("epochs", "batch", "val_every"),
            non_negative=("workers",),
            stride=("img",),
            problems=[
                *(["data must be given unless resuming"] if no_data else []),
                *([f"time must be positive minutes, got {self.time}"] if bad_time else []),
                *(
                    [f"background_share must lie in [0, 1), got {self.background_share}"]
                    if bad_share
                    else []
                ),
            ],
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
