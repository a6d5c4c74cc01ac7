"""bench/train_quality.py's cross-validation by clip: how the clips are dealt into folds, and
when two runs' folds may be paired. Every lever the recipes keep is judged by these two rules,
so they are tested like library code; how bench/footage_train.py states a spread, and where
bench/negative_objects.py puts a false positive."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.fixture(scope="module")
def tq():
    sys.path.insert(0, str(BENCH))  # the benchmarks import their neighbours by bare name
    try:
        import train_quality

        yield train_quality
    finally:
        sys.path.remove(str(BENCH))


def rows(groups: dict[tuple[str, str], int]) -> list[dict]:
    """Manifest-like rows: ``n`` clips of each (distance bin, drone type)."""
    out = []
    for (bin_, kind), n in groups.items():
        out += [
            {"clip": f"{bin_}_{kind}_{i}", "distance_bin": bin_, "drone_type": kind}
            for i in range(n)
        ]
    return out


def test_folds_share_every_group_and_differ_by_at_most_one_clip(tq):
    """Groups of 7, 5 and 2 clips dealt round 3 folds by one counter that runs on from group
    to group, in the groups' sorted order: far_b's 5 take counter 0..4 (folds 0, 1, 2, 0, 1),
    mid_c's 2 take 5, 6 (2, 0), near_a's 7 take 7..13 (1, 2, 0, 1, 2, 0, 1). Fold sizes 5, 5,
    4; a group of n clips puts ceil or floor of n / 3 in each fold."""
    clips = rows({("near", "a"): 7, ("far", "b"): 5, ("mid", "c"): 2})
    folds = tq.assign_folds(clips, 3, seed=0)
    assert sorted(Counter(folds.values()).values()) == [4, 5, 5]
    for group, n in (("near_a", 7), ("far_b", 5)):
        per_fold = Counter(f for c, f in folds.items() if c.startswith(group))
        assert sorted(per_fold.values()) == sorted([n // 3 + (i < n % 3) for i in range(3)])
    assert folds == tq.assign_folds(clips, 3, seed=0)  # the seed alone decides the deal
    assert folds != tq.assign_folds(clips, 3, seed=1)


def args_for(**kw) -> argparse.Namespace:
    base = dict(per_clip=4, folds=2, fold_seed=0, epochs=10, img=416, batch=8, weights=None)
    return argparse.Namespace(**{**base, **kw})


def write_run(path: Path, split: dict, held_out: list[list[str]], aps: list[float]) -> Path:
    folds = [
        {"clips": c, "ap50": a, "precision": 0.9, "recall": a - 0.1, "minutes": 1.0}
        for c, a in zip(held_out, aps, strict=True)
    ]
    path.write_text(json.dumps({"setting": "", "split": split, "run": {}, "folds": folds}))
    return path


def test_a_baseline_pairs_only_with_a_run_of_its_own_split(tq, tmp_path):
    held_out = [["c0", "c2"], ["c1", "c3"]]
    split = tq.split_key(args_for(), 4)
    base = write_run(tmp_path / "base.json", split, held_out, [0.80, 0.70])
    assert [f["ap50"] for f in tq.read_baseline(base, split, held_out)] == [0.80, 0.70]

    other_seed = tq.split_key(args_for(fold_seed=1), 4)
    with pytest.raises(SystemExit, match=r"base\.json: another split.*fold_seed 0 there, 1 here"):
        tq.read_baseline(base, other_seed, held_out)
    with pytest.raises(SystemExit, match=r"base\.json: fold 2 held out other clips"):
        tq.read_baseline(base, split, [["c0", "c2"], ["c1", "c4"]])
    # A run from before training validated as flown (340c062) has no "scored" key: its
    # folds are letterboxed figures, which differ from as-flown ones by up to 0.039 a fold.
    letterboxed = {k: v for k, v in split.items() if k != "scored"}
    old = write_run(tmp_path / "old.json", letterboxed, held_out, [0.80, 0.70])
    with pytest.raises(SystemExit, match=r"old\.json: another split.*scored None there, as flown"):
        tq.read_baseline(old, split, held_out)
    (tmp_path / "log.txt").write_text("fold 1/3: AP@0.5 0.8")
    with pytest.raises(SystemExit, match=r"log\.txt: not a train_quality\.py --json file"):
        tq.read_baseline(tmp_path / "log.txt", split, held_out)


def test_paired_differences_are_by_fold_and_stop_at_the_shorter_run(tq):
    """Baseline 0.80, 0.70, 0.75; a lever 0.85, 0.65 (cut short after two folds): +0.05 and
    -0.05, nothing for the third fold."""
    base = [{"ap50": 0.80}, {"ap50": 0.70}, {"ap50": 0.75}]
    ours = [{"ap50": 0.85}, {"ap50": 0.65}]
    assert tq.paired(base, ours, "ap50") == pytest.approx([0.05, -0.05])


def test_a_fold_without_figures_is_refused(tq, tmp_path):
    held_out = [["c0"], ["c1"]]
    split = tq.split_key(args_for(), 2)
    path = write_run(tmp_path / "cut.json", split, held_out, [0.8, 0.7])
    run = json.loads(path.read_text())
    del run["folds"][1]["recall"]
    path.write_text(json.dumps(run))
    with pytest.raises(SystemExit, match=r"cut\.json: not a train_quality\.py --json file"):
        tq.read_baseline(path, split, held_out)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--folds", "3", "--json", "{done}"], r"done\.json: exists; name another --json file"),
        (["--json", "{new}"], r"--json and --against record and pair the folds of --folds K"),
    ],
)
def test_the_command_refuses_before_it_trains(tmp_path, extra, message):
    """An existing --json file is a finished run's folds: never overwritten; --json or
    --against without --folds would be silently ignored: refused."""
    (tmp_path / "done.json").write_text("{}")
    paths = {"done": tmp_path / "done.json", "new": tmp_path / "new.json"}
    argv = [a.format(**paths) for a in extra]
    cmd = [sys.executable, str(BENCH / "train_quality.py"), "--data", "real", *argv]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and re.search(message, result.stderr), result.stderr
    assert (tmp_path / "done.json").read_text() == "{}"
    assert not (tmp_path / "new.json").exists()


@pytest.fixture(scope="module")
def ft(tq):
    import footage_train  # imports train_quality, which the tq fixture put on the path

    return footage_train


def footage_args(fold: int | None) -> argparse.Namespace:
    return argparse.Namespace(
        background=False, background_every=10, background_share=0.0, decoys=False,
        decoys_from=None, decoy_conf=0.25, folds=3,
        fold_seed=0, time=20.0, img=512, batch=8, size_map=True, hyp_set=[], fold=fold,
    )  # fmt: skip


def footage_fold(ap50: float) -> dict:
    keys = ("R", "R_rec", "fp", "fp_still", "conf_within", "R_within")
    return {"AP50": ap50} | dict.fromkeys(keys, 0.5)


def test_footage_summary_shows_a_spread_only_over_folds(ft, capsys, monkeypatch):
    """Two folds of AP@0.5 0.8 and 0.9: mean 0.85, sd (ddof 1) sqrt(2 x 0.05^2 / 1) = 0.071.
    One fold (--fold 1) has no spread: its line gives the value alone, not "+- 0.000"."""
    monkeypatch.delenv("VSWARM_BENCH_RESULTS", raising=False)  # print only, record nothing
    ft.summarise(footage_args(None), 0, [footage_fold(0.8), footage_fold(0.9)])
    assert "AP@0.5 0.850 +- 0.071," in capsys.readouterr().out
    ft.summarise(footage_args(1), 0, [footage_fold(0.8)])
    line = capsys.readouterr().out
    assert "fold 1 only: AP@0.5 0.800, recall at 0.5 0.500," in line
    assert "+-" not in line


def test_footage_summary_names_the_background_share(ft, capsys, monkeypatch):
    """--background-share 0.2 shows each background image as often as makes them a fifth of
    an epoch: the summary says so, and says nothing of it at the default 0 (each once)."""
    monkeypatch.delenv("VSWARM_BENCH_RESULTS", raising=False)
    args = footage_args(1)
    args.background, args.background_every = True, 3
    ft.summarise(args, 0, [footage_fold(0.8)])
    assert "one negative frame in 3 as background, fold 1" in capsys.readouterr().out
    args.background_share = 0.2
    ft.summarise(args, 0, [footage_fold(0.8)])
    assert "in 3 as background (share 0.2), fold 1" in capsys.readouterr().out


def test_footage_decoys_are_the_background_frames_hand_boxes(ft, tmp_path):
    """A negative clip V whose labels/V.csv boxes frame 0 at x, y = 11, 21 (1-based), 20 x 10
    px, and frame 3 twice; its background images in the dataset are frames 0, 3 and 6 of 100 x
    50 px. Frame 0's decoys file: corners (10, 20)-(30, 30), so cx 0.2, cy 0.5, w 0.2, h 0.2;
    frame 3's holds two lines; frame 6, unboxed, gets none. The summary says decoys."""
    import cv2

    (tmp_path / "labels").mkdir()
    (tmp_path / "labels" / "V.csv").write_text(
        "frame,x,y,w,h\n0,11,21,20,10\n3,1,1,5,5\n3,51,1,5,5\n"
    )
    images = tmp_path / "ds" / "images" / "V"
    images.mkdir(parents=True)
    for k in (0, 3, 6):
        cv2.imwrite(str(images / f"frame_{k:06d}.png"), np.zeros((50, 100), np.uint8))
    assert ft.write_decoys(tmp_path / "ds", [tmp_path / "videos" / "V.mp4"]) == 3
    decoys = tmp_path / "ds" / "decoys" / "V"
    assert (decoys / "frame_000000.txt").read_text() == "0 0.200000 0.500000 0.200000 0.200000\n"
    assert len((decoys / "frame_000003.txt").read_text().splitlines()) == 2
    assert sorted(p.name for p in decoys.iterdir()) == ["frame_000000.txt", "frame_000003.txt"]


