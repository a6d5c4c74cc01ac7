"""The flight stack's tracker and flocking against hand-worked cases, the sensor's geometry, and
the simulation: seeded runs identical twice, and the paper's figures with an ideal sensor."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from vswarm_train import cli, cli_swarm
from vswarm_train.demo import flock_lines
from vswarm_train.swarm.flocking import FlockingConfig, limit_speed, migration, reynolds, route
from vswarm_train.swarm.phd import (
    TRACKERS,
    GmPhdFilter,
    TrackerConfig,
    mahalanobis,
    merge_groups,
    to_polar,
)
from vswarm_train.swarm.report import SimulateConfig, SimulateReport, run_simulate
from vswarm_train.swarm.sensor import (
    SENSORS,
    SensorModel,
    in_view,
    measure,
    measure_flock,
    still_detections,
)
from vswarm_train.swarm.simulate import SimConfig, fly, summary

DT = 0.1


def _scan(*xy) -> np.ndarray:
    return to_polar(np.array(xy, float).reshape(-1, 2))


def test_one_static_target_is_tracked_at_once_without_clutter():
    """The flight stack's filter (no clutter): a measurement's own birth component, alone,
    takes the whole weight, w = p_d w q / (0 + p_d w q) = 1: a track at the first scan, where
    the drone is, and it stays one track."""
    f = GmPhdFilter(TRACKERS["flightstack"])
    tracks = f.step(_scan((5, 0)), np.zeros(2), DT)
    assert len(tracks) == 1 and tracks[0, :2] == pytest.approx([5, 0], abs=1e-6)
    assert f.w.max() == pytest.approx(1.0)
    for _ in range(20):
        tracks = f.step(_scan((5, 0)), np.zeros(2), DT)
    assert len(tracks) == 1 and tracks[0, :2] == pytest.approx([5, 0], abs=0.05)


def test_a_birth_under_the_papers_clutter_takes_scans_to_become_a_track():
    """The paper's clutter intensity 0.01 per m^2 and p_d 0.9: the first scan's birth weight
    1e-6 becomes 0.9 1e-6 q / (0.01 + 0.9 1e-6 q), q the Gaussian at its mean: for a drone at
    (5, 0) and the birth covariance I, S = H I H' + R = diag(1 + 0.2^2, 1 / 25 + (3 deg)^2) =
    diag(1.04, 0.04274), q = 1 / (2 pi sqrt(1.04 x 0.04274)) = 0.7550: w = 6.795e-5; no track
    yet. With p_s 1 and
    the covariance shrinking each scan, it is a track within five scans."""
    f = GmPhdFilter(TRACKERS["paper"])
    assert len(f.step(_scan((5, 0)), np.zeros(2), DT)) == 0
    s = np.array([1.04, 1 / 25 + math.radians(3) ** 2])
    q = 1 / (2 * math.pi * math.sqrt(s.prod()))
    assert f.w.max() == pytest.approx(0.9e-6 * q / (0.01 + 0.9e-6 * q), rel=1e-3)
    assert f.w.max() == pytest.approx(6.795e-5, rel=1e-3)
    found = [len(f.step(_scan((5, 0)), np.zeros(2), DT)) for _ in range(4)]
    assert found[-1] == 1


def test_clutter_alone_gives_no_track():
    """A scan of three false measurements in new places each step, under the paper's clutter
    intensity: every birth stays far below 0.5, so no track is ever reported."""
    rng = np.random.default_rng(0)
    f = GmPhdFilter(TRACKERS["paper"])
    for _ in range(50):
        xy = rng.uniform(-10, 10, (3, 2))
        assert len(f.step(to_polar(xy), np.zeros(2), DT)) == 0


def test_a_miss_drops_the_track_for_that_scan():
    """p_d 1 (the code): a scan without the drone leaves weight (1 - 1) w = 0, so the track is
    gone at once and born again, at weight 1, from the next measurement. p_d 0.9 (the paper):
    (1 - 0.9) x 1 = 0.1 < 0.5, no track that scan either; the next scan brings it back."""
    for name in ("flightstack", "paper"):
        f = GmPhdFilter(TRACKERS[name])
        for _ in range(10):
            f.step(_scan((4, 3)), np.zeros(2), DT)
        assert len(f.step(_scan(), np.zeros(2), DT)) == 0, name
        assert len(f.step(_scan((4, 3)), np.zeros(2), DT)) == 1, name


def test_two_targets_crossing_keep_two_tracks():
    """Two drones 4 m apart in range, moving across the field of view in opposite directions
    at 1 m/s, crossing in bearing: two tracks before and after, each within 0.3 m."""
    f = GmPhdFilter(TrackerConfig())
    for k in range(60):
        t = k * DT
        a, b = np.array([3.0, -3 + t]), np.array([7.0, 3 - t])
        tracks = f.step(_scan(a, b), np.zeros(2), DT)
    assert len(tracks) == 2
    for truth in (a, b):
        assert np.linalg.norm(tracks[:, :2] - truth, axis=1).min() < 0.3


def test_egomotion_keeps_a_static_target_in_place():
    """The drone flies at 1 m/s along x past a drone hovering at (5, 2) in the world: with its
    velocity as the control input the filter predicts the relative position 0.1 m nearer each
    scan, so the track's velocity stays near (-1, 0) relative and its position on the truth."""
    f = GmPhdFilter(TrackerConfig())
    own = np.array([1.0, 0.0])
    for k in range(30):
        rel = np.array([5.0 - k * DT, 2.0])
        tracks = f.step(_scan(rel), own, DT)
    assert tracks[0, :2] == pytest.approx(rel, abs=0.05)


