"""Localization accuracy: range and bearing error of each range model on synthetic flights, by
true range, from exact boxes (the truth's, so the error is the formula's alone) and, with
``--weights``, from a detector's boxes (``vswarm detect``'s thresholds, 0.5 and 0.6).

    .venv/bin/python bench/localize_accuracy.py [--flights 6] [--frames 200] [--seed 100]
        [--weights runs/train/x/weights/best.pt] [--img 512x384]

Prints, per model, the median and p90 of |range error| / range and the median signed one
(bias), overall and per 2 m of true range; and the fitted tracker noise of each model.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from results import record

from vswarm_train.camera import Camera
from vswarm_train.detect import DetectConfig, detect_source_boxes
from vswarm_train.localize import (
    Errors,
    bins_by_range,
    fit_noise,
    localization_errors,
    match_truth_frames,
    read_truth,
)
from vswarm_train.ranging import RANGE_MODELS
from vswarm_train.synth import FlightConfig, write_flight

ROOT = Path(__file__).resolve().parents[1]


def truth_boxes(truth_json: Path) -> dict[int, np.ndarray]:
    doc = json.loads(truth_json.read_text())
    return {
        f["index"]: np.array([[*f["box_xyxy"], 1.0]]) if f["box_xyxy"] else np.zeros((0, 5))
        for f in doc["frames"]
    }


def concat(errors: list[Errors]) -> Errors:
    return Errors(
        *(np.concatenate([getattr(e, k) for e in errors]) for k in Errors.__annotations__)
    )


def report(title: str, per_model: dict[str, list[Errors]], truth: list) -> None:
    print(f"\n## {title}")
    print("| model | matched | |rel err| median | p90 | rel bias median | bearing median deg |")
    print("|---|---|---|---|---|---|")
    merged = {m: concat(e) for m, e in per_model.items()}
    base = merged[RANGE_MODELS[0]]
    base_median = float(np.median(np.abs(base.range_error_m / base.true_range_m)))
    for m, e in merged.items():
        rel = e.range_error_m / e.true_range_m
        if m != RANGE_MODELS[0]:
            figure = f"{title}: median |range error| / range, {m}"
            median = float(np.median(np.abs(rel)))
            record("localize_accuracy", figure, median, "share", RANGE_MODELS[0], base_median)
        print(
            f"| {m} | {len(rel)} | {np.median(np.abs(rel)):.3f} | "
            f"{np.percentile(np.abs(rel), 90):.3f} | {np.median(rel):+.3f} | "
            f"{np.median(e.bearing_error_deg):.2f} |"
        )
    print("\nper 2 m of true range, median relative error (signed) per model:")
    print("| range m | " + " | ".join(RANGE_MODELS) + " |")
    print("|---|" + "---|" * len(RANGE_MODELS))
    keys = np.floor(merged[RANGE_MODELS[0]].true_range_m / 2).astype(int)
    for k in sorted(set(keys.tolist())):
        cells = []
        for m in RANGE_MODELS:
            e = merged[m]
            rel = (e.range_error_m / e.true_range_m)[keys == k]
            cells.append(f"{np.median(rel):+.3f} (n {len(rel)})")
        print(f"| {2 * k}-{2 * k + 2} | " + " | ".join(cells) + " |")
    print("\nfitted noise (range sigma a + b d m, bearing sigma deg; flight stack: 0.2 m, 3 deg):")
    for m, e in merged.items():
        noise = fit_noise(e, bins_by_range(e, truth))
        print(
            f"- {m}: {noise.range_sigma_a_m:.3f} + {noise.range_sigma_b:.3f} d, "
            f"bearing {noise.bearing_sigma_deg:.2f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=int, default=6)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--img", default="512x384")
    ap.add_argument("--distractors", action="store_true")
    args = ap.parse_args()
    w, h = (int(v) for v in args.img.split("x"))
    exact: dict[str, list[Errors]] = {m: [] for m in RANGE_MODELS}
    detected: dict[str, list[Errors]] = {m: [] for m in RANGE_MODELS}
    all_truth = []
    found = in_view = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.flights):
            folder = Path(tmp) / f"flight_{k:03d}"
            cfg = FlightConfig(frames=args.frames, distractors=args.distractors)
            video = write_flight(folder, cfg, seed=args.seed + k)
            camera = Camera.load(folder / "camera.yaml")
            truth = read_truth(folder / "truth.json").frames
            all_truth += truth
            matches, _ = match_truth_frames(truth, truth_boxes(folder / "truth.json"))
            for m in RANGE_MODELS:
                exact[m].append(localization_errors(matches, camera, cfg.drone_size, m))
            if args.weights:
                dcfg = DetectConfig(width=w, height=h)
                boxes = detect_source_boxes(
                    video, args.weights, ROOT / "configs" / "yolov3-tiny.cfg", dcfg
                )
                matches, _ = match_truth_frames(truth, boxes)
                found += len(matches)
                in_view += len(truth)
                for m in RANGE_MODELS:
                    detected[m].append(localization_errors(matches, camera, cfg.drone_size, m))
    print(f"{args.flights} synthetic flights of {args.frames} frames, seeds {args.seed}..")
    report("exact boxes (truth)", exact, all_truth)
    if args.weights:
        print(f"\ndetector: {found} of {in_view} in-view frames matched")
        report(f"detector boxes ({args.weights})", detected, all_truth)


if __name__ == "__main__":
    main()