def test_footage_summary_names_the_decoys(ft, capsys, monkeypatch):
    monkeypatch.delenv("VSWARM_BENCH_RESULTS", raising=False)
    args = footage_args(1)
    args.background, args.background_every, args.decoys = True, 3, True
    ft.summarise(args, 0, [footage_fold(0.8)])
    assert "in 3 as background, their hand boxes as decoys, fold 1" in capsys.readouterr().out
    args.decoys, args.decoys_from = False, Path("/runs/first")
    ft.summarise(args, 0, [footage_fold(0.8)])
    out = capsys.readouterr().out
    assert "in 3 as background, decoys mined at 0.25 by the runs in /runs/first, fold 1" in out


def test_footage_refuses_decoys_without_background():
    cmd = [sys.executable, str(BENCH / "footage_train.py"), "--decoys"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "--decoys and --decoys-from box the --background images: give them with it" in (
        result.stderr
    )


def test_footage_refuses_a_background_share_of_one():
    cmd = [sys.executable, str(BENCH / "footage_train.py"), "--background-share", "1"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "--background-share must lie in [0, 1), got 1.0" in result.stderr


@pytest.fixture(scope="module")
def no(ft):
    import negative_objects  # bench/, on the path while ft is

    return negative_objects


def test_negative_false_positives_by_place_hand_worked(no):
    """Four frames of one negative clip, a bird boxed at x 100-110 in the first three and
    unlabelled in the fourth. A lamp at x 0-10 in every frame (score 0.9): still, 4. A box at
    x 105-115 on the bird in frames 0 and 1 (0.8): on the object, 2, though at one place in
    half the frames (the object comes first). A box at x 300, 400, 500 in frames 0-2 (0.7),
    each at its place once: elsewhere, 3; the same box over where the bird was, in frame 3,
    is elsewhere too (no label there). At 0.75 the moving ones are gone: 4, 2, 0."""

    def box(x, score):
        return [x, 10, x + 10, 20, score]

    frames = [
        np.array([box(0, 0.9), box(105, 0.8), box(300, 0.7)]),
        np.array([box(0, 0.9), box(105, 0.8), box(400, 0.7)]),
        np.array([box(0, 0.9), box(500, 0.7)]),
        np.array([box(0, 0.9), box(100, 0.7)]),
    ]
    bird = np.array([[100.0, 10, 110, 20]])
    objects = [bird, bird, bird, np.zeros((0, 4))]
    assert no.places(frames, objects, 0.5) == {"object": 2, "still": 4, "elsewhere": 4}
    assert no.places(frames, objects, 0.75) == {"object": 2, "still": 4, "elsewhere": 0}


def test_negative_object_boxes_read_one_based_corners(no, tmp_path):
    """labels/<clip>.csv gives x, y 1-based (MATLAB's): x 11, y 21, w 5, h 4 is [10, 20,
    15, 24] in 0-based pixels. A frame of two birds has two rows, and keeps both."""
    (tmp_path / "labels").mkdir()
    (tmp_path / "videos").mkdir()
    (tmp_path / "labels" / "V_BIRD_001.csv").write_text(
        "frame,x,y,w,h\n7,11,21,5,4\n8,1,1,2,2\n8,51,1,2,2\n"
    )
    boxes = no.object_boxes(tmp_path / "videos" / "V_BIRD_001.mp4")
    assert list(boxes) == [7, 8] and boxes[7].tolist() == [[10.0, 20.0, 15.0, 24.0]]
    assert boxes[8].tolist() == [[0.0, 0.0, 2.0, 2.0], [50.0, 0.0, 52.0, 2.0]]
