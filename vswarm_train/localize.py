"""`vswarm localize`: the range and bearing error of detections against a synthetic flight's truth.

``run_localize`` measures these against a synthetic flight's ``truth.json``: detections matched
to the true box per frame, errors per matched detection, and per 1 m of true range the spread of
range and bearing errors, a fitted range sigma ``a + b d`` and a bearing sigma for the tracker's R
(the flight stack's tracker uses a constant ``diag(0.2 m, 3 deg)^2``).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from .boxes import BoxXYXY, as_array, centre_inside, pairwise_iou
from .camera import Camera
from .errors import VswarmError
from .files import atomic_write_text
from .formats import FormatError, read_json, write_yaml
from .plots import box_plot
from .ranging import RANGE_MODELS, bearing_angles_deg, localize_boxes
from .runs import RunOutput, staged_folder
from .settings import check_settings, setting
from .swarm.sensor import EDGE_SHARE, edge_detection, sensor_from_bins

FLIGHTSTACK_RANGE_SIGMA_M = 0.2  # the flight stack's tracker R (extended_gmphd_filter_2d_polar)
FLIGHTSTACK_BEARING_SIGMA_DEG = 3.0
MATCH_IOU = 0.5  # a detection matches the true box at this IoU, or with its centre inside it
MIN_BIN_COUNT = 3  # bins with fewer matched detections take no part in the noise fit


class LocalizeError(VswarmError, ValueError):
    """Inputs that cannot be localised against each other; the message names the file."""


# ---------------------------------------------------------------------------------------------
# Truth and detections


@dataclass(frozen=True)
class TruthFrame:
    """One frame of a synthetic flight where the drone is wholly in view."""

    frame: int
    box: BoxXYXY  # pixel xyxy
    position_m: np.ndarray  # (3,) camera frame
    range_m: float


@dataclass(frozen=True)
class Truth:
    """A synthetic flight's truth: its in-view frames, frame size (px) and drone size (m)."""

    frames: list[TruthFrame]
    width: int
    height: int
    drone_size_m: float | None


def read_truth(path: Path) -> Truth:
    """The in-view frames of a ``vswarm synth`` ``truth.json``, with its frame and drone size.

    A frame where the drone is cut by the image edge has a cut box, which no range model can
    read: it is left out, as the flight stack drops detections at the edge.
    """
    doc = read_json(path)
    try:
        frames = [
            TruthFrame(
                int(f["index"]),
                BoxXYXY(*(float(v) for v in f["box_xyxy"])),
                np.array(f["position_m"], dtype=np.float64),
                float(f["range_m"]),
            )
            for f in doc["frames"]
            if f.get("in_view") and f.get("box_xyxy")
        ]
        size = doc.get("drone_size_m")
        return Truth(frames, int(doc["width"]), int(doc["height"]), size and float(size))
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise FormatError(f"{path}: not a vswarm synth truth.json ({e!r})") from e


def read_detections(path: Path, source: str | None = None) -> dict[int, np.ndarray]:
    """Per frame index, (k, 5) [x1, y1, x2, y2 px, score] from a ``detections.jsonl`` (the
    lines of ``vswarm detect``, or any detector's written the same way: ``frame``,
    ``boxes_xyxy_px``, optional ``scores`` and ``source``).

    A file of several sources needs ``source``, the name of the one to read; a file of one
    source is read whatever it is named.
    """
    by_source: dict[str | None, dict[int, np.ndarray]] = {}
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except UnicodeDecodeError as e:
        raise FormatError(f"{path}: not JSON lines ({e})") from e
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            boxes = np.array(record["boxes_xyxy_px"], dtype=np.float64).reshape(-1, 4)
            scores = np.array(record.get("scores", [1.0] * len(boxes)), dtype=np.float64)
            rows = np.concatenate([boxes, scores.reshape(-1, 1)], axis=1)
            by_source.setdefault(record.get("source"), {})[int(record["frame"])] = rows
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
            raise FormatError(f"{path}: line {number} is not a detection record ({e})") from e
    if source in by_source:
        return by_source[source]
    if len(by_source) == 1:
        return next(iter(by_source.values()))
    names = ", ".join(sorted(str(n) for n in by_source)) or "none"
    raise FormatError(f"{path}: no detections of source {source!r} (it holds: {names})")


