"""The ``vswarm`` command line: each command parses its options, calls one library function and
prints what it returns (``terminal``); the footage commands (synth, label, dataset) are in
``cli_label``. An option's help is its setting's (``settings.setting``), written once on the
dataclass field; any labeller setting is ``--set KEY=VALUE``, any hyperparameter
``--hyp-set KEY=VALUE``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from . import options as o
from . import terminal as show
from .cli_label import dataset_app, label_app, synth
from .cli_review import review_app
from .cli_swarm import simulate
from .detect import DetectConfig, detect_source_boxes, run_detect
from .errors import SettingsError
from .evaluate import EvalConfig, misses_line, run_eval
from .export import FORMATS, ExportConfig, check_formats
from .export import export as run_export
from .localize import LocalizeConfig, read_detections, run_localize
from .recipes import RECIPES, recipe_file, run_hyperparameters
from .train import train as train_run
from .train_config import Hyp, TrainConfig, resumed_config

app = typer.Typer(
    cls=o.ErrorsAsOneLine,
    help="vswarm-train: autolabel tripod drone footage, train, evaluate and export a detector.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
train_app = typer.Typer(
    cls=o.RunHelpGroup,
    help="Train a detector (vswarm train --data DATA.yaml ...); list the hyperparameters.",
)
app.command()(synth)
app.command()(simulate)
app.add_typer(label_app, name="label")
app.add_typer(train_app, name="train")
app.add_typer(dataset_app, name="dataset")
app.add_typer(review_app, name="review")


@app.callback()
def quiet_ffmpeg() -> None:
    # FFmpeg, inside OpenCV, writes its own lines ("moov atom not found", a damaged frame's
    # macroblocks) straight to stderr, around the one-line error or the corrupt-frame warning
    # and count the sources give. Set OPENCV_FFMPEG_LOGLEVEL (e.g. 24) to see them.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


@train_app.command("run")
def train(
    data: Annotated[Path | None, o.opt(TrainConfig, "data")] = None,
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    recipe: o.RecipeOpt = "auto",
    hyp: Annotated[Path | None, typer.Option(help="Hyperparameter YAML, not a --recipe.")] = None,
    hyp_set: o.HypSetOpt = None,
    weights: Annotated[Path | None, o.opt(TrainConfig, "weights")] = None,
    epochs: Annotated[int, o.opt(TrainConfig, "epochs")] = TrainConfig.epochs,
    time: Annotated[float | None, o.opt(TrainConfig, "time")] = None,
    batch: Annotated[int, o.opt(TrainConfig, "batch")] = TrainConfig.batch,
    img: Annotated[str, o.opt(TrainConfig, "img")] = str(TrainConfig.img),
    device: Annotated[str, o.opt(TrainConfig, "device")] = TrainConfig.device,
    workers: Annotated[int, o.opt(TrainConfig, "workers")] = TrainConfig.workers,
    cache: Annotated[bool, o.opt(TrainConfig, "cache")] = False,
    name: Annotated[str, o.opt(TrainConfig, "name")] = TrainConfig.name,
    exist_ok: Annotated[bool, o.opt(TrainConfig, "exist_ok")] = False,
    resume: Annotated[Path | None, o.opt(TrainConfig, "resume")] = None,
    val_every: Annotated[int, o.opt(TrainConfig, "val_every")] = TrainConfig.val_every,
    background_share: Annotated[
        float, o.opt(TrainConfig, "background_share")
    ] = TrainConfig.background_share,
    skip_bad: Annotated[bool, o.opt(TrainConfig, "skip_bad")] = False,
    seed: Annotated[int, o.opt(TrainConfig, "seed")] = TrainConfig.seed,
) -> None:
    """Train YOLOv3-tiny (the paper's recipe, or a short-run one); writes runs/train/NAME/.

    `vswarm train settings` lists every hyperparameter of --hyp-set with each recipe's value.
    """
    overrides = o.key_values(hyp_set, "--hyp-set")
    size = o.parse_img(img)
    long_side = size.get("long_side") or max(size["width"], size["height"])
    if "width" in size:
        show.console.print(f"--img {img}: training at {long_side}, its long side")
    config = TrainConfig(
        data=data,
        cfg=cfg,
        weights=weights,
        epochs=epochs,
        time=time,
        batch=batch,
        img=long_side,
        device=device,
        workers=workers,
        cache=cache,
        name=name,
        exist_ok=exist_ok,
        resume=resume,
        val_every=val_every,
        background_share=background_share,
        skip_bad=skip_bad,
        seed=seed,
    )
    hyperparameters = None  # a resumed run trains with its own args.yaml and hyp.yaml
    if resume:  # its batch, for the progress bar's images/s
        config = resumed_config(config)
    else:

        def recipe_for(run_epochs: float) -> Hyp:
            chosen, why = run_hyperparameters(
                recipe,
                data=config.data,
                epochs=run_epochs,
                pretrained=weights is not None,
                hyp_file=hyp,
                overrides=overrides,
                background_share=background_share,
            )
            show.console.print(why)
            return chosen

        # --recipe auto on a run for a time reasons from the epochs that the run's own speed
        # probe finds the time affords: train() calls recipe_for with them
        hyperparameters = recipe_for if time and recipe == "auto" else recipe_for(epochs)
    with show.progress_bars() as progress:
        result = train_run(
            config,
            hyperparameters,
            log=show.say,
            on_batch=show.EpochBar(progress, config.batch),
        )
    if result.run_dir:  # None on the other processes of a distributed run
        show.console.print(f"run: {result.run_dir}")


@train_app.command("settings")
def train_settings_command() -> None:
    """Every hyperparameter (--hyp-set KEY=VALUE) with the paper's value (the default), each
    recipe's and its meaning."""
    presets = {name: Hyp.load(recipe_file(name)) for name in RECIPES[1:]}
    show.console.print(show.hyp_table(Hyp, presets))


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
    negatives: Annotated[Path | None, o.opt(EvalConfig, "negatives")] = None,
    negatives_every: Annotated[
        int, o.opt(EvalConfig, "negatives_every")
    ] = EvalConfig.negatives_every,
    max_false_positives: Annotated[
        float, o.opt(EvalConfig, "max_false_positives")
    ] = EvalConfig.max_false_positives,
    name: o.NameOpt = "exp",
    exist_ok: o.ExistOkOpt = False,
) -> None:
    """AP@0.5, AP@.5:.95 and P/R/F1 at the paper's, the recommended and the F1-best
    confidence; false positives per frame on --negatives; optional size sweep."""
    sweep = tuple(o.parse_size(t) for t in sizes.split(",") if t.strip())
    ecfg = EvalConfig(
        split=split,
        **o.parse_img(img),
        batch=batch,
        conf=conf,
        iou=iou,
        sizes=sweep,
        device=device,
        runtime=runtime,
        negatives=negatives,
        negatives_every=negatives_every,
        max_false_positives=max_false_positives,
        name=name,
        exist_ok=exist_ok,
    )
    with show.progress_bars() as progress:
        report = run_eval(weights, data, cfg, ecfg, on_batch=show.Bars(progress, "batches"))
    for warning in report.metrics.get("negatives", {}).get("warnings", []):
        show.warn(warning)
    show.console.print(show.eval_table(report.metrics))
    show.console.print(show.thresholds_table(report.metrics))
    if "misses" in report.metrics:
        show.console.print(misses_line(report.metrics["misses"]))
    if report.metrics.get("sizes"):
        show.console.print(show.sizes_table(report.metrics))
    written = ["metrics.json", "predictions.json", "pr_curve.png", "f1_curve.png"]
    written += ["val_batch*_pred.jpg"]
    neg = report.metrics.get("negatives", {})
    written += [neg[k] for k in ("sheet", "curve_plot") if k in neg]
    if report.metrics.get("sizes"):
        written += ["sizes.csv", "sizes.png"]
    show.console.print(f"eval: {report.run_dir} ({', '.join(written)})")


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
    dcfg = DetectConfig(
        conf=conf,
        iou=iou,
        **o.parse_img(img),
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
    with show.progress_bars() as progress:
        result = run_detect(
            sources,
            weights,
            cfg,
            dcfg,
            source_names=source_name,
            on_frames=show.Bars(progress),
            on_warning=show.warn,
        )
    show.console.print(show.detect_table(result.sources, conf, iou))
    if show_fps:
        show.console.print(show.detect_speed(result.sources, batch, runtime, device))
    w, h = result.input_size
    show.console.print(
        f"detect: {result.run_dir} (detections.jsonl, labels/, annotated output); input {w}x{h}"
    )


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
    lcfg = LocalizeConfig(
        drone_size=drone_size, range_model=range_model, bin_m=bin_m, name=name, exist_ok=exist_ok
    )
    dcfg = DetectConfig(conf=conf, iou=iou, **o.parse_img(img), device=device)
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
        str, typer.Option(help=f"{o.IMG_HELP}; N at the flight stack's 4:3 (512x384).")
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
    ecfg = ExportConfig(
        formats=check_formats(formats),
        **o.parse_img(img),
        batch=batch,
        opset=opset,
        half=half,
        dynamic=dynamic,
        confidence=conf,
        name=name,
        exist_ok=exist_ok,
    )
    result = run_export(weights, cfg, ecfg, log=show.say)
    show.console.print(f"export: {result.run_dir} (manifest.json lists every file)")


def main() -> None:
    app()
