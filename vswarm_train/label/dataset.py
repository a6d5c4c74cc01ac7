"""A labelled dataset on disk: where a flight's files live, replacing a flight as a whole,
merging ``data.yaml`` under a lock, and cleaning up after a killed run.

Layout under the dataset root (what Ultralytics, CVAT and FiftyOne read)::

    images/<flight>/frame_<index:06d>.png      accepted frames only
    labels/<flight>/frame_<index:06d>.txt      YOLO, normalised cx cy w h
    labelme/<flight>/frame_<index:06d>.json    LabelMe, imagePath relative
    annotations/<flight>.json                  COCO, with area and iscrowd
    report/<flight>.csv                        every frame: index, status, reason, stage, box
    report/<flight>.png                        contact sheet
    report/<flight>.yaml                       the labeller settings, frame rate and size map used
    data.yaml                                  path/train/val/names, split by flight
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path

from ..errors import VswarmError
from ..faults import kill_point
from ..files import stale_temporaries
from ..formats import read_data_yaml, write_data_yaml

LAYOUT_FOLDERS = ("images", "labels", "labelme")


class DatasetError(VswarmError, RuntimeError):
    """A dataset that cannot be written as asked (an existing flight without overwrite, ...)."""


def flight_paths(root: Path, name: str) -> list[Path]:
    """Every path that belongs to flight ``name`` in a dataset."""
    return [
        *(root / folder / name for folder in LAYOUT_FOLDERS),
        root / "annotations" / f"{name}.json",
        root / "report" / f"{name}.csv",
        root / "report" / f"{name}.png",
        root / "report" / f"{name}.yaml",
    ]


def flight_exists(root: Path, name: str) -> bool:
    return any(p.exists() for p in flight_paths(root, name))


@contextlib.contextmanager
def dataset_lock(root: Path) -> Iterator[None]:
    """An exclusive lock on the dataset folder (flock on the folder itself, so no lock file is
    left behind), held while ``data.yaml`` is read, merged and rewritten: several ``vswarm
    label`` processes writing flights into one dataset each add theirs."""
    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def recover_dataset(root: Path) -> list[str]:
    """Undo what a killed ``vswarm label`` left in ``root``; returns one message per repair.

    A flight is assembled in ``.tmp-<flight>-<pid>/``, moved into place part by part, then
    merged into ``data.yaml``. A temporary folder whose process is gone is removed; so is that
    flight wherever it is not whole and listed in ``data.yaml`` (half moved, or moved but not
    merged): the same command again labels it anew. Other litter of dead processes (atomic
    writes' temporary files) is removed too.
    """
    messages = []
    with dataset_lock(root):
        listed = set()
        if (root / "data.yaml").exists():
            doc = read_data_yaml(root / "data.yaml")
            listed = {Path(e).name for e in [*doc["train"], *doc["val"]]}
        for entry in stale_temporaries(root):
            messages.append(f"{entry}: removed, left by a process that is gone")
            if not entry.is_dir():
                entry.unlink(missing_ok=True)
                continue
            shutil.rmtree(entry)
            name = entry.name[len(".tmp-") :].rsplit("-", 1)[0]
            paths = flight_paths(root, name)
            parts = [p for p in paths if p.exists()]
            whole = len(parts) == len(paths)
            if parts and not (whole and name in listed):
                for path in parts:
                    if path.is_dir():
                        shutil.rmtree(path)
                    else:
                        path.unlink()
                if name in listed:
                    _drop_from_data_yaml(root, name)
                messages.append(f"{root}: flight {name!r} was half written by it; removed")
    return messages


def move_flight_into_place(tmp: Path, root: Path, name: str) -> None:
    for path in flight_paths(root, name):
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    for folder in LAYOUT_FOLDERS:
        (root / folder).mkdir(parents=True, exist_ok=True)
        os.replace(tmp / folder, root / folder / name)
        kill_point("label.move")
    for src, dst in (
        ("annotations.json", f"annotations/{name}.json"),
        ("report.csv", f"report/{name}.csv"),
        ("sheet.png", f"report/{name}.png"),
        ("settings.yaml", f"report/{name}.yaml"),
    ):
        (root / dst).parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp / src, root / dst)
        kill_point("label.move")


def _drop_from_data_yaml(root: Path, name: str) -> None:
    doc = read_data_yaml(root / "data.yaml")
    entry = f"images/{name}"
    train = [t for t in doc["train"] if t != entry]
    val = [v for v in doc["val"] if v != entry]
    write_data_yaml(root / "data.yaml", root.resolve(), train, val)


def update_data_yaml(
    root: Path, flights: Sequence[str], val_flights: Sequence[str] = (), val_fraction: float = 0.0
) -> dict:
    """Merge ``flights`` into ``root/data.yaml`` and rewrite it; returns the new document.

    A flight keeps its split if the YAML had it, goes to val if named in ``val_flights``, else to
    val while the val share of flights is below ``val_fraction``. Splits are by flight, never by
    frame: neighbouring frames are near duplicates. The caller holds ``dataset_lock``.
    """
    path = root / "data.yaml"
    train: list[str] = []
    val: list[str] = []
    if path.exists():
        doc = read_data_yaml(path)
        train, val = list(doc["train"]), list(doc["val"])
    for flight in flights:
        entry = f"images/{flight}"
        if flight in val_flights:
            train = [t for t in train if t != entry]
            if entry not in val:
                val.append(entry)
            continue
        if entry in train or entry in val:
            continue
        total = len(train) + len(val) + 1
        if val_fraction > 0 and (len(val) + 1) / total <= val_fraction + 1e-9:
            val.append(entry)
        else:
            train.append(entry)
    write_data_yaml(path, root.resolve(), train, val)
    return read_data_yaml(path)
