"""The ``vswarm`` command line: each command parses its options, calls one library function and
prints what it returns (``terminal``). An option's help is its setting's (``settings.setting``),
written once on the dataclass field; any labeller setting is ``--set KEY=VALUE``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from . import options as o
from . import terminal as show
from .detect import DetectConfig, detect_source_boxes, run_detect
from .errors import SettingsError
from .evaluate import EvalConfig, run_eval
from .export import FORMATS, ExportConfig, check_formats
from .export import export as run_export
from .label.autolabel import calibrate_sources, label_dataset
from .label.compare import compare_labels, load_labels
from .label.config import LabelConfig, labelled_fps
from .label.size_map import SizeMap
from .localize import LocalizeConfig, read_detections, run_localize
from .recipes import run_hyperparameters
from .synth import FlightConfig, write_dataset, write_flights
from .train import train as train_run
from .train_config import Hyp, TrainConfig, resumed_config

app = typer.Typer(
    cls=o.ErrorsAsOneLine,
    help="vswarm-train: autolabel tripod drone footage, train, evaluate and export a detector.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
label_app = typer.Typer(
    cls=o.DefaultCommandGroup,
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


@app.command()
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
    cfg = FlightConfig(frames=frames, fps=fps, width=w, height=h, drone_size=drone_size,
                       min_range=min_range, max_range=max_range,
                       distractors=distractors)  # fmt: skip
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
) -> None:
    """Label tripod footage by background subtraction into a YOLO dataset."""
    cfg = o.label_settings(settings_file, set_, history=history, every=every, max_frames=max_frames)
    with show.progress_bars() as progress:
        results = label_dataset(
            sources, out, cfg, size_map=SizeMap.load(size_map) if size_map else None,
            names=name or (), topic=topic, fps=fps, overwrite=overwrite,
            val_flights=[v for v in val_flights.split(",") if v], val_fraction=val_fraction,
            on_progress=show.Bars(progress), on_warning=show.warn,
        )  # fmt: skip
    show.console.print(show.label_table(results))
    show.console.print(f"dataset: {out / 'data.yaml'}   contact sheets: {out}/report/<flight>.png")
    if sum(r.labelled for r in results) == 0:
        raise o.fail("no frame was labelled")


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


@app.command()
def train(
    data: Annotated[Path | None, o.opt(TrainConfig, "data")] = None,
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    recipe: o.RecipeOpt = "auto",
    hyp: Annotated[Path | None, typer.Option(help="Hyperparameter YAML, not a --recipe.")] = None,
    hyp_set: o.HypSetOpt = None,
    weights: Annotated[Path | None, o.opt(TrainConfig, "weights")] = None,
    epochs: Annotated[int, o.opt(TrainConfig, "epochs")] = TrainConfig.epochs,
    batch: Annotated[int, o.opt(TrainConfig, "batch")] = TrainConfig.batch,
    img: Annotated[int, o.opt(TrainConfig, "img")] = TrainConfig.img,
    device: Annotated[str, o.opt(TrainConfig, "device")] = TrainConfig.device,
    workers: Annotated[int, o.opt(TrainConfig, "workers")] = TrainConfig.workers,
    cache: Annotated[bool, o.opt(TrainConfig, "cache")] = False,
    name: Annotated[str, o.opt(TrainConfig, "name")] = TrainConfig.name,
    exist_ok: Annotated[bool, o.opt(TrainConfig, "exist_ok")] = False,
    resume: Annotated[Path | None, o.opt(TrainConfig, "resume")] = None,
    val_every: Annotated[int, o.opt(TrainConfig, "val_every")] = TrainConfig.val_every,
    skip_bad: Annotated[bool, o.opt(TrainConfig, "skip_bad")] = False,
    seed: Annotated[int, o.opt(TrainConfig, "seed")] = TrainConfig.seed,
) -> None:
    """Train YOLOv3-tiny (the paper's recipe, or a short-run one); writes runs/train/NAME/."""
    overrides = o.key_values(hyp_set, "--hyp-set")
    config = TrainConfig(data=data, cfg=cfg, weights=weights, epochs=epochs, batch=batch, img=img,
                         device=device, workers=workers, cache=cache, name=name,
                         exist_ok=exist_ok, resume=resume, val_every=val_every,
                         skip_bad=skip_bad, seed=seed)  # fmt: skip
    if resume:  # the run's own settings and hyp.yaml, as the library will use them
        config, hyperparameters = resumed_config(config), Hyp()
    else:
        hyperparameters, why = run_hyperparameters(
            recipe,
            data=config.data,
            epochs=epochs,
            pretrained=weights is not None,
            hyp_file=hyp,
            overrides=overrides,
        )
        show.console.print(why)
    with show.progress_bars() as progress:
        result = train_run(config, hyperparameters, log=show.console.print,
                           on_batch=show.EpochBar(progress, config.batch))  # fmt: skip
    if result.run_dir:  # None on the other processes of a distributed run
        show.console.print(f"run: {result.run_dir}")


@app.command("eval")
def eval_command(
    weights: o.WeightsOpt,
    data: Annotated[Path, typer.Option(help="Dataset YAML.")],
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    split: Annotated[str, o.opt(EvalConfig, "split")] = EvalConfig.split,
    img: o.InputSizeOpt = "512x384",
    batch: Annotated[int, o.opt(EvalConfig, "batch")] = EvalConfig.batch,
    conf: Annotated[float, o.opt(EvalConfig, "conf")] = EvalConfig.conf,
    iou: Annotated[float, o.opt(EvalConfig, "iou")] = EvalConfig.iou,
    sizes: Annotated[
        str, typer.Option(help="Speed/accuracy sweep, e.g. 320x240,416x320,512x384,640x480.")
    ] = "",
    device: o.DeviceOpt = "cpu",
    runtime: Annotated[str, o.opt(EvalConfig, "runtime")] = EvalConfig.runtime,
    name: o.NameOpt = "exp",
    exist_ok: o.ExistOkOpt = False,
) -> None:
    """AP@0.5, AP@.5:.95 and P/R/F1 at the deployment thresholds; optional size sweep."""
    w, h = o.parse_size(img)
    sweep = tuple(o.parse_size(t) for t in sizes.split(",") if t.strip())
    ecfg = EvalConfig(split=split, width=w, height=h, batch=batch, conf=conf, iou=iou,
                      sizes=sweep, device=device, runtime=runtime, name=name,
                      exist_ok=exist_ok)  # fmt: skip
    with show.progress_bars() as progress:
        report = run_eval(weights, data, cfg, ecfg, on_batch=show.Bars(progress, "batches"))
    show.console.print(show.eval_table(report.metrics))
    if report.metrics.get("sizes"):
        show.console.print(show.sizes_table(report.metrics))
    show.console.print(
        f"eval: {report.run_dir} (metrics.json, predictions.json, pr_curve.png, f1_curve.png, "
        f"val_batch*_pred.jpg{', sizes.csv, sizes.png' if report.metrics.get('sizes') else ''})"
    )


@app.command()
def detect(
    sources: Annotated[
        list[Path], typer.Argument(help="Images, image folders, videos or ROS1/ROS2 bags.")
    ],
    weights: o.WeightsOpt,
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    conf: o.ConfOpt = DetectConfig.conf,
    iou: o.IouOpt = DetectConfig.iou,
    img: o.InputSizeOpt = "512x384",
    batch: Annotated[int, o.opt(DetectConfig, "batch")] = DetectConfig.batch,
    device: o.DeviceOpt = "cpu",
    runtime: Annotated[str, o.opt(DetectConfig, "runtime")] = DetectConfig.runtime,
    topic: o.TopicOpt = None,
    source_name: Annotated[
        list[str] | None, typer.Option(help="Output name per source (default: file stem).")
    ] = None,
    save_media: Annotated[bool, o.opt(DetectConfig, "save_media")] = True,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default runs/detect/NAME).")
    ] = None,
    name: o.NameOpt = "exp",
    exist_ok: o.ExistOkOpt = False,
    show_fps: Annotated[bool, typer.Option(help="Print throughput per source.")] = False,
    camera: Annotated[Path | None, o.opt(DetectConfig, "camera")] = None,
    drone_size: Annotated[float, o.opt(DetectConfig, "drone_size")] = DetectConfig.drone_size,
    range_model: o.RangeModelOpt = DetectConfig.range_model,
) -> None:
    """Detect drones in footage: annotated images or video, YOLO txt with scores, JSON lines
    (with --camera, each detection's range, azimuth, elevation and position too)."""
    w, h = o.parse_size(img)
    dcfg = DetectConfig(conf=conf, iou=iou, width=w, height=h, batch=batch, device=device,
                        runtime=runtime, topic=topic, save_media=save_media,
                        project=out.parent if out else DetectConfig.project,
                        name=out.name if out else name, exist_ok=exist_ok, camera=camera,
                        drone_size=drone_size, range_model=range_model)  # fmt: skip
    with show.progress_bars() as progress:
        result = run_detect(sources, weights, cfg, dcfg, source_names=source_name,
                            on_frames=show.Bars(progress), on_warning=show.warn)  # fmt: skip
    show.console.print(show.detect_table(result.sources, conf, iou))
    if show_fps:
        show.console.print(show.detect_speed(result.sources, batch, runtime, device))
    show.console.print(f"detect: {result.run_dir} (detections.jsonl, labels/, annotated output)")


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
    drone_size: Annotated[float | None, o.opt(LocalizeConfig, "drone_size")] = None,
    range_model: Annotated[str, o.opt(LocalizeConfig, "range_model")] = LocalizeConfig.range_model,
    bin_m: Annotated[float, o.opt(LocalizeConfig, "bin_m", "--bin")] = LocalizeConfig.bin_m,
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    conf: o.ConfOpt = DetectConfig.conf,
    iou: o.IouOpt = DetectConfig.iou,
    img: o.InputSizeOpt = "512x384",
    device: o.DeviceOpt = "cpu",
    name: o.NameOpt = "exp",
    exist_ok: o.ExistOkOpt = False,
) -> None:
    """Range and bearing error of detections against a synthetic flight's truth, by distance;
    writes errors.csv, summary.json, noise.yaml (the tracker's R) and box plots."""
    if (weights is None) == (detections is None):
        raise SettingsError("give exactly one of `weights` and `detections`")
    lcfg = LocalizeConfig(drone_size=drone_size, range_model=range_model, bin_m=bin_m,
                          name=name, exist_ok=exist_ok)  # fmt: skip
    w, h = o.parse_size(img)
    dcfg = DetectConfig(conf=conf, iou=iou, width=w, height=h, device=device)
    if weights is not None:
        with show.progress_bars() as progress:
            found = detect_source_boxes(source, weights, cfg, dcfg, on_frames=show.Bars(progress))
        used = {"source": str(source), "weights": str(weights)}
    else:
        found = read_detections(detections, source=source.stem)
        used = {"source": str(source), "detections": str(detections)}
    result = run_localize(truth, camera, found, lcfg, inputs=used)
    show.console.print(show.localize_table(result))
    show.console.print(show.models_table(result))
    show.console.print(show.noise_text(result))
    show.console.print(
        f"localize: {result.folder} (errors.csv, summary.json, noise.yaml, range_error.png, "
        "bearing_error.png)"
    )


