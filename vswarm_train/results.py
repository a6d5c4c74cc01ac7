"""A training run's record: the rows of ``results.csv`` (one per epoch), the line the log shows
for each, and the pictures drawn from them (``results.png``, ``labels.png``)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from .files import atomic_write_bytes
from .metrics import Metrics
from .plots import histogram_panels, line_panels

RESULTS_COLUMNS = [
    "epoch",
    "time",
    "train/box_loss",
    "train/obj_loss",
    "lr",
    "val/AP50",
    "val/AP50-95",
    "val/P",
    "val/R",
]
OLD_COLUMNS = {"train/giou_loss": "train/box_loss"}  # a results.csv written before the rename


def epoch_row(epoch: int, seconds: float, stats: dict, m: Metrics | None) -> dict:
    row = {
        "epoch": epoch,
        "time": round(seconds, 2),
        "train/box_loss": stats["box"],
        "train/obj_loss": stats["obj"],
        "lr": stats["lr"],
    }
    if m:
        row.update(
            {"val/AP50": m.ap50, "val/AP50-95": m.ap, "val/P": m.precision, "val/R": m.recall}
        )
    return row


def format_epoch(m: dict, epochs: int, images_per_s: float, data_share: float = 0.0) -> str:
    val = (
        f"  AP50 {m['val/AP50']:.3f}  AP {m['val/AP50-95']:.3f}"
        f"  P {m['val/P']:.3f}  R {m['val/R']:.3f}"
        if "val/AP50" in m
        else ""
    )
    return (
        f"epoch {m['epoch'] + 1}/{epochs}  box {m['train/box_loss']:.4f}  "
        f"obj {m['train/obj_loss']:.4f}  "
        f"lr {m['lr']:.5f}  {images_per_s:.1f} img/s  waiting for data {data_share:.0%}{val}"
    )


def append_results(path: Path, row: dict) -> None:
    """Append one row to results.csv (header on first write), atomically rewritten."""
    rows = read_results(path)
    rows = [{OLD_COLUMNS.get(k, k): v for k, v in r.items()} for r in rows]
    rows = [r for r in rows if int(r["epoch"]) < row["epoch"]]  # a resume rewrites later rows
    rows.append({k: row.get(k, "") for k in RESULTS_COLUMNS})
    out = io.StringIO()
    writer = csv.DictWriter(out, RESULTS_COLUMNS)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_bytes(path, out.getvalue().encode())


def read_results(path: Path) -> list[dict]:
    """The rows of a results.csv (none where there is no file yet)."""
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def plot_results(csv_path: Path, png_path: Path) -> None:
    """results.png: one panel per results.csv column against the epoch."""
    rows = read_results(csv_path)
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