def _greedy_groups(reach: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The flight stack's merge as its loop: the first ungrouped component heads a group of
    every ungrouped one it reaches, then the next."""
    J = len(valid)
    group = np.where(valid, -1, J)
    for j in range(J):
        if group[j] < 0:
            group[(group < 0) & reach[j]] = j
    return group


def test_merge_groups_are_the_greedy_loops():
    """Components 0-3, heaviest first, each reaching itself and the next (a chain): 0 heads
    a group and takes 1; 1 is taken, so it heads nothing and 2, reached only by 1, heads a
    group of 2 and 3. Groups [0, 0, 2, 2], not the [0, 0, 0, 0] of joining the chain up,
    nor [0, 0, 1, 1] of a group per reacher. A padded slot (valid False) is in none (J, 5).
    Then random gates (asymmetric, as each head's covariance gates) against the loop."""
    chain = np.eye(5, dtype=bool) | np.eye(5, k=1, dtype=bool)
    valid = np.array([True, True, True, True, False])
    assert merge_groups(chain[None], valid[None])[0].tolist() == [0, 0, 2, 2, 5]
    rng = np.random.default_rng(0)
    reach = (rng.random((20, 30, 30)) < 0.15) | np.eye(30, dtype=bool)
    valid = np.arange(30)[None] < rng.integers(0, 31, (20, 1))
    expected = [_greedy_groups(r, v) for r, v in zip(reach, valid, strict=True)]
    assert np.array_equal(merge_groups(reach, valid), np.stack(expected))


def test_mahalanobis_is_the_gate_of_each_heads_covariance():
    """gap[j, i] = (m_i - m_j)' P_j^-1 (m_i - m_j): with P_0 = diag(1, 4, 1, 1) and m_1 - m_0
    = (0, 2, 0, 0), 2^2 / 4 = 1 from component 0; with P_1 = I, 4 from component 1; 0 on
    the diagonal. And random mixtures against the difference form."""
    m = np.zeros((1, 2, 4))
    m[0, 1, 1] = 2.0
    P = np.stack([np.diag([1.0, 4.0, 1.0, 1.0]), np.eye(4)])[None]
    assert mahalanobis(m, P)[0] == pytest.approx(np.array([[0.0, 1.0], [4.0, 0.0]]), abs=1e-12)
    rng = np.random.default_rng(1)
    m = rng.normal(0, 3, (3, 7, 4))
    A = rng.normal(0, 0.5, (3, 7, 4, 4))
    P = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(4)
    d = m[:, None] - m[:, :, None]
    direct = np.einsum("njia,njab,njib->nji", d, np.linalg.inv(P), d)
    assert mahalanobis(m, P) == pytest.approx(direct, rel=1e-9, abs=1e-9)


def test_the_flocks_commands_are_each_drones():
    """Commands for drones side by side (padded tracks masked out) are those of each drone
    alone: reynolds, migration and the speed limit over a leading axis."""
    cfg = FlockingConfig()
    drones = [np.array([[2.0, 0.0], [0.0, 3.0]]), np.zeros((0, 2)), np.array([[1.0, 1.0]])]
    tracks = np.zeros((3, 2, 2))
    live = np.zeros((3, 2), bool)
    for i, t in enumerate(drones):
        tracks[i, : len(t)], live[i, : len(t)] = t, True
    tracks[1, 0] = (1.0, 0.0)  # padding with a value: the mask keeps it out
    alone = np.stack([reynolds(t, cfg) for t in drones])
    assert reynolds(tracks, cfg, mask=live) == pytest.approx(alone)
    to_wp = np.array([[3.0, 4.0], [0.0, 0.0]])
    assert migration(to_wp, cfg) == pytest.approx(np.array([[0.6, 0.8], [0.0, 0.0]]))
    assert limit_speed(np.array([[3.0, 4.0], [0.1, 0.0]]), 0.5) == pytest.approx(
        np.array([[0.3, 0.4], [0.1, 0.0]])
    )


def test_a_flocks_measurements_are_each_drones():
    """measure_flock draws for every drone at once; each drone's list holds its own
    neighbours (with the ideal sensor, exactly those of ``measure`` alone) followed by its
    false detections (ranges in [0.5 m, the perception radius])."""
    positions = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0], [-2.0, -2.0]])
    others = [np.delete(positions, i, 0) - positions[i] for i in range(4)]
    ideal = [measure(rel, SENSORS["ideal"], np.random.default_rng(0), 10.0) for rel in others]
    flock = measure_flock(positions, SENSORS["ideal"], np.random.default_rng(0), 10.0)
    assert len(flock) == 4
    for a, b in zip(flock, ideal, strict=True):
        assert np.array_equal(a, b)
    noisy = dataclasses.replace(SENSORS["ideal"], false_positives=2.0)
    flock = measure_flock(positions, noisy, np.random.default_rng(0), 10.0)
    for z, own in zip(flock, ideal, strict=True):
        assert np.array_equal(z[: len(own)], own)
        assert (z[len(own) :, 0] >= 0.5).all() and (z[len(own) :, 0] <= 10.0).all()
    assert sum(len(z) - len(own) for z, own in zip(flock, ideal, strict=True)) > 0


