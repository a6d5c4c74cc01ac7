"""Range and bearing from boxes: the flight stack's formula, the paper's and ours, measured on
exact boxes of a cube projected through the real Firefly calibration; the noise fit on made-up
errors with a known answer; ``vswarm localize`` on a synthetic flight."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from vswarm_train import cli
from vswarm_train.boxes import BoxXYXY
from vswarm_train.camera import Camera, point_at
from vswarm_train.formats import FormatError
from vswarm_train.localize import (
    Errors,
    LocalizeConfig,
    TruthFrame,
    bins_by_range,
    fit_noise,
    fit_range_sigma,
    match_truth_frames,
    read_detections,
    run_localize,
)
from vswarm_train.ranging import RANGE_MODELS, localize_boxes
from vswarm_train.swarm.sensor import SensorModel, edge_detection
from vswarm_train.synth import FlightConfig, write_flight

# Firefly S 19308182 as calibrated for the vswarm drones (lis-epfl/vswarm
# config/cameras/firefly/kalibr/reality.yaml): a 166 x 116 degree lens at 720x540.
FIREFLY = Camera(
    720,
    540,
    260.2658763809593,
    260.0440478950455,
    330.0828565150854,
    261.9032621402001,
    (-0.020160496006313807, 0.006071557188899182, -0.0067492162928841325, 0.0015802807058136674),
)
K = np.array([[FIREFLY.fu, 0, FIREFLY.pu], [0, FIREFLY.fv, FIREFLY.pv], [0, 0, 1]])
D = np.array(FIREFLY.distortion)
SIDE = 0.5  # m, the flight stack's default object_width
CORNERS = np.array(list(itertools.product((-0.5, 0.5), repeat=3))) * SIDE


def cube_box(centre: np.ndarray) -> np.ndarray:
    """The pixel xyxy box of a camera-aligned cube's 8 corners, projected by OpenCV itself."""
    uv, _ = cv2.fisheye.projectPoints(
        (centre + CORNERS).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D
    )
    uv = uv.reshape(-1, 2)
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def flight_stack_range(box: np.ndarray, object_width: float) -> np.ndarray:
    """lis-epfl/vswarm relative_localization.detection_to_bearing, line for line: returns the
    bearing scaled by the distance (cv.fisheye.undistortPoints with P=K, then K^-1)."""

    def point_to_bearing(point):
        undistorted = cv2.fisheye.undistortPoints(point.reshape(1, -1, 2), K, D, P=K).reshape(2)
        world = np.linalg.inv(K).dot(np.array([*undistorted, 1.0]))
        return world / np.linalg.norm(world)

    x, y = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    width = box[2] - box[0]
    centre = point_to_bearing(np.array([x, y]))
    right = point_to_bearing(np.array([x + width / 2.0, y]))
    angle = np.arccos(centre.dot(right))
    return centre * ((object_width / 2.0) / np.tan(angle))