@app.command()
def export(
    weights: Annotated[Path, typer.Option(help="Our .pt (EMA weights used) or Darknet .weights.")],
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    formats: Annotated[str, o.opt(ExportConfig, "formats")] = ",".join(FORMATS),
    img: Annotated[
        str, typer.Option(help="Input WIDTHxHEIGHT, px (flight stack: 512x384).")
    ] = "512x384",
    batch: Annotated[int, o.opt(ExportConfig, "batch")] = ExportConfig.batch,
    opset: Annotated[int, o.opt(ExportConfig, "opset")] = ExportConfig.opset,
    half: Annotated[bool, o.opt(ExportConfig, "half")] = False,
    dynamic: Annotated[bool, o.opt(ExportConfig, "dynamic")] = False,
    conf: Annotated[float | None, o.opt(ExportConfig, "confidence")] = None,
    name: o.NameOpt = "exp",
    exist_ok: o.ExistOkOpt = False,
) -> None:
    """Export flight-stack .pt + .cfg, ONNX, Darknet and TorchScript, each verified."""
    w, h = o.parse_size(img)
    ecfg = ExportConfig(formats=check_formats(formats), height=h, width=w, batch=batch,
                        opset=opset, half=half, dynamic=dynamic, confidence=conf, name=name,
                        exist_ok=exist_ok)  # fmt: skip
    result = run_export(weights, cfg, ecfg, log=show.console.print)
    show.console.print(f"export: {result.run_dir} (manifest.json lists every file)")


def main() -> None:
    app()
