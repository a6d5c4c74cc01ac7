"""``kill -9`` of ``vswarm label`` and ``vswarm train`` at moments chosen by seed, then the same
command again (label) or ``--resume`` (train): nothing lost, nothing twice, no litter.

The kill comes from ``VSWARM_KILL_AT`` (``vswarm_train.faults``): SIGKILL at a named point,
the N-th time it is reached, so a case hits its moment every time instead of racing a timer.
"""

from __future__ import annotations

import csv
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from vswarm_train.files import process_alive
from vswarm_train.formats import read_data_yaml
from vswarm_train.label.dataset import LAYOUT_FOLDERS, flight_paths
from vswarm_train.synth import FlightConfig, write_dataset, write_flight

pytestmark = pytest.mark.faults

PRIME_FRAMES = 50  # prime_seconds 5 at 10 frames/s: the first 50 frames wait for priming
FRAMES = 80  # per flight
MOVES = len(LAYOUT_FOLDERS) + 4  # folders, then annotations, report csv, sheet and settings


def vswarm(args: list[str], cwd: Path, kill_at: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "VSWARM_KILL_AT"}
    if kill_at:
        env["VSWARM_KILL_AT"] = kill_at
    return subprocess.run(
        [sys.executable, "-m", "vswarm_train", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def litter(root: Path) -> list[Path]:
    """Temporary files and folders anywhere under ``root``."""
    return sorted(p for p in root.rglob("*") if p.name.startswith(".tmp-") or p.suffix == ".tmp")


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("kill-flights")
    cfg = FlightConfig(frames=FRAMES, width=320, height=240, distractors=True)
    return [write_flight(root / f"f{k}", cfg, seed=20 + k) for k in range(2)]


def label_args(flights: list[Path], out: Path, overwrite: bool, jobs: int = 1) -> list[str]:
    """One job unless asked: a kill point counts its hits per process."""
    names = [a for k in range(len(flights)) for a in ("--name", f"f{k}")]
    extra = (["--overwrite"] if overwrite else []) + (["--val-flights", "f1"] if names[3:] else [])
    return ["label", *map(str, flights), *names, "--out", str(out), "--jobs", str(jobs), *extra]


def dataset_state(root: Path) -> dict[str, object]:
    """What a dataset holds: data.yaml's splits and, per flight, each image with its label."""
    doc = read_data_yaml(root / "data.yaml")
    flights = {}
    for entry in [*doc["train"], *doc["val"]]:
        name = Path(entry).name
        assert all(p.exists() for p in flight_paths(root, name)), f"flight {name} is not whole"
        images = sorted(p.stem for p in (root / "images" / name).glob("*.png"))
        labels = {p.stem: p.read_text() for p in (root / "labels" / name).glob("*.txt")}
        assert sorted(labels) == images  # every image with its label, each once
        with (root / "report" / f"{name}.csv").open() as f:
            labelled = [int(r["index"]) for r in csv.DictReader(f) if r["status"] == "labelled"]
        assert images == [f"frame_{i:06d}" for i in labelled]
        flights[name] = labels
    return {"train": doc["train"], "val": doc["val"], "flights": flights}


@pytest.fixture(scope="module")
def reference(flights, tmp_path_factory) -> dict[str, object]:
    """The dataset an uninterrupted run writes."""
    out = tmp_path_factory.mktemp("kill-ref") / "ds"
    done = vswarm(label_args(flights, out, overwrite=False), out.parent)
    assert done.returncode == 0, done.stderr
    return dataset_state(out)


# (case, where, how many flights, --overwrite): the seed picks the moment inside the window
LABEL_CASES = [
    ("priming", "label.read", (3, PRIME_FRAMES - 3), 2, True),
    ("mid-flight", "label.read", (PRIME_FRAMES + 5, 2 * FRAMES - 5), 2, True),
    ("moving-into-place", "label.move", (1, 2 * MOVES - 1), 2, True),
    ("moving-without-overwrite", "label.move", (1, MOVES - 1), 1, False),
]


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize(
    ("case", "point", "window", "count", "overwrite"), LABEL_CASES, ids=[c[0] for c in LABEL_CASES]
)
def test_label_killed_then_run_again(
    tmp_path, flights, reference, seed, case, point, window, count, overwrite
):
    """Killed at a seeded moment, the same command again gives the uninterrupted run's
    dataset: every frame once with its label, no half flight, data.yaml listing every flight,
    and no temporary left; the rerun names what it removed."""
    out = tmp_path / "ds"
    args = label_args(flights[:count], out, overwrite)
    hit = random.Random(seed).randint(*window)
    killed = vswarm(args, tmp_path, kill_at=f"{point}:{hit}")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    left = [p for p in litter(out) if p.parent == out]
    assert left  # the killed run's flight folder, at least
    again = vswarm(args, tmp_path)
    assert again.returncode == 0, again.stderr
    warnings = " ".join(again.stderr.split())  # rich wraps long lines
    assert all(p.name in warnings for p in left), (left, again.stderr)
    assert litter(out) == []
    state = dataset_state(out)
    expected = (
        reference
        if count == 2
        else {"train": ["images/f0"], "val": [], "flights": {"f0": reference["flights"]["f0"]}}
    )
    assert state == expected


def test_label_with_two_jobs_a_worker_killed_then_run_again(tmp_path, flights, reference):
    """Two flights in two processes, each killed (SIGKILL) at its 60th frame read, past
    priming: the command exits 1 saying a labelling process died and what to do; the same
    command again gives the uninterrupted run's dataset and leaves no temporary."""
    out = tmp_path / "ds"
    args = label_args(flights, out, overwrite=False, jobs=2)
    killed = vswarm(args, tmp_path, kill_at="label.read:60")
    message = " ".join(killed.stderr.split())
    assert killed.returncode == 1, killed.stderr
    assert "died (killed, or out of memory)" in message and "run the same command" in message
    again = vswarm(args, tmp_path)
    assert again.returncode == 0, again.stderr
    assert litter(out) == [] and dataset_state(out) == reference


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads /proc (Linux)")
def test_label_killed_with_its_workers_then_run_again(tmp_path, flights, reference):
    """`kill -9` of a `vswarm label --jobs 2` while its workers label: the workers die with
    it (none goes on writing into the dataset), and the same command again gives the
    uninterrupted run's dataset."""
    out = tmp_path / "ds"
    args = label_args(flights, out, overwrite=False, jobs=2)
    env = {k: v for k, v in os.environ.items() if k != "VSWARM_KILL_AT"}
    cmd = [sys.executable, "-m", "vswarm_train", *args]
    parent = subprocess.Popen(cmd, cwd=tmp_path, env=env, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (out.exists() and any(p.name.startswith(".tmp-") for p in out.iterdir())):
        assert parent.poll() is None and time.monotonic() < deadline, "no flight was started"
        time.sleep(0.05)
    workers = _children(parent.pid)
    assert len(workers) >= 2  # two workers (and spawn's resource tracker)
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    while any(process_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(process_alive(w) for w in workers)
    again = vswarm(args, tmp_path)
    assert again.returncode == 0, again.stderr
    assert litter(out) == [] and dataset_state(out) == reference


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kill-tiny")
    return write_dataset(
        root, 10, 2, FlightConfig(width=160, height=120, min_range=1.5, max_range=3)
    )


EPOCHS = 3


def train_args(data: Path) -> list[str]:
    return [
        "train",
        "--data",
        str(data),
        "--epochs",
        str(EPOCHS),
        "--batch",
        "4",
        "--img",
        "128",
        "--workers",
        "0",
        "--name",
        "k",
        "--hyp-set",
        "warmup_iterations=2",
    ]


def results(run: Path) -> list[dict[str, str]]:
    with (run / "results.csv").open() as f:
        return [{k: v for k, v in r.items() if k != "time"} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def straight(tiny, tmp_path_factory) -> list[dict[str, str]]:
    cwd = tmp_path_factory.mktemp("kill-straight")
    done = vswarm(train_args(tiny), cwd)
    assert done.returncode == 0, done.stderr
    return results(cwd / "runs" / "train" / "k")


def _batches_per_epoch(tiny: Path) -> int:
    doc = yaml.safe_load(tiny.read_text())
    train_images = list((Path(doc["path"]) / doc["train"][0]).glob("*.png"))
    return -(-len(train_images) // 4)


# (case, point, window of the hit given the batches per epoch, the epoch the resume starts
# at given the hit: None where no checkpoint is complete yet)
TRAIN_CASES = [
    ("mid-epoch-1", "train.batch", lambda b: (1, b - 1), lambda hit: None),
    ("mid-epoch-2", "train.batch", lambda b: (b + 1, 2 * b - 1), lambda hit: 2),
    ("writing-last.pt", "replace:last.pt", lambda b: (2, 3), lambda hit: hit),
    ("writing-best.pt", "replace:best.pt", lambda b: (1, 1), lambda hit: None),
]


@pytest.mark.parametrize(
    ("case", "point", "window", "resumes_at"), TRAIN_CASES, ids=[c[0] for c in TRAIN_CASES]
)
def test_train_killed_then_resumed(tmp_path, tiny, straight, case, point, window, resumes_at):
    """Killed mid-epoch or while a checkpoint is written, ``--resume`` starts after the last
    complete checkpoint (from the first epoch if there is none yet), removes and names the
    killed write's temporary file, and ends with the uninterrupted run's results.csv (each
    epoch once), a best.pt and the last epoch in last.pt."""
    hit = random.Random(case).randint(*window(_batches_per_epoch(tiny)))
    killed = vswarm(train_args(tiny), tmp_path, kill_at=f"{point}:{hit}")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    run = tmp_path / "runs" / "train" / "k"
    left = litter(run)
    resumed = vswarm(["train", "--resume", str(run), "--workers", "0"], tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    log = " ".join((resumed.stdout + resumed.stderr).split())
    start = resumes_at(hit)
    if start is None:
        assert "no checkpoint yet; the run starts again from its first epoch" in log
    else:
        assert f"resuming {run} at epoch {start}" in log
    assert all(p.name in log for p in left), (left, log)
    assert litter(run) == []
    rows = results(run)
    assert [r["epoch"] for r in rows] == [str(e) for e in range(EPOCHS)]
    for x, y in zip(straight, rows, strict=True):
        for k in x:
            assert float(x[k] or 0) == pytest.approx(float(y[k] or 0), rel=1e-4, abs=1e-6), k
    assert (run / "weights" / "best.pt").exists()
    assert torch.load(run / "weights" / "last.pt", weights_only=True)["epoch"] == EPOCHS - 1