def test_reynolds_hand_worked():
    """k_sep 7, k_coh 1: a neighbour at distance d along x gives -7 / d + d: zero at
    d = sqrt(7) = 2.646 m, a push away nearer (d 1: -6), a pull farther (d 4: 4 - 1.75 =
    2.25); beyond the perception radius (10 m) nothing. Migration is k_mig along the
    waypoint; the sum is capped at 0.5 m/s."""
    cfg = FlockingConfig()
    assert reynolds(np.array([[math.sqrt(7), 0]]), cfg) == pytest.approx([0, 0], abs=1e-12)
    assert reynolds(np.array([[1.0, 0]]), cfg) == pytest.approx([-6, 0])
    assert reynolds(np.array([[4.0, 0]]), cfg) == pytest.approx([2.25, 0])
    assert reynolds(np.array([[11.0, 0]]), cfg) == pytest.approx([0, 0])
    two = np.array([[2.0, 0], [0, 2.0]])  # mean of -7 r / |r|^2 and of r
    assert reynolds(two, cfg) == pytest.approx([-1.75 + 1, -1.75 + 1])
    assert migration(np.array([3.0, 4.0]), cfg) == pytest.approx([0.6, 0.8])
    assert limit_speed(np.array([3.0, 4.0]), 0.5) == pytest.approx([0.3, 0.4])
    assert len(route("circle")) == 12 and np.linalg.norm(route("circle"), axis=1) == pytest.approx(
        5
    )


