"""The labelling run end to end: every output read back by its consumer, overwrite and merge,
a synthetic flight scored against its truth, and a real clip scored against hand boxes."""

from __future__ import annotations

import csv
import json
import threading

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from tests.conftest import CLIPS, REAL, require_shared, video_of
from vswarm_train.formats import read_data_yaml, read_yolo
from vswarm_train.label.autolabel import calibrate, label_dataset, run_labeller
from vswarm_train.label.compare import compare_labels, load_labels
from vswarm_train.label.config import LabelConfig, labelled_fps
from vswarm_train.label.dataset import DatasetError, update_data_yaml
from vswarm_train.label.labeller import STAGE_OF_SKIP, FrameLabeller
from vswarm_train.label.sources import open_source
from vswarm_train.synth import FlightConfig, write_flight


@pytest.fixture(scope="module")
def labelled(synthetic_flight, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "dataset"
    results = label_dataset([video_of(synthetic_flight)], out, LabelConfig(), names=["f0"])
    return out, results[0], synthetic_flight


def test_outputs_read_back_by_their_consumers(labelled):
    out, result, flight = labelled
    assert result.labelled > 20
    pngs = sorted((out / "images" / "f0").glob("*.png"))
    txts = sorted((out / "labels" / "f0").glob("*.txt"))
    assert len(pngs) == len(txts) == result.labelled
    assert [p.stem for p in pngs] == [t.stem for t in txts]
    assert cv2.imread(str(pngs[0]), cv2.IMREAD_UNCHANGED).shape == (540, 720)
    assert all(len(read_yolo(t)) == 1 for t in txts)
    coco = COCO(str(out / "annotations" / "f0.json"))
    assert len(coco.getImgIds()) == result.labelled == len(coco.getAnnIds())
    first = coco.loadImgs(coco.getImgIds()[0])[0]
    assert (out / first["file_name"]).exists()
    doc = json.loads((out / "labelme" / "f0" / f"{pngs[0].stem}.json").read_text())
    assert doc["shapes"][0]["shape_type"] == "rectangle" and doc["imageData"] is None
    image = (out / "labelme" / "f0" / doc["imagePath"]).resolve()
    assert image == pngs[0].resolve()
    rows = list(csv.DictReader((out / "report" / "f0.csv").open()))
    assert len(rows) == 90 and {r["status"] for r in rows} == {"labelled", "skipped"}
    assert all(r["reason"] for r in rows if r["status"] == "skipped")
    # the stage that skipped each frame (the first is all foreground to a new KNN model)
    assert (rows[0]["reason"], rows[0]["stage"]) == ("foreground_flood", "flood_test")
    assert {r["stage"] for r in rows if r["status"] == "skipped"} >= {"flood_test", "warmup"}
    assert all(r["stage"] == STAGE_OF_SKIP[r["reason"]] for r in rows if r["status"] == "skipped")
    assert not any(r["stage"] for r in rows if r["status"] == "labelled")
    assert cv2.imread(str(out / "report" / "f0.png")) is not None
    assert LabelConfig.load(out / "report" / "f0.yaml") == LabelConfig()  # what labelled it
    assert labelled_fps(out / "report" / "f0.yaml") == open_source(video_of(flight)).fps
    assert read_data_yaml(out / "data.yaml")["train"] == ["images/f0"]
    assert not list(out.glob(".tmp-*"))


def test_labels_match_truth(labelled):
    """Labels on the drone: precision and mean IoU against the synthetic truth."""
    out, _, flight = labelled
    c = compare_labels(load_labels(out / "labels" / "f0"), load_labels(flight / "truth.json"))
    assert c.pred_boxes > 20
    assert c.precision >= 0.6 and c.mean_iou >= 0.6


def test_existing_flight_needs_overwrite(labelled):
    out, _, flight = labelled
    before = sorted(p.name for p in (out / "labels" / "f0").iterdir())
    with pytest.raises(DatasetError, match="exists already"):
        label_dataset([video_of(flight)], out, LabelConfig(), names=["f0"])
    assert sorted(p.name for p in (out / "labels" / "f0").iterdir()) == before


def test_merge_and_overwrite(synthetic_flight, tmp_path):
    out = tmp_path / "ds"
    cfg = LabelConfig(max_frames=40)
    label_dataset([video_of(synthetic_flight)], out, cfg, names=["a"])
    label_dataset([video_of(synthetic_flight)], out, cfg, names=["b"], val_flights=["b"])
    doc = read_data_yaml(out / "data.yaml")
    assert doc["train"] == ["images/a"] and doc["val"] == ["images/b"]
    (out / "labels" / "a" / "stray.txt").write_text("")
    label_dataset([video_of(synthetic_flight)], out, cfg, names=["a"], overwrite=True)
    assert not (out / "labels" / "a" / "stray.txt").exists()
    assert read_data_yaml(out / "data.yaml")["train"] == ["images/a"]


def test_background_flight_is_every_nth_frame_with_empty_labels(synthetic_flight, tmp_path):
    """`--background` on a 90-frame source, every 10th frame of the first 45: frames 0, 10,
    20, 30, 40 written as images with empty label files (background images, read back with
    no box), LabelMe documents without shapes, COCO images without annotations; the report
    says "background" for each; the flight joins train although val_fraction asks for val,
    and the training split reads its five images with no labels."""
    from vswarm_train.data import load_split

    out = tmp_path / "ds"
    cfg = LabelConfig(every=10, max_frames=45)
    (result,) = label_dataset(
        [video_of(synthetic_flight)], out, cfg, names=["sky"], val_fraction=1.0, background=True
    )
    assert (result.frames_read, result.background, result.labelled) == (45, 5, 0)
    stems = [f"frame_{k:06d}" for k in (0, 10, 20, 30, 40)]
    assert sorted(p.stem for p in (out / "images" / "sky").glob("*.png")) == stems
    assert all((out / "labels" / "sky" / f"{s}.txt").read_bytes() == b"" for s in stems)
    doc = json.loads((out / "labelme" / "sky" / f"{stems[0]}.json").read_text())
    assert doc["shapes"] == []
    coco = COCO(str(out / "annotations" / "sky.json"))
    assert len(coco.getImgIds()) == 5 and coco.getAnnIds() == []
    rows = list(csv.DictReader((out / "report" / "sky.csv").open()))
    assert [r["status"] for r in rows] == ["background"] * 5
    doc = read_data_yaml(out / "data.yaml")
    assert (doc["train"], doc["val"]) == (["images/sky"], [])
    split = load_split(out / "data.yaml", "train")
    assert len(split.images) == 5 and all(len(lab) == 0 for lab in split.labels)


def test_val_fraction_splits_by_flight(tmp_path):
    doc = update_data_yaml(tmp_path, ["a", "b", "c", "d"], val_fraction=0.25)
    assert len(doc["val"]) == 1 and len(doc["train"]) == 3


def test_real_clip_labelled_and_scored():
    """V_DRONE_001 (a close F450): with a size map fitted on its hand boxes, most labels match."""
    real = CLIPS
    src = open_source(real / "videos" / "V_DRONE_001.mp4")
    truth = load_labels(real / "yolo" / "V_DRONE_001")
    result = run_labeller(src, LabelConfig())
    assert result.image_size == (640, 512)
    fit = calibrate([result], [truth])
    assert fit.iou_after > fit.iou_before
    labels = {
        f"frame_{i:06d}": [fit.size_map.apply(d.raw_box)]
        for i, _, d in result.decisions
        if d.labelled
    }
    norm = {
        k: [b.__class__(b.x1 / 640, b.y1 / 512, b.x2 / 640, b.y2 / 512) for b in v]
        for k, v in labels.items()
    }
    c = compare_labels(norm, truth)
    assert c.precision >= 0.95 and c.recall >= 0.6


def test_distant_drone_against_the_sky_is_labelled_on_the_drone():
    """V_DRONE_010: a distant F450, a few px of darker gray on a bright sky, which KNN's shadow
    test with OpenCV's tau = 0.5 calls shadow (no label at all). With the default tau every
    written label's centre lies inside the hand box of its frame, and over half the frames are
    labelled (0.45 while boxes under 4 px were "too small": the drone is often 3 px long)."""
    real = CLIPS
    truth = load_labels(real / "yolo" / "V_DRONE_010")
    result = run_labeller(open_source(real / "videos" / "V_DRONE_010.mp4"), LabelConfig())
    labelled = [(i, d) for i, _, d in result.decisions if d.labelled]
    assert len(labelled) >= 0.55 * len(truth)
    w, h = result.image_size
    for i, d in labelled:
        (b,) = truth[f"frame_{i:06d}"]
        cx, cy = d.box.center
        assert b.x1 * w <= cx <= b.x2 * w and b.y1 * h <= cy <= b.y2 * h, i
    opencv = run_labeller(
        open_source(real / "videos" / "V_DRONE_010.mp4"), LabelConfig(shadow_threshold=0.5)
    )
    assert opencv.labelled < 0.05 * len(truth)


def test_every_shared_clip_is_labelled_on_the_drone():
    """The twelve Halmstad clips of ../shared (where present; CI has them): with the default
    settings at least 60 % of each clip's frames are labelled (the fewest: V_DRONE_051, 196 of
    309) and no label's centre lies outside the hand box of its frame."""
    real = require_shared(REAL)
    for video in sorted((real / "videos").glob("*.mp4")):
        truth = load_labels(real / "yolo" / video.stem)
        result = run_labeller(open_source(video), LabelConfig())
        w, h = result.image_size
        labelled = [(i, d) for i, _, d in result.decisions if d.labelled]
        assert len(labelled) >= 0.6 * len(truth), video.stem
        for i, d in labelled:
            (b,) = truth[f"frame_{i:06d}"]
            cx, cy = d.box.center
            assert b.x1 * w <= cx <= b.x2 * w and b.y1 * h <= cy <= b.y2 * h, (video.stem, i)


def test_labels_do_not_depend_on_what_ran_before(tmp_path):
    """OpenCV's KNN draws from the thread's global RNG. Labelling the same flight twice in one
    process, with that RNG advanced in between (as by a flight labelled before it), used to
    change 3 of these 150 decisions (seed 105: a drone lingering by the swaying tree); each
    flight now starts the RNG afresh, so its labels depend on its frames and settings alone."""
    write_flight(tmp_path, FlightConfig(frames=150, distractors=True), seed=105)
    source = next(tmp_path.glob("flight.*"))

    def decisions():
        result = run_labeller(open_source(source), LabelConfig())
        return [(i, d.reason, d.raw_box) for i, _, d in result.decisions]

    first = decisions()
    cv2.randu(np.zeros((64, 64), np.float32), 0, 1)
    assert decisions() == first


def test_threaded_run_decides_as_one_thread_would(tmp_path):
    """A run decodes, subtracts and decides on three threads. Its decisions must equal those of
    ``FrameLabeller.push`` called frame by frame on this one thread, with this thread's OpenCV
    RNG advanced first (``subtract`` seeds it in whichever thread runs the subtractor), and
    primed with the first ``prime_frames`` frames, as the run does before deciding the first."""
    write_flight(tmp_path, FlightConfig(frames=150, distractors=True), seed=105)
    source = next(tmp_path.glob("flight.*"))
    threaded = run_labeller(open_source(source), LabelConfig())

    cv2.randu(np.zeros((64, 64), np.float32), 0, 1)
    opened = open_source(source)
    labeller = FrameLabeller(LabelConfig(), opened.fps)
    frames = list(opened.frames())
    assert labeller.prime_frames == 50  # 5 s at 10 fps
    labeller.prime([f.image for f in frames[: labeller.prime_frames]])
    ready = []
    for frame in frames:
        ready += labeller.push(frame.index, frame.image, frame)
    ready += labeller.flush()
    assert [(f.index, d.reason, d.raw_box) for f, d in ready] == [
        (i, d.reason, d.raw_box) for i, _, d in threaded.decisions
    ]


def test_run_stopped_early_leaves_no_thread_behind(synthetic_flight):
    """``max_frames`` ends the run while the decoder and subtractor threads are still ahead of
    it; both must be stopped and joined before the run returns."""
    before = threading.active_count()
    result = run_labeller(open_source(video_of(synthetic_flight)), LabelConfig(max_frames=5))
    assert result.frames_read == 5
    assert threading.active_count() == before


def test_two_jobs_write_the_dataset_one_job_writes(tmp_path):
    """Three flights (60 frames each) and val_fraction 0.34 (a flight goes to val where it
    keeps val's share within it: a 1/1 and b 1/2 do not, c 1/3 does; order matters),
    labelled with 1 job and with 2 processes: every file of the two datasets has the same
    bytes (data.yaml's absolute `path` aside), the flights come back in the order given, and
    each flight's progress reached the parent, ending at its last frame."""
    videos = []
    for k in range(3):
        write_flight(tmp_path / f"f{k}", FlightConfig(frames=60, distractors=True), seed=110 + k)
        videos.append(video_of(tmp_path / f"f{k}"))
    names = ["a", "b", "c"]
    progress: dict[str, list[tuple[int, int]]] = {}

    def label(out, jobs):
        return label_dataset(
            videos,
            out,
            LabelConfig(),
            names=names,
            val_fraction=0.34,
            jobs=jobs,
            on_progress=lambda n, d, t: progress.setdefault(f"{jobs}/{n}", []).append((d, t)),
        )

    one, two = label(tmp_path / "one", 1), label(tmp_path / "two", 2)
    assert [r.name for r in two] == names and [r.labelled for r in two] == [r.labelled for r in one]
    assert sum(r.labelled for r in one) > 30

    def files(root):
        found = {}
        for p in sorted(q for q in root.rglob("*") if q.is_file()):
            data = p.read_bytes()
            found[p.relative_to(root).as_posix()] = data.replace(str(root.resolve()).encode(), b"")
        return found

    a, b = files(tmp_path / "one"), files(tmp_path / "two")
    assert sorted(a) == sorted(b) and len(a) > 100
    assert [k for k in a if a[k] != b[k]] == []
    assert read_data_yaml(tmp_path / "two" / "data.yaml")["val"] == ["images/c"]
    for n in names:
        assert progress[f"2/{n}"][-1] == (60, 60), n
