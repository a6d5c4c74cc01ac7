"""Whether a fixed-seed short training run still writes the same results.csv: a refactoring check.

    .venv/bin/python bench/train_identity.py --write bench/train_identity.txt   # record
    .venv/bin/python bench/train_identity.py --check bench/train_identity.txt   # compare

Trains 3 epochs of the short recipe (batch 8, 128 px, seed 0, no loader workers) from scratch on
48 synthetic images and compares every results.csv column but the wall time. Floating-point
results depend on the CPU and the torch build: record and check on the same machine.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
from pathlib import Path

from vswarm_train.recipes import recipe_file
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import Hyp, TrainConfig, train


def rows(tmp: Path) -> list[str]:
    data = write_dataset(tmp / "ds", 48, 3, FlightConfig(width=160, height=120))
    cfg = TrainConfig(
        data=data, epochs=3, batch=8, img=128, workers=0, project=tmp / "runs", name="r", seed=0
    )
    result = train(cfg, Hyp.load(recipe_file("short")))
    with open(result.run_dir / "results.csv") as f:
        return [
            ",".join(f"{k}={v}" for k, v in row.items() if k != "time") for row in csv.DictReader(f)
        ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", type=Path, help="record the rows in this file")
    action.add_argument("--check", type=Path, help="compare with the rows in this file")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        got = rows(Path(tmp))
    if args.write:
        args.write.write_text("\n".join(got) + "\n")
        print(f"{len(got)} epochs recorded in {args.write}")
        return 0
    # a record written before the box loss's column was renamed from giou_loss compares too
    recorded = args.check.read_text().replace("train/giou_loss=", "train/box_loss=").splitlines()
    for k, (a, b) in enumerate(zip(recorded, got, strict=False)):
        if a != b:
            print(f"epoch {k} differs:\n  recorded {a}\n  now      {b}")
    same = recorded == got
    print(f"results.csv {'identical to' if same else 'differs from'} {args.check}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
