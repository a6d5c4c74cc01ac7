"""Pinhole camera with equidistant (fisheye) distortion, read from and written as Kalibr YAML.

Kalibr's ``camchain``/``camera.yaml`` layout::

    cam0:
      camera_model: pinhole
      intrinsics: [fu, fv, pu, pv]          # px
      distortion_model: equidistant
      distortion_coeffs: [k1, k2, k3, k4]
      resolution: [width, height]           # px

Projection of a camera-frame point (X, Y, Z), Z forward: a = X/Z, b = Y/Z, r = |(a, b)|,
theta = atan(r), theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8),
(x, y) = theta_d / r (a, b), u = fu x + pu, v = fv y + pv (OpenCV's ``cv2.fisheye`` model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .formats import FormatError, read_yaml, write_yaml


def point_at(range_m: float, azimuth: float, elevation: float) -> np.ndarray:
    """Camera-frame point (X right, Y down, Z forward) at ``range_m`` metres, ``azimuth`` right of
    the optical axis and ``elevation`` above it (radians)."""
    return range_m * np.array(
        [
            math.cos(elevation) * math.sin(azimuth),
            -math.sin(elevation),
            math.cos(elevation) * math.cos(azimuth),
        ]
    )


@dataclass(frozen=True)
class Camera:
    """Intrinsics in pixels, equidistant distortion coefficients, resolution in pixels."""

    width: int = 720
    height: int = 540
    fu: float = 260.0  # px; the paper's 720x540 Firefly with a wide lens
    fv: float = 260.0
    pu: float = 360.0
    pv: float = 270.0
    distortion: tuple[float, float, float, float] = field(default=(-0.02, 0.004, 0.0, 0.0))

    @classmethod
    def default_for(cls, width: int, height: int, focal: float | None = None) -> Camera:
        """The default camera scaled to another resolution (focal 260 px at 720 px wide)."""
        f = focal if focal is not None else 260.0 * width / 720
        return cls(width, height, f, f, width / 2, height / 2)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project (N, 3) camera-frame points (metres, Z forward) to (N, 2) pixels.

        Points at or behind the camera (Z <= 1 cm) come back as NaN.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        z = pts[:, 2]
        out = np.full((len(pts), 2), np.nan)
        ok = z > 0.01
        a = pts[ok, 0] / z[ok]
        b = pts[ok, 1] / z[ok]
        r = np.hypot(a, b)
        theta = np.arctan(r)
        k1, k2, k3, k4 = self.distortion
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 1.0)
        out[ok, 0] = self.fu * a * scale + self.pu
        out[ok, 1] = self.fv * b * scale + self.pv
        return out

    def unproject(self, pixels: np.ndarray) -> np.ndarray:
        """Unit bearing vectors (N, 3) for (N, 2) pixels (Newton inversion of theta_d(theta)).

        The ray is built from theta's sine and cosine, not as (x, y, 1) scaled by tan(theta),
        so pixels more than 90 degrees off the axis (the corners of a fisheye image) get their
        true direction.
        """
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        x = (px[:, 0] - self.pu) / self.fu
        y = (px[:, 1] - self.pv) / self.fv
        theta_d = np.hypot(x, y)
        theta = theta_d.copy()
        k1, k2, k3, k4 = self.distortion
        for _ in range(20):
            t2 = theta * theta
            f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            theta = theta - f / df
        # sin(theta) / theta_d -> 1 at the principal point, where theta = theta_d = 0
        scale = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-12), 1.0)
        return np.stack([x * scale, y * scale, np.cos(theta)], axis=1)

    def to_kalibr(self) -> dict:
        return {
            "cam0": {
                "camera_model": "pinhole",
                "intrinsics": [self.fu, self.fv, self.pu, self.pv],
                "distortion_model": "equidistant",
                "distortion_coeffs": list(self.distortion),
                "resolution": [self.width, self.height],
            }
        }

    def save(self, path: Path) -> None:
        write_yaml(path, self.to_kalibr())

    @classmethod
    def load(cls, path: Path) -> Camera:
        doc = read_yaml(path)
        try:
            cam = doc.get("cam0", doc)
            if cam.get("camera_model", "pinhole") != "pinhole":
                raise FormatError(f"{path}: camera_model {cam['camera_model']!r} is not pinhole")
            if cam.get("distortion_model", "equidistant") != "equidistant":
                raise FormatError(
                    f"{path}: distortion_model {cam['distortion_model']!r} is not equidistant"
                )
            fu, fv, pu, pv = (float(v) for v in cam["intrinsics"])
            k = tuple(float(v) for v in cam.get("distortion_coeffs", [0, 0, 0, 0]))
            w, h = (int(v) for v in cam["resolution"])
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(f"{path}: not a Kalibr camera YAML ({e!r})") from e
        if len(k) != 4:
            raise FormatError(f"{path}: equidistant needs 4 distortion_coeffs, got {len(k)}")
        return cls(w, h, fu, fv, pu, pv, k)  # type: ignore[arg-type]
