"""What the commands print: progress bars and result tables (rich), on the terminal only.

The library reports through plain callbacks and returns results; this module turns them into
bars and tables, so ``cli`` stays a list of commands.
"""

from __future__ import annotations

import math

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

from .label.config import REASONS
from .label.report import summary_rows
from .localize import FLIGHTSTACK_BEARING_SIGMA_DEG, FLIGHTSTACK_RANGE_SIGMA_M, LocalizeResult
from .settings import setting_help

console = Console()
err_console = Console(stderr=True)


def warn(message: str) -> None:
    """A library warning (a corrupt frame, a stale temporary removed), on stderr; unwrapped,
    so a path in it stays whole to copy (the terminal wraps the line)."""
    err_console.print(f"[yellow]warning:[/] {message}", highlight=False, soft_wrap=True)


def say(message: str) -> None:
    """A library's log line (training's epochs, what a resume removed), unwrapped."""
    console.print(message, soft_wrap=True)


def progress_bars() -> Progress:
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


class Bars:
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


class EpochBar:
    """A bar per training epoch, fed by ``train``'s ``on_batch`` (epoch, done, total, box, obj),
    with the running losses and images/s."""

    def __init__(self, progress: Progress, batch: int):
        self.progress, self.batch = progress, batch
        self.epoch, self.task = None, None

    def __call__(self, epoch: int, done: int, total: int, box: float, obj: float) -> None:
        if self.epoch != epoch:
            if self.task is not None:
                self.progress.remove_task(self.task)
            self.epoch = epoch
            self.task = self.progress.add_task(f"epoch {epoch + 1}", total=total, rate="")
        speed = self.progress.tasks[-1].speed
        rate = f"box {box:.3f} obj {obj:.4f}" + (
            f" {speed * self.batch:.1f} img/s" if speed else ""
        )
        self.progress.update(self.task, completed=done, rate=rate)


def label_table(results) -> Table:
    """Frames read, labelled (written), left out by --select, written as background and
    skipped per reason, a row per flight (and their total). The
    reasons share one column, most frequent first, so the table fits a terminal of any width
    however many reasons occur."""
    rows = summary_rows(results)
    if len(rows) > 1:
        rows.append({k: "total" if k == "flight" else sum(r[k] for r in rows) for k in rows[0]})
    corrupt = any(r["corrupt"] for r in rows)
    extra = [c for c in ("unselected", "background") if any(r[c] for r in rows)]
    table = Table(title="vswarm label")
    table.add_column("flight", no_wrap=True)
    for c in ("read", "labelled", *extra):
        table.add_column(c, justify="right")
    table.add_column("skipped, by reason")
    if corrupt:
        table.add_column("corrupt", justify="right")
    for r in rows:
        counts = sorted(((r[k], k) for k in REASONS if r[k]), key=lambda c: (-c[0], c[1]))
        cells = [r["flight"], str(r["read"]), str(r["labelled"]), *(str(r[c]) for c in extra)]
        cells.append(", ".join(f"{reason} {n}" for n, reason in counts) or "-")
        table.add_row(*cells, *([str(r["corrupt"])] if corrupt else []))
    return table


def compare_table(c, title: str) -> Table:
    """``compare_labels``' figures, one row each."""
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in c.as_dict().items():
        text = f"{value:.3f}" if isinstance(value, float) and not math.isnan(value) else str(value)
        table.add_row(key, text)
    return table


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


