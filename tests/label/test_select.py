"""`vswarm label --select N`: the spread selection by hand, then on a labelled flight (the
frames kept are a subset of those labelled, spread over them, with their files and nothing
else; the others reported `unselected`)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.conftest import video_of
from vswarm_train import cli, cli_label
from vswarm_train.boxes import BoxXYXY
from vswarm_train.label.autolabel import label_dataset
from vswarm_train.label.config import Decision, LabelConfig
from vswarm_train.label.report import FlightResult
from vswarm_train.label.select import near_duplicates, select_spread


def _box(cx: float, cy: float, w: float, h: float) -> BoxXYXY:
    return BoxXYXY(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def test_near_duplicates_hand_worked():
    """shift 0.25; a 40 x 20 box at (100, 50) against one of 44 x 20 at (108, 52): mean size
    42 x 20, |dx| 8 < 10.5, |dy| 2 < 5, |dw| 4 < 10.5, |dh| 0 < 5: a duplicate. Moved 11 px
    right (|dx| 11 > 10.5), or 6 px taller (|dh| 6 > 0.25 x 23 = 5.75): not."""
    kept = np.array([_box(100, 50, 40, 20).as_list()])
    assert near_duplicates(_box(108, 52, 44, 20), kept, 0.25)
    assert not near_duplicates(_box(111, 50, 44, 20), kept, 0.25)
    assert not near_duplicates(_box(100, 50, 40, 26), kept, 0.25)
    assert not near_duplicates(_box(100, 50, 40, 20), np.zeros((0, 4)), 0.25)


def test_select_spread_hand_worked():
    """Labelled frames 0-9 (frame index 10 k): n 2 gives strata 0-4 and 5-9, middles 2 and 7:
    frames 20 and 70 when every box differs. When frames 5-9 all repeat frame 2's box but 9,
    the second stratum falls back by distance to its middle (7, then 6 and 8, 5, 9): 90.
    When all ten boxes are one, the second stratum keeps nothing."""
    moving = [(10 * k, _box(100 + 50 * k, 100, 20, 20)) for k in range(10)]
    assert select_spread(moving, 2, 0.25) == [20, 70]
    repeat = [(i, b if k < 5 or k == 9 else moving[2][1]) for k, (i, b) in enumerate(moving)]
    assert select_spread(repeat, 2, 0.25) == [20, 90]
    still = [(10 * k, _box(100, 100, 20, 20)) for k in range(10)]
    assert select_spread(still, 2, 0.25) == [20]
    assert select_spread(moving, 50, 0.25) == [i for i, _ in moving]  # n above the count
    assert select_spread([], 3, 0.25) == []
    with pytest.raises(ValueError, match="select must be positive"):
        select_spread(moving, 0, 0.25)


def test_select_writes_a_spread_subset_of_the_labelled_frames(synthetic_flight, tmp_path):
    """--select 8 on the 90-frame synthetic flight: the frames written are 8 (the drone moves)
    of those an unselected run labels, each with its image, label, LabelMe and COCO entry
    identical to that run's; the report keeps every frame's decision, the others labelled ones
    `unselected` with their box; the kept frames reach both ends of the labelled stretch."""
    video = video_of(synthetic_flight)
    full = tmp_path / "full"
    (every,) = label_dataset([video], full, LabelConfig(), names=["f"])
    out = tmp_path / "sel"
    (sel,) = label_dataset([video], out, LabelConfig(select=8), names=["f"])
    kept = sorted(p.name for p in (out / "labels" / "f").iterdir())
    labelled = sorted(p.name for p in (full / "labels" / "f").iterdir())
    assert sel.labelled == len(kept) == 8 and set(kept) < set(labelled)
    assert sel.unselected == every.labelled - 8
    for name in kept:
        stem = name[: -len(".txt")]
        assert (out / "labels" / "f" / name).read_bytes() == (full / "labels/f" / name).read_bytes()
        for sub in (f"images/f/{stem}.png", f"labelme/f/{stem}.json"):
            assert (out / sub).read_bytes() == (full / sub).read_bytes()
    assert len(list((out / "images" / "f").iterdir())) == 8
    rows = list(csv.DictReader((out / "report" / "f.csv").open()))
    full_rows = list(csv.DictReader((full / "report" / "f.csv").open()))
    assert len(rows) == len(full_rows) == 90
    for r, f in zip(rows, full_rows, strict=True):
        expected = f["status"] if f["status"] != "labelled" else r["status"]
        assert r["status"] == expected and r["x1"] == f["x1"]
        if f["status"] == "labelled":
            assert r["status"] in ("labelled", "unselected")
    indices = [int(n[len("frame_") : -len(".txt")]) for n in kept]
    first, last = (int(labelled[k][len("frame_") : -len(".txt")]) for k in (0, -1))
    stratum = (last - first) / 8
    assert indices[0] - first <= stratum and last - indices[-1] <= stratum


def test_cli_select_reaches_the_labeller_and_the_table_counts_it(monkeypatch, tmp_path):
    """`vswarm label --select 12` gives the library LabelConfig(select=12), and the table
    counts the frames it left out; --select 0 is a one-line error."""
    seen = {}

    def fake(sources, out, cfg, **kwargs):
        seen["cfg"] = cfg
        result = FlightResult("clip")
        result.decisions += [(3, 0.1, Decision("labelled", "", None))]
        result.decisions += [(4, 0.2, Decision("unselected", "", None))] * 2
        result.frames_read = 5
        return [result]

    monkeypatch.setattr(cli_label, "label_dataset", fake)
    args = ["label", "a.mp4", "--out", str(tmp_path / "ds"), "--select"]
    result = CliRunner().invoke(cli.app, [*args, "12"], terminal_width=120)
    assert result.exit_code == 0, result.output
    assert seen["cfg"] == LabelConfig(select=12)
    lines = result.output.splitlines()
    header = next(line for line in lines if "unselected" in line)
    row = next(line for line in lines if "clip" in line)
    columns = ["flight", "read", "labelled", "unselected"]
    assert [c.strip() for c in header.split("┃")[1:5]] == columns
    assert [c.strip() for c in row.split("│")[1:5]] == ["clip", "5", "1", "2"]
    result = CliRunner().invoke(cli.app, [*args, "0"])
    assert result.exit_code == 1 and "select must be at least 1 (got 0)" in result.output
