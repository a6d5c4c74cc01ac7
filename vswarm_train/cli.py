"""The ``vswarm`` command line: parses options into configs and calls one library function each.

Nothing here holds logic a user could not reach from Python: every command's body is a call into
``vswarm_train`` with plain arguments, plus progress bars and tables around it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from typer.core import TyperGroup

from .detect import DetectConfig, detect_source_boxes, run_detect
from .errors import VswarmError
from .evaluate import EvalConfig, run_eval
from .export import FORMATS, ExportConfig, check_formats
from .export import export as run_export
from .label.autolabel import (
    calibrate,
    label_dataset,
    run_labeller,
    summary_rows,
)
from .label.compare import compare_labels, load_labels
from .label.config import REASONS, LabelConfig, labelled_fps
from .label.size_map import SizeMap
from .label.sources import open_source
from .localize import (
    FLIGHTSTACK_BEARING_SIGMA_DEG,
    FLIGHTSTACK_RANGE_SIGMA_M,
    LocalizeConfig,
    LocalizeResult,
    read_detections,
    run_localize,
)
from .recipes import run_hyperparameters
from .synth import FlightConfig, write_dataset, write_flight
from .train import Hyp, TrainConfig, resumed_config
from .train import train as train_run

console = Console()
err_console = Console(stderr=True)
_L = LabelConfig()
_F = FlightConfig()


class DefaultCommandGroup(TyperGroup):
    """A group that runs its ``run`` command when the first word is not a command name.

    So ``vswarm label video.mp4 --out ds`` works beside ``vswarm label calibrate ...``.
    """

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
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
        except OSError as e:
            where = f"{e.filename}: " if e.filename else ""
            raise fail(f"{where}{e.strerror or e}") from None


app = typer.Typer(
    cls=ErrorsAsOneLine,
    help="vswarm-train: autolabel tripod drone footage, train, evaluate and export a detector.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
label_app = typer.Typer(
    cls=DefaultCommandGroup,
    help="Autolabel footage into a YOLO dataset (vswarm label SOURCE... --out DATASET); calibrate.",
    no_args_is_help=True,
)
dataset_app = typer.Typer(help="Inspect and compare label sets.", no_args_is_help=True)
app.add_typer(label_app, name="label")
app.add_typer(dataset_app, name="dataset")


@app.callback()
def quiet_ffmpeg() -> None:
    # FFmpeg, inside OpenCV, writes its own lines ("moov atom not found", a damaged frame's
    # macroblocks) straight to stderr, around the one-line error or the corrupt-frame warning
    # and count the sources give. Set OPENCV_FFMPEG_LOGLEVEL (e.g. 24) to see them.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


def fail(message: str) -> typer.Exit:
    """Print a one-line error and return the exit to raise."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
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


ConfigT = TypeVar("ConfigT")


def settings(config_type: type[ConfigT], **values: Any) -> ConfigT:
    """``config_type(**values)``; a setting out of range (ValueError) is a one-line error."""
    try:
        return config_type(**values)
    except ValueError as e:
        raise fail(str(e)) from None


def parse_size(text: str) -> tuple[int, int]:
    """'720x540' -> (720, 540)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not WIDTHxHEIGHT, e.g. 720x540") from None
    if w <= 0 or h <= 0:
        raise typer.BadParameter(f"{text!r}: width and height must be positive")
    return w, h


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
    )


class _Bars:
    """One rich progress task per flight, fed by the library's (name, done, total) callback."""

    def __init__(self, progress: Progress, unit: str = "frames"):
        self.progress = progress
        self.unit = unit
        self.tasks: dict[str, int] = {}

    def __call__(self, name: str, done: int, total: int) -> None:
        if name not in self.tasks:
            self.tasks[name] = self.progress.add_task(name, total=total or None, rate="")
        task_id = self.tasks[name]
        task = self.progress.tasks[task_id]
        speed = task.speed
        rate = f"{speed:6.1f} {self.unit}/s" if speed else ""
        self.progress.update(task_id, completed=done, rate=rate)


# ---------------------------------------------------------------------------------------------
# synth


