"""Four ``vswarm label`` processes writing different flights into one dataset at once: each
merges ``data.yaml`` under a lock on the dataset folder, so none loses another's flight."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vswarm_train.formats import read_data_yaml
from vswarm_train.synth import FlightConfig, write_flight

pytestmark = pytest.mark.faults

WRITERS = 4
ROUNDS = 10


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("concurrent")
    cfg = FlightConfig(frames=40, width=160, height=120)
    return [write_flight(root / f"f{k}", cfg, seed=40 + k) for k in range(WRITERS)]


def test_four_writers_into_one_dataset_keep_every_flight(tmp_path, flights):
    """Ten rounds, each a fresh dataset and four processes started together: every round ends
    with all four flights listed in data.yaml, each whole, and nothing temporary left."""
    for round_ in range(ROUNDS):
        out = tmp_path / f"ds{round_}"
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "vswarm_train",
                    "label",
                    str(video),
                    "--name",
                    f"f{k}",
                    "--set",
                    "prime_seconds=1",
                    "--out",
                    str(out),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            for k, video in enumerate(flights)
        ]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err
        doc = read_data_yaml(out / "data.yaml")
        assert sorted(doc["train"]) == [f"images/f{k}" for k in range(WRITERS)], round_
        for k in range(WRITERS):
            assert any((out / "labels" / f"f{k}").iterdir())
        assert not [p for p in out.rglob("*") if p.name.startswith(".tmp") or p.suffix == ".tmp"]
