"""Shared fixtures: small synthetic tripod flights made on the fly, and the shared real data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from vswarm_train.synth import FlightConfig, write_flight

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "real" / "halmstad-dev"
WEIGHTS = SHARED / "weights" / "yolov3-tiny.weights"
# Two of the Halmstad clips with their hand boxes, committed (CC0): a bare clone tests on them.
CLIPS = Path(__file__).resolve().parent / "data" / "halmstad"
REQUIRE_SHARED = "VSWARM_REQUIRE_SHARED"  # CI sets it: a missing ../shared then fails the test


@pytest.fixture(scope="session")
def synthetic_flight(tmp_path_factory) -> Path:
    """A 90-frame 720x540 flight with distractors: folder with video, camera.yaml, truth.json."""
    folder = tmp_path_factory.mktemp("flight") / "flight_000"
    write_flight(folder, FlightConfig(frames=90, distractors=True), seed=7)
    return folder


def video_of(folder: Path) -> Path:
    return next(folder.glob("flight.*"))


def require_shared(path: Path) -> Path:
    """``path`` inside ../shared, which a user's clone does not have: there the test is skipped
    (saying so); under ``VSWARM_REQUIRE_SHARED`` (CI, which lays ../shared beside the clone) a
    missing path fails it."""
    if path.exists():
        return path
    message = f"{path} is missing: this test needs the shared folder beside the clone"
    if os.environ.get(REQUIRE_SHARED):
        pytest.fail(message)
    pytest.skip(f"{message} (set {REQUIRE_SHARED}=1 to make this a failure)")
