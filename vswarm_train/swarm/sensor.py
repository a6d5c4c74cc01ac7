"""The detector as the simulation's sensor: what a drone's four cameras report of its neighbours,
from measured figures (``sensor.yaml``) or a preset.

Per neighbour in view of a camera (four, 90 degrees apart, 166 degrees each: every bearing is
seen, the overlaps twice) and not hidden behind a nearer drone: detected with probability
``detection_prob`` at its distance (interpolated in the table by distance); range measured as
the true range times (1 + bias) plus normal noise of ``range_spread`` times the range (both by
distance), bearing with normal noise of ``bearing_std_deg``; in the outer ``EDGE_SHARE`` of a
camera's half-view the probability is ``edge_ratio`` times that (a drone cut by the image's
edge, or where a wide lens squeezes it); each camera also reports Poisson
``false_positives`` per frame at a uniform bearing in its view and a uniform range up to the
perception radius, fresh each frame; ``still_false_positives`` per camera are still things
taken for a drone (a street lamp's head, a camera on a pole: what the real detectors fire on
frame after frame, README section 6): drawn once per flight the same way, then reported at
that range and bearing every frame (far away, they keep their bearing as the drone moves, and
their box, so their range). ``latency`` s: the measurement is of where the neighbour was that
long ago.

Every bearing is within 45 degrees of some camera's axis, inside its centre, so ``edge_ratio``
thins only the second detection a neighbour in two cameras' overlap gets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..formats import FormatError, read_yaml, write_yaml
from ..settings import check_settings, setting

CAMERAS = 4
FOV_DEG = 166.0  # each camera's horizontal field of view (reference §9)
HALF_VIEW = math.radians(FOV_DEG) / 2  # rad, a bearing this far off a camera's axis is in view
DRONE_WIDTH = 0.5  # m, what hides a drone behind it
# The edge of a view: the outer fifth of each half of the image (of its width, in localize; of
# the half-angle, here: the same for a pinhole camera only near the axis, a first guess)
EDGE_SHARE = 0.2


@dataclass(frozen=True)
class SensorModel:
    """The detector's errors, each a table over ``distances`` where it varies with distance."""

    distances: tuple[float, ...] = setting((1.0, 10.0), "m, where the tables below are given")
    detection_prob: tuple[float, ...] = setting((1.0, 1.0), "probability of detection there")
    range_bias: tuple[float, ...] = setting((0.0, 0.0), "range error's mean, share of range")
    range_spread: tuple[float, ...] = setting((0.0, 0.0), "range error's sd, share of range")
    bearing_std_deg: float = setting(0.0, "degrees, bearing error's sd")
    false_positives: float = setting(0.0, "false detections per camera frame, anew each frame")
    still_false_positives: float = setting(
        0.0, "still things per camera taken for a drone, at a fixed range and bearing all flight"
    )
    latency: float = setting(0.0, "s, from the frame to the tracker")
    edge_ratio: float = setting(
        1.0, "detection probability at a view's edge (outer EDGE_SHARE) over that elsewhere"
    )

    def __post_init__(self) -> None:
        n = len(self.distances)
        tables = (self.detection_prob, self.range_bias, self.range_spread)
        check_settings(
            "sensor settings",
            self,
            non_negative=(
                "bearing_std_deg",
                "false_positives",
                "still_false_positives",
                "latency",
                "edge_ratio",
            ),
            problems=(
                ["distances must be as many as detection_prob, range_bias and range_spread"]
                if any(len(t) != n for t in tables) or n == 0
                else []
            ),
        )

    def at(self, table: tuple[float, ...], d: np.ndarray) -> np.ndarray:
        return np.interp(d, self.distances, table)

    def save(self, path: Path) -> None:
        values = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        write_yaml(path, {"sensor": values})

    @classmethod
    def load(cls, path: Path) -> SensorModel:
        doc = read_yaml(path)
        try:
            values = doc["sensor"].items()
            return cls(
                **{k: tuple(map(float, v)) if isinstance(v, list) else float(v) for k, v in values}
            )
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(f"{path}: not a sensor file ({e!r})") from e


# ``ideal``: every neighbour seen where it is; ``flightstack``: what the flight stack's tracker
# assumes (every drone seen, R constant: 0.2 m, 3 degrees); ``paper``: the paper's simulation
# (p_d 0.9, clutter of 1 per 10 x 10 m^2: about one false detection a frame over the four
# cameras, R as the tracker's), at the TX2's 10 Hz.
SENSORS = {
    "ideal": SensorModel(),
    "flightstack": SensorModel(range_spread=(0.02, 0.02), bearing_std_deg=3.0),
    "paper": SensorModel(
        detection_prob=(0.9, 0.9),
        range_spread=(0.02, 0.02),
        bearing_std_deg=3.0,
        false_positives=0.25,
    ),
}