@app.command()
def synth(
    out: Annotated[Path, typer.Argument(help="Output folder (one sub-folder per flight).")],
    flights: Annotated[int, typer.Option(min=1, help="Number of flights.")] = 1,
    frames: Annotated[int, typer.Option(help="Frames per flight.")] = _F.frames,
    seed: Annotated[int, typer.Option(help="Random seed; flight k uses seed + k.")] = 0,
    size: Annotated[str, typer.Option(help="Frame size WIDTHxHEIGHT in px.")] = "720x540",
    fps: Annotated[float, typer.Option(help="Frames per second.")] = _F.fps,
    drone_size: Annotated[
        float, typer.Option(help="Side of the cube holding the drone, metres.")
    ] = _F.drone_size,
    min_range: Annotated[
        float, typer.Option(help="Closest approach to the camera, metres (>= 1).")
    ] = _F.min_range,
    max_range: Annotated[float, typer.Option(help="Farthest range, metres.")] = _F.max_range,
    distractors: Annotated[
        bool, typer.Option(help="Add a distant walker and a tree swaying in the wind.")
    ] = False,
    dataset: Annotated[
        bool, typer.Option(help="Write a YOLO dataset straight from truth instead of flights.")
    ] = False,
    images: Annotated[int, typer.Option(min=1, help="Images in --dataset mode.")] = 200,
    overwrite: Annotated[bool, typer.Option(help="Replace existing flights.")] = False,
) -> None:
    """Synthesise tripod flights (video, camera.yaml, truth.json) or a YOLO dataset."""
    w, h = parse_size(size)
    cfg = settings(
        FlightConfig,
        frames=frames,
        fps=fps,
        width=w,
        height=h,
        drone_size=drone_size,
        min_range=min_range,
        max_range=max_range,
        distractors=distractors,
    )
    with _progress() as progress:
        bars = _Bars(progress, "images" if dataset else "frames")
        if dataset:
            if (out / "data.yaml").exists() and not overwrite:
                raise fail(f"{out}: a dataset exists already (pass --overwrite to replace it)")
            done = iter(range(1, images + 1))
            write_dataset(
                out, images, seed, cfg, progress=lambda: bars("dataset", next(done), images)
            )
            console.print(f"dataset: {out / 'data.yaml'}")
            return
        for k in range(flights):
            folder = out / f"flight_{k:03d}"
            if (folder / "truth.json").exists() and not overwrite:
                raise fail(f"{folder}: flight exists already (pass --overwrite to replace it)")
            done = iter(range(1, frames + 1))
            video = write_flight(
                folder,
                cfg,
                seed + k,
                progress=lambda n=folder.name, d=done: bars(n, next(d), frames),
            )
            console.print(f"flight: {video}")


# ---------------------------------------------------------------------------------------------
# label


HistoryOpt = Annotated[int, typer.Option(help="KNN background history, frames (paper: 10).")]
Dist2Opt = Annotated[float, typer.Option(help="KNN squared-distance threshold (paper: 500).")]
DilateOpt = Annotated[int, typer.Option(help="3x3 dilations joining arms and rotors (paper: 20).")]


