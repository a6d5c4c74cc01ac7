"""The matplotlib charts: what each figure shows (read back from its axes), and the PNG on disk."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vswarm_train.plots import box_plot, histogram_panels, line_panels, xy_chart


def test_line_panels_one_axes_per_series_with_gaps(tmp_path):
    """Five series in rows of four: 5 visible axes (2 rows x 4 columns at 100 dpi), each
    titled, its line through the values with None as a gap (NaN), the x axis labelled."""
    fig = line_panels(tmp_path / "r.png", [1, 2, 3], {f"s{k}": [1.0, None, 3.0] for k in range(5)})
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == [f"s{k}" for k in range(5)]
    (line,) = axes[0].get_lines()
    assert line.get_xdata().tolist() == [1, 2, 3]
    y = line.get_ydata()
    assert y[0] == 1.0 and np.isnan(y[1]) and y[2] == 3.0
    assert axes[0].get_xlabel() == "epoch" and axes[0].xaxis.get_gridlines()[0].get_visible()
    img = cv2.imread(str(tmp_path / "r.png"))
    assert img.shape[:2] == (2 * 270, 4 * 360)


def test_histogram_bar_sits_over_the_values(tmp_path):
    """All 100 values at 0.25: the only non-empty bin of 30 is the one holding 0.25
    (0.2333-0.2667), 100 boxes high."""
    fig = histogram_panels(tmp_path / "h.png", {"x": np.full(100, 0.25)})
    (ax,) = fig.axes
    heights = [p.get_height() for p in ax.patches]
    assert len(heights) == 30 and heights[7] == 100 and sum(heights) == 100
    left = ax.patches[7].get_x()
    assert left == pytest.approx(7 / 30) and left + ax.patches[7].get_width() > 0.25
    assert ax.get_title() == "x (n=100)" and ax.get_ylabel() == "boxes"
    assert cv2.imread(str(tmp_path / "h.png")) is not None


def test_xy_chart_circles_the_marker_and_labels_points(tmp_path):
    fig = xy_chart(
        tmp_path / "pr.png",
        "PR",
        ("recall", "precision"),
        [(0.0, 1.0), (0.5, 0.9), (1.0, 0.2)],
        labels=["a", "b", "c"],
        limits=(0, 1, 0, 1.02),
        marker=(0.5, 0.9),
    )
    (ax,) = fig.axes
    curve, marker = ax.get_lines()
    assert curve.get_xdata().tolist() == [0.0, 0.5, 1.0]
    assert (marker.get_xdata()[0], marker.get_ydata()[0]) == (0.5, 0.9)
    assert [t.get_text() for t in ax.texts] == ["a", "b", "c"]
    assert ax.get_xlim() == (0, 1) and ax.get_ylim() == (0, 1.02)
    assert ax.get_legend().get_texts()[0].get_text() == "deployment threshold"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("recall", "precision")


def test_box_plot_places_each_group_at_its_distance(tmp_path):
    """Groups at 1.5 and 2.5 m (an empty one at 3.5 m is left out): two medians, at 2 and 20."""
    fig = box_plot(
        tmp_path / "b.png",
        [(1.5, np.array([1.0, 2, 3])), (2.5, np.array([10.0, 20, 30])), (3.5, np.zeros(0))],
        title="t",
        xlabel="m",
        ylabel="e",
        width=1.0,
        lines=[("sigma", np.array([1, 4]), np.array([0.5, 0.5]))],
    )
    (ax,) = fig.axes
    flat = {
        (round(float(np.mean(line.get_xdata())), 3), float(line.get_ydata()[0]))
        for line in ax.get_lines()
        if len(line.get_xdata()) == 2 and line.get_ydata()[0] == line.get_ydata()[1]
    }
    assert {(1.5, 2.0), (2.5, 20.0)} <= flat  # the medians (also caps, at the whisker ends)
    assert not [x for x, _ in flat if x == 3.5]
    assert ax.get_legend().get_texts()[0].get_text() == "sigma"
