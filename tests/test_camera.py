"""Equidistant projection against hand-worked values, inversion, Kalibr YAML round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vswarm_train.camera import Camera
from vswarm_train.formats import FormatError


def test_projection_hand_worked():
    """Point (1, 0, 1): a = 1, theta = pi/4; with k1 = 0.1 only, theta_d = pi/4 (1 + 0.1 pi^2/16).

    u = fu * theta_d + pu = 100 * 0.8339 + 50 = 133.39; v = pv = 40.
    """
    cam = Camera(100, 80, 100.0, 100.0, 50.0, 40.0, (0.1, 0.0, 0.0, 0.0))
    theta = math.pi / 4
    expected_u = 100 * theta * (1 + 0.1 * theta**2) + 50
    ((u, v),) = cam.project(np.array([[1.0, 0.0, 1.0]]))
    assert u == pytest.approx(expected_u) and v == pytest.approx(40.0)
    assert expected_u == pytest.approx(133.39, abs=0.01)


def test_centre_and_behind():
    cam = Camera()
    out = cam.project(np.array([[0, 0, 5.0], [0, 0, -1.0]]))
    assert out[0] == pytest.approx([cam.pu, cam.pv])
    assert np.isnan(out[1]).all()


def test_unproject_inverts_project():
    cam = Camera()
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-2, 2, 50), rng.uniform(1, 10, 50)])
    rays = cam.unproject(cam.project(pts))
    expected = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.abs(rays - expected).max() < 1e-6


def test_kalibr_round_trip(tmp_path):
    cam = Camera(640, 480, 250.0, 251.0, 320.5, 240.5, (0.01, -0.002, 0.0003, 0.0))
    cam.save(tmp_path / "camera.yaml")
    text = (tmp_path / "camera.yaml").read_text()
    assert "distortion_model: equidistant" in text and "cam0:" in text
    assert Camera.load(tmp_path / "camera.yaml") == cam


def test_wrong_model_is_refused(tmp_path):
    (tmp_path / "c.yaml").write_text(
        "cam0:\n  camera_model: pinhole\n  distortion_model: radtan\n"
        "  intrinsics: [1, 1, 1, 1]\n  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [2, 2]\n"
    )
    with pytest.raises(FormatError, match=r"c\.yaml: distortion_model 'radtan'"):
        Camera.load(tmp_path / "c.yaml")


def test_point_at_hand_worked():
    """10 m at azimuth 90 deg is (10, 0, 0); at elevation 30 deg straight ahead, y is up:
    (0, -10 sin 30, 10 cos 30) = (0, -5, 8.66)."""
    from vswarm_train.camera import point_at

    assert point_at(10, math.pi / 2, 0) == pytest.approx([10, 0, 0], abs=1e-9)
    assert point_at(10, 0, math.radians(30)) == pytest.approx([0, -5, 8.660254], abs=1e-6)