@label_app.command("run")
def label_run(
    sources: Annotated[
        list[Path], typer.Argument(help="Videos, image folders or ROS1/ROS2 bags; one flight each.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset folder to write or extend.")],
    val_flights: Annotated[
        str, typer.Option(help="Comma-separated flight names for the val split.")
    ] = "",
    val_fraction: Annotated[
        float, typer.Option(help="Share of flights for val when --val-flights is not given.")
    ] = 0.0,
    name: Annotated[
        list[str] | None, typer.Option(help="Flight name per source (default: file name).")
    ] = None,
    topic: Annotated[str | None, typer.Option(help="Image topic of a ROS bag.")] = None,
    fps: Annotated[float | None, typer.Option(help="Frame rate of an image folder, Hz.")] = None,
    history: HistoryOpt = _L.history,
    history_seconds: Annotated[
        float | None, typer.Option(help="Background history in seconds (overrides --history).")
    ] = None,
    dist2_threshold: Dist2Opt = _L.dist2_threshold,
    shadow_threshold: Annotated[
        float,
        typer.Option(help="KNN shadow ratio: darker by at most 1/this is shadow (OpenCV: 0.5)."),
    ] = _L.shadow_threshold,
    dilate_iterations: DilateOpt = _L.dilate_iterations,
    min_area: Annotated[
        float, typer.Option(help="Smallest dilated blob, fraction of frame.")
    ] = _L.min_area,
    max_area: Annotated[
        float, typer.Option(help="Largest dilated blob, fraction of frame.")
    ] = _L.max_area,
    min_foreground_px: Annotated[
        int, typer.Option(help="Fewest undilated foreground pixels of a drone blob.")
    ] = _L.min_foreground_px,
    extent_threshold: Annotated[
        float, typer.Option(help="Gray levels off the background that widen a box (0: off).")
    ] = _L.extent_threshold,
    min_box_px: Annotated[
        float, typer.Option(help="Shortest longer side of a drone's box, px.")
    ] = _L.min_box_px,
    max_height_ratio: Annotated[
        float, typer.Option(help="Tallest box, as height / width (a walker is about 3).")
    ] = _L.max_height_ratio,
    min_fill: Annotated[
        float,
        typer.Option(help="Fewest foreground pixels per pixel of the box (scattered specks)."),
    ] = _L.min_fill,
    warmup_frames: Annotated[
        int | None, typer.Option(help="Frames skipped while the model fills (default: history).")
    ] = None,
    every: Annotated[int, typer.Option(help="Label every n-th frame.")] = _L.every,
    max_frames: Annotated[int | None, typer.Option(help="Stop after this many frames.")] = None,
    prime_seconds: Annotated[
        float,
        typer.Option(
            help="First seconds whose median frame starts the slow background, s; those frames "
            "wait in memory (0: off)."
        ),
    ] = _L.prime_seconds,
    border_margin: Annotated[
        int, typer.Option(help="Skip boxes this close to the border, px.")
    ] = _L.border_margin,
    ambiguity_ratio: Annotated[
        float, typer.Option(help="Skip when the 2nd blob is this fraction of the largest.")
    ] = _L.ambiguity_ratio,
    max_jump: Annotated[
        float, typer.Option(help="Largest centre move from the last box, in box diagonals.")
    ] = _L.max_jump,
    max_size_change: Annotated[
        float, typer.Option(help="Largest width/height ratio to the last box.")
    ] = _L.max_size_change,
    size_slack_px: Annotated[
        float, typer.Option(help="Px added to both widths (heights) in that ratio.")
    ] = _L.size_slack_px,
    confirm_track: Annotated[
        bool,
        typer.Option(help="Label only blobs on a three-frame track (in its middle or at its end)."),
    ] = _L.confirm_track,
    track_gap_frames: Annotated[
        int, typer.Option(help="Frames after which the previous blob is too old to compare with.")
    ] = _L.track_gap_frames,
    max_foreground: Annotated[
        float, typer.Option(help="Foreground fraction of a frame that counts as a flood.")
    ] = _L.max_foreground,
    clutter_seconds: Annotated[
        float, typer.Option(help="Clutter window centred on each frame, s.")
    ] = _L.clutter_seconds,
    clutter_onsets: Annotated[
        float, typer.Option(help="Times per window a 16 px cell turns busy before it is clutter.")
    ] = _L.clutter_onsets,
    clutter_share: Annotated[
        float, typer.Option(help="Share of the window a cell may be busy before it is clutter.")
    ] = _L.clutter_share,
    clutter_spill: Annotated[
        float,
        typer.Option(
            help="Share of the onset limit that makes a clutter cell's neighbour clutter."
        ),
    ] = _L.clutter_spill,
    clutter_pixel_share: Annotated[
        float,
        typer.Option(
            help="A box cut by cleared clutter grows back over pixels busy at most this share of "
            "the window (a drone passing, not foliage); 0: never."
        ),
    ] = _L.clutter_pixel_share,
    clutter_pixel_block: Annotated[
        float,
        typer.Option(
            help="... and stays cut (frame skipped) where it borders a cleared pixel busier than "
            "this share; at least --clutter-pixel-share."
        ),
    ] = _L.clutter_pixel_block,
    size_map: Annotated[
        Path | None, typer.Option(help="Size map YAML from `vswarm label calibrate`.")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace flights that exist already.")] = False,
) -> None:
    """Label tripod footage by background subtraction into a YOLO dataset."""
    # Every LabelConfig field is an option of the same name (tests/test_cli.py checks it).
    options = locals()
    cfg = LabelConfig(**{f.name: options[f.name] for f in dataclasses.fields(LabelConfig)})
    smap = SizeMap.load(size_map) if size_map else None
    with _progress() as progress:
        results = label_dataset(
            sources,
            out,
            cfg,
            size_map=smap,
            names=name or (),
            topic=topic,
            fps=fps,
            val_flights=[v for v in val_flights.split(",") if v],
            val_fraction=val_fraction,
            overwrite=overwrite,
            on_progress=_Bars(progress),
            on_warning=lambda m: err_console.print(f"[yellow]warning:[/] {m}", highlight=False),
        )
    _print_summary(results)
    console.print(f"dataset: {out / 'data.yaml'}   contact sheets: {out / 'report'}/<flight>.png")
    if sum(r.labelled for r in results) == 0:
        raise fail("no frame was labelled")


def _print_summary(results) -> None:
    """Frames read, labelled and skipped per reason, a row per flight (and their total). The
    reasons share one column, most frequent first, so the table fits a terminal of any width
    however many reasons occur."""
    rows = summary_rows(results)
    if len(rows) > 1:
        rows.append({k: "total" if k == "flight" else sum(r[k] for r in rows) for k in rows[0]})
    corrupt = any(r["corrupt"] for r in rows)
    table = Table(title="vswarm label")
    table.add_column("flight", no_wrap=True)
    for c in ("read", "labelled"):
        table.add_column(c, justify="right")
    table.add_column("skipped, by reason")
    if corrupt:
        table.add_column("corrupt", justify="right")
    for r in rows:
        counts = sorted(((r[k], k) for k in REASONS if r[k]), key=lambda c: (-c[0], c[1]))
        cells = [r["flight"], str(r["read"]), str(r["labelled"])]
        cells.append(", ".join(f"{reason} {n}" for n, reason in counts) or "-")
        table.add_row(*cells, *([str(r["corrupt"])] if corrupt else []))
    console.print(table)


@label_app.command("calibrate")
def label_calibrate(
    sources: Annotated[list[Path], typer.Argument(help="Footage, as for `vswarm label`.")],
    reference: Annotated[
        list[Path],
        typer.Option(help="YOLO or LabelMe folder of hand boxes, one per source (repeat)."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Size map YAML to write.")],
    topic: Annotated[str | None, typer.Option(help="Image topic of a ROS bag.")] = None,
    fps: Annotated[
        float | None,
        typer.Option(
            help="Frame rate of an image folder, Hz (as given to `vswarm label`; default: the "
            "one --settings records)."
        ),
    ] = None,
    settings_file: Annotated[
        Path | None,
        typer.Option(
            "--settings",
            help="Labeller settings to fit with, e.g. DATASET/report/<flight>.yaml as `vswarm "
            "label` wrote it (default: the defaults).",
        ),
    ] = None,
    history: Annotated[
        int | None, typer.Option(help="Override: background history, frames.")
    ] = None,
    dist2_threshold: Annotated[
        float | None, typer.Option(help="Override: KNN squared-distance threshold.")
    ] = None,
    dilate_iterations: Annotated[
        int | None, typer.Option(help="Override: 3x3 dilations joining arms and rotors.")
    ] = None,
) -> None:
    """Fit a linear size map (w = a*raw + b, h likewise) from hand-corrected frames.

    Fit with the settings the flights are labelled with: the raw boxes depend on them.
    """
    if len(reference) not in (1, len(sources)):
        raise fail(f"{len(reference)} --reference for {len(sources)} sources: give 1 or one each")
    overrides = {
        k: v
        for k, v in (
            ("history", history),
            ("dist2_threshold", dist2_threshold),
            ("dilate_iterations", dilate_iterations),
        )
        if v is not None
    }
    base = LabelConfig.load(settings_file) if settings_file else LabelConfig()
    cfg = dataclasses.replace(base, **overrides)
    if fps is None and settings_file:
        fps = labelled_fps(settings_file)
    opened = [open_source(p, topic=topic, fps=fps) for p in sources]
    refs = [load_labels(reference[i if len(reference) > 1 else 0]) for i in range(len(opened))]
    with _progress() as progress:
        bars = _Bars(progress)
        results = [
            run_labeller(s, cfg, progress=lambda d, s=s: bars(s.name, d, len(s))) for s in opened
        ]
    fit = calibrate(results, refs)
    fit.size_map.save(out, fit.pairs, fit.iou_before, fit.iou_after)
    m = fit.size_map
    console.print(
        f"size map from {fit.pairs} pairs: w = {m.w_scale:.3f} raw + {m.w_offset:.1f} px, "
        f"h = {m.h_scale:.3f} raw + {m.h_offset:.1f} px\n"
        f"mean IoU against the reference: {fit.iou_before:.3f} before, {fit.iou_after:.3f} after\n"
        f"written: {out}"
    )


# ---------------------------------------------------------------------------------------------
# dataset compare


@dataset_app.command("compare")
def dataset_compare(
    pred: Annotated[Path, typer.Argument(help="Labels to judge: YOLO or LabelMe folder.")],
    ref: Annotated[Path, typer.Argument(help="Reference: YOLO/LabelMe folder or truth.json.")],
    iou: Annotated[float, typer.Option(help="IoU at which a label matches.")] = 0.5,
    worst: Annotated[int, typer.Option(help="How many of the worst frames to list.")] = 10,
    in_view_only: Annotated[
        bool, typer.Option(help="truth.json: leave out frames where the drone is cut off.")
    ] = False,
) -> None:
    """Recall, precision and mean IoU of one label set against another."""
    c = compare_labels(load_labels(pred), load_labels(ref, in_view_only), iou, worst)
    table = Table(title=f"{pred.name} vs {ref.name}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in c.as_dict().items():
        text = f"{value:.3f}" if isinstance(value, float) and not math.isnan(value) else str(value)
        table.add_row(key, text)
    console.print(table)
    if c.worst:
        console.print("worst labels (frame, IoU): " + ", ".join(f"{s} {v:.2f}" for s, v in c.worst))


# ---------------------------------------------------------------------------------------------
# train


@app.command()
def train(
    data: Annotated[
        Path | None,
        typer.Option(help="Dataset YAML (path/train/val/names); a --resume keeps its own."),
    ] = None,
    cfg: Annotated[Path, typer.Option(help="Darknet model cfg.")] = TrainConfig.cfg,
    recipe: Annotated[
        str,
        typer.Option(
            help="auto, paper or short (configs/<recipe>.yaml): auto takes the paper's for "
            "runs of >= 10,000 updates of 64 images, else short."
        ),
    ] = "auto",
    hyp: Annotated[
        Path | None, typer.Option(help="Hyperparameter YAML, instead of a --recipe.")
    ] = None,
    hyp_set: Annotated[
        list[str] | None, typer.Option(help="Override one hyperparameter: KEY=VALUE (repeat).")
    ] = None,
    weights: Annotated[
        Path | None,
        typer.Option(
            help="Start from our .pt or Darknet .weights (e.g. COCO yolov3-tiny.weights)."
        ),
    ] = None,
    epochs: Annotated[int, typer.Option(help="Epochs (paper: 77).")] = 77,
    batch: Annotated[int, typer.Option(help="Images per iteration; accumulated to 64.")] = 64,
    img: Annotated[int, typer.Option(help="Training size, px (square mosaics).")] = 512,
    device: Annotated[str, typer.Option(help="cpu, cuda or cuda:N.")] = "cpu",
    workers: Annotated[int, typer.Option(help="Data-loading worker processes.")] = 2,
    cache: Annotated[bool, typer.Option(help="Keep decoded images in RAM.")] = False,
    name: Annotated[str, typer.Option(help="Run name under runs/train/.")] = "exp",
    exist_ok: Annotated[
        bool, typer.Option(help="Reuse runs/train/NAME instead of NAME2...")
    ] = False,
    resume: Annotated[
        Path | None,
        typer.Option(
            help="Run folder to continue from last.pt, with its own settings (args.yaml) "
            "but --device and --workers."
        ),
    ] = None,
    val_every: Annotated[int, typer.Option(help="Epochs between validations.")] = 1,
    skip_bad: Annotated[
        bool, typer.Option(help="Skip malformed label files, counting them.")
    ] = False,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Train YOLOv3-tiny (the paper's recipe, or a short-run one); writes runs/train/NAME/."""
    try:
        overrides = key_values(hyp_set, "--hyp-set")
        progress = _progress()
        bar: dict = {}

        def on_batch(epoch: int, done: int, total: int, giou: float, obj: float) -> None:
            if bar.get("epoch") != epoch:
                if "task" in bar:
                    progress.remove_task(bar["task"])
                bar.update(
                    epoch=epoch, task=progress.add_task(f"epoch {epoch + 1}", total=total, rate="")
                )
            speed = progress.tasks[-1].speed
            rate = f"giou {giou:.3f} obj {obj:.4f}" + (
                f" {speed * config.batch:.1f} img/s" if speed else ""
            )
            progress.update(bar["task"], completed=done, rate=rate)

        config = TrainConfig(
            data=data,
            cfg=cfg,
            weights=weights,
            epochs=epochs,
            batch=batch,
            img=img,
            device=device,
            workers=workers,
            cache=cache,
            name=name,
            exist_ok=exist_ok,
            resume=resume,
            val_every=val_every,
            skip_bad=skip_bad,
            seed=seed,
            log=console.print,
            on_batch=on_batch,
        )
        if resume:  # the run's own settings and hyp.yaml, as the library will use them
            config, hyperparameters = resumed_config(config), Hyp()
        else:
            hyperparameters, why = run_hyperparameters(
                recipe, data=config.data, epochs=epochs, hyp_file=hyp, overrides=overrides
            )
            console.print(why)
        with progress:
            result = train_run(config, hyperparameters)
    except FloatingPointError as e:
        raise fail(str(e)) from None
    if result["run_dir"]:  # None on the other processes of a distributed run
        console.print(f"run: {result['run_dir']}")


# ---------------------------------------------------------------------------------------------
# eval


# Options `eval` and `detect` share: how a weights file is loaded, fed and run.
WeightsOpt = Annotated[
    Path, typer.Option(help="Our .pt, the flight-stack .pt, Darknet .weights or an exported .onnx.")
]
ModelCfgOpt = Annotated[Path, typer.Option(help="Darknet model cfg (for .pt and .weights).")]
InputSizeOpt = Annotated[
    str, typer.Option(help="Input WIDTHxHEIGHT, px (plain resize, as onboard).")
]
InferenceDeviceOpt = Annotated[str, typer.Option(help="cpu or cuda[:N].")]
RuntimeOpt = Annotated[
    str,
    typer.Option(help="pytorch or onnxruntime (a .pt is exported to ONNX for each input size)."),
]


@app.command("eval")
def eval_command(
    weights: WeightsOpt,
    data: Annotated[Path, typer.Option(help="Dataset YAML.")],
    cfg: ModelCfgOpt = TrainConfig.cfg,
    split: Annotated[str, typer.Option(help="val or test.")] = "val",
    img: InputSizeOpt = "512x384",
    batch: Annotated[int, typer.Option(help="Images per batch (one per camera).")] = 4,
    conf: Annotated[float, typer.Option(help="Confidence threshold for AP.")] = 0.001,
    iou: Annotated[float, typer.Option(help="NMS IoU.")] = 0.6,
    sizes: Annotated[
        str, typer.Option(help="Speed/accuracy sweep, e.g. 320x240,416x320,512x384,640x480.")
    ] = "",
    device: InferenceDeviceOpt = "cpu",
    runtime: RuntimeOpt = "pytorch",
    name: Annotated[str, typer.Option(help="Folder under runs/eval/.")] = "exp",
    exist_ok: Annotated[
        bool, typer.Option(help="Write into an existing runs/eval/NAME (else NAME2, ...).")
    ] = False,
) -> None:
    """AP@0.5, AP@.5:.95 and P/R/F1 at the deployment thresholds; optional size sweep."""
    w, h = parse_size(img)
    sweep = tuple(parse_size(t) for t in sizes.split(",") if t.strip())
    ecfg = settings(
        EvalConfig,
        split=split,
        width=w,
        height=h,
        batch=batch,
        conf=conf,
        iou=iou,
        sizes=sweep,
        device=device,
        runtime=runtime,
        name=name,
        exist_ok=exist_ok,
    )
    with _progress() as progress:
        result = run_eval(
            weights, data, cfg, ecfg, log=lambda _: None, on_batch=_Bars(progress, "batches")
        )
    console.print(eval_table(result))
    if result.get("sizes"):
        console.print(sizes_table(result))
    console.print(
        f"eval: {result['run_dir']} (metrics.json, predictions.json, pr_curve.png, f1_curve.png, "
        f"val_batch*_pred.jpg{', sizes.csv, sizes.png' if result.get('sizes') else ''})"
    )


def eval_table(result: dict) -> Table:
    table = Table(
        title=f"{result['split']} at {result['input']} ({result['runtime']}, {result['device']})"
    )
    for column in ("images", "boxes", "AP50", "AP50-95", "P", "R", "F1"):
        table.add_column(column, justify="right")
    table.add_row(
        str(result["images"]),
        str(result["boxes"]),
        *(f"{result[k]:.4f}" for k in ("AP50", "AP50-95")),
        *(f"{result[k]:.3f}" for k in ("P", "R", "F1")),
    )
    best = result["best_f1"]
    table.caption = (
        f"AP at confidence {result['conf']}, NMS {result['nms_iou']}; P/R/F1 at confidence "
        f"{result['deploy']['confidence']}, NMS {result['deploy']['nms_iou']}; best F1 "
        f"{best['F1']:.3f} at confidence {best['confidence']:.2f} (P {best['P']:.3f}, "
        f"R {best['R']:.3f})"
    )
    return table


def sizes_table(result: dict) -> Table:
    table = Table(title="speed/accuracy per input size (latency per batch, after warm-up)")
    for column in ("size", "AP50", "median ms", "p90 ms", "images/s"):
        table.add_column(column, justify="right")
    for r in result["sizes"]:
        table.add_row(
            r["size"],
            f"{r['AP50']:.4f}",
            f"{r['median_ms']:.1f}",
            f"{r['p90_ms']:.1f}",
            f"{r['images_per_s']:.1f}",
        )
    return table


# ---------------------------------------------------------------------------------------------
# detect

CameraOpt = Annotated[
    Path | None,
    typer.Option(help="Kalibr camera.yaml of the footage: adds range and bearing per detection."),
]
RangeModelOpt = Annotated[
    str,
    typer.Option(
        help="flightstack (the drone's code: width, no depth term), paper (+ half the drone's "
        "depth) or cube (a camera-aligned cube at the box's bearing)."
    ),
]


@app.command()
def detect(
    sources: Annotated[
        list[Path], typer.Argument(help="Images, image folders, videos or ROS1/ROS2 bags.")
    ],
    weights: WeightsOpt,
    cfg: ModelCfgOpt = TrainConfig.cfg,
    conf: Annotated[float, typer.Option(help="Confidence threshold (deployment: 0.5).")] = 0.5,
    iou: Annotated[float, typer.Option(help="NMS IoU (deployment: 0.6).")] = 0.6,
    img: InputSizeOpt = "512x384",
    batch: Annotated[int, typer.Option(help="Frames per forward pass.")] = 4,
    device: InferenceDeviceOpt = "cpu",
    runtime: RuntimeOpt = "pytorch",
    topic: Annotated[str | None, typer.Option(help="Image topic of a ROS bag.")] = None,
    source_name: Annotated[
        list[str] | None, typer.Option(help="Output name per source (default: file stem).")
    ] = None,
    save_media: Annotated[
        bool, typer.Option(help="Write annotated images or video (labels and JSONL always).")
    ] = True,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default runs/detect/NAME).")
    ] = None,
    name: Annotated[str, typer.Option(help="Folder under runs/detect/.")] = "exp",
    exist_ok: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
    show_fps: Annotated[bool, typer.Option(help="Print throughput per source.")] = False,
    camera: CameraOpt = None,
    drone_size: Annotated[
        float, typer.Option(help="Side of the cube holding the drone, m (with --camera).")
    ] = 0.5,
    range_model: RangeModelOpt = "flightstack",
) -> None:
    """Detect drones in footage: annotated images or video, YOLO txt with scores, JSON lines
    (with --camera, each detection's range, azimuth, elevation and position too)."""
    w, h = parse_size(img)
    dcfg = settings(
        DetectConfig,
        conf=conf,
        iou=iou,
        width=w,
        height=h,
        batch=batch,
        device=device,
        runtime=runtime,
        topic=topic,
        save_media=save_media,
        project=out.parent if out else DetectConfig.project,
        name=out.name if out else name,
        exist_ok=exist_ok,
        camera=camera,
        drone_size=drone_size,
        range_model=range_model,
    )
    with _progress() as progress:
        folder, summaries = run_detect(
            sources,
            weights,
            cfg,
            dcfg,
            on_frames=_Bars(progress),
            on_warning=lambda m: err_console.print(f"[yellow]warning:[/] {m}", highlight=False),
            source_names=source_name,
        )
    table = Table(title=f"detections at confidence {conf}, NMS {iou}")
    for column in ("source", "frames", "with drones", "boxes", "corrupt", "frames/s"):
        table.add_column(column, justify="right")
    for s in summaries:
        table.add_row(
            s.name,
            str(s.frames),
            str(s.frames_with_detections),
            str(s.detections),
            str(s.corrupt_frames),
            f"{s.fps:.1f}",
        )
    console.print(table)
    if show_fps:
        for s in summaries:
            per_batch = 1000 * s.detect_seconds / max(math.ceil(s.frames / batch), 1)
            console.print(
                f"{s.name}: {s.fps:.1f} frames/s end to end; detection (resize, model, NMS) "
                f"{per_batch:.1f} ms per batch of {batch} ({runtime} on {device})"
            )
    console.print(f"detect: {folder} (detections.jsonl, labels/, annotated output)")


# ---------------------------------------------------------------------------------------------
# localize


@app.command()
def localize(
    source: Annotated[Path, typer.Argument(help="The flight: video, image folder or ROS bag.")],
    truth: Annotated[Path, typer.Option(help="Its truth.json (vswarm synth).")],
    camera: Annotated[Path, typer.Option(help="Its Kalibr camera.yaml.")],
    weights: Annotated[
        Path | None, typer.Option(help="Run this detector over SOURCE (or give --detections).")
    ] = None,
    detections: Annotated[
        Path | None,
        typer.Option(help="detections.jsonl from vswarm detect or any detector (SOURCE's lines)."),
    ] = None,
    drone_size: Annotated[
        float | None,
        typer.Option(help="Side of the cube holding the drone, m (default: the truth's, or 0.5)."),
    ] = None,
    range_model: RangeModelOpt = "flightstack",
    bin_m: Annotated[float, typer.Option("--bin", help="Width of the distance bins, m.")] = 1.0,
    cfg: ModelCfgOpt = TrainConfig.cfg,
    conf: Annotated[float, typer.Option(help="Confidence threshold (deployment: 0.5).")] = 0.5,
    iou: Annotated[float, typer.Option(help="NMS IoU (deployment: 0.6).")] = 0.6,
    img: InputSizeOpt = "512x384",
    device: InferenceDeviceOpt = "cpu",
    name: Annotated[str, typer.Option(help="Folder under runs/localize/.")] = "exp",
    exist_ok: Annotated[
        bool, typer.Option(help="Write into an existing runs/localize/NAME (else NAME2, ...).")
    ] = False,
) -> None:
    """Range and bearing error of detections against a synthetic flight's truth, by distance;
    writes errors.csv, summary.json, noise.yaml (the tracker's R) and box plots."""
    if (weights is None) == (detections is None):
        raise fail("give exactly one of --weights and --detections")
    lcfg = settings(
        LocalizeConfig,
        drone_size=drone_size,
        range_model=range_model,
        bin_m=bin_m,
        name=name,
        exist_ok=exist_ok,
    )
    w, h = parse_size(img)
    dcfg = settings(DetectConfig, conf=conf, iou=iou, width=w, height=h, device=device)
    if weights is not None:
        with _progress() as progress:
            found = detect_source_boxes(source, weights, cfg, dcfg, on_frames=_Bars(progress))
        used = {"source": str(source), "weights": str(weights)}
    else:
        found = read_detections(detections, source=source.stem)
        used = {"source": str(source), "detections": str(detections)}
    result = run_localize(truth, camera, found, lcfg, inputs=used)
    console.print(localize_table(result))
    console.print(models_table(result))
    n = result.noise
    console.print(
        f"noise.yaml ({result.range_model}): range sigma {n.range_sigma_a_m:.3f} + "
        f"{n.range_sigma_b:.3f} d m, bearing sigma {n.bearing_sigma_deg:.2f} deg (the flight "
        f"stack's tracker: {FLIGHTSTACK_RANGE_SIGMA_M} m, {FLIGHTSTACK_BEARING_SIGMA_DEG:g} deg)"
    )
    console.print(
        f"localize: {result.folder} (errors.csv, summary.json, noise.yaml, range_error.png, "
        "bearing_error.png)"
    )


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def localize_table(result: LocalizeResult) -> Table:
    table = Table(
        title=f"localization error by true range ({result.range_model}, drone "
        f"{result.drone_size_m:g} m)"
    )
    for column in (
        "range m", "frames", "detected", "|err| med m", "|err| p90 m", "bias m",
        "bearing med deg", "bearing p90 deg",
    ):  # fmt: skip
        table.add_column(column, justify="right")
    for b in result.bins[result.range_model]:
        table.add_row(
            f"{b['range_m'][0]:g}-{b['range_m'][1]:g}",
            str(b["truth_frames"]),
            f"{b['detection_rate']:.0%}",
            _fmt(b["range_error_m"]["median"]),
            _fmt(b["range_error_m"]["p90"]),
            _fmt(b["range_bias_m"]),
            _fmt(b["bearing_error_deg"]["median"], 2),
            _fmt(b["bearing_error_deg"]["p90"], 2),
        )
    table.caption = (
        f"{result.matched} of {result.truth_frames} in-view frames matched, "
        f"{result.false_positives} other detections"
    )
    return table


def models_table(result: LocalizeResult) -> Table:
    table = Table(title="every range model on the same detections")
    for column in ("model", "|rel err| med", "|rel err| p90", "rel bias med", "bearing med deg"):
        table.add_column(column, justify="right")
    for model, o in result.overall.items():
        table.add_row(
            model,
            f"{o['relative_range_error']['median']:.1%}",
            f"{o['relative_range_error']['p90']:.1%}",
            f"{o['relative_range_bias']:+.1%}",
            _fmt(o["bearing_error_deg"]["median"], 2),
        )
    return table


# ---------------------------------------------------------------------------------------------
# export


@app.command()
def export(
    weights: Annotated[Path, typer.Option(help="Our .pt (EMA weights used) or Darknet .weights.")],
    cfg: Annotated[Path, typer.Option(help="Darknet model cfg.")] = TrainConfig.cfg,
    formats: Annotated[
        str, typer.Option(help="Comma-separated: vswarm, onnx, darknet, torchscript.")
    ] = ",".join(FORMATS),
    img: Annotated[
        str, typer.Option(help="Input WIDTHxHEIGHT, px (flight stack: 512x384).")
    ] = "512x384",
    batch: Annotated[int, typer.Option(help="Fixed batch (one image per camera).")] = 4,
    opset: Annotated[int, typer.Option(help="ONNX opset (TensorRT 7: <= 11).")] = 11,
    half: Annotated[bool, typer.Option(help="ONNX with FP16 weights, FP32 input/output.")] = False,
    dynamic: Annotated[bool, typer.Option(help="ONNX with a dynamic batch.")] = False,
    conf: Annotated[
        float | None,
        typer.Option(
            help="confidence_threshold to fly with (default: the F1-best one of the training "
            "run's validation, else 0.5)."
        ),
    ] = None,
    name: Annotated[str, typer.Option(help="Folder under runs/export/.")] = "exp",
    exist_ok: Annotated[bool, typer.Option(help="Replace runs/export/NAME.")] = False,
) -> None:
    """Export flight-stack .pt + .cfg, ONNX, Darknet and TorchScript, each verified."""
    w, h = parse_size(img)
    chosen = check_formats(formats)
    ecfg = settings(
        ExportConfig,
        formats=chosen,
        height=h,
        width=w,
        batch=batch,
        opset=opset,
        half=half,
        dynamic=dynamic,
        confidence=conf,
        name=name,
        exist_ok=exist_ok,
    )
    run_export(weights, cfg, ecfg, log=console.print)
    console.print(f"export: {ecfg.project / ecfg.name} (manifest.json lists every file)")


def main() -> None:
    app()