def test_cameras_see_every_bearing_and_a_nearer_drone_hides_one_behind():
    """Four 166-degree cameras 90 degrees apart: every bearing is in view, those 7 to 83
    degrees off an axis in two. A drone right behind another (same bearing, farther) is not
    measured; with the ideal sensor the others are measured exactly."""
    views = in_view(np.radians(np.arange(-180, 180, 1.0))).sum(1)
    assert views.min() >= 1 and views.max() == 2
    assert in_view(np.radians(np.array([45.0])))[0].tolist() == [True, True, False, False]
    rng = np.random.default_rng(0)
    z = measure(np.array([[3.0, 0.0], [6.0, 0.0], [0.0, 4.0]]), SENSORS["ideal"], rng, 10.0)
    assert sorted(z[:, 0].round(6).tolist()) == [3.0, 4.0]  # the drone at 6 m is hidden


def test_a_view_edge_thins_the_second_detection_of_the_overlap():
    """The edge is beyond 0.8 x 83 = 66.4 degrees off a camera's axis. A drone at bearing 75:
    75 off camera 0 (the edge), 15 off camera 90 (its centre): two detections, one with
    edge_ratio 0. At bearing 45 (45 off both, neither's edge) two either way."""
    blind_edges = dataclasses.replace(SENSORS["ideal"], edge_ratio=0.0)
    for bearing, expected in ((75.0, (2, 1)), (45.0, (2, 2))):
        rel = 3.0 * np.array([[math.cos(math.radians(bearing)), math.sin(math.radians(bearing))]])
        counts = [
            len(measure(rel, s, np.random.default_rng(0), 10.0))
            for s in (SENSORS["ideal"], blind_edges)
        ]
        assert tuple(counts) == expected, bearing


def test_still_false_positives_stay_and_the_tracker_takes_them_for_neighbours():
    """A still thing (a lamp) is drawn once per flight: none without the setting (and no
    draw from the generator), else the same [range, bearing] in every scan of its drone,
    ranges in [0.5 m, the perception radius]. Three drones with one still thing each on
    average (0.25 per camera) fly with false tracks most of the time: the tracker confirms
    what comes back every frame. Without them, none."""
    rng = np.random.default_rng(0)
    assert still_detections(SENSORS["ideal"], 3, rng, 10.0) is None
    assert rng.random() == np.random.default_rng(0).random()
    lamp = dataclasses.replace(SENSORS["ideal"], still_false_positives=0.25)
    still = still_detections(lamp, 3, np.random.default_rng(0), 10.0)
    assert len(still) == 3 and sum(map(len, still)) > 0
    assert all(((z[:, 0] >= 0.5) & (z[:, 0] <= 10.0)).all() for z in still)
    positions = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    for frame in range(2):
        flock = measure_flock(positions, lamp, np.random.default_rng(frame), 10.0, still)
        for z, own in zip(flock, still, strict=True):
            assert np.array_equal(z[len(z) - len(own) :], own)
    sim = SimConfig(agents=3, minutes=0.5)
    with_lamps = fly(sim, lamp, TRACKERS["paper"], FlockingConfig(), seed=0)
    without = fly(sim, SENSORS["ideal"], TRACKERS["paper"], FlockingConfig(), seed=0)
    assert without.false_tracks.sum() == 0
    assert with_lamps.false_tracks.mean() > 0.5


