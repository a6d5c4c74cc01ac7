"""Issue 30's table: minimum and mean inter-agent distance (and the rest of ``summary``) for the
sensor presets and any measured sensor.yaml, over seeds with their spread, and which sensor
error moves minimum distance most when varied alone from ``ideal``.

    .venv/bin/python bench/simulate_table.py [--agents 3 10] [--seeds 10] [--route linear]
        [--sensor runs/localize/demo/sensor.yaml ...] [--minutes M]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from results import record  # bench/, beside this file

from vswarm_train.swarm.flocking import FlockingConfig
from vswarm_train.swarm.phd import TRACKERS
from vswarm_train.swarm.sensor import SENSORS, sensor_from
from vswarm_train.swarm.simulate import SimConfig, fly, summary

IDEAL = SENSORS["ideal"]
# One error at a time, from the ideal sensor, at about what the demo's and real detectors show.
ALONE = {
    "misses by distance (p_d 1 at 1 m to 0.5 at 10 m)": dataclasses.replace(
        IDEAL, detection_prob=(1.0, 0.5)
    ),
    "range bias +15 %": dataclasses.replace(IDEAL, range_bias=(0.15, 0.15)),
    "range spread 15 %": dataclasses.replace(IDEAL, range_spread=(0.15, 0.15)),
    "false positives 0.25 per camera frame": dataclasses.replace(IDEAL, false_positives=0.25),
    "still false positives 0.25 per camera (a lamp a drone)": dataclasses.replace(
        IDEAL, still_false_positives=0.25
    ),
    "latency 0.3 s": dataclasses.replace(IDEAL, latency=0.3),
}


def row(name: str, sensor, sim: SimConfig, seeds: int, tracker: str) -> dict:
    t0 = time.time()
    runs = [
        summary(fly(sim, sensor, TRACKERS[tracker], FlockingConfig(), s), sim.rate)
        for s in range(seeds)
    ]
    out = {
        k: (float(np.mean([r[k] for r in runs])), float(np.std([r[k] for r in runs], ddof=1)))
        for k in runs[0]
    }
    print(
        f"{sim.agents:>2} agents  {name:<48} min {out['min_distance'][0]:.2f} +- "
        f"{out['min_distance'][1]:.2f}  mean {out['mean_distance'][0]:.2f} +- "
        f"{out['mean_distance'][1]:.2f}  <1 m {out['seconds_below_1m'][0]:.1f} s  collisions "
        f"{out['collisions'][0]:.1f}  track loss {out['track_loss'][0]:.3f}  false tracks "
        f"{out['false_tracks_per_agent_step'][0]:.3f}  ({(time.time() - t0) / seeds:.1f} s a run)",
        flush=True,
    )
    record(
        "simulate",
        f"{sim.agents} agents, {sim.route}, {name}: min distance",
        out["min_distance"][0],
        "m",
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[3, 10])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--route", default="linear")
    parser.add_argument("--minutes", type=float, default=None)
    parser.add_argument("--tracker", default="paper")
    parser.add_argument("--sensor", nargs="*", default=[], help="measured sensor.yaml files")
    parser.add_argument("--alone-seeds", type=int, default=5, help="seeds per error alone")
    args = parser.parse_args()
    for n in args.agents:
        sim = SimConfig(agents=n, route=args.route, minutes=args.minutes)
        for name in ("ideal", "paper", "flightstack", *args.sensor):
            row(name, sensor_from(name), sim, args.seeds, args.tracker)
        for name, sensor in ALONE.items():
            row(name, sensor, sim, args.alone_seeds, args.tracker)


if __name__ == "__main__":
    main()