@dataclass
class Match:
    """The detection of one truth frame that matches its box best."""

    truth: TruthFrame
    box: np.ndarray  # (4,) pixel xyxy
    score: float
    iou: float


def match_truth_frames(
    truth: Sequence[TruthFrame], detections: dict[int, np.ndarray]
) -> tuple[list[Match], int]:
    """Per truth frame, the detection with the highest IoU among those with IoU >= 0.5 or their
    centre inside the true box; returns the matches and the number of detections left over
    (false positives, in frames with truth or without)."""
    matches = []
    for t in truth:
        rows = np.asarray(detections.get(t.frame, np.zeros((0, 5))), np.float64).reshape(-1, 5)
        true_box = as_array([t.box])
        ious = pairwise_iou(rows[:, :4], true_box)[:, 0]
        ok = np.flatnonzero((ious >= MATCH_IOU) | centre_inside(rows[:, :4], true_box)[:, 0])
        if len(ok):
            k = ok[np.argmax(ious[ok])]  # the first of the highest
            matches.append(Match(t, rows[k, :4].copy(), float(rows[k, 4]), float(ious[k])))
    total = sum(len(d) for d in detections.values())
    return matches, total - len(matches)


# ---------------------------------------------------------------------------------------------
# Errors by distance and the noise fit


@dataclass
class Errors:
    """Per matched detection, by one range model: true and estimated range (m), signed range
    error (estimate - truth, m), azimuth and elevation errors (deg, signed) and the angle
    between the estimated and true bearings (deg)."""

    frame: np.ndarray
    true_range_m: np.ndarray
    range_m: np.ndarray
    range_error_m: np.ndarray
    azimuth_error_deg: np.ndarray
    elevation_error_deg: np.ndarray
    bearing_error_deg: np.ndarray


def _wrap_deg(angle: np.ndarray) -> np.ndarray:
    return (angle + 180.0) % 360.0 - 180.0


def localization_errors(
    matches: Sequence[Match], camera: Camera, drone_size_m: float, model: str
) -> Errors:
    """The errors of ``model`` on every match."""
    boxes = np.array([m.box for m in matches]).reshape(-1, 4)
    true_pos = np.array([m.truth.position_m for m in matches]).reshape(-1, 3)
    loc = localize_boxes(boxes, camera, drone_size_m, model)
    true_az, true_el = bearing_angles_deg(true_pos)
    true_dir = true_pos / np.linalg.norm(true_pos, axis=1, keepdims=True)
    cos = np.clip(np.sum(true_dir * loc.bearing, axis=1), -1.0, 1.0)
    true_range = np.array([m.truth.range_m for m in matches], dtype=np.float64)
    return Errors(
        frame=np.array([m.truth.frame for m in matches], dtype=np.int64),
        true_range_m=true_range,
        range_m=loc.range_m,
        range_error_m=loc.range_m - true_range,
        azimuth_error_deg=_wrap_deg(loc.azimuth_deg - true_az),
        elevation_error_deg=loc.elevation_deg - true_el,
        bearing_error_deg=np.degrees(np.arccos(cos)),
    )


def _stats(values: np.ndarray) -> dict[str, float | None]:
    if len(values) == 0:
        return {"median": None, "p90": None}
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}


def _rms(values: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(values**2))) if len(values) else None


