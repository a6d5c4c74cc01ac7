"""Range and bearing of a detected drone from its box (paper §II-B-1), as the drone computes them.

On the drone, every detection becomes a 3D position in the camera frame that the tracker and the
flocking controller act on. The box is in the original frame's pixels (``BoxXYXY``: x1, y1, x2,
y2); the camera is the Kalibr pinhole + equidistant model of ``camera.Camera``; the drone's size
``l`` (metres) is the side of the cube that holds it (the flight stack's ``object_width``).

Range models (``RANGE_MODELS``), all along the unit bearing ``b`` of the box centre:

- ``flightstack``: lis-epfl/vswarm ``relative_localization.py`` exactly. Two image points are
  back-projected to unit bearings: the box centre ``(cx, cy)`` and its right-edge midpoint
  ``(cx + w/2, cy)``, which lies on the drone's outline at its half-width; ``alpha`` is the angle
  between them and ``d = (l / 2) / tan(alpha)``. That is the distance at which a half-width of
  ``l / 2`` subtends ``alpha``: the plane of the drone's nearest face, so on the optical axis
  it reads short by ``l / 2``.
- ``paper``: the paper's formula, ``d = (l / 2) / tan(alpha) + l / 2``, to the drone's centre
  (the flight stack has the ``+ l / 2`` commented out).
- ``cube``: ours. The drone is a level cube of side ``l`` square to the camera axes; the range
  is the one at which that cube, centred on a ray, projects (through the lens model) to a box of
  the detected width, and the ray is the one whose cube box has the detected centre. Off the
  optical axis a box also spans the cube's side face, which the two models above read as a
  nearer drone; this one knows the bearing, so it does not. Only the width is matched, as in the
  flight stack: a quadcopter's rotors span its width and depth, its height is smaller.

Camera frame: X right, Y down, Z forward (OpenCV). ``azimuth = atan2(X, Z)`` (right of the axis
positive), ``elevation = atan2(-Y, hypot(X, Z))`` (above positive), as in ``vswarm synth``'s truth.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .boxes import xyxy_to_cxcywh
from .camera import Camera
from .errors import SettingsError

RANGE_MODELS = ("flightstack", "paper", "cube")


CUBE_ITERATIONS = 30  # fixed-point steps; the widths agree to < 1e-9 px well before this


@dataclass(frozen=True)
class Localization:
    """Per box: unit bearing (N, 3), range (N,) in metres along it, position (N, 3) in metres,
    azimuth and elevation (N,) in degrees; NaN where the box has no width."""

    bearing: np.ndarray
    range_m: np.ndarray
    position_m: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray


def bearing_angles_deg(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(azimuth, elevation) in degrees of (N, 3) camera-frame vectors (see the module)."""
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    return np.degrees(np.arctan2(x, z)), np.degrees(np.arctan2(-y, np.hypot(x, z)))


_CUBE_CORNERS = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))  # (8, 3), unit cube


def cube_boxes(camera: Camera, centres_m: np.ndarray, side_m: float) -> np.ndarray:
    """Pixel xyxy boxes (N, 4) of the 8 projected corners of cubes of side ``side_m`` (metres),
    square to the camera axes, centred at (N, 3) camera-frame points."""
    corners = centres_m[:, None, :] + side_m * _CUBE_CORNERS[None]
    uv = camera.project(corners.reshape(-1, 3)).reshape(len(centres_m), 8, 2)
    return np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)


def _centres(boxes: np.ndarray) -> np.ndarray:
    """(N, 2) pixel centres of (N, 4) xyxy boxes."""
    return xyxy_to_cxcywh(boxes)[:, :2]


def _half_width_angle(camera: Camera, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit bearing of each box centre and the angle (rad) to its right-edge midpoint."""
    centre_px = _centres(boxes)
    right_px = centre_px + np.stack([(boxes[:, 2] - boxes[:, 0]) / 2, np.zeros(len(boxes))], 1)
    centre = camera.unproject(centre_px)
    edge = camera.unproject(right_px)
    alpha = np.arccos(np.clip(np.sum(centre * edge, axis=1), -1.0, 1.0))
    return centre, alpha


def _cube_fit(
    camera: Camera, boxes: np.ndarray, side_m: float, start_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bearing and range at which a cube's projected box has the detected width and centre.

    A fixed point: a box's width falls about as 1 / range, so the range is scaled by the ratio
    of the cube box's width to the detected one; the image point the ray goes through is moved
    by the offset between the two boxes' centres.
    """
    centre_px = _centres(boxes)
    width = boxes[:, 2] - boxes[:, 0]
    aim = centre_px.copy()
    bearing = camera.unproject(aim)
    range_m = start_m.copy()
    for _ in range(CUBE_ITERATIONS):
        predicted = cube_boxes(camera, range_m[:, None] * bearing, side_m)
        range_m = range_m * (predicted[:, 2] - predicted[:, 0]) / width
        aim = aim + centre_px - _centres(predicted)
        bearing = camera.unproject(aim)
    return bearing, range_m


def localize_boxes(
    boxes_xyxy: np.ndarray, camera: Camera, drone_size_m: float, model: str = "flightstack"
) -> Localization:
    """Range, bearing and position of each (N, 4) pixel xyxy box by the named range model."""
    if model not in RANGE_MODELS:
        raise SettingsError(f"range model must be one of {RANGE_MODELS}, got {model!r}")
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    bearing, alpha = _half_width_angle(camera, boxes)
    with np.errstate(divide="ignore", invalid="ignore"):
        range_m = (drone_size_m / 2) / np.tan(alpha)
    range_m = np.where((boxes[:, 2] > boxes[:, 0]) & np.isfinite(range_m), range_m, np.nan)
    if model == "paper":
        range_m = range_m + drone_size_m / 2
    elif model == "cube":
        ok = np.isfinite(range_m)
        start = range_m[ok] + drone_size_m / 2
        bearing[ok], range_m[ok] = _cube_fit(camera, boxes[ok], drone_size_m, start)
    position = range_m[:, None] * bearing
    azimuth, elevation = bearing_angles_deg(bearing)
    return Localization(bearing, range_m, position, azimuth, elevation)


def localization_fields(loc: Localization) -> dict[str, list]:
    """Per-box lists for a JSON record: range_m, azimuth_deg, elevation_deg, position_m."""

    def rounded(values: np.ndarray, digits: int) -> list:
        return [None if not math.isfinite(v) else round(float(v), digits) for v in values]

    return {
        "range_m": rounded(loc.range_m, 4),
        "azimuth_deg": rounded(loc.azimuth_deg, 3),
        "elevation_deg": rounded(loc.elevation_deg, 3),
        "position_m": [rounded(p, 4) for p in loc.position_m],
    }
