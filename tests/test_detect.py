"""`vswarm detect`: box mapping worked by hand, every output read back, every source kind."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tests.label.test_sources import write_ros2_bag
from vswarm_train.darknet import build_model
from vswarm_train.detect import DetectConfig, detect_frames, run_detect, yolo_lines
from vswarm_train.formats import FormatError
from vswarm_train.label.sources import SourceError
from vswarm_train.synth import FlightConfig, write_flight

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def test_detect_frames_maps_input_pixels_to_the_frame():
    """A 640x480 frame run at 320x240 (padded to 320x256): the row [cx 160, cy 120, w 20,
    h 10, obj 0.9, cls 1] in input px is x 150-170, y 115-125 there, so x 300-340, y 230-250
    in the frame (factors 2, 2). A row at obj 0.2 falls under conf 0.5; a row hanging off the
    left edge (cx 2, w 8 -> x -2..6) is clipped to x 0..12."""
    seen = {}

    def predict(x: torch.Tensor) -> torch.Tensor:
        seen["shape"] = tuple(x.shape)
        rows = [[160.0, 120, 20, 10, 0.9, 1], [50, 50, 10, 10, 0.2, 1], [2, 60, 8, 4, 0.8, 1]]
        return torch.tensor([rows])

    (d,) = detect_frames(predict, [np.zeros((480, 640), np.uint8)], 320, 240, 0.5, 0.6)
    assert seen["shape"] == (1, 3, 256, 320)
    assert d.tolist() == [
        pytest.approx([300, 230, 340, 250, 0.9]),
        pytest.approx([0, 116, 12, 124, 0.8]),
    ]


def test_yolo_lines_carry_the_score():
    """x 300-340, y 230-250 in a 640x480 frame: cx 320/640 = 0.5, cy 240/480 = 0.5,
    w 40/640 = 0.0625, h 20/480 = 0.041667."""
    text = yolo_lines(np.array([[300, 230, 340, 250, 0.9]]), 640, 480)
    assert text == "0 0.500000 0.500000 0.062500 0.041667 0.90000\n"


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("w") / "w.pt"
    torch.manual_seed(0)
    torch.save({"model": build_model(CFG).state_dict()}, path)
    return path


def test_detect_on_every_source_kind_writes_what_it_reports(tmp_path, weights):
    """A video, a folder of images, a single image and a ROS2 bag in one run: one annotated
    video per video or bag (as many frames as the source), one JPEG per image, a YOLO txt
    per frame and one JSON line per frame whose boxes are the txt's, in original pixels."""
    video = write_flight(tmp_path / "flight", FlightConfig(frames=6, width=160, height=120), 0)
    frames = [np.full((96, 128), 60 + 20 * k, np.uint8) for k in range(3)]
    folder = tmp_path / "stills"
    folder.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"img{k}.png"), f)
    single = tmp_path / "one.png"
    cv2.imwrite(str(single), np.full((60, 80), 128, np.uint8))
    write_ros2_bag(tmp_path / "bag", frames)
    dcfg = DetectConfig(conf=0.005, width=128, height=96, project=tmp_path / "runs", name="d")
    progress = []
    result = run_detect(
        [video, folder, single, tmp_path / "bag"],
        weights,
        CFG,
        dcfg,
        on_frames=lambda name, done, total: progress.append((name, done)),
    )
    out, summaries = result.run_dir, result.sources
    assert out == tmp_path / "runs" / "d"
    assert [(s.name, s.frames) for s in summaries] == [
        ("flight", 6),
        ("stills", 3),
        ("one", 1),
        ("bag", 3),
    ]
    assert progress[-1] == ("bag", 3)
    lines = [json.loads(line) for line in (out / "detections.jsonl").read_text().splitlines()]
    assert len(lines) == 13
    assert sum(s.detections for s in summaries) == sum(len(r["boxes_xyxy_px"]) for r in lines) > 0
    sizes = {"flight": (160, 120), "stills": (128, 96), "one": (80, 60), "bag": (128, 96)}
    for r in lines:
        txt = out / "labels" / r["source"] / f"frame_{r['frame']:06d}.txt"
        rows = [list(map(float, line.split())) for line in txt.read_text().splitlines()]
        assert len(rows) == len(r["boxes_xyxy_px"]) == len(r["scores"])
        w, h = sizes[r["source"]]
        for (c, cx, cy, bw, bh, score), (x1, y1, x2, y2), s in zip(
            rows, r["boxes_xyxy_px"], r["scores"], strict=True
        ):
            assert c == 0 and 0 <= x1 < x2 <= w and 0 <= y1 < y2 <= h
            assert (cx * w, cy * h) == (
                pytest.approx((x1 + x2) / 2, abs=0.01),
                pytest.approx((y1 + y2) / 2, abs=0.01),
            )
            assert (bw * w, bh * h) == (
                pytest.approx(x2 - x1, abs=0.01),
                pytest.approx(y2 - y1, abs=0.01),
            )
            assert score == pytest.approx(s, abs=1e-5)
    for name, count in (("flight", 6), ("bag", 3)):
        (media,) = out.glob(f"{name}.*")
        cap = cv2.VideoCapture(str(media))
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == count
        ok, frame = cap.read()
        assert ok and frame.shape[:2] == sizes[name][::-1]
    assert sorted(p.name for p in (out / "stills").iterdir()) == [
        f"frame_{k:06d}.jpg" for k in range(3)
    ]
    assert cv2.imread(str(out / "one" / "frame_000000.jpg")).shape == (60, 80, 3)
    assert not list((tmp_path / "runs").glob(".tmp-*"))
    renamed = DetectConfig(conf=0.5, width=128, height=96, project=tmp_path / "runs", name="n")
    result = run_detect([single, single], weights, CFG, renamed, source_names=["left", "right"])
    out, summaries = result.run_dir, result.sources
    assert [s.name for s in summaries] == ["left", "right"]
    assert sorted(p.name for p in (out / "labels").iterdir()) == ["left", "right"]


