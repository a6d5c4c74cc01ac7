"""Run folders (``runs/<task>/<name>/``), and writing a folder that appears whole or not at all.

One meaning of ``exist_ok`` for every command: False (the default) never touches an existing
folder and writes ``<name>2``, ``<name>3``... instead (the Ultralytics convention); True writes
``<name>`` itself, replacing a finished folder's contents when the new one is complete (train,
which writes as it goes, reuses it: see ``train.new_run_folder``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from .settings import setting


def next_free(path: Path) -> Path:
    """``path``, or ``path2``, ``path3``... if it exists (Ultralytics-style run folders)."""
    if not path.exists():
        return path
    k = 2
    while path.with_name(f"{path.name}{k}").exists():
        k += 1
    return path.with_name(f"{path.name}{k}")


def run_folder(project: Path, name: str, exist_ok: bool = False) -> Path:
    """Where a run named ``name`` under ``project`` writes: ``project/name`` with ``exist_ok``,
    else the first of ``name``, ``name2``, ... that does not exist."""
    folder = Path(project) / name
    return folder if exist_ok else next_free(folder)


@dataclass
class RunOutput:
    """Where a command writes its run, ``runs/<task>/<name>/``: the settings every command's
    config shares (each names its ``TASK``), with one meaning of each."""

    TASK: ClassVar[str] = "exp"

    project: Path | None = setting(None, "folder of the runs (default: runs/<command>)")
    name: str = setting("exp", "run folder under the project")
    exist_ok: bool = setting(
        False, "write into an existing NAME, its files replaced, instead of NAME2, NAME3..."
    )

    @property
    def runs_folder(self) -> Path:
        """``project``, or ``runs/<TASK>`` when none is given."""
        return Path(self.project) if self.project is not None else Path("runs") / self.TASK

    def run_dir(self) -> Path:
        """The folder this run writes (``run_folder``)."""
        return run_folder(self.runs_folder, self.name, self.exist_ok)


@contextlib.contextmanager
def staged_folder(final: Path, place: Callable[[Path], None] | None = None) -> Iterator[Path]:
    """A temporary folder ``.tmp-<name>-<pid>`` beside ``final`` to write into; when the block
    ends without an error it takes the place of ``final`` (an existing ``final`` is removed
    first), and the temporary folder is removed in every case. ``place(tmp)`` moves the files
    into place instead of the rename, for outputs spread over several folders (a dataset's
    flight). A process killed meanwhile leaves only the ``.tmp-`` folder, which
    ``files.stale_temporaries`` recognises by its pid."""
    final = Path(final)
    tmp = final.with_name(f".tmp-{final.name}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        if place is not None:
            place(tmp)
        else:
            if final.exists():
                shutil.rmtree(final)
            tmp.rename(final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
