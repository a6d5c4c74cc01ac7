"""The model's input sizes: the one meaning of `--img N`, hand-worked."""

from __future__ import annotations

import pytest

from vswarm_train.errors import SettingsError
from vswarm_train.evaluate import EvalConfig
from vswarm_train.sizes import fit_long_side, with_input_of


def test_a_long_side_keeps_the_aspect_rounded_to_the_stride():
    """720x540 frames (4:3): 512 -> 384 exactly; 416 -> 312, rounded to 320; 320 -> 240, which
    is 7.5 strides, rounded to 8 (256; Python rounds halves to even). A portrait 540x720 frame
    swaps them; a very wide one keeps at least one stride."""
    assert fit_long_side(512, 720, 540) == (512, 384)
    assert fit_long_side(416, 720, 540) == (416, 320)
    assert fit_long_side(320, 720, 540) == (320, 256)
    assert fit_long_side(416, 540, 720) == (320, 416)
    assert fit_long_side(256, 1000, 10) == (256, 32)


def test_a_config_takes_its_input_from_the_frame_only_for_a_long_side():
    """width/height as given stay; a long side becomes width and height (and is then spent);
    a long side off the stride is a settings error naming it."""
    given = EvalConfig(width=320, height=240)
    assert with_input_of(given, 720, 540) is given
    sized = with_input_of(EvalConfig(long_side=416), 720, 540)
    assert (sized.width, sized.height, sized.long_side) == (416, 320, None)
    with pytest.raises(SettingsError, match="long_side must be a positive multiple of 32"):
        EvalConfig(long_side=400)
