"""What every command shares: options whose help is their setting's, the parsing of
WIDTHxHEIGHT and KEY=VALUE, and the one error handler (``ErrorsAsOneLine``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from . import terminal as show
from .detect import DetectConfig
from .errors import VswarmError
from .label.config import LabelConfig
from .settings import setting_help
from .train_config import TrainConfig


def opt(config: type, name: str, *flags: str, **kwargs: Any) -> Any:
    """An option whose help is ``config``'s field ``name``'s (written once, on the field)."""
    text = setting_help(config)[name]
    return typer.Option(*flags, help=f"{text[:1].upper()}{text[1:]}.", **kwargs)


class DefaultCommandGroup(TyperGroup):
    """A group that runs its ``run`` command when the first word is not a command name, so
    ``vswarm label video.mp4 --out ds`` works beside ``vswarm label calibrate ...``."""

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        bare = (
            not args and not self.no_args_is_help
        )  # `vswarm train` alone: run, which says why not
        if bare or (args and args[0] not in self.commands and args[0] not in ("--help", "-h")):
            args = ["run", *args]
        return super().parse_args(ctx, args)


class RunHelpGroup(DefaultCommandGroup):
    """A ``DefaultCommandGroup`` whose ``--help`` is its ``run`` command's: ``vswarm train
    --help`` lists the training options (and names ``vswarm train settings``)."""

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        if args and args[0] in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


# Library parameters whose flag is not `--` + the name with dashes.
FLAG_OF_PARAMETER = {"names": "--name", "source_names": "--source-name"}


def as_flags(message: str) -> str:
    """A library message with each parameter it names in backticks (`overwrite=True`,
    `name`) shown as the command-line flag (--overwrite, --name)."""

    def flag(m: re.Match) -> str:
        name = m.group(1)
        return FLAG_OF_PARAMETER.get(name, "--" + name.replace("_", "-"))

    return re.sub(r"`([a-z_]+)(?:=True)?`", flag, message)


class ErrorsAsOneLine(TyperGroup):
    """The top-level group and the one error handler of every command: the library's own
    errors (``VswarmError``) and those of the operating system (a full disk, a read-only
    folder, a file that went away) are one line naming the file or flag, exit status 1."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except VswarmError as e:
            raise fail(as_flags(str(e))) from None
        except FloatingPointError as e:  # a training run whose loss is no longer finite
            raise fail(str(e)) from None
        except OSError as e:
            where = f"{e.filename}: " if e.filename else ""
            raise fail(f"{where}{e.strerror or e}") from None


def fail(message: str) -> typer.Exit:
    """Print a one-line error and return the exit to raise."""
    show.err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code=1)


def key_values(items: list[str] | None, flag: str) -> dict[str, str]:
    """``KEY=VALUE`` items of a repeated option as a dict; anything else is a one-line error."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise fail(f"{flag} {item!r}: expected KEY=VALUE")
        out[key] = value
    return out


def parse_size(text: str) -> tuple[int, int]:
    """'720x540' -> (720, 540)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not WIDTHxHEIGHT, e.g. 720x540") from None
    if w <= 0 or h <= 0:
        raise typer.BadParameter(f"{text!r}: width and height must be positive")
    return w, h


def parse_img(text: str) -> dict[str, int]:
    """``--img``, one meaning in every command: 'N' -> {"long_side": N} (the other side from
    the data's aspect, rounded to 32), 'WxH' -> {"width": W, "height": H}."""
    if "x" not in text.lower():
        try:
            n = int(text)
        except ValueError:
            raise typer.BadParameter(
                f"{text!r} is neither N nor WIDTHxHEIGHT, e.g. 416 or 512x384"
            ) from None
        if n <= 0:
            raise typer.BadParameter(f"{text!r}: the long side must be positive")
        return {"long_side": n}
    w, h = parse_size(text)
    return {"width": w, "height": h}


IMG_HELP = (
    "Input size, px: N, the long side (the other from the data's aspect, rounded to 32), or "
    "WIDTHxHEIGHT"
)

# Options several commands share.
TopicOpt = Annotated[str | None, opt(DetectConfig, "topic")]
FpsOpt = Annotated[float | None, typer.Option(help="Frame rate of an image folder, Hz.")]
SettingsOpt = Annotated[
    Path | None,
    typer.Option(
        "--settings",
        help="Labeller settings YAML, e.g. DATASET/report/<flight>.yaml as `vswarm label` wrote "
        "it (default: the defaults; `vswarm label settings` lists them).",
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override one labeller setting: KEY=VALUE (repeat)."),
]
HistoryOpt = Annotated[int | None, opt(LabelConfig, "history")]
EveryOpt = Annotated[int | None, opt(LabelConfig, "every")]
MaxFramesOpt = Annotated[int | None, opt(LabelConfig, "max_frames")]
SelectOpt = Annotated[int | None, opt(LabelConfig, "select")]
WeightsOpt = Annotated[
    Path, typer.Option(help="Our .pt, the flight-stack .pt, Darknet .weights or an exported .onnx.")
]
ModelCfgOpt = Annotated[Path, opt(TrainConfig, "cfg")]
InputSizeOpt = Annotated[str, typer.Option(help=f"{IMG_HELP} (plain resize, as onboard).")]
ConfOpt = Annotated[float, opt(DetectConfig, "conf")]
IouOpt = Annotated[float, opt(DetectConfig, "iou")]
DeviceOpt = Annotated[str, opt(DetectConfig, "device")]
RangeModelOpt = Annotated[str, opt(DetectConfig, "range_model")]
NameOpt = Annotated[str, opt(DetectConfig, "name")]
ExistOkOpt = Annotated[bool, opt(DetectConfig, "exist_ok")]


def label_settings(
    settings_file: Path | None, sets: list[str] | None, **flags: int | None
) -> LabelConfig:
    """The labeller's settings: the file, then ``--set`` items, then the flags given."""
    overrides = key_values(sets, "--set")
    overrides.update({k: str(v) for k, v in flags.items() if v is not None})
    return LabelConfig.load(settings_file, overrides)


LabelledFpsOpt = Annotated[
    float | None,
    typer.Option(help="Frame rate of an image folder, Hz (default: the one --settings records)."),
]
RecipeOpt = Annotated[
    str,
    typer.Option(
        help="auto, paper, short or scratch (configs/<recipe>.yaml): auto takes the paper's for "
        "runs of >= 10,000 updates of 64 images, else short from --weights, scratch without."
    ),
]
HypSetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--hyp-set",
        "--set",
        help="Override one hyperparameter: KEY=VALUE (repeat; `vswarm train settings` lists them).",
    ),
]
