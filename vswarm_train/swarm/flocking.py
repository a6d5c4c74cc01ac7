"""The flight stack's flocking (lis-epfl/vswarm ``reynolds.py``, ``flocking_node.py``,
``FlockingNode.cfg``; reference §9), usable outside the simulator: Reynolds separation and
cohesion over the neighbours in the perception radius, a migration term towards the current
waypoint, the sum capped at the speed limit; and the paper's three routes.

    command = -k_sep mean(r / |r|^2) + k_coh mean(r) + k_align mean(v) + k_mig w / |w|

over the relative positions r of the neighbours closer than the perception radius, w the
current waypoint relative to the drone; then scaled down to ``max_speed`` where faster. With
k_sep 7 and k_coh 1 two drones settle where separation and cohesion cancel: 7 / d = d, so
d = sqrt(7) = 2.65 m apart (migration pulls both alike).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..settings import check_settings, setting


@dataclass(frozen=True)
class FlockingConfig:
    """The flocking node's settings (the flight stack's defaults)."""

    separation_gain: float = setting(7.0, "k_sep: push away, over the distance")
    cohesion_gain: float = setting(1.0, "k_coh: pull towards the neighbours' centre")
    alignment_gain: float = setting(0.0, "k_align: match the neighbours' velocity")
    migration_gain: float = setting(1.0, "k_mig: m/s towards the current waypoint")
    perception_radius: float = setting(10.0, "m: neighbours farther away are ignored")
    max_speed: float = setting(0.5, "m/s: the command's speed limit")
    acceptance_radius: float = setting(3.0, "m: a waypoint this near is reached")

    def __post_init__(self) -> None:
        check_settings(
            "flocking settings",
            self,
            non_negative=("separation_gain", "cohesion_gain", "alignment_gain", "migration_gain"),
            positive=("perception_radius", "max_speed", "acceptance_radius"),
        )


def reynolds(
    positions: np.ndarray,
    cfg: FlockingConfig,
    velocities: np.ndarray | None = None,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """The flocking command (..., 2) from the neighbours' relative positions (..., K, 2) (and
    their velocities), those where ``mask`` (..., K) when given; zero with no neighbour in the
    perception radius. Leading axes are drones: the flock's commands in one call."""
    positions = np.asarray(positions, float)
    if positions.ndim < 2:
        positions = positions.reshape(-1, 2)
    d = np.linalg.norm(positions, axis=-1)
    near = (d < cfg.perception_radius) & (d > 1e-9)
    if mask is not None:
        near &= mask
    count = near.sum(-1)[..., None]

    def mean(x: np.ndarray) -> np.ndarray:  # over the near neighbours
        return np.where(near[..., None], x, 0.0).sum(-2) / np.maximum(count, 1)

    safe = np.where(near, d, 1.0)[..., None]
    command = -cfg.separation_gain * mean(positions / safe**2) + cfg.cohesion_gain * mean(positions)
    if velocities is not None and cfg.alignment_gain:
        command += cfg.alignment_gain * mean(np.asarray(velocities, float))
    return np.where(count > 0, command, 0.0)


def migration(to_waypoint: np.ndarray, cfg: FlockingConfig) -> np.ndarray:
    """``migration_gain`` along the direction to the waypoint (..., 2) (zero on it)."""
    to_waypoint = np.asarray(to_waypoint, float)
    norm = np.linalg.norm(to_waypoint, axis=-1, keepdims=True)
    return np.where(norm < 1e-9, 0.0, cfg.migration_gain * to_waypoint / np.maximum(norm, 1e-9))


def limit_speed(command: np.ndarray, max_speed: float) -> np.ndarray:
    """``command`` (..., 2) scaled down to ``max_speed`` where faster."""
    speed = np.linalg.norm(command, axis=-1, keepdims=True)
    return command * np.where(speed > max_speed, max_speed / np.maximum(speed, 1e-300), 1.0)


def route(name: str) -> np.ndarray:
    """The paper's routes (reference §9), waypoints (N, 2) m: ``linear`` two 10 m apart,
    ``rectangle`` the corners of a 10 m square, ``circle`` twelve on a 10 m diameter."""
    if name == "linear":
        return np.array([[-5.0, 0.0], [5.0, 0.0]])
    if name == "rectangle":
        return np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
    if name == "circle":
        a = np.arange(12) * 2 * math.pi / 12
        return np.stack([5 * np.cos(a), 5 * np.sin(a)], 1)
    raise ValueError(f"route must be linear, rectangle or circle, got {name!r}")


# The paper's flight times for each route (reference §9), the default length of a run.
ROUTE_MINUTES = {"linear": 2.5, "rectangle": 3.3, "circle": 5.0}