def thresholds_table(result: dict) -> Table:
    """P / R / F1 at the paper's confidence, the one the weights recommend and this split's
    best F1; with negatives, the false positives per frame with no drone at each."""
    negatives = result.get("negatives")
    table = Table(title=f"operating points (NMS IoU {result['deploy']['nms_iou']})")
    for column in ("confidence", "", "P", "R", "F1"):
        table.add_column(column, justify="right" if column else "left")
    if negatives:
        table.add_column("FP / frame", justify="right")
    rec, best = result["recommended"], result["best_f1"]
    rows = [
        ("deploy", result["deploy"]["confidence"], "the paper's", result),
        ("recommended", rec["confidence"], f"recommended ({rec['source']})", rec),
        ("best_f1", best["confidence"], "best F1 of this split", best),
    ]
    for key, conf, what, point in rows:
        cells = [f"{conf:.2f}", what, *(f"{point[k]:.3f}" for k in ("P", "R", "F1"))]
        if negatives:
            fp = negatives["false_positives_per_frame"][key]
            cells.append(f"{fp['rate']:.4f} ({fp['still']:.4f} still)")
        table.add_row(*cells)
    within = (negatives or {}).get("within")
    if within and within["confidence"] is not None:
        what = f"least within {within['max_false_positives']:g} FP / frame"
        cells = [f"{within[k]:.3f}" for k in ("P", "R", "F1")]
        table.add_row(f"{within['confidence']:.2f}", what, *cells, f"{within['rate']:.4f}")
    if negatives:
        table.caption = (
            f"FP / frame: detections on {negatives['frames']} frames with no drone from "
            f"{negatives['folder']} (every {negatives['videos_every']}th frame of a video)"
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


def detect_table(summaries, conf: float, iou: float) -> Table:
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
    return table


def detect_speed(summaries, batch: int, runtime: str, device: str) -> str:
    """Throughput per source, end to end and of the detection alone."""
    lines = []
    for s in summaries:
        per_batch = 1000 * s.detect_seconds / max(math.ceil(s.frames / batch), 1)
        lines.append(
            f"{s.name}: {s.fps:.1f} frames/s end to end; detection (resize, model, NMS) "
            f"{per_batch:.1f} ms per batch of {batch} ({runtime} on {device})"
        )
    return "\n".join(lines)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def localize_table(result: LocalizeResult) -> Table:
    table = Table(
        title=f"localization error by true range ({result.range_model}, drone "
        f"{result.drone_size_m:g} m)"
    )
    for column in (
        "range m",
        "frames",
        "detected",
        "|err| med m",
        "|err| p90 m",
        "bias m",
        "bearing med deg",
        "bearing p90 deg",
    ):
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


def settings_table(config_type: type, title: str) -> Table:
    """Every field of a settings dataclass: name, default and help (``settings.setting``)."""
    table = Table(title=title)
    for column in ("setting", "default", "meaning"):
        table.add_column(column)
    defaults = config_type()
    for name, text in setting_help(config_type).items():
        table.add_row(name, repr(getattr(defaults, name)), text)
    return table


def hyp_table(config_type: type, presets: dict) -> Table:
    """Every hyperparameter: name, its value in each preset (``presets``: name -> settings; a
    value that differs from the first preset's in bold) and its help, units included."""
    table = Table(title="hyperparameters (--hyp-set KEY=VALUE; configs/<recipe>.yaml)")
    table.add_column("setting")
    for name in presets:
        table.add_column(name, justify="right")
    table.add_column("meaning")
    first = next(iter(presets.values()))
    for key, text in setting_help(config_type).items():
        cells = []
        for preset in presets.values():
            value = repr(getattr(preset, key))
            cells.append(value if getattr(preset, key) == getattr(first, key) else f"[b]{value}[/]")
        table.add_row(key, *cells, text)
    return table


def calibration_text(fit) -> str:
    m = fit.size_map
    return (
        f"size map from {fit.pairs} pairs: w = {m.w_scale:.3f} raw + {m.w_offset:.1f} px, "
        f"h = {m.h_scale:.3f} raw + {m.h_offset:.1f} px\n"
        f"mean IoU against the reference: {fit.iou_before:.3f} before, {fit.iou_after:.3f} after"
    )


def noise_text(result: LocalizeResult) -> str:
    n = result.noise
    return (
        f"noise.yaml ({result.range_model}): range sigma {n.range_sigma_a_m:.3f} + "
        f"{n.range_sigma_b:.3f} d m, bearing sigma {n.bearing_sigma_deg:.2f} deg (the flight "
        f"stack's tracker: {FLIGHTSTACK_RANGE_SIGMA_M} m, {FLIGHTSTACK_BEARING_SIGMA_DEG:g} deg)"
    )