def test_sensor_file_round_trip(tmp_path):
    sensor = SensorModel(
        (1.0, 5.0, 10.0), (1.0, 0.9, 0.5), (0.0, 0.05, 0.1), (0.02, 0.05, 0.1), edge_ratio=0.7
    )
    sensor.save(tmp_path / "sensor.yaml")
    assert SensorModel.load(tmp_path / "sensor.yaml") == sensor


def test_a_seeded_run_is_identical_twice():
    cfg = SimConfig(agents=3, route="rectangle", minutes=0.2)
    a = fly(cfg, SENSORS["paper"], TRACKERS["paper"], FlockingConfig(), seed=4)
    b = fly(cfg, SENSORS["paper"], TRACKERS["paper"], FlockingConfig(), seed=4)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.tracks, b.tracks)
    c = fly(cfg, SENSORS["paper"], TRACKERS["paper"], FlockingConfig(), seed=5)
    assert not np.array_equal(a.positions, c.positions)


def test_ideal_sensor_flies_like_the_paper_on_the_linear_route():
    """Three agents, the ideal sensor and the paper's tracker on the linear route for the
    paper's 2.5 min: minimum and mean inter-agent distance within 30 % of the paper's 1.82 /
    2.42 m (measured: 1.54 / 2.51 with seed 0), nobody closer than 1 m."""
    cfg = SimConfig(agents=3, route="linear")
    f = fly(cfg, SENSORS["ideal"], TRACKERS["paper"], FlockingConfig(), seed=0)
    s = summary(f, 10.0)
    assert s["min_distance"] == pytest.approx(1.82, rel=0.3)
    assert s["mean_distance"] == pytest.approx(2.42, rel=0.3)
    assert s["seconds_below_1m"] == 0 and s["collisions"] == 0


def test_simulate_writes_its_run(tmp_path):
    """Two sensors (a preset and a sensor.yaml) over two seeds: summary.json holds each seed's
    figures and their mean and sd side by side, the steps CSV a row per agent and step, the
    plots and the video open."""
    measured = SensorModel((1.0, 10.0), (0.9, 0.5), (0.0, 0.1), (0.05, 0.1), 2.0, 0.1, 0.1)
    measured.save(tmp_path / "mine.yaml")
    sim = SimConfig(agents=3, minutes=0.1)
    cfg = SimulateConfig(seeds=2, project=tmp_path / "runs", name="s")
    report = run_simulate(["ideal", str(tmp_path / "mine.yaml")], sim, cfg)
    run = tmp_path / "runs" / "s"
    doc = json.loads((run / "summary.json").read_text())
    assert set(doc["sensors"]) == {"ideal", "mine"}
    assert doc == json.loads(json.dumps(report.summary))
    mine = doc["sensors"]["mine"]
    assert len(mine["seeds"]) == 2 and SensorModel(**_tuples(mine["sensor"])) == measured
    values = [r["min_distance"] for r in mine["seeds"]]
    assert mine["mean"]["min_distance"] == pytest.approx(np.mean(values))
    assert mine["sd"]["min_distance"] == pytest.approx(np.std(values, ddof=1))
    rows = list(csv.DictReader((run / "steps_mine.csv").open()))
    assert len(rows) == sim.steps * 3 and {"x", "tracks", "nearest_m"} <= set(rows[0])
    for png in ("trajectories.png", "distances.png"):
        assert cv2.imread(str(run / png)) is not None
    video = cv2.VideoCapture(str(next(run.glob("flock.*"))))
    assert video.read()[0]
    # make demo's summary reads it: a line per sensor, with the figures of summary.json
    lines = flock_lines(doc)
    assert lines[0].startswith("a flock of 3 (linear route, 2 seeds")
    ideal = doc["sensors"]["ideal"]
    assert lines[1].startswith(
        f"  ideal: minimum distance {ideal['mean']['min_distance']:.2f} +- "
        f"{ideal['sd']['min_distance']:.2f} m"
    )
    assert lines[2].startswith("  mine: ")


