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


def yolo_folder(root: Path, lines: dict[str, str]) -> Path:
    """data.yaml of black 64 x 48 frames ``images/f/<name>.png``, one per entry of ``lines``
    (name: the text of its label file; "" a background image), train and val alike."""
    for name, text in lines.items():
        (root / "images" / "f").mkdir(parents=True, exist_ok=True)
        (root / "labels" / "f").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "images" / "f" / f"{name}.png"), np.zeros((48, 64), np.uint8))
        (root / "labels" / "f" / f"{name}.txt").write_text(text)
    write_data_yaml(root / "data.yaml", root, ["images/f"], ["images/f"])
    return root / "data.yaml"


@pytest.fixture
def three_drones_and_a_background(tmp_path) -> Path:
    """``yolo_folder`` of frames 0-2 with a box each and 3, a background image."""
    box = "0 0.5 0.5 0.2 0.2\n"
    return yolo_folder(tmp_path, {"0": box, "1": box, "2": box, "3": ""})
