"""Shared fixtures: small synthetic tripod flights made on the fly, and the shared real data."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from vswarm_train.formats import write_data_yaml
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


@pytest.fixture
def three_drones_and_a_background(tmp_path) -> Path:
    """data.yaml of four black 64 x 48 frames in ``images/f`` (train and val alike): 0-2 with a
    box each, 3 a background image (an empty label file)."""
    for sub in ("images", "labels"):
        (tmp_path / sub / "f").mkdir(parents=True)
    for k, text in enumerate(["0 0.5 0.5 0.2 0.2\n"] * 3 + [""]):
        cv2.imwrite(str(tmp_path / "images" / "f" / f"{k}.png"), np.zeros((48, 64), np.uint8))
        (tmp_path / "labels" / "f" / f"{k}.txt").write_text(text)
    write_data_yaml(tmp_path / "data.yaml", tmp_path, ["images/f"], ["images/f"])
    return tmp_path / "data.yaml"