def test_flightstack_model_is_the_flight_stack_code():
    """Boxes all over the image (within 80 degrees of the axis, where the flight stack's
    pinhole ray exists): the same position as its code to 1e-6 m."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        centre = point_at(
            rng.uniform(1, 12),
            math.radians(rng.uniform(-60, 60)),
            math.radians(rng.uniform(-40, 40)),
        )
        box = cube_box(centre)
        ours = localize_boxes(box[None], FIREFLY, SIDE, "flightstack")
        assert ours.position_m[0] == pytest.approx(flight_stack_range(box, SIDE), abs=1e-6)


def test_bearing_at_the_centre_and_near_the_edges_of_a_166_degree_lens():
    """The principal point looks down the axis (azimuth = elevation = 0). The middle of the
    left and right edges are 75.5 and 90.9 degrees off the axis (166 degrees across: the
    principal point is 30 px left of centre), top and bottom 58.9 and 62.6 degrees. Within 85
    degrees every bearing is OpenCV's undistortPoints + K^-1; past 90 degrees (the right
    edge) the bearing still projects back onto its pixel, where a pinhole ray (x, y, 1) points
    the other way."""
    pixels = np.array(
        [
            [FIREFLY.pu, FIREFLY.pv],
            [0, FIREFLY.pv],
            [719.5, FIREFLY.pv],
            [FIREFLY.pu, 0],
            [FIREFLY.pu, 539.5],
            [40, 60],
            [690, 500],
        ]
    )
    rays = FIREFLY.unproject(pixels)
    off_axis = np.degrees(np.arccos(rays[:, 2]))
    assert off_axis[:5] == pytest.approx([0, 75.51, 90.85, 58.92, 62.65], abs=0.01)
    loc = localize_boxes(
        np.array([[FIREFLY.pu - 5, FIREFLY.pv - 5, FIREFLY.pu + 5, FIREFLY.pv + 5]]), FIREFLY, SIDE
    )
    assert loc.azimuth_deg[0] == pytest.approx(0, abs=1e-9)
    assert loc.elevation_deg[0] == pytest.approx(0, abs=1e-9)
    within = off_axis < 85
    undistorted = cv2.fisheye.undistortPoints(pixels[within].reshape(-1, 1, 2), K, D, P=K)
    pinhole = np.c_[undistorted.reshape(-1, 2), np.ones(within.sum())] @ np.linalg.inv(K).T
    pinhole /= np.linalg.norm(pinhole, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((pinhole * rays[within]).sum(1), -1, 1))).max() < 1e-5
    # past 90 degrees: the ray's angle theta maps onto the pixel's distorted radius
    # theta_d = (719.5 - pu) / fu = 1.4962 by theta (1 + k1 theta^2 + ... + k4 theta^8)
    x, y, z = rays[2]
    theta = math.acos(z)
    k1, k2, k3, k4 = FIREFLY.distortion
    theta_d = theta * (1 + k1 * theta**2 + k2 * theta**4 + k3 * theta**6 + k4 * theta**8)
    assert theta_d == pytest.approx((719.5 - FIREFLY.pu) / FIREFLY.fu, abs=1e-9)
    assert x > 0 and y == pytest.approx(0, abs=1e-12) and z < 0


@pytest.mark.parametrize("distance", [1, 2, 3, 5, 7, 10])
def test_on_the_optical_axis_paper_is_right_and_the_flight_stack_short_by_half_the_cube(distance):
    """On the axis the box is the cube's near face, l = 0.5 m at d - l/2, so
    (l/2) / tan(alpha) = d - l/2 for a pinhole: the flight stack's code reads short by
    l/2 = 0.25 m (0.222 at 1 m to 0.245 at 5 m: the lens's barrel distortion narrows the box
    the nearer the drone), the paper's + l/2 gives d (within 3 % at 1 m, 1 % from 2 m), and
    ours, which knows the lens and the bearing, gives d."""
    box = cube_box(np.array([0.0, 0.0, distance]))[None]
    flightstack, paper, cube = (
        float(localize_boxes(box, FIREFLY, SIDE, m).range_m[0]) for m in RANGE_MODELS
    )
    assert paper == pytest.approx(distance, rel=0.03 if distance == 1 else 0.01)
    assert distance - flightstack == pytest.approx(SIDE / 2, abs=0.03)
    assert paper - flightstack == pytest.approx(SIDE / 2)
    assert cube == pytest.approx(distance, rel=1e-6)


def _relative_errors_at_random_bearings(distance: float, n: int = 300) -> dict[str, np.ndarray]:
    """Relative range errors of each model on cubes at random azimuth (+-70 deg) and elevation
    (+-45 deg), those wholly inside the image."""
    rng = np.random.default_rng(int(distance * 10))
    boxes = []
    while len(boxes) < n:
        centre = point_at(
            distance, math.radians(rng.uniform(-70, 70)), math.radians(rng.uniform(-45, 45))
        )
        box = cube_box(centre)
        if box[0] >= 0 and box[1] >= 0 and box[2] < 720 and box[3] < 540:
            boxes.append(box)
    boxes = np.array(boxes)
    return {
        m: (localize_boxes(boxes, FIREFLY, SIDE, m).range_m - distance) / distance
        for m in RANGE_MODELS
    }


@pytest.mark.parametrize("distance", [2, 4, 8])
def test_off_axis_the_box_spans_a_side_face_and_only_the_cube_model_knows(distance):
    """At random bearings the box also spans the cube's side (and top or bottom) face, so it
    is wider than the near face: the flight stack's code reads short by a median 31 % at every
    distance (p90 41-42 %), the paper's by 18 % at 2 m to 28 % at 8 m (its + l/2 matters less
    the farther the drone); the cube model is exact."""
    errors = _relative_errors_at_random_bearings(distance)
    flightstack, paper, cube = (errors[m] for m in RANGE_MODELS)
    assert np.all(flightstack < 0)
    assert 0.29 < -np.median(flightstack) < 0.33
    assert 0.38 < np.percentile(-flightstack, 90) < 0.43
    assert {2: 0.185, 4: 0.247, 8: 0.283}[distance] == pytest.approx(-np.median(paper), abs=0.01)
    assert np.abs(cube).max() < 1e-6


def test_cube_model_removes_the_off_axis_bias_at_1_m():
    """Close up, too: at 1 m the flight stack's code reads a median 30 % short, ours exact."""
    errors = _relative_errors_at_random_bearings(1.0, n=100)
    assert 0.28 < -np.median(errors["flightstack"]) < 0.32
    assert np.abs(errors["cube"]).max() < 1e-6