def sensor_from_bins(
    bins: list[dict],
    false_positives: int,
    frames: int,
    bearing_std_deg: float,
    latency: float = 0.1,
    min_matched: int = 3,
    edge_ratio: float = 1.0,
) -> SensorModel:
    """The sensor ``vswarm localize`` measured: per distance bin (its ``bins_by_range`` rows)
    the detection rate, the range error's mean and spread (sqrt(RMS^2 - mean^2)) as shares of
    the bin's centre (bins with fewer than ``min_matched`` matches take the nearest bin's);
    false positives per frame; the bearing sigma of its noise fit. ``latency``: one frame at
    the TX2's 10 Hz, which localize cannot see."""
    centres = [float(np.mean(b["range_m"])) for b in bins]
    rate = [float(b["detection_rate"]) for b in bins]
    good = [k for k, b in enumerate(bins) if b["matched"] >= min_matched]
    if not good:
        raise FormatError(f"no distance bin has {min_matched} matched detections")
    bias, spread = [], []
    for k in range(len(centres)):
        g = bins[min(good, key=lambda j, k=k: abs(j - k))]
        b, rms = float(g["range_bias_m"]), float(g["range_rms_m"])
        centre = float(np.mean(g["range_m"]))
        bias.append(b / centre)
        spread.append(math.sqrt(max(rms**2 - b**2, 0.0)) / centre)
    return SensorModel(
        tuple(centres),
        tuple(rate),
        tuple(bias),
        tuple(spread),
        bearing_std_deg=float(bearing_std_deg),
        false_positives=false_positives / max(frames, 1),
        latency=latency,
        edge_ratio=edge_ratio,
    )


def edge_detection(
    centres_x: Sequence[float], detected: Sequence[bool], width: int, min_frames: int = 10
) -> dict[str, float | int]:
    """Of frames whose drone's box centre is at ``centres_x`` (px) in an image ``width`` wide,
    ``detected`` or not: the detection rate of those in the outer ``EDGE_SHARE`` of either
    half of the width (``edge``) and of the others (``centre``), and their ratio (1.0, no
    evidence of a difference, where either has fewer than ``min_frames`` frames or the
    centre's rate is 0)."""
    half = width / 2
    at_edge = np.abs(np.asarray(centres_x, float) - half) > (1 - EDGE_SHARE) * half
    hit = np.asarray(detected, bool)
    frames = {"edge": int(at_edge.sum()), "centre": int((~at_edge).sum())}
    found = {"edge": int(hit[at_edge].sum()), "centre": int(hit[~at_edge].sum())}
    rate = {k: found[k] / frames[k] if frames[k] else 0.0 for k in frames}
    enough = min(frames.values()) >= min_frames and rate["centre"] > 0
    return {
        "edge_frames": frames["edge"],
        "centre_frames": frames["centre"],
        "edge_rate": rate["edge"],
        "centre_rate": rate["centre"],
        "ratio": rate["edge"] / rate["centre"] if enough else 1.0,
    }


def sensor_from(name_or_path: str) -> SensorModel:
    if name_or_path in SENSORS:
        return SENSORS[name_or_path]
    path = Path(name_or_path)
    if not path.exists():
        raise FormatError(f"{path}: no such sensor file (or a preset: {', '.join(SENSORS)})")
    return SensorModel.load(path)


def off_axis(bearing: np.ndarray) -> np.ndarray:
    """(..., CAMERAS) the angle of ``bearing`` from each camera's axis (0, 90, 180, 270
    degrees), in [0, pi]."""
    facing = np.arange(CAMERAS) * 2 * math.pi / CAMERAS
    return np.abs(wrap(bearing[..., None] - facing))


def in_view(bearing: np.ndarray) -> np.ndarray:
    """(..., CAMERAS) whether each camera sees ``bearing``."""
    return off_axis(bearing) <= HALF_VIEW


def measure(
    rel: np.ndarray, sensor: SensorModel, rng: np.random.Generator, max_range: float
) -> np.ndarray:
    """What one drone's cameras report of neighbours at ``rel`` (K, 2) relative positions:
    (M, 2) [range, bearing] measurements, the false ones among them."""
    return draw(*sight(np.asarray(rel, float).reshape(1, -1, 2)), sensor, rng, max_range)[0]