def bins_by_range(
    errors: Errors, truth: Sequence[TruthFrame], bin_m: float = 1.0
) -> list[dict[str, object]]:
    """Per ``bin_m`` metres of true range (bins [k bin_m, (k + 1) bin_m)): truth frames,
    matched detections, detection rate, median and p90 of |range error| and |bearing error|,
    the range error's mean (bias) and RMS, and the azimuth error's RMS."""
    truth_bins = np.floor(np.array([t.range_m for t in truth]) / bin_m).astype(int)
    error_bins = np.floor(errors.true_range_m / bin_m).astype(int)
    rows = []
    for k in sorted(set(truth_bins.tolist())):
        pick = error_bins == k
        frames = int(np.sum(truth_bins == k))
        range_err = errors.range_error_m[pick]
        rows.append(
            {
                "range_m": [k * bin_m, (k + 1) * bin_m],
                "truth_frames": frames,
                "matched": int(pick.sum()),
                "detection_rate": float(pick.sum() / frames),
                "range_error_m": _stats(np.abs(range_err)),
                "range_bias_m": float(np.mean(range_err)) if len(range_err) else None,
                "range_rms_m": _rms(range_err),
                "bearing_error_deg": _stats(errors.bearing_error_deg[pick]),
                "azimuth_rms_deg": _rms(errors.azimuth_error_deg[pick]),
            }
        )
    return rows


@dataclass(frozen=True)
class Noise:
    """Measurement noise for the tracker: range sigma ``a + b d`` (metres, d the range in
    metres) and a constant bearing sigma (degrees)."""

    range_sigma_a_m: float
    range_sigma_b: float
    bearing_sigma_deg: float
    bins_used: int


def fit_range_sigma(centres_m: np.ndarray, spreads_m: np.ndarray) -> tuple[float, float]:
    """Least-squares line ``spread = a + b d`` through per-bin (centre, spread) pairs, with
    ``a >= 0`` (a negative offset would give a negative sigma near the camera: then the line
    goes through the origin, ``b = sum(d s) / sum(d^2)``); one bin gives ``b = 0``."""
    centres_m, spreads_m = np.asarray(centres_m, float), np.asarray(spreads_m, float)
    if len(centres_m) == 0:
        raise LocalizeError("no distance bin has enough matched detections for a noise fit")
    if len(centres_m) == 1 or np.ptp(centres_m) == 0:
        return float(np.mean(spreads_m)), 0.0
    design = np.stack([np.ones_like(centres_m), centres_m], axis=1)
    (a, b), *_ = np.linalg.lstsq(design, spreads_m, rcond=None)
    if a < 0:
        return 0.0, float(centres_m @ spreads_m / (centres_m @ centres_m))
    return float(a), float(b)


def fit_noise(errors: Errors, bins: Sequence[dict]) -> Noise:
    """Range sigma from the bins' RMS range errors (bias included: the tracker takes each
    measurement as unbiased, so a bias is noise to it), fitted on bins with at least
    ``MIN_BIN_COUNT`` matches; bearing sigma the RMS azimuth error over all matches (the
    tracker measures the azimuth alone)."""
    used = [b for b in bins if b["matched"] >= MIN_BIN_COUNT]
    centres = np.array([sum(b["range_m"]) / 2 for b in used])
    a, b = fit_range_sigma(centres, np.array([b["range_rms_m"] for b in used]))
    bearing = _rms(errors.azimuth_error_deg)
    return Noise(a, b, float(bearing), len(used))


# ---------------------------------------------------------------------------------------------
# The measurement run


@dataclass
class LocalizeConfig(RunOutput):
    """What ``run_localize`` measures and where it writes."""

    TASK: ClassVar[str] = "localize"

    drone_size: float | None = setting(
        None, "m, side of the cube holding the drone (default: the truth's, else 0.5)"
    )
    range_model: str = setting(
        "flightstack",
        "the model the tables show (the drone's: flightstack); every model is in summary.json",
    )
    bin_m: float = setting(1.0, "m, width of the distance bins")

    def __post_init__(self) -> None:
        check_settings(
            "localize settings",
            self,
            positive=("drone_size", "bin_m"),
            problems=[f"range_model must be one of {RANGE_MODELS}"]
            if self.range_model not in RANGE_MODELS
            else (),
        )


