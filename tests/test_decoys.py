"""Decoys mined from a detector: background images only, the detections' boxes as YOLO rows,
nothing overwritten without being asked, and `vswarm dataset decoys` as its user runs it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from vswarm_train import cli_label
from vswarm_train.cli import app
from vswarm_train.darknet import build_model
from vswarm_train.data import load_split
from vswarm_train.decoys import MineSummary, background_images, mine_decoys
from vswarm_train.errors import OutputExistsError
from vswarm_train.formats import write_data_yaml
from vswarm_train.shipped import MODEL_CFG


def dataset(root: Path) -> Path:
    """images/c/: a.png and b.png background (empty label files), d.png with a drone, n.png
    with no label file (not known to be empty); 100 x 50 px, black."""
    images, labels = root / "images" / "c", root / "labels" / "c"
    images.mkdir(parents=True)
    labels.mkdir(parents=True)
    for name in ("a", "b", "d", "n"):
        cv2.imwrite(str(images / f"{name}.png"), np.zeros((50, 100), np.uint8))
    for name in ("a", "b"):
        (labels / f"{name}.txt").write_text("")
    (labels / "d.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    return images


def one_box(x: torch.Tensor) -> torch.Tensor:
    """Per image, two rows [cx, cy, w, h (input px), obj, cls]: one at score 0.9, one at 0.2."""
    rows = torch.tensor([[32.0, 16.0, 16.0, 8.0, 0.9, 1.0], [8.0, 8.0, 4.0, 4.0, 0.2, 1.0]])
    return rows.expand(len(x), 2, 6)


def test_only_background_images_are_mined(tmp_path):
    """A label file with a drone, or none at all, is not a background image."""
    images = dataset(tmp_path)
    assert [p.name for p in background_images([images])] == ["a.png", "b.png"]


def test_a_detection_becomes_a_decoy_row(tmp_path):
    """100 x 50 px frames at long side 64: input 64 x 32 (``fit_long_side``), 1.5625 frame px
    an input px both ways. The 0.9 row, centre (32, 16) and 16 x 8 in the input, is (37.5,
    18.75)-(62.5, 31.25) in the frame: cx 50 / 100 = 0.5, cy 25 / 50 = 0.5, w 25 / 100 =
    0.25, h 12.5 / 50 = 0.25. The 0.2 row is under the confidence 0.25 and is not written."""
    images = dataset(tmp_path)
    summary = mine_decoys(background_images([images]), one_box, long_side=64, conf=0.25)
    decoys = tmp_path / "decoys" / "c"
    assert sorted(p.name for p in decoys.iterdir()) == ["a.txt", "b.txt"]
    assert (decoys / "a.txt").read_text() == "0 0.500000 0.500000 0.250000 0.250000\n"
    assert (summary.images, summary.with_decoys, summary.boxes) == (2, 2, 2)
    assert summary.line() == (
        "decoys: 2 boxes that the detector takes for a drone in 2 of 2 background images"
    )


def test_existing_decoys_stay_unless_overwrite(tmp_path):
    """Refused, nothing is written; with overwrite each is replaced, and one whose image the
    detector now finds nothing in is removed."""
    images = dataset(tmp_path)
    kept = tmp_path / "decoys" / "c" / "b.txt"
    kept.parent.mkdir(parents=True)
    kept.write_text("0 0.1 0.1 0.1 0.1\n")
    with pytest.raises(OutputExistsError, match=r"b\.txt: 1 decoys files exist; --overwrite"):
        mine_decoys(background_images([images]), one_box, long_side=64)
    assert kept.read_text() == "0 0.1 0.1 0.1 0.1\n"
    assert not (tmp_path / "decoys" / "c" / "a.txt").exists()  # nothing written
    mine_decoys(background_images([images]), one_box, long_side=64, overwrite=True)
    assert kept.read_text() == "0 0.500000 0.500000 0.250000 0.250000\n"
    # mined again by a detector that finds nothing (the 0.2 row alone): the old decoys go
    mine_decoys(background_images([images]), lambda x: one_box(x)[:, 1:], 64, overwrite=True)
    assert list((tmp_path / "decoys" / "c").iterdir()) == []


def test_an_unreadable_image_is_skipped_and_counted(tmp_path):
    images = dataset(tmp_path)
    (images / "b.png").write_bytes(b"not a png")
    warnings = []
    summary = mine_decoys(background_images([images]), one_box, 64, warn=warnings.append)
    assert (summary.images, summary.skipped) == (1, 1)
    assert len(warnings) == 1 and "b.png" in warnings[0]
    assert summary.line().endswith("in 1 of 1 background images (1 unreadable, skipped)")


def firing_weights(path: Path) -> Path:
    """A model whose heads' objectness bias is +10: it takes every cell for a drone."""
    model = build_model(MODEL_CFG)
    with torch.no_grad():
        for index, yolo in zip(model.head_indices(), model.yolo_layers, strict=True):
            model.module_list[index].Conv2d.bias.view(yolo.na, yolo.no)[:, 4] = 10.0
    torch.save({"model": model.state_dict()}, path)
    return path


def test_the_command_mines_a_dataset_that_training_then_reads(tmp_path):
    """`vswarm dataset decoys` with a model that fires everywhere: both background images get
    decoys, the drone's image and the unlabelled one none; load_split reads them as the
    split's decoys. Run again, it refuses to overwrite, naming the file."""
    images = dataset(tmp_path)
    weights = firing_weights(tmp_path / "fires.pt")
    runner = CliRunner()
    result = runner.invoke(app, ["dataset", "decoys", str(images), "--weights", str(weights)])
    assert result.exit_code == 0, result.output
    assert "in 2 of 2 background images" in result.output
    assert sorted(p.name for p in (tmp_path / "decoys" / "c").iterdir()) == ["a.txt", "b.txt"]
    write_data_yaml(tmp_path / "d.yaml", tmp_path, ["images"], ["images"])
    split = load_split(tmp_path / "d.yaml", "train")
    assert [p.name for p, _ in split.decoys] == ["a.png", "b.png"]
    assert all(len(rows) > 0 for _, rows in split.decoys)
    again = runner.invoke(app, ["dataset", "decoys", str(images), "--weights", str(weights)])
    assert again.exit_code == 1
    assert "a.txt: 2 decoys files exist; --overwrite replaces them" in again.output


def test_the_command_hands_its_options_to_the_library(tmp_path, monkeypatch):
    seen = {}

    def fake(folders, weights, cfg, long_side, conf, overwrite, device, **kwargs):
        seen.update(folders=folders, weights=weights, long_side=long_side, conf=conf)
        seen.update(overwrite=overwrite, device=device)
        return MineSummary()

    monkeypatch.setattr(cli_label, "mine_folders", fake)
    args = ["dataset", "decoys", "x", "y", "--weights", "w.pt", "--conf", "0.4"]
    result = CliRunner().invoke(app, [*args, "--long-side", "640", "--overwrite"])
    assert result.exit_code == 0, result.output
    assert seen == {
        "folders": [Path("x"), Path("y")],
        "weights": Path("w.pt"),
        "long_side": 640,
        "conf": 0.4,
        "overwrite": True,
        "device": "cpu",
    }


def test_a_folder_without_background_images_is_an_error(tmp_path):
    images = dataset(tmp_path)
    for name in ("a", "b"):
        (tmp_path / "labels" / "c" / f"{name}.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    result = CliRunner().invoke(app, ["dataset", "decoys", str(images), "--weights", "w.pt"])
    assert result.exit_code == 1
    assert "no background image (an image whose label file is empty) to mine" in result.output
