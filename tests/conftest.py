"""Shared fixtures: small synthetic tripod flights made on the fly, and the shared real data."""

from __future__ import annotations

from pathlib import Path

import pytest

from vswarm_train.synth import FlightConfig, write_flight

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "real" / "halmstad-dev"
WEIGHTS = SHARED / "weights" / "yolov3-tiny.weights"


@pytest.fixture(scope="session")
def synthetic_flight(tmp_path_factory) -> Path:
    """A 90-frame 720x540 flight with distractors: folder with video, camera.yaml, truth.json."""
    folder = tmp_path_factory.mktemp("flight") / "flight_000"
    write_flight(folder, FlightConfig(frames=90, distractors=True), seed=7)
    return folder


def video_of(folder: Path) -> Path:
    return next(folder.glob("flight.*"))


def require_real() -> Path:
    """The shared real clips; these tests need ../shared, which CI lays beside the clone."""
    if not REAL.exists():
        pytest.fail(f"{REAL} is missing: the real-footage tests need the shared folder")
    return REAL