@dataclass
class LocalizeResult:
    folder: Path
    range_model: str
    drone_size_m: float
    truth_frames: int
    matched: int
    false_positives: int
    bins: dict[str, list[dict]]  # per range model
    overall: dict[str, dict]  # per range model
    noise: Noise
    errors: Errors = field(repr=False)


def _overall(errors: Errors) -> dict[str, object]:
    relative = errors.range_error_m / errors.true_range_m
    return {
        "matched": len(errors.frame),
        "range_error_m": _stats(np.abs(errors.range_error_m)),
        "relative_range_error": _stats(np.abs(relative)),
        "range_bias_m": float(np.mean(errors.range_error_m)) if len(errors.frame) else None,
        "relative_range_bias": float(np.median(relative)) if len(errors.frame) else None,
        "bearing_error_deg": _stats(errors.bearing_error_deg),
    }


def _errors_csv(errors: Errors, matches: Sequence[Match]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        [
            "frame",
            "true_range_m",
            "range_m",
            "range_error_m",
            "azimuth_error_deg",
            "elevation_error_deg",
            "bearing_error_deg",
            "score",
            "iou",
        ]
    )
    for k, m in enumerate(matches):
        writer.writerow(
            [
                int(errors.frame[k]),
                f"{errors.true_range_m[k]:.4f}",
                f"{errors.range_m[k]:.4f}",
                f"{errors.range_error_m[k]:.4f}",
                f"{errors.azimuth_error_deg[k]:.4f}",
                f"{errors.elevation_error_deg[k]:.4f}",
                f"{errors.bearing_error_deg[k]:.4f}",
                f"{m.score:.5f}",
                f"{m.iou:.4f}",
            ]
        )
    return buf.getvalue()


def _noise_document(noise: Noise, model: str, drone_size_m: float) -> dict:
    return {
        "range_model": model,
        "drone_size_m": drone_size_m,
        "range_sigma_m": {
            "a": round(noise.range_sigma_a_m, 5),
            "b": round(noise.range_sigma_b, 5),
            "formula": "sigma(d) = a + b * d, d the range in m",
        },
        "bearing_sigma_deg": round(noise.bearing_sigma_deg, 4),
        "bins_used": noise.bins_used,
        "flightstack_constant": {
            "range_sigma_m": FLIGHTSTACK_RANGE_SIGMA_M,
            "bearing_sigma_deg": FLIGHTSTACK_BEARING_SIGMA_DEG,
            "where": "extended_gmphd_filter_2d_polar.py: R = diag(std_range, std_bearing)^2",
        },
    }


def _write_plots(folder: Path, errors: Errors, bin_m: float, noise: Noise, model: str) -> None:
    """``range_error.png`` and ``bearing_error.png``: |error| by distance bin (the paper's
    Fig. 6), with the fitted sigma and the flight stack's constant."""
    keys = np.floor(errors.true_range_m / bin_m).astype(int)
    bins = sorted(set(keys.tolist()))
    xs = np.array([bins[0], bins[-1] + 1], dtype=float) * bin_m if bins else np.zeros(0)

    def groups(values: np.ndarray) -> list[tuple[float, np.ndarray]]:
        return [((k + 0.5) * bin_m, np.abs(values[keys == k])) for k in bins]

    box_plot(
        folder / "range_error.png",
        groups(errors.range_error_m),
        title=f"range error by distance ({model} range model)",
        xlabel="true range (m)",
        ylabel="|range error| (m)",
        width=bin_m,
        lines=[
            ("fitted sigma a + b d", xs, noise.range_sigma_a_m + noise.range_sigma_b * xs),
            ("flight stack's constant 0.2 m", xs, np.full(len(xs), FLIGHTSTACK_RANGE_SIGMA_M)),
        ],
    )
    box_plot(
        folder / "bearing_error.png",
        groups(errors.bearing_error_deg),
        title=f"bearing error by distance ({model} range model)",
        xlabel="true range (m)",
        ylabel="bearing error (deg)",
        width=bin_m,
        lines=[
            ("fitted sigma (azimuth RMS)", xs, np.full(len(xs), noise.bearing_sigma_deg)),
            ("flight stack's constant 3 deg", xs, np.full(len(xs), FLIGHTSTACK_BEARING_SIGMA_DEG)),
        ],
    )


