"""Whether `vswarm label` writes the same dataset as a recorded run: a refactoring check.

    .venv/bin/python bench/label_identity.py --write bench/label_identity.json   # record
    .venv/bin/python bench/label_identity.py --check bench/label_identity.json   # compare
    .venv/bin/python bench/label_identity.py --check bench/label_identity.json --jobs 4


Labels the bench's synthetic flights (``label_quality``'s: 300 frames, distractors, seeds
100-105) and, where ``../shared`` is present, the 12 Halmstad clips, each group into one dataset
through ``label_dataset`` (what `vswarm label run` calls), once without and once with a size map
for the synthetic group. Per flight it hashes the images and labels folders (file names and
bytes), the LabelMe and COCO files, and the report's decision columns (index, time, status,
reason and both boxes: a column added to the report does not count as a change). ``--check``
exits 1 naming every flight and part that differs. ``--jobs N`` labels each group with N
processes (`vswarm label --jobs`): checked against a record of one job, it holds that parallel
labelling writes the same bytes.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import sys
import tempfile
from pathlib import Path

from vswarm_train.label.autolabel import label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.size_map import SizeMap
from vswarm_train.synth import FlightConfig, write_flight

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "halmstad-dev"
DECISION_COLUMNS = (
    "index",
    "time_s",
    "status",
    "reason",
    "x1",
    "y1",
    "x2",
    "y2",
    "raw_x1",
    "raw_y1",
    "raw_x2",
    "raw_y2",
)
SIZE_MAP = SizeMap(1.1, 2.0, 0.9, 1.0)  # any map: the check is that it is applied the same way


def folder_hash(folder: Path) -> str:
    """sha256 over the sorted relative names and bytes of every file under ``folder``."""
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()


def decisions_hash(report: Path) -> str:
    """sha256 of the report's decision columns, row by row."""
    digest = hashlib.sha256()
    with report.open(newline="") as f:
        for row in csv.DictReader(f):
            digest.update(",".join(row[c] for c in DECISION_COLUMNS).encode() + b"\n")
    return digest.hexdigest()


def dataset_hashes(root: Path, flights: list[str]) -> dict[str, dict[str, str]]:
    return {
        name: {
            "images": folder_hash(root / "images" / name),
            "labels": folder_hash(root / "labels" / name),
            "labelme": folder_hash(root / "labelme" / name),
            "coco": hashlib.sha256(
                (root / "annotations" / f"{name}.json").read_bytes()
            ).hexdigest(),
            "decisions": decisions_hash(root / "report" / f"{name}.csv"),
        }
        for name in flights
    }


def run(tmp: Path, jobs: int) -> dict[str, dict[str, str]]:
    hashes: dict[str, dict[str, str]] = {}
    videos = []
    for k in range(6):
        folder = tmp / "flights" / f"flight_{k}"
        write_flight(folder, FlightConfig(frames=300, distractors=True), seed=100 + k)
        videos.append(next(folder.glob("flight.*")))
    names = [f"synthetic_{k}" for k in range(len(videos))]
    for group, size_map in (("plain", None), ("size_map", SIZE_MAP)):
        out = tmp / group
        label_dataset(videos, out, LabelConfig(), size_map=size_map, names=names, jobs=jobs)
        hashes |= {f"{group}/{n}": h for n, h in dataset_hashes(out, names).items()}
    clips = sorted(REAL.glob("videos/*.mp4"))
    if clips:
        label_dataset(clips, tmp / "halmstad", LabelConfig(), jobs=jobs)
        hashes |= {
            f"halmstad/{n}": h
            for n, h in dataset_hashes(tmp / "halmstad", [c.stem for c in clips]).items()
        }
    else:
        print(f"{REAL} absent: synthetic flights only", file=sys.stderr)
    return hashes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", type=Path, help="record the hashes in this JSON file")
    action.add_argument("--check", type=Path, help="compare with the hashes in this JSON file")
    parser.add_argument("--jobs", type=int, default=1, help="label with this many processes")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        hashes = run(Path(tmp), args.jobs)
    if args.write:
        args.write.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
        print(f"{len(hashes)} flights recorded in {args.write}")
        return 0
    recorded = json.loads(args.check.read_text())
    differ = [
        f"{flight}: {part}"
        for flight, parts in sorted(recorded.items())
        if flight in hashes
        for part, value in parts.items()
        if hashes[flight].get(part) != value
    ]
    missing = sorted(set(recorded) - set(hashes))
    for line in differ:
        print(f"differs  {line}")
    for flight in missing:
        print(f"not run  {flight}", file=sys.stderr)
    same = len(hashes) - len({d.split(":")[0] for d in differ})
    print(f"{same} of {len(hashes)} flights identical to {args.check} ({args.jobs} jobs)")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
