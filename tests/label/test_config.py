"""The labeller's settings: range checks, YAML round trip, the frame rate recorded."""

from __future__ import annotations

import pytest

from vswarm_train.formats import FormatError
from vswarm_train.label.config import LabelConfig, labelled_fps
from vswarm_train.label.size_map import SizeMap


def test_history_seconds_follows_fps():
    assert LabelConfig(history_seconds=1.0).resolved_history(30) == 30
    assert LabelConfig(history_seconds=1.0).resolved_history(10) == 10
    assert LabelConfig(history=10).resolved_history(30) == 10


def test_label_settings_yaml_round_trip(tmp_path):
    """Every setting comes back; the size map applied is recorded beside them, readable by
    --size-map."""
    cfg = LabelConfig(history=25, shadow_threshold=0.5, history_seconds=1.5)
    cfg.save(tmp_path / "s.yaml", SizeMap(1.1, 18.0, 0.7, 20.0))
    assert LabelConfig.load(tmp_path / "s.yaml") == cfg
    assert SizeMap.load(tmp_path / "s.yaml") == SizeMap(1.1, 18.0, 0.7, 20.0)
    (tmp_path / "bad.yaml").write_text("label_settings: {every: 0}\n")
    with pytest.raises(FormatError, match=r"bad\.yaml: labeller settings: every must be at least"):
        LabelConfig.load(tmp_path / "bad.yaml")


def test_label_settings_yaml_records_the_frame_rate_labelled_at(tmp_path):
    """The labeller's windows are in seconds, so the frame rate a flight was labelled at is part
    of what labelled it: an image folder has none of its own (`--fps`)."""
    LabelConfig().save(tmp_path / "s.yaml", fps=10.0)
    assert labelled_fps(tmp_path / "s.yaml") == 10.0
    LabelConfig().save(tmp_path / "none.yaml")
    assert labelled_fps(tmp_path / "none.yaml") is None
    (tmp_path / "bad.yaml").write_text("label_settings: {}\nfps: fast\n")
    with pytest.raises(FormatError, match=r"bad\.yaml: fps must be a positive number"):
        labelled_fps(tmp_path / "bad.yaml")


def test_clutter_pixel_block_below_grow_limit_is_refused():
    """Growing over pixels busier than those that stop the box would let a box grow over the
    pixels it must stop at."""
    with pytest.raises(
        ValueError, match="clutter_pixel_block must be at least clutter_pixel_share"
    ):
        LabelConfig(clutter_pixel_share=0.3)
    assert LabelConfig(clutter_pixel_share=0.3, clutter_pixel_block=0.3).clutter_pixel_block == 0.3