def run_localize(
    truth_path: Path,
    camera_path: Path,
    detections: dict[int, np.ndarray],
    lcfg: LocalizeConfig,
    *,
    inputs: dict[str, str] | None = None,
) -> LocalizeResult:
    """Match ``detections`` (per frame index, rows [x1, y1, x2, y2 px, score]) to the truth,
    measure every range model and write ``runs/localize/<name>/``: ``errors.csv`` (the chosen
    model), ``summary.json`` (every model by distance), ``noise.yaml`` (the fitted tracker
    noise), ``range_error.png`` and ``bearing_error.png``.

    ``inputs`` (name -> path text, e.g. the weights or detections file) is recorded in
    summary.json.
    """
    camera = Camera.load(camera_path)
    flight = read_truth(truth_path)
    truth = flight.frames
    if not truth:
        raise LocalizeError(f"{truth_path}: no frame has the drone wholly in view")
    if (camera.width, camera.height) != (flight.width, flight.height):
        raise LocalizeError(
            f"{camera_path}: resolution {camera.width}x{camera.height}, but {truth_path} is of "
            f"{flight.width}x{flight.height} frames; give the camera.yaml of that flight"
        )
    size = lcfg.drone_size or flight.drone_size_m or 0.5
    matches, false_positives = match_truth_frames(truth, detections)
    if not matches:
        raise LocalizeError(f"{truth_path}: no detection matches the drone in any frame")
    per_model = {m: localization_errors(matches, camera, size, m) for m in RANGE_MODELS}
    bins = {m: bins_by_range(e, truth, lcfg.bin_m) for m, e in per_model.items()}
    chosen = per_model[lcfg.range_model]
    noise = fit_noise(chosen, bins[lcfg.range_model])
    overall = {m: _overall(e) for m, e in per_model.items()}
    found = {m.truth.frame for m in matches}
    centres = [t.box.center[0] for t in truth]
    edge = edge_detection(centres, [t.frame in found for t in truth], flight.width)
    summary = {
        "inputs": {**(inputs or {}), "truth": str(truth_path), "camera": str(camera_path)},
        "drone_size_m": size,
        "range_model": lcfg.range_model,
        "bin_m": lcfg.bin_m,
        "truth_frames": len(truth),
        "matched": len(matches),
        "false_positives": false_positives,
        "match": f"IoU >= {MATCH_IOU} or the detection's centre inside the true box",
        "range_error": "estimate - truth (m); |.| medians and p90s; bias = mean",
        "bearing_error": "angle between the estimated and the true bearing (deg)",
        "overall": overall,
        "bins": bins,
        "edge": {**edge, "share": EDGE_SHARE, "of": "each half of the image's width"},
    }

    final = lcfg.run_dir()
    with staged_folder(final) as tmp:
        atomic_write_text(tmp / "errors.csv", _errors_csv(chosen, matches))
        atomic_write_text(tmp / "summary.json", json.dumps(summary, indent=2) + "\n")
        write_yaml(tmp / "noise.yaml", _noise_document(noise, lcfg.range_model, size))
        # the detector as `vswarm simulate --sensor` flies it
        sensor = sensor_from_bins(
            bins[lcfg.range_model],
            false_positives,
            len(truth),
            noise.bearing_sigma_deg,
            edge_ratio=edge["ratio"],
        )
        sensor.save(tmp / "sensor.yaml")
        _write_plots(tmp, chosen, lcfg.bin_m, noise, lcfg.range_model)
    return LocalizeResult(
        final,
        lcfg.range_model,
        size,
        len(truth),
        len(matches),
        false_positives,
        bins,
        overall,
        noise,
        chosen,
    )
