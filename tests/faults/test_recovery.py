"""Recovery: what a killed process leaves is known by the pid in its name and removed by the
next run; a resume falls back on the checkpoint before an unreadable last.pt."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from vswarm_train.checkpoints import load_checkpoint
from vswarm_train.files import _zombie, remove_stale_temporaries, stale_temporaries
from vswarm_train.formats import FormatError, read_data_yaml, write_data_yaml
from vswarm_train.label.dataset import flight_paths, recover_dataset
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import Hyp, TrainConfig, train

pytestmark = pytest.mark.faults


@pytest.fixture(scope="module")
def dead_pid() -> int:
    """The pid of a process that has ended."""
    done = subprocess.Popen(["true"])
    done.wait()
    return done.pid


def test_temporaries_of_dead_processes_are_found_by_their_pid(tmp_path, dead_pid):
    """An atomic write's ``.<name>.<pid>.<random>.tmp`` and a flight's ``.tmp-<flight>-<pid>``
    are litter when their process is gone; a live process's (here the parent's) and files of
    other names are left alone."""
    live = os.getppid()
    (tmp_path / f".best.pt.{dead_pid}.x1y2.tmp").write_bytes(b"half")
    (tmp_path / f".tmp-flight-a-{dead_pid}").mkdir()
    (tmp_path / f".tmp-flight-a-{dead_pid}" / "frame.png").write_bytes(b"x")
    (tmp_path / f".last.pt.{live}.abcd.tmp").write_bytes(b"writing")
    (tmp_path / f".tmp-flight-b-{live}").mkdir()
    (tmp_path / "data.yaml").write_text("train: []\n")
    (tmp_path / "notes.tmp").write_text("mine")
    expected = [tmp_path / f".best.pt.{dead_pid}.x1y2.tmp", tmp_path / f".tmp-flight-a-{dead_pid}"]
    assert stale_temporaries(tmp_path) == sorted(expected)
    assert remove_stale_temporaries(tmp_path) == sorted(expected)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f".last.pt.{live}.abcd.tmp", f".tmp-flight-b-{live}", "data.yaml", "notes.tmp"]
    )


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_a_zombie_is_a_process_that_is_gone(tmp_path):
    """A process that has exited but is not yet reaped (a zombie: a killed `vswarm label`'s
    worker until init reaps it, which under load can take longer than the command run again
    takes to start) still answers signal 0; its temporaries are litter all the same, or the
    run again keeps them (tests/faults/test_kill.py saw this under the full suite)."""
    zombie = subprocess.Popen(["true"])
    deadline = time.monotonic() + 10
    while not _zombie(zombie.pid):
        assert time.monotonic() < deadline, "the child never exited"
        time.sleep(0.01)
    try:
        (tmp_path / f".tmp-flight-a-{zombie.pid}").mkdir()
        assert stale_temporaries(tmp_path) == [tmp_path / f".tmp-flight-a-{zombie.pid}"]
    finally:
        zombie.wait()


def _flight(root: Path, name: str, parts: int | None = None) -> None:
    """Flight ``name``'s files, all of them or the first ``parts`` (a half-done move)."""
    for path in flight_paths(root, name)[:parts]:
        if path.suffix:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(name)
        else:
            path.mkdir(parents=True)
            (path / "frame_000000.txt").write_text("0 0.5 0.5 0.1 0.1\n")


def test_recover_dataset_removes_what_a_killed_labeller_half_wrote(tmp_path, dead_pid):
    """Dataset with flights a (whole, listed), b (half moved by a killed --overwrite run: listed
    from before), c (whole but never merged), d (whole, listed; its killed run had moved it and
    merged before dying). After recovery: a and d untouched, b and c gone, b dropped from
    data.yaml, no temporary left; one message per repair."""
    root = tmp_path / "ds"
    for name in ("a", "c", "d"):
        _flight(root, name)
    _flight(root, "b", parts=2)
    write_data_yaml(root / "data.yaml", root, ["images/a", "images/b"], ["images/d"])
    for name in ("b", "c", "d"):
        (root / f".tmp-{name}-{dead_pid}").mkdir()
    (root / f".data.yaml.{dead_pid}.zz.tmp").write_text("half")
    messages = recover_dataset(root)
    assert all(p.exists() for n in ("a", "d") for p in flight_paths(root, n))
    assert not any(p.exists() for n in ("b", "c") for p in flight_paths(root, n))
    doc = read_data_yaml(root / "data.yaml")
    assert (doc["train"], doc["val"]) == (["images/a"], ["images/d"])
    assert not [p for p in root.iterdir() if ".tmp" in p.name]
    assert len(messages) == 4 + 2  # four temporaries, two flights
    assert any("flight 'b' was half written" in m for m in messages)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rec-tiny")
    return write_dataset(
        root, 10, 2, FlightConfig(width=160, height=120, min_range=1.5, max_range=3)
    )


def _stopped_after(tiny: Path, tmp_path: Path, epochs_done: int) -> Path:
    """A 3-epoch run stopped (SIGINT) after ``epochs_done`` epochs."""

    def stop(message: str) -> None:
        if message.startswith(f"epoch {epochs_done}/"):
            signal.raise_signal(signal.SIGINT)

    cfg = TrainConfig(data=tiny, epochs=3, batch=4, img=128, workers=0, project=tmp_path, name="r")
    return train(cfg, Hyp(warmup_iterations=2), log=stop).run_dir


def test_resume_falls_back_on_the_checkpoint_before_an_unreadable_last_pt(tiny, tmp_path):
    """last.pt cut in half (a full disk, a copy cut short): --resume warns in one line and goes
    on from last.prev.pt, the epoch before; results.csv ends with each epoch once."""
    run = _stopped_after(tiny, tmp_path, 2)
    last = run / "weights" / "last.pt"
    assert load_checkpoint(last)["epoch"] == 1
    assert load_checkpoint(run / "weights" / "last.prev.pt")["epoch"] == 0
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    said: list[str] = []
    done = train(TrainConfig(resume=run, workers=0), log=said.append)
    warnings = [m for m in said if m.startswith("warning:")]
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert f"{last}: not a checkpoint" in warnings[0]
    assert "resuming from" in warnings[0] and "last.prev.pt (epoch 1)" in warnings[0]
    assert f"resuming {run} at epoch 2" in said
    assert done.last_epoch["epoch"] == 2
    with (run / "results.csv").open() as f:
        assert [r["epoch"] for r in csv.DictReader(f)] == ["0", "1", "2"]


def test_resume_with_no_readable_checkpoint_names_last_pt(tiny, tmp_path):
    """The run's only checkpoint cut short: the error names it, says it cannot resume and what
    to do instead (train again, or from the best.pt beside it)."""
    run = _stopped_after(tiny, tmp_path, 1)
    last = run / "weights" / "last.pt"
    last.write_bytes(b"cut")
    assert not (run / "weights" / "last.prev.pt").exists()  # one epoch: nothing before it
    with pytest.raises(FormatError, match=r"last\.pt: not a checkpoint of plain tensors") as e:
        train(TrainConfig(resume=run, workers=0))
    assert "only checkpoint, cut short or damaged" in str(e.value)
    assert f"train it again, or from its best weights: `weights` {run / 'weights' / 'best.pt'}" in (
        str(e.value)
    )