def test_a_box_without_width_has_no_range():
    loc = localize_boxes(np.array([[100.0, 100, 100, 120]]), FIREFLY, SIDE, "cube")
    assert np.isnan(loc.range_m[0]) and np.isnan(loc.position_m[0]).all()


def test_range_sigma_fit_recovers_a_known_line():
    """Spreads 0.11, 0.15, 0.19 m at 1.5, 2.5, 3.5 m lie on 0.05 + 0.04 d exactly."""
    a, b = fit_range_sigma(np.array([1.5, 2.5, 3.5]), np.array([0.11, 0.15, 0.19]))
    assert (a, b) == (pytest.approx(0.05), pytest.approx(0.04))


def test_range_sigma_fit_keeps_the_offset_non_negative():
    """Spreads 0.1, 0.3, 0.5 at 1, 2, 3 m: the line is -0.1 + 0.2 d, negative below 0.5 m; the
    line through the origin instead: b = (0.1 + 0.6 + 1.5) / (1 + 4 + 9) = 2.2 / 14."""
    a, b = fit_range_sigma(np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.3, 0.5]))
    assert a == 0.0 and b == pytest.approx(2.2 / 14)


def test_noise_fit_on_made_up_errors_with_a_known_answer():
    """Per 1 m bin from 1 to 8 m, 20 errors of +-sigma(d) about the bin centre d, with
    sigma(d) = 0.05 + 0.03 d: each bin's RMS is sigma(d) exactly, so the fit returns a = 0.05,
    b = 0.03. Azimuth errors of +-1.5 deg: the bearing sigma is 1.5 deg."""
    centres = np.arange(1, 8) + 0.5
    true_range = np.repeat(centres, 20)
    signs = np.tile([1.0, -1.0], len(true_range) // 2)
    error = signs * (0.05 + 0.03 * true_range)
    errors = Errors(
        frame=np.arange(len(true_range)),
        true_range_m=true_range,
        range_m=true_range + error,
        range_error_m=error,
        azimuth_error_deg=1.5 * signs,
        elevation_error_deg=np.zeros(len(true_range)),
        bearing_error_deg=np.full(len(true_range), 1.5),
    )
    truth = [TruthFrame(k, BoxXYXY(0, 0, 1, 1), np.zeros(3), r) for k, r in enumerate(true_range)]
    bins = bins_by_range(errors, truth)
    assert [b["range_m"] for b in bins] == [[k, k + 1] for k in range(1, 8)]
    assert all(b["detection_rate"] == 1.0 for b in bins)
    noise = fit_noise(errors, bins)
    assert noise.range_sigma_a_m == pytest.approx(0.05)
    assert noise.range_sigma_b == pytest.approx(0.03)
    assert noise.bearing_sigma_deg == pytest.approx(1.5)
    assert noise.bins_used == 7


def test_matching_takes_iou_or_centre_inside_and_counts_the_rest():
    """Truth 100-140 x 100-120 in frames 0-2. Frame 0: a box at IoU 0.6 (100-124, whole
    height: 24/40) and one far away (a false positive). Frame 1: a loose box 90-170 x 90-130
    (IoU 800/3200 = 0.25) whose centre (130, 110) is inside: matched. Frame 2: a box beside
    it, IoU 0 and centre outside: not matched, a false positive."""
    truth = [
        TruthFrame(k, BoxXYXY(100, 100, 140, 120), np.array([0, 0, 5.0]), 5.0) for k in range(3)
    ]
    detections = {
        0: np.array([[100, 100, 124, 120, 0.9], [400, 400, 420, 420, 0.8]]),
        1: np.array([[90, 90, 170, 130, 0.7]]),
        2: np.array([[150, 100, 190, 120, 0.9]]),
    }
    matches, false_positives = match_truth_frames(truth, detections)
    assert [m.truth.frame for m in matches] == [0, 1]
    assert matches[0].iou == pytest.approx(0.6) and matches[1].iou == pytest.approx(0.25)
    assert false_positives == 2


def test_detection_at_the_image_edge_against_the_centre():
    """A 1000 px wide image: the edge is a centre more than 0.8 x 500 = 400 px from x = 500
    (x < 100 or x > 900). 10 frames at x = 950 (edge), 4 detected; 10 at x = 500, 8 detected;
    one at x = 880 (not the edge), detected: edge 4 / 10 = 0.4, centre 9 / 11, ratio
    0.4 / (9 / 11) = 0.4889. With min_frames 11 the edge's 10 frames are too few: ratio 1."""
    centres = [950.0] * 10 + [500.0] * 10 + [880.0]
    detected = [True] * 4 + [False] * 6 + [True] * 8 + [False] * 2 + [True]
    e = edge_detection(centres, detected, 1000)
    assert (e["edge_frames"], e["centre_frames"]) == (10, 11)
    assert e["edge_rate"] == pytest.approx(0.4) and e["centre_rate"] == pytest.approx(9 / 11)
    assert e["ratio"] == pytest.approx(0.4 / (9 / 11))
    assert edge_detection(centres, detected, 1000, min_frames=11)["ratio"] == 1.0


def test_read_detections_needs_the_source_when_a_file_holds_several(tmp_path):
    path = tmp_path / "detections.jsonl"
    lines = [
        {"source": "a", "frame": 3, "boxes_xyxy_px": [[1, 2, 3, 4]], "scores": [0.9]},
        {"source": "b", "frame": 3, "boxes_xyxy_px": [], "scores": []},
    ]
    path.write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert read_detections(path, "a")[3].tolist() == [[1, 2, 3, 4, 0.9]]
    with pytest.raises(FormatError, match=r"detections\.jsonl: no detections of source 'c'"):
        read_detections(path, "c")
    path.write_text('{"frame": 1}\n')
    with pytest.raises(FormatError, match=r"detections\.jsonl: line 1 is not a detection"):
        read_detections(path)


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    """60 frames at 360x270 (focal 130 px), drone 1.5-8 m away."""
    folder = tmp_path_factory.mktemp("loc") / "flight_000"
    cfg = FlightConfig(frames=60, width=360, height=270, min_range=1.5, max_range=8.0)
    write_flight(folder, cfg, seed=4)
    return folder


def _truth_detections(flight: Path, out: Path) -> int:
    """The truth boxes written as detections.jsonl, as an exact detector would; returns the
    number of in-view frames."""
    doc = json.loads((flight / "truth.json").read_text())
    with out.open("w") as f:
        for frame in doc["frames"]:
            boxes = [frame["box_xyxy"]] if frame["box_xyxy"] else []
            record = {
                "source": "flight",
                "frame": frame["index"],
                "boxes_xyxy_px": boxes,
                "scores": [1.0] * len(boxes),
            }
            f.write(json.dumps(record) + "\n")
    return sum(bool(f["in_view"] and f["box_xyxy"]) for f in doc["frames"])


def test_localize_cli_on_a_synthetic_flight(tmp_path, flight, monkeypatch):
    """Exact boxes from truth: every in-view frame is matched, errors.csv has a row each,
    summary.json has every model by distance, noise.yaml the tracker's sigmas beside the
    flight stack's constants, and the two box plots are PNGs."""
    monkeypatch.chdir(tmp_path)
    in_view = _truth_detections(flight, tmp_path / "detections.jsonl")
    result = CliRunner().invoke(
        cli.app,
        [
            "localize",
            str(next(flight.glob("flight.*"))),
            "--truth",
            str(flight / "truth.json"),
            "--camera",
            str(flight / "camera.yaml"),
            "--detections",
            "detections.jsonl",
            "--name",
            "t",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "localization error by true range" in result.output
    run = tmp_path / "runs" / "localize" / "t"
    rows = list(csv.DictReader((run / "errors.csv").open()))
    assert len(rows) == in_view > 30
    summary = json.loads((run / "summary.json").read_text())
    assert set(summary["bins"]) == set(RANGE_MODELS) and summary["matched"] == in_view
    assert summary["drone_size_m"] == 0.5 and summary["false_positives"] == 0
    for row in rows:  # the csv is the flight stack's model: true + error = estimate
        assert float(row["true_range_m"]) + float(row["range_error_m"]) == pytest.approx(
            float(row["range_m"]), abs=2e-4
        )
    noise = yaml.safe_load((run / "noise.yaml").read_text())
    assert noise["range_model"] == "flightstack" and noise["range_sigma_m"]["a"] >= 0
    constant = noise["flightstack_constant"]
    assert (constant["range_sigma_m"], constant["bearing_sigma_deg"]) == (0.2, 3.0)
    # the detector as `vswarm simulate` flies it: exact boxes, every drone in view detected
    sensor = SensorModel.load(run / "sensor.yaml")
    chosen = summary["bins"]["flightstack"]
    assert sensor.distances == tuple(float(np.mean(b["range_m"])) for b in chosen)
    assert sensor.detection_prob == pytest.approx([1.0] * len(chosen))
    assert sensor.false_positives == 0 and sensor.bearing_std_deg < 2.0
    assert sensor.edge_ratio == summary["edge"]["ratio"]
    first = next(b for b in chosen if b["matched"] >= 3)
    assert sensor.range_bias[chosen.index(first)] == pytest.approx(
        first["range_bias_m"] / float(np.mean(first["range_m"])), abs=1e-9
    )
    for png in ("range_error.png", "bearing_error.png"):
        image = cv2.imread(str(run / png))
        assert image is not None and image.shape[1] > 400
    # exact boxes: the error is the formula's alone; bearings within a degree or two
    overall = summary["overall"]
    assert overall["flightstack"]["bearing_error_deg"]["p90"] < 2.0
    assert abs(overall["paper"]["relative_range_bias"]) < 0.1


def test_localize_cli_passes_its_options_to_the_library(tmp_path, monkeypatch, flight):
    seen = {}

    def fake_run(truth, camera, detections, lcfg, *, inputs):
        seen.update(truth=truth, camera=camera, frames=sorted(detections), lcfg=lcfg)
        raise FormatError("stop here")

    monkeypatch.setattr(cli, "run_localize", fake_run)
    _truth_detections(flight, tmp_path / "d.jsonl")
    result = CliRunner().invoke(
        cli.app,
        [
            "localize",
            "x.mp4",
            "--truth",
            "t.json",
            "--camera",
            "c.yaml",
            "--detections",
            str(tmp_path / "d.jsonl"),
            "--range-model",
            "cube",
            "--drone-size",
            "0.4",
            "--bin",
            "2",
            "--name",
            "n",
        ],
    )
    assert result.exit_code == 1 and "stop here" in result.output
    assert seen["truth"] == Path("t.json") and seen["camera"] == Path("c.yaml")
    assert seen["frames"] == list(range(60))
    lcfg = seen["lcfg"]
    assert (lcfg.range_model, lcfg.drone_size, lcfg.bin_m, lcfg.name) == ("cube", 0.4, 2.0, "n")


def test_localize_cli_wants_weights_or_detections_and_a_known_model(tmp_path):
    runner = CliRunner()
    base = ["localize", "x.mp4", "--truth", "t.json", "--camera", "c.yaml"]
    result = runner.invoke(cli.app, base)
    assert result.exit_code == 1 and "exactly one of --weights and --detections" in result.output
    result = runner.invoke(cli.app, [*base, "--detections", "d", "--range-model", "sphere"])
    assert result.exit_code == 1 and "range_model must be one of" in result.output


def test_a_camera_of_another_resolution_is_refused(tmp_path, flight):
    Camera(720, 540).save(tmp_path / "camera.yaml")
    _truth_detections(flight, tmp_path / "d.jsonl")
    with pytest.raises(ValueError, match=r"camera\.yaml: resolution 720x540"):
        run_localize(
            flight / "truth.json",
            tmp_path / "camera.yaml",
            read_detections(tmp_path / "d.jsonl"),
            LocalizeConfig(project=tmp_path),
        )