def test_sensor_files_keep_their_own_names(tmp_path):
    """Two `vswarm localize` runs each write sensor.yaml: compared in one simulate run they
    are named by their run folders (first, second), each keeping its own figures, not one
    "sensor" that the second overwrites. Two files that still share a name are refused,
    naming both, before anything flies."""
    for run, p_d in (("first", 1.0), ("second", 0.2)):
        folder = tmp_path / "localize" / run
        folder.mkdir(parents=True)
        dataclasses.replace(SENSORS["ideal"], detection_prob=(p_d, p_d)).save(
            folder / "sensor.yaml"
        )
    files = [str(tmp_path / "localize" / r / "sensor.yaml") for r in ("first", "second")]
    sim = SimConfig(agents=3, minutes=0.1)
    cfg = SimulateConfig(seeds=1, project=tmp_path / "runs", name="s", video=False)
    doc = run_simulate(files, sim, cfg).summary
    assert list(doc["sensors"]) == ["first", "second"]
    assert [doc["sensors"][r]["sensor"]["detection_prob"][0] for r in ("first", "second")] == [
        1.0,
        0.2,
    ]
    assert (tmp_path / "runs" / "s" / "steps_second.csv").is_file()
    (tmp_path / "other" / "first").mkdir(parents=True)
    SENSORS["ideal"].save(tmp_path / "other" / "first" / "sensor.yaml")
    clash = [files[0], str(tmp_path / "other" / "first" / "sensor.yaml")]
    cfg = SimulateConfig(seeds=1, project=tmp_path / "runs", name="t", video=False)
    with pytest.raises(ValueError, match="both named 'first'") as e:
        run_simulate(clash, sim, cfg)
    assert clash[1] in str(e.value) and not (tmp_path / "runs" / "t").exists()


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def test_cli_simulate_passes_its_options(monkeypatch, tmp_path):
    seen = {}

    def fake(sensors, sim, cfg, **kwargs):
        seen.update(sensors=sensors, sim=sim, cfg=cfg)
        row = dict.fromkeys(
            (
                "min_distance",
                "mean_distance",
                "seconds_below_1m",
                "collisions",
                "track_loss",
                "false_tracks_per_agent_step",
                "order",
            ),
            0.0,
        )
        summary = {
            "settings": {"agents": 10, "route": "circle", "seeds": 3, "tracker": "x"},
            "sensors": {"ideal": {"mean": row, "sd": row}},
        }
        return SimulateReport(tmp_path, summary)

    monkeypatch.setattr(cli_swarm, "run_simulate", fake)
    args = [
        "simulate",
        "--sensor",
        "ideal",
        "--sensor",
        "paper",
        "--agents",
        "10",
        "--route",
        "circle",
        "--seeds",
        "3",
        "--tracker",
        "flightstack",
        "--name",
        "x",
        "--no-video",
    ]
    result = CliRunner().invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    assert seen["sensors"] == ["ideal", "paper"]
    assert (seen["sim"].agents, seen["sim"].route) == (10, "circle")
    assert (seen["cfg"].seeds, seen["cfg"].tracker, seen["cfg"].video) == (3, "flightstack", False)
    bad = CliRunner().invoke(cli.app, ["simulate", "--route", "zigzag"])
    assert bad.exit_code == 1
    assert "route must be one of linear, rectangle, circle (got 'zigzag')" in bad.output
    monkeypatch.undo()  # the library's own check: a sensor file that is not there
    bad = CliRunner().invoke(cli.app, ["simulate", "--sensor", str(tmp_path / "no.yaml")])
    assert bad.exit_code == 1 and "no such sensor file" in bad.output
