"""The size map: its fit on hand-made pairs and its YAML."""

from __future__ import annotations

import pytest

from vswarm_train.boxes import BoxXYXY
from vswarm_train.label.size_map import SizeMap, fit_size_map


def test_size_map_fit_recovers_a_linear_map():
    """Reference sizes made exactly as w = 0.8 raw - 4, h = 0.9 raw + 2: the fit returns them."""
    raw = [BoxXYXY(0, 0, w, h) for w, h in [(20, 10), (40, 30), (60, 35), (100, 80)]]
    ref = [BoxXYXY.from_center_size(*b.center, 0.8 * b.width - 4, 0.9 * b.height + 2) for b in raw]
    m = fit_size_map(raw, ref)
    assert (m.w_scale, m.w_offset, m.h_scale, m.h_offset) == pytest.approx((0.8, -4, 0.9, 2))
    out = m.apply(BoxXYXY(10, 10, 60, 40))
    assert (
        out.center == (35, 25)
        and out.width == pytest.approx(36)
        and out.height == pytest.approx(29)
    )


def test_size_map_fit_keeps_slope_one_when_the_raw_sizes_cannot_tell_a_slope():
    """V_DRONE_034's first 10 labelled frames (rounded to px): raw widths 8 px but one of 9,
    hand-drawn widths 50 41 53 40 52 59 42 41 38 37. The least-squares line through them falls
    by 5.89 px per raw px (w = -5.89 raw + 93.0), set by the one 9 px frame alone: at the clip's
    usual 7 px that gives 52 px against hand boxes of about 36. Left out, that frame leaves no
    slope to fit (its leverage is 1/10 + 0.9^2 / 0.9 = 1), so the line's leave-one-out error is
    unbounded and the offset alone is fitted: w = raw + mean(hand - raw) = raw + 37.2.
    Heights 6 6 5 6 5 6 5 4 5 4 against 45 36 47 35 45 53 37 37 34 33: the line (3.32 raw +
    22.9) predicts each frame left out with a mean squared error of 53.1, the offset alone with
    46.9 (the residuals of hand - raw about their mean 35.0, times 10/9), so h = raw + 35.0."""
    widths = [8, 8, 8, 9, 8, 8, 8, 8, 8, 8]
    heights = [6, 6, 5, 6, 5, 6, 5, 4, 5, 4]
    hand_w = [50, 41, 53, 40, 52, 59, 42, 41, 38, 37]
    hand_h = [45, 36, 47, 35, 45, 53, 37, 37, 34, 33]
    raw = [BoxXYXY(0, 0, w, h) for w, h in zip(widths, heights, strict=True)]
    ref = [BoxXYXY(0, 0, w, h) for w, h in zip(hand_w, hand_h, strict=True)]
    m = fit_size_map(raw, ref)
    assert (m.w_scale, m.w_offset, m.h_scale, m.h_offset) == pytest.approx((1, 37.2, 1, 35.0))


def test_size_map_yaml_round_trip(tmp_path):
    m = SizeMap(1.1, 18.0, 0.7, 20.0)
    m.save(tmp_path / "map.yaml", pairs=10, iou_before=0.4, iou_after=0.7)
    assert SizeMap.load(tmp_path / "map.yaml") == m