def test_detect_bad_input_fails_before_writing(tmp_path, weights):
    """A missing source names itself; two sources of one name are refused; nothing is left
    half-written; an existing run folder is kept without --exist-ok (the run writes d2)."""
    dcfg = DetectConfig(project=tmp_path / "runs", name="d")
    with pytest.raises(SourceError, match=r"nope\.mp4: no such file"):
        run_detect([tmp_path / "nope.mp4"], weights, CFG, dcfg)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for sub in ("a", "b"):
        cv2.imwrite(str(tmp_path / sub / "same.png"), np.zeros((32, 32), np.uint8))
    twins = [tmp_path / "a" / "same.png", tmp_path / "b" / "same.png"]
    with pytest.raises(FormatError, match="both named 'same': give each its own"):
        run_detect(twins, weights, CFG, dcfg)
    with pytest.raises(FormatError, match="1 `source_names` for 2 sources"):
        run_detect(twins, weights, CFG, dcfg, source_names=["a"])
    assert not (tmp_path / "runs").exists()
    (tmp_path / "runs" / "d").mkdir(parents=True)
    (tmp_path / "runs" / "d" / "kept.txt").write_text("earlier run")
    out = run_detect([tmp_path / "a"], weights, CFG, dcfg).run_dir
    assert out == tmp_path / "runs" / "d2"
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["d", "d2"]
    assert [p.name for p in (tmp_path / "runs" / "d").iterdir()] == ["kept.txt"]
    replaced = run_detect([tmp_path / "a"], weights, CFG, replace(dcfg, exist_ok=True)).run_dir
    assert replaced == tmp_path / "runs" / "d" and not (replaced / "kept.txt").exists()
    assert (replaced / "detections.jsonl").exists()


def test_bag_video_rate_comes_from_time_stamps():
    """Frames 0.04 s apart play at 25 frames/s; one frame or equal stamps fall back to 10."""
    from vswarm_train.detect import _rate
    from vswarm_train.label.sources import Frame

    blank = np.zeros((2, 2), np.uint8)
    assert _rate([Frame(k, 0.04 * k, blank) for k in range(4)]) == pytest.approx(25.0)
    assert _rate([Frame(0, 0.0, blank)]) == 10.0
    assert _rate([Frame(0, 1.0, blank), Frame(1, 1.0, blank)]) == 10.0


def test_detect_with_a_camera_localises_every_detection(tmp_path, weights):
    """With the flight's camera.yaml, every detection of detections.jsonl carries range_m,
    azimuth_deg, elevation_deg and position_m (position = range along the bearing), the
    values localize_boxes gives for its box; a camera of another resolution is refused, naming
    its file; detect_source_boxes finds the same boxes without writing anything."""
    from vswarm_train.camera import Camera
    from vswarm_train.detect import detect_source_boxes
    from vswarm_train.ranging import localize_boxes

    video = write_flight(tmp_path / "flight", FlightConfig(frames=4, width=160, height=120), 0)
    camera = tmp_path / "flight" / "camera.yaml"
    small = {"conf": 0.005, "width": 128, "height": 96, "project": tmp_path / "runs"}
    dcfg = DetectConfig(
        **small, name="d", camera=camera, drone_size=0.4, range_model="paper", save_media=False
    )
    out = run_detect([video], weights, CFG, dcfg).run_dir
    lines = [json.loads(line) for line in (out / "detections.jsonl").read_text().splitlines()]
    assert sum(len(r["boxes_xyxy_px"]) for r in lines) > 0
    cam = Camera.load(camera)
    for r in lines:
        boxes = np.array(r["boxes_xyxy_px"]).reshape(-1, 4)
        loc = localize_boxes(boxes, cam, 0.4, "paper")
        # the boxes are written to 0.01 px: a range from them differs by up to 0.2 %
        assert r["range_m"] == pytest.approx(loc.range_m.tolist(), rel=2e-3)
        assert r["azimuth_deg"] == pytest.approx(loc.azimuth_deg.tolist(), abs=0.01)
        assert r["elevation_deg"] == pytest.approx(loc.elevation_deg.tolist(), abs=0.01)
        for p, d in zip(r["position_m"], r["range_m"], strict=True):
            assert np.linalg.norm(p) == pytest.approx(d, abs=1e-3)
    found = detect_source_boxes(video, weights, CFG, dcfg)
    assert sorted(found) == [r["frame"] for r in lines]
    for r in lines:
        assert found[r["frame"]][:, :4] == pytest.approx(np.array(r["boxes_xyxy_px"]), abs=0.01)
    Camera(320, 240).save(tmp_path / "other.yaml")
    other = DetectConfig(**small, name="o", camera=tmp_path / "other.yaml", save_media=False)
    with pytest.raises(FormatError, match=r"other\.yaml: calibrated at 320x240, but flight's"):
        run_detect([video], weights, CFG, other)
    assert not (tmp_path / "runs" / "o").exists()