def measure_flock(
    positions: np.ndarray,
    sensor: SensorModel,
    rng: np.random.Generator,
    max_range: float,
    still: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """``measure`` of every drone of the flock at ``positions`` (n, 2), each of the others
    (in index order), then its ``still`` false detections (``still_detections``): a list of
    n (M_i, 2) arrays."""
    n = len(positions)
    others = ~np.eye(n, dtype=bool)
    rel = (positions[None, :, :] - positions[:, None, :])[others].reshape(n, n - 1, 2)
    scans = draw(*sight(rel), sensor, rng, max_range)
    return scans if still is None else [np.concatenate(z) for z in zip(scans, still, strict=True)]


def still_detections(
    sensor: SensorModel, n: int, rng: np.random.Generator, max_range: float
) -> list[np.ndarray] | None:
    """Each of n drones' still false detections for a flight, (K_i, 2) [range, bearing]:
    Poisson ``still_false_positives`` per camera, placed as ``draw`` places its false ones;
    None without any (and then nothing is drawn from ``rng``)."""
    if not sensor.still_false_positives:
        return None
    counts = rng.poisson(sensor.still_false_positives * CAMERAS, n)
    out = [_false(int(k), rng, max_range) for k in counts]
    for z in out:
        z[:, 1] = wrap(z[:, 1])
    return out


def _false(k: int, rng: np.random.Generator, max_range: float) -> np.ndarray:
    """``k`` false detections (k, 2) [range, bearing]: a uniform camera, a uniform bearing in
    its view (not wrapped), a uniform range in [0.5 m, ``max_range``]."""
    cam = rng.integers(0, CAMERAS, k)
    bearing = cam * 2 * math.pi / CAMERAS + rng.uniform(-HALF_VIEW, HALF_VIEW, k)
    return np.stack([rng.uniform(0.5, max_range, k), bearing], 1)


def wrap(angle: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def sight(rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Of each of n drones' neighbours at ``rel`` (n, K, 2): distance and bearing (n, K),
    which cameras see it (n, K, CAMERAS): in a camera's field of view and not hidden behind a
    nearer neighbour (their angular half-widths overlap), and in which it is at the edge."""
    d = np.hypot(rel[..., 0], rel[..., 1])
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    half = np.arctan2(DRONE_WIDTH / 2, np.maximum(d, 1e-9))  # angular half-width
    gap = np.abs(wrap(bearing[..., :, None] - bearing[..., None, :]))
    nearer = d[..., None, :] < d[..., :, None]
    hidden = ((gap < half[..., None, :] + half[..., :, None]) & nearer).any(-1)
    off = off_axis(bearing)
    cams = (off <= HALF_VIEW) & ~hidden[..., None]
    return d, bearing, cams, off > (1 - EDGE_SHARE) * HALF_VIEW


def draw(
    d: np.ndarray,
    bearing: np.ndarray,
    cams: np.ndarray,
    edge: np.ndarray,
    sensor: SensorModel,
    rng: np.random.Generator,
    max_range: float,
) -> list[np.ndarray]:
    """The n drones' measurements of the neighbours ``sight`` gave (n, K): each camera that
    sees one detects it with the sensor's probability at its distance (times ``edge_ratio``
    at the view's edge; range biased and spread, bearing spread), then each drone's false
    detections, uniform over each camera's view. A list of n (M_i, 2) [range, bearing]."""
    n = len(d)
    p = sensor.at(sensor.detection_prob, d)[..., None] * np.where(edge, sensor.edge_ratio, 1.0)
    seen = cams & (rng.random(cams.shape) < p)
    who, k, _ = np.nonzero(seen)  # drone, neighbour, camera; in drone order
    dk = d[who, k]
    r = dk * (1 + sensor.at(sensor.range_bias, dk))
    r = r + rng.normal(0, 1, len(dk)) * sensor.at(sensor.range_spread, dk) * dk
    b = bearing[who, k] + rng.normal(0, math.radians(sensor.bearing_std_deg), len(dk))
    n_false = rng.poisson(sensor.false_positives * CAMERAS, n)
    z = np.concatenate(
        [np.stack([np.maximum(r, 0.05), b], 1), _false(int(n_false.sum()), rng, max_range)]
    )
    z[:, 1] = wrap(z[:, 1])
    owner = np.concatenate([who, np.repeat(np.arange(n), n_false)])
    z = z[np.argsort(owner, kind="stable")]  # each drone's true detections, then its false
    return np.split(z, np.cumsum(np.bincount(owner, minlength=n))[:-1])
