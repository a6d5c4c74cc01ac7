"""Synthetic flights: truth boxes hold the drone's pixels, size follows range, files written."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import video_of
from vswarm_train.camera import Camera
from vswarm_train.formats import read_data_yaml, read_json, read_yolo
from vswarm_train.label.sources import open_source
from vswarm_train.synth import (
    FlightConfig,
    _rotation,
    composite_drone,
    make_scene,
    render_drone_masks,
    write_dataset,
)


def _drone_box(range_m: float):
    cam = Camera()
    img = np.full((cam.height, cam.width), 200.0, np.float32)
    masks = render_drone_masks(cam, np.array([0.0, 0.0, range_m]), _rotation(0.3, 0, 0), 0.5)
    return composite_drone(img, [masks]), img


def test_box_holds_the_drone_and_shrinks_with_range():
    near, img = _drone_box(2.0)
    far, _ = _drone_box(8.0)
    # Pinhole: size ~ f * s / Z; 4x the range gives about a quarter of the width.
    assert near.width / far.width == pytest.approx(4.0, rel=0.25)
    changed = np.abs(img - 200) > 1
    ys, xs = np.nonzero(changed)
    # every changed pixel lies inside the truth box, within antialiasing (1 px)
    assert xs.min() >= near.x1 - 1 and xs.max() < near.x2 + 1
    assert ys.min() >= near.y1 - 1 and ys.max() < near.y2 + 1


def test_flight_files(synthetic_flight):
    truth = read_json(synthetic_flight / "truth.json")
    assert len(truth["frames"]) == 90
    assert Camera.load(synthetic_flight / "camera.yaml").fu == pytest.approx(260.0)
    frame = truth["frames"][10]
    assert {"box_xyxy", "in_view", "position_m", "range_m", "bearing_deg"} <= set(frame)
    assert 1.0 <= frame["range_m"] <= 12.5
    source = open_source(video_of(synthetic_flight))
    frames = list(source.frames())
    assert len(frames) == 90 and frames[0].image.shape == (540, 720)


def test_dataset_mode(tmp_path):
    data = write_dataset(tmp_path / "ds", images=12, seed=3, cfg=FlightConfig())
    doc = read_data_yaml(data)
    assert doc["train"] == ["images/train"] and doc["val"] == ["images/val"]
    labels = sorted((tmp_path / "ds" / "labels").rglob("*.txt"))
    assert len(labels) == 12 and len(list((tmp_path / "ds" / "images").rglob("*.png"))) == 12
    counts = [len(read_yolo(p)) for p in labels]
    assert max(counts) <= 3 and sum(counts) > 0


def test_swaying_tree_box_holds_every_pixel_the_tree_moves_over():
    """Over 4 s of sway, every pixel where the frame differs from the static background (the
    walker left out) lies inside ``sway_tree_box``, and the box is the tree's, not the frame's."""
    scene = make_scene(np.random.default_rng(7), 720, 540, distractors=True)
    scene.walker = None
    box = scene.sway_tree_box()
    assert box is not None and box.area < 0.2 * 720 * 540
    moved = np.zeros((540, 720), bool)
    for t in np.arange(0, 4, 0.1):
        moved |= scene.render(float(t)) != scene.background
    ys, xs = np.nonzero(moved)
    assert box.x1 <= xs.min() and xs.max() < box.x2 and box.y1 <= ys.min() and ys.max() < box.y2
    assert make_scene(np.random.default_rng(7), 720, 540, distractors=False).sway_tree_box() is None
