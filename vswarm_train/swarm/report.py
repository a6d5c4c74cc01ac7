"""`vswarm simulate`'s run: every sensor over the seeds, and ``runs/simulate/<name>/``:

- ``summary.json``: per sensor, each seed's figures (``simulate.summary``) and their mean and
  spread (sd over seeds), the settings, and the sensors side by side;
- ``steps_<sensor>.csv``: seed 0 step by step, per agent: position, velocity, tracks, true
  neighbours tracked, false tracks, nearest-neighbour distance;
- ``trajectories.png`` (seed 0, a panel per sensor), ``distances.png`` (the closest pair over
  time, per sensor, with the 0.5 and 1 m lines) and ``flock.mp4`` (the first sensor's seed 0).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np

from ..errors import SettingsError
from ..files import atomic_write_text
from ..media import open_video_writer
from ..runs import RunOutput, staged_folder
from ..settings import check_settings, setting
from .flocking import FlockingConfig, route
from .phd import TRACKERS
from .sensor import sensor_from
from .simulate import Flight, SimConfig, fly, pair_distances, summary


@dataclass
class SimulateConfig(RunOutput):
    TASK: ClassVar[str] = "simulate"

    seeds: int = setting(10, "seeded runs per sensor")
    tracker: str = setting("paper", "paper or flightstack: the tracker's values (reference §9)")
    video: bool = setting(True, "write flock.mp4 of the first sensor's first seed")

    def __post_init__(self) -> None:
        check_settings(
            "simulate settings",
            self,
            at_least_one=("seeds",),
            problems=[]
            if self.tracker in TRACKERS
            else [f"tracker must be one of {', '.join(TRACKERS)}"],
        )


@dataclass(frozen=True)
class SimulateReport:
    run_dir: Path
    summary: dict


def run_simulate(
    sensors: Sequence[str],
    sim: SimConfig,
    cfg: SimulateConfig,
    flocking: FlockingConfig | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> SimulateReport:
    """Fly every sensor (a preset name or a sensor.yaml) ``cfg.seeds`` times and write the run
    folder; ``progress(sensor, steps done, steps in all)``."""
    flocking = flocking or FlockingConfig()
    # bad names fail before flying; each sensor is known by its label from here on
    models = {label: sensor_from(name) for label, name in sensor_labels(sensors).items()}
    tracker = TRACKERS[cfg.tracker]
    out = {"settings": {**asdict(sim), "seeds": cfg.seeds, "tracker": cfg.tracker}}
    out["sensors"], first = {}, {}
    for name, model in models.items():
        runs = []
        for seed in range(cfg.seeds):
            done = seed * sim.steps

            def tick(t, total, done=done, name=name) -> None:
                if progress:
                    progress(name, done + t, total * cfg.seeds)

            flight = fly(sim, model, tracker, flocking, seed, tick)
            runs.append(summary(flight, sim.rate))
            if seed == 0:
                first[name] = flight
        keys = runs[0].keys()
        out["sensors"][name] = {
            "sensor": asdict(model),
            "seeds": runs,
            "mean": {k: float(np.mean([r[k] for r in runs])) for k in keys},
            "sd": {
                k: float(np.std([r[k] for r in runs], ddof=1)) if len(runs) > 1 else 0.0
                for k in keys
            },
        }
    run_dir = cfg.run_dir()
    with staged_folder(run_dir) as tmp:
        atomic_write_text(tmp / "summary.json", json.dumps(out, indent=2) + "\n")
        for name, flight in first.items():
            atomic_write_text(tmp / f"steps_{name}.csv", steps_csv(flight, sim.rate))
        _plots(tmp, first, sim)
        if cfg.video:
            flock_video(tmp, next(iter(first.values())), route(sim.route), sim.rate)
    return SimulateReport(run_dir, out)


def sensor_labels(sensors: Sequence[str]) -> dict[str, str]:
    """Each sensor's name in the run (label -> what was given): a preset's own, a file's stem,
    and for the ``sensor.yaml`` that `vswarm localize` writes its run folder's name (two runs'
    files would both be "sensor"). The same sensor given twice is flown once."""
    labels: dict[str, str] = {}
    for name in dict.fromkeys(sensors):
        path = Path(name)
        label = name
        if name.endswith((".yaml", ".yml")):
            label = path.parent.name if path.stem == "sensor" and path.parent.name else path.stem
        if label in labels:
            raise SettingsError(
                f"{labels[label]} and {name} are both named {label!r} in the run: rename one"
            )
        labels[label] = name
    return labels


def steps_csv(f: Flight, rate: float) -> str:
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(
        [
            "step",
            "time_s",
            "agent",
            "x",
            "y",
            "vx",
            "vy",
            "tracks",
            "tracked",
            "false_tracks",
            "visible",
            "nearest_m",
        ]
    )
    n = f.positions.shape[1]
    full = np.linalg.norm(f.positions[:, :, None] - f.positions[:, None], axis=3)
    full[:, np.arange(n), np.arange(n)] = np.inf
    nearest = full.min(2)
    for t in range(len(f.positions)):
        for i in range(n):
            x, y = f.positions[t, i]
            vx, vy = f.velocities[t, i]
            w.writerow(
                [
                    t,
                    f"{t / rate:.1f}",
                    i,
                    f"{x:.3f}",
                    f"{y:.3f}",
                    f"{vx:.3f}",
                    f"{vy:.3f}",
                    f.tracks[t, i],
                    f.tracked[t, i],
                    f.false_tracks[t, i],
                    f.visible[t, i],
                    f"{nearest[t, i]:.3f}",
                ]
            )
    return out.getvalue()


def _plots(folder: Path, flights: dict[str, Flight], sim: SimConfig) -> None:
    from matplotlib.figure import Figure

    waypoints = route(sim.route)
    fig = Figure(figsize=(4 * len(flights), 4))
    for k, (name, f) in enumerate(flights.items()):
        ax = fig.add_subplot(1, len(flights), k + 1)
        for i in range(f.positions.shape[1]):
            ax.plot(f.positions[:, i, 0], f.positions[:, i, 1], lw=0.8)
        ax.scatter(waypoints[:, 0], waypoints[:, 1], marker="x", color="k", label="waypoints")
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(folder / "trajectories.png", dpi=100)
    fig = Figure(figsize=(8, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    for name, f in flights.items():
        d = pair_distances(f.positions)
        t = np.arange(len(d)) / sim.rate
        ax.plot(t, d.min(1) if d.size else t * 0, lw=0.8, label=f"{name}: closest pair")
    for level in (0.5, 1.0):
        ax.axhline(level, color="r" if level < 1 else "orange", lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance (m)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "distances.png", dpi=100)


def flock_video(folder: Path, f: Flight, waypoints: np.ndarray, rate: float) -> Path:
    """The flight from above at 4x speed: each agent a dot with its last 5 s of trail."""
    size, margin = 480, 2.0
    lo = np.minimum(f.positions.reshape(-1, 2).min(0), waypoints.min(0)) - margin
    hi = np.maximum(f.positions.reshape(-1, 2).max(0), waypoints.max(0)) + margin
    scale = size / float(max(hi - lo))

    def px(p: np.ndarray) -> tuple[int, int]:
        return int((p[0] - lo[0]) * scale), int(size - (p[1] - lo[1]) * scale)

    writer, path = open_video_writer(folder, rate / 4 * 4, (size, size), stem="flock")
    colours = [
        tuple(int(c) for c in cv2.applyColorMap(np.uint8([[k * 40 % 255]]), 2)[0, 0])
        for k in range(f.positions.shape[1])
    ]
    try:
        for t in range(0, len(f.positions), 4):
            frame = np.full((size, size, 3), 255, np.uint8)
            for w in waypoints:
                cv2.drawMarker(frame, px(w), (0, 0, 0), cv2.MARKER_CROSS, 10)
            for i, colour in enumerate(colours):
                trail = f.positions[max(0, t - int(5 * rate)) : t + 1, i]
                pts = np.array([px(p) for p in trail], np.int32)
                cv2.polylines(frame, [pts], False, colour, 1)
                cv2.circle(frame, px(f.positions[t, i]), 5, colour, -1)
            cv2.putText(
                frame, f"{t / rate:5.1f} s", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1
            )
            writer.write(frame)
    finally:
        writer.release()
    return path
