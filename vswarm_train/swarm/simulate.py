"""`vswarm simulate`: agents that see each other through the detector (``sensor``), track what
they see (``phd``) and flock on the tracks (``flocking``), in 2-D at the flight stack's 10 Hz.

Each step, every agent measures its neighbours as they were ``latency`` ago, runs its own
GM-PHD filter with its velocity as egomotion, flocks on the tracks plus the migration to its
current waypoint (the next once within the acceptance radius; the list repeats), and its
velocity follows the command as a first-order response of time constant ``response``. The
agents start on a grid 2 m apart around the route's first waypoint, jittered by the seed. A run
is seeded: the same seed gives the same run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..settings import check_settings, setting
from .flocking import ROUTE_MINUTES, FlockingConfig, limit_speed, migration, reynolds, route
from .phd import GmPhdFilters, TrackerConfig
from .sensor import SensorModel, measure_flock, still_detections

ROUTES = ", ".join(ROUTE_MINUTES)
COLLISION = 0.5  # m: closer than this is a collision (drones 0.5 m wide)
NEAR = 1.0  # m: time closer than this is reported too
TRACK_MATCH = 1.0  # m: a track this near a neighbour is that neighbour's


@dataclass(frozen=True)
class SimConfig:
    """One simulated flight."""

    agents: int = setting(3, "drones in the flock")
    route: str = setting("linear", "linear, rectangle or circle (the paper's routes)")
    minutes: float | None = setting(None, "flight time; empty: the paper's for the route")
    rate: float = setting(10.0, "Hz: detection, tracking and control (the flight stack's)")
    response: float = setting(0.5, "s: time constant of the drone's velocity response")
    spacing: float = setting(2.0, "m: the starting grid's spacing")

    def __post_init__(self) -> None:
        check_settings(
            "simulation settings",
            self,
            at_least_one=("agents",),
            positive=("rate", "response", "spacing"),
            problems=[] if self.route in ROUTE_MINUTES else [f"route must be one of {ROUTES}"],
        )

    @property
    def steps(self) -> int:
        return round((self.minutes or ROUTE_MINUTES[self.route]) * 60 * self.rate)


@dataclass
class Flight:
    """A run's record: positions (T, N, 2), velocities (T, N, 2), tracks per agent (T, N),
    true neighbours tracked (T, N), false tracks (T, N)."""

    positions: np.ndarray
    velocities: np.ndarray
    tracks: np.ndarray
    tracked: np.ndarray
    false_tracks: np.ndarray
    visible: np.ndarray  # (T, N): neighbours within the perception radius


def start_positions(n: int, spacing: float, at: np.ndarray, rng: np.random.Generator):
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(i % side, i // side) for i in range(n)], float) * spacing
    grid -= grid.mean(0)
    return at + grid + rng.uniform(-0.2, 0.2, grid.shape) * spacing


def fly(
    cfg: SimConfig,
    sensor: SensorModel,
    tracker: TrackerConfig,
    flocking: FlockingConfig,
    seed: int,
    progress=None,
) -> Flight:
    """Simulate one seeded flight."""
    rng = np.random.default_rng(seed)
    waypoints = route(cfg.route)
    n, dt, steps = cfg.agents, 1 / cfg.rate, cfg.steps
    pos = start_positions(n, cfg.spacing, waypoints[0], rng)
    vel = np.zeros((n, 2))
    target = np.zeros(n, int)
    filters = GmPhdFilters(tracker, n)
    lag = round(sensor.latency * cfg.rate)
    history = [pos.copy()] * (lag + 1)
    out = {k: np.zeros((steps, n, 2)) for k in ("positions", "velocities")}
    counts = {
        k: np.zeros((steps, n), int) for k in ("tracks", "tracked", "false_tracks", "visible")
    }
    still = still_detections(sensor, n, rng, flocking.perception_radius)
    others = ~np.eye(n, dtype=bool)
    for t in range(steps):
        # what each drone's cameras see of where the others were ``latency`` ago
        scans = measure_flock(history[0], sensor, rng, flocking.perception_radius, still)
        filters.advance(scans, vel, dt)
        states, live = filters.tracks()
        tracks = states[..., :2]
        true_rel = (pos[None] - pos[:, None])[others].reshape(n, n - 1, 2)
        _count(counts, t, tracks, live, true_rel, flocking.perception_radius)
        reached = np.linalg.norm(waypoints[target] - pos, axis=1) < flocking.acceptance_radius
        target = np.where(reached, (target + 1) % len(waypoints), target)
        command = reynolds(tracks, flocking, mask=live) + migration(
            waypoints[target] - pos, flocking
        )
        commands = limit_speed(command, flocking.max_speed)
        vel = vel + (commands - vel) * min(1.0, dt / cfg.response)
        pos = pos + vel * dt
        history = [*history[1:], pos.copy()]
        out["positions"][t], out["velocities"][t] = pos, vel
        if progress:
            progress(t + 1, steps)
    return Flight(out["positions"], out["velocities"], **counts)


def _count(counts, t, tracks, live, true_rel, radius) -> None:
    """The drones' tracks at step ``t`` (``tracks`` (n, J, 2) where ``live`` (n, J)), against
    the true neighbours ``true_rel`` (n, n - 1, 2): how many tracks, how many neighbours
    within the perception radius one of them is on (within TRACK_MATCH), how many tracks
    are on none."""
    visible = np.linalg.norm(true_rel, axis=2) < radius
    gaps = np.linalg.norm(tracks[:, :, None] - true_rel[:, None], axis=3)  # (n, J, n - 1)
    gaps = np.where(live[..., None], gaps, np.inf)
    counts["tracks"][t] = live.sum(1)
    counts["visible"][t] = visible.sum(1)
    counts["tracked"][t] = ((gaps.min(1, initial=np.inf) < TRACK_MATCH) & visible).sum(1)
    counts["false_tracks"][t] = (live & (gaps.min(2, initial=np.inf) >= TRACK_MATCH)).sum(1)


def pair_distances(positions: np.ndarray) -> np.ndarray:
    """(T, pairs) distances between every two agents at each step."""
    n = positions.shape[1]
    i, j = np.triu_indices(n, 1)
    return np.linalg.norm(positions[:, i] - positions[:, j], axis=2)


def summary(f: Flight, rate: float) -> dict:
    """The flight's figures: minimum and mean inter-agent distance (over every pair and step,
    as the paper's), the mean nearest-neighbour distance, time below 1 m and 0.5 m (s, summed
    over pairs), collisions (a pair coming within 0.5 m), track loss (share of neighbour-steps
    within the perception radius with no track on them), false tracks per agent-step, order
    (the mean of |mean unit velocity|: 1 all flying alike)."""
    d = pair_distances(f.positions)
    n = f.positions.shape[1]
    nearest = np.full(f.positions.shape[:2], np.inf)
    if n > 1:
        full = np.linalg.norm(f.positions[:, :, None] - f.positions[:, None], axis=3)
        full[:, np.arange(n), np.arange(n)] = np.inf
        nearest = full.min(2)
    below = d < COLLISION
    entered = below[1:] & ~below[:-1]
    speed = np.linalg.norm(f.velocities, axis=2, keepdims=True)
    unit = np.where(speed > 1e-6, f.velocities / np.maximum(speed, 1e-9), 0)
    visible = f.visible.sum()
    return {
        "min_distance": float(d.min()) if d.size else float("nan"),
        "mean_distance": float(d.mean()) if d.size else float("nan"),
        "mean_nearest": float(nearest.mean()) if n > 1 else float("nan"),
        "seconds_below_1m": float((d < NEAR).sum() / rate),
        "seconds_below_0.5m": float(below.sum() / rate),
        "collisions": int(entered.sum() + below[0].sum()),
        "track_loss": float(1 - f.tracked.sum() / visible) if visible else 0.0,
        "false_tracks_per_agent_step": float(f.false_tracks.mean()),
        "order": float(np.linalg.norm(unit.mean(1), axis=1).mean()),
    }
