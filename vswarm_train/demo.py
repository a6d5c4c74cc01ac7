"""``make demo``'s closing summary: the autolabels against the synthetic truth, the detector
on the held-out flight, and the pictures to open.

    python -m vswarm_train.demo data/demo --held-out flight_004 [--runs runs] [--name demo]

``data/demo`` holds ``flights/<flight>/truth.json`` (``vswarm synth``) and
``dataset/labels/<flight>/`` (``vswarm label``); ``runs/<task>/<name>/`` the outputs of
``vswarm train``, ``eval``, ``detect`` and ``export``, and where they ran, ``localize`` and
``simulate`` (the flock flown on the detector's measured errors beside ``ideal``).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from .formats import FormatError, read_json, read_yaml
from .label.compare import Comparison, compare_labels, load_labels


@dataclass
class DemoSummary:
    labels: Comparison  # every flight's autolabels against its truth, in one comparison
    flights: int
    metrics: dict  # runs/eval/<name>/metrics.json: AP50, P and R at the deployment thresholds
    detected: Comparison  # vswarm detect's boxes (confidence 0.5) against the held-out truth
    flown: dict  # runs/export/<name>/object_detection_node.yaml
    pictures: dict[str, Path]
    flock: dict | None = None  # runs/simulate/<name>/summary.json, where simulate ran


def summarize(demo: Path, held_out: str, runs: Path = Path("runs"), name: str = "demo"):
    """Read what the demo wrote; raises FormatError naming a missing or unreadable file."""
    flights = sorted(p.parent for p in (demo / "flights").glob("*/truth.json"))
    if not flights:
        raise FormatError(f"{demo / 'flights'}: no flight with a truth.json")
    # one comparison over every flight's frames, keyed <flight>/<frame>
    autolabels, truths = {}, {}
    for f in flights:
        for key, boxes in load_labels(demo / "dataset" / "labels" / f.name).items():
            autolabels[f"{f.name}/{key}"] = boxes
        for key, boxes in load_labels(f / "truth.json").items():
            truths[f"{f.name}/{key}"] = boxes
    labels = compare_labels(autolabels, truths)
    truth = load_labels(demo / "flights" / held_out / "truth.json")
    detected = compare_labels(load_labels(runs / "detect" / name / "labels" / held_out), truth)
    videos = sorted((runs / "detect" / name).glob(f"{held_out}.*"))
    pictures = {
        "contact sheet of the labels": demo / "dataset" / "report" / f"{flights[0].name}.png",
        "a training batch": runs / "train" / name / "train_batch0.jpg",
        "training curves": runs / "train" / name / "results.png",
        "PR curve": runs / "eval" / name / "pr_curve.png",
        "annotated video": videos[0] if videos else runs / "detect" / name,
    }
    flock_file = runs / "simulate" / name / "summary.json"
    flock = read_json(flock_file) if flock_file.exists() else None
    if flock is not None:
        pictures["the simulated flock"] = runs / "simulate" / name / "trajectories.png"
    return DemoSummary(
        labels,
        len(flights),
        read_json(runs / "eval" / name / "metrics.json"),
        detected,
        read_yaml(runs / "export" / name / "object_detection_node.yaml"),
        pictures,
        flock,
    )


def flock_lines(flock: dict) -> list[str]:
    """One line per sensor of ``vswarm simulate``'s summary: minimum and mean distance and
    collisions, mean +- sd over the seeds."""
    s = flock["settings"]
    lines = [f"a flock of {s['agents']} ({s['route']} route, {s['seeds']} seeds, vswarm simulate):"]
    for sensor, r in flock["sensors"].items():
        m, sd = r["mean"], r["sd"]
        lines.append(
            f"  {sensor}: minimum distance {m['min_distance']:.2f} +- {sd['min_distance']:.2f} m, "
            f"mean {m['mean_distance']:.2f} m, {m['collisions']:.1f} collisions a run"
        )
    return lines


def summary_lines(s: DemoSummary, held_out: str) -> list[str]:
    m, best = s.metrics, s.metrics["best_f1"]
    return [
        f"labels against truth ({s.flights} flights, {s.labels.ref_boxes} drones): "
        f"precision {s.labels.precision:.3f}, recall {s.labels.recall:.3f}, "
        f"mean IoU {s.labels.mean_iou:.3f}",
        f"detector on the held-out {held_out} ({m['images']} autolabelled frames, "
        f"input {m['input']}):",
        f"AP@0.5: {m['AP50']:.3f}",
        f"recall@conf0.5: {m['R']:.3f}",
        f"precision@conf0.5: {m['P']:.3f}",
        f"best F1 {best['F1']:.3f} at confidence {best['confidence']:.2f}; the drone flies with "
        f"confidence_threshold {s.flown['confidence_threshold']:g}",
        f"detections against truth on every frame of {held_out} (confidence 0.5): "
        f"precision {s.detected.precision:.3f}, recall {s.detected.recall:.3f}",
        *(flock_lines(s.flock) if s.flock else []),
        "pictures:",
        *(f"  {what}: {path}" for what, path in s.pictures.items()),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vswarm_train.demo", description=__doc__)
    parser.add_argument("demo", type=Path, help="the demo's data folder (data/demo)")
    parser.add_argument("--held-out", required=True, help="the flight held out of training")
    parser.add_argument("--runs", type=Path, default=Path("runs"))
    parser.add_argument("--name", default="demo", help="the run name of every step")
    args = parser.parse_args(argv)
    try:
        s = summarize(args.demo, args.held_out, args.runs, args.name)
    except FormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print("\n".join(summary_lines(s, args.held_out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
