"""The footage side of the ``vswarm`` command line: ``synth``, ``label`` (run, settings,
calibrate) and ``dataset`` (compare, decoys); ``cli`` adds them to the app. Each command
parses its options, calls one library function and prints what it returns (``terminal``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import options as o
from . import terminal as show
from .decoys import MINE_CONF, mine_folders
from .label.autolabel import calibrate_sources, label_dataset
from .label.compare import compare_labels, load_labels
from .label.config import LabelConfig, labelled_fps
from .label.parallel import default_jobs
from .label.size_map import SizeMap
from .synth import FlightConfig, write_dataset, write_flights
from .train_config import TrainConfig

label_app = typer.Typer(
    cls=o.DefaultCommandGroup,
    help="Autolabel footage into a YOLO dataset (vswarm label SOURCE... --out DATASET); calibrate.",
    no_args_is_help=True,
)
dataset_app = typer.Typer(
    help="Compare label sets; mine decoys for a dataset's background images.",
    no_args_is_help=True,
)


def synth(
    out: Annotated[Path, typer.Argument(help="Output folder (one sub-folder per flight).")],
    flights: Annotated[int, typer.Option(min=1, help="Number of flights.")] = 1,
    frames: Annotated[int, o.opt(FlightConfig, "frames")] = FlightConfig.frames,
    seed: Annotated[int, typer.Option(help="Random seed; flight k uses seed + k.")] = 0,
    size: Annotated[str, typer.Option(help="Frame size WIDTHxHEIGHT in px.")] = "720x540",
    fps: Annotated[float, o.opt(FlightConfig, "fps")] = FlightConfig.fps,
    drone_size: Annotated[float, o.opt(FlightConfig, "drone_size")] = FlightConfig.drone_size,
    min_range: Annotated[float, o.opt(FlightConfig, "min_range")] = FlightConfig.min_range,
    max_range: Annotated[float, o.opt(FlightConfig, "max_range")] = FlightConfig.max_range,
    distractors: Annotated[bool, o.opt(FlightConfig, "distractors")] = False,
    dataset: Annotated[
        bool, typer.Option(help="Write a YOLO dataset straight from truth instead of flights.")
    ] = False,
    images: Annotated[int, typer.Option(min=1, help="Images in --dataset mode.")] = 200,
    overwrite: Annotated[bool, typer.Option(help="Replace existing flights.")] = False,
) -> None:
    """Synthesise tripod flights (video, camera.yaml, truth.json) or a YOLO dataset."""
    w, h = o.parse_size(size)
    cfg = FlightConfig(
        frames=frames,
        fps=fps,
        width=w,
        height=h,
        drone_size=drone_size,
        min_range=min_range,
        max_range=max_range,
        distractors=distractors,
    )
    with show.progress_bars() as progress:
        bars = show.Bars(progress, "images" if dataset else "frames")
        if dataset:
            done = iter(range(1, images + 1))
            report = lambda: bars("dataset", next(done), images)  # noqa: E731
            path = write_dataset(out, images, seed, cfg, progress=report, overwrite=overwrite)
            show.console.print(f"dataset: {path}")
            return
        videos = write_flights(out, flights, cfg, seed, overwrite=overwrite, progress=bars)
    for video in videos:
        show.console.print(f"flight: {video}")


@label_app.command("run")
def label_run(
    sources: Annotated[
        list[Path], typer.Argument(help="Videos, image folders or ROS1/ROS2 bags; one flight each.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset folder to write or extend.")],
    settings_file: o.SettingsOpt = None,
    set_: o.SetOpt = None,
    history: o.HistoryOpt = None,
    every: o.EveryOpt = None,
    select: o.SelectOpt = None,
    max_frames: o.MaxFramesOpt = None,
    size_map: Annotated[
        Path | None, typer.Option(help="Size map YAML from `vswarm label calibrate`.")
    ] = None,
    val_flights: Annotated[
        str, typer.Option(help="Comma-separated flight names for the val split.")
    ] = "",
    val_fraction: Annotated[
        float, typer.Option(help="Share of flights for val when --val-flights is not given.")
    ] = 0.0,
    name: Annotated[
        list[str] | None, typer.Option(help="Flight name per source (default: file name).")
    ] = None,
    topic: o.TopicOpt = None,
    fps: o.FpsOpt = None,
    overwrite: Annotated[bool, typer.Option(help="Replace flights that exist already.")] = False,
    background: Annotated[
        bool,
        typer.Option(
            help="The sources film no drone (birds, aircraft, empty sky): every --every'th "
            "frame becomes a background image (an empty label file) of the train split."
        ),
    ] = False,
    jobs: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Flights labelled side by side, one process each (default: the cores); "
            "the dataset is byte for byte the one a single job writes.",
        ),
    ] = None,
) -> None:
    """Label tripod footage by background subtraction into a YOLO dataset."""
    cfg = o.label_settings(
        settings_file, set_, history=history, every=every, select=select, max_frames=max_frames
    )
    with show.progress_bars() as progress:
        results = label_dataset(
            sources,
            out,
            cfg,
            size_map=SizeMap.load(size_map) if size_map else None,
            names=name or (),
            topic=topic,
            fps=fps,
            overwrite=overwrite,
            val_flights=[v for v in val_flights.split(",") if v],
            val_fraction=val_fraction,
            on_progress=show.Bars(progress),
            on_warning=show.warn,
            background=background,
            jobs=jobs or default_jobs(),
        )
    show.console.print(show.label_table(results))
    show.console.print(f"dataset: {out / 'data.yaml'}   contact sheets: {out}/report/<flight>.png")
    if sum(r.background if background else r.labelled for r in results) == 0:
        raise o.fail("no frame was written" if background else "no frame was labelled")


@label_app.command("settings")
def label_settings_command() -> None:
    """Every labeller setting with its default and meaning (set one with --set KEY=VALUE)."""
    show.console.print(show.settings_table(LabelConfig, "labeller settings"))


@label_app.command("calibrate")
def label_calibrate(
    sources: Annotated[list[Path], typer.Argument(help="Footage, as for `vswarm label`.")],
    reference: Annotated[
        list[Path],
        typer.Option(help="YOLO or LabelMe folder of hand boxes, one per source (repeat)."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Size map YAML to write.")],
    settings_file: o.SettingsOpt = None,
    set_: o.SetOpt = None,
    history: o.HistoryOpt = None,
    every: o.EveryOpt = None,
    max_frames: o.MaxFramesOpt = None,
    topic: o.TopicOpt = None,
    fps: o.LabelledFpsOpt = None,
) -> None:
    """Fit a linear size map (w = a*raw + b, h likewise) from hand-corrected frames.

    Fit with the settings the flights are labelled with (--settings): the raw boxes depend on them.
    """
    cfg = o.label_settings(settings_file, set_, history=history, every=every, max_frames=max_frames)
    if fps is None and settings_file:
        fps = labelled_fps(settings_file)
    with show.progress_bars() as progress:
        fit = calibrate_sources(
            sources, reference, cfg, topic=topic, fps=fps, on_progress=show.Bars(progress)
        )
    fit.size_map.save(out, fit.pairs, fit.iou_before, fit.iou_after)
    show.console.print(show.calibration_text(fit) + f"\nwritten: {out}")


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
    show.console.print(show.compare_table(c, f"{pred.name} vs {ref.name}"))
    if c.worst:
        show.console.print(
            "worst labels (frame, IoU): " + ", ".join(f"{s} {v:.2f}" for s, v in c.worst)
        )


@dataset_app.command("decoys")
def dataset_decoys(
    folders: Annotated[
        list[Path], typer.Argument(help="Image folders of a dataset (its images/<clip>).")
    ],
    weights: o.WeightsOpt,
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    conf: Annotated[
        float, typer.Option(help="Confidence from which a detection is taken for a drone.")
    ] = MINE_CONF,
    long_side: Annotated[
        int, typer.Option(help="px, the input's long side (vswarm train's --img).")
    ] = TrainConfig.img,
    device: o.DeviceOpt = "cpu",
    overwrite: Annotated[bool, typer.Option(help="Replace existing decoys files.")] = False,
) -> None:
    """Write what WEIGHTS take for a drone on the background images (empty label files) under
    FOLDERS as their decoys files (decoys/ beside labels/), which training pastes into its
    samples with no label (the recipe's decoys)."""
    with show.progress_bars() as progress:
        summary = mine_folders(
            folders,
            weights,
            cfg,
            long_side,
            conf,
            overwrite,
            device,
            warn=show.warn,
            on_progress=show.Bars(progress, unit="images"),
        )
    show.console.print(summary.line(), soft_wrap=True)
