"""``vswarm simulate``: will this detector keep a flock together and apart? The flight stack's
tracker and flocking, driven by the sensor a detector measured (``vswarm localize`` writes
sensor.yaml) or a preset."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from . import options as o
from . import terminal as show
from .swarm.report import SimulateConfig, run_simulate
from .swarm.sensor import SENSORS
from .swarm.simulate import SimConfig

SHOWN = (
    ("min_distance", "min m"),
    ("mean_distance", "mean m"),
    ("seconds_below_1m", "< 1 m s"),
    ("collisions", "collisions"),
    ("track_loss", "track loss"),
    ("false_tracks_per_agent_step", "false tracks"),
    ("order", "order"),
)


def simulate(
    sensor: Annotated[
        list[str] | None,
        typer.Option(
            help=f"sensor.yaml (vswarm localize) or a preset: {', '.join(SENSORS)}; repeat "
            "to compare"
        ),
    ] = None,
    agents: Annotated[int, o.opt(SimConfig, "agents")] = SimConfig.agents,
    route: Annotated[str, o.opt(SimConfig, "route")] = SimConfig.route,
    minutes: Annotated[float | None, o.opt(SimConfig, "minutes")] = None,
    seeds: Annotated[int, o.opt(SimulateConfig, "seeds")] = SimulateConfig.seeds,
    tracker: Annotated[str, o.opt(SimulateConfig, "tracker")] = SimulateConfig.tracker,
    video: Annotated[bool, o.opt(SimulateConfig, "video")] = True,
    name: o.NameOpt = "exp",
    exist_ok: o.ExistOkOpt = False,
) -> None:
    """Fly a simulated flock on each sensor over seeded runs; writes runs/simulate/NAME/
    (summary.json, steps CSV, trajectories.png, distances.png, flock.mp4)."""
    sim = SimConfig(agents=agents, route=route, minutes=minutes)
    cfg = SimulateConfig(seeds=seeds, tracker=tracker, video=video, name=name, exist_ok=exist_ok)
    with show.progress_bars() as progress:
        report = run_simulate(sensor or ["ideal"], sim, cfg, progress=show.Bars(progress, "steps"))
    show.console.print(summary_table(report.summary))
    show.console.print(f"simulate: {report.run_dir}")


def summary_table(summary: dict) -> Table:
    """Each sensor's mean +- sd over its seeds."""
    s = summary["settings"]
    table = Table(
        title=f"{s['agents']} agents, {s['route']}, {s['seeds']} seeds, tracker {s['tracker']}"
    )
    table.add_column("sensor")
    for _, title in SHOWN:
        table.add_column(title, justify="right")
    for name, r in summary["sensors"].items():
        cells = [f"{r['mean'][k]:.2f} ± {r['sd'][k]:.2f}" for k, _ in SHOWN]
        table.add_row(name, *cells)
    return table
