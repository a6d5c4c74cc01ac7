"""Issue 30's speed target: how long `vswarm simulate` takes to fly 10 drones for 10 minutes at
10 Hz on each sensor preset with its tracker (the paper's clutter costs most: more
measurements, more components), target well under a minute each on a 2-core CPU.

    .venv/bin/python bench/simulate_speed.py [--agents 10] [--minutes 10] [--route linear]

Wall-clock seconds of one seeded flight (``simulate.fly``), nothing else running beside it.
"""

from __future__ import annotations

import argparse
import time

from results import record  # bench/, beside this file

from vswarm_train.swarm.flocking import FlockingConfig
from vswarm_train.swarm.phd import TRACKERS
from vswarm_train.swarm.sensor import SENSORS
from vswarm_train.swarm.simulate import SimConfig, fly

# (sensor, tracker): the presets as `vswarm simulate` pairs them in the README's table
CASES = (("ideal", "paper"), ("flightstack", "flightstack"), ("paper", "paper"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=10)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--route", default="linear")
    args = parser.parse_args()
    sim = SimConfig(agents=args.agents, route=args.route, minutes=args.minutes)
    for sensor, tracker in CASES:
        t0 = time.perf_counter()
        fly(sim, SENSORS[sensor], TRACKERS[tracker], FlockingConfig(), seed=0)
        seconds = time.perf_counter() - t0
        print(
            f"{args.agents} agents x {args.minutes:g} min, sensor {sensor}, tracker {tracker}: "
            f"{seconds:.1f} s ({seconds / args.minutes:.2f} s a simulated minute)",
            flush=True,
        )
        record(
            "simulate_speed",
            f"{args.agents} agents x {args.minutes:g} min, {sensor} sensor, {tracker} tracker",
            seconds,
            "s",
            target="well under 60 s for 10 agents x 10 min",
        )


if __name__ == "__main__":
    main()
