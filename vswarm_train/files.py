"""Files that appear whole or not at all: atomic writes (a temporary file in the same folder,
then a rename), and the temporaries a killed process leaves, recognised by the pid in their name.

An interrupted run never leaves a half-written file behind; ``remove_stale_temporaries`` clears
what a killed one left.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .faults import kill_point

_UMASK = os.umask(0o022)  # read once at import (os.umask can only be read by setting it)
os.umask(_UMASK)


@contextlib.contextmanager
def naming_os_errors(path: Path) -> Iterator[None]:
    """An OSError without a file name (a write that finds the disk full) gets ``path``'s, so
    the one-line error says which file could not be written."""
    try:
        yield
    except OSError as e:
        if e.filename is None:
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise


def write_file(path: Path, data: bytes) -> None:
    """A plain write (inside a folder that is moved into place whole) naming ``path`` in an
    OSError."""
    with naming_os_errors(path):
        Path(path).write_bytes(data)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    The temporary file is ``.<name>.<pid>.<random>.tmp``: a process killed before the rename
    leaves it behind, and ``remove_stale_temporaries`` knows from the pid that it is litter.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp"
    )
    try:
        with naming_os_errors(path), os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual file mode
        kill_point(f"replace:{path.name}")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# Temporaries named with the pid of the process that made them: atomic writes' files, and the
# folders a flight or a run is assembled in before it is moved into place.
_TEMPORARY_FILE = re.compile(r"^\..+\.(?P<pid>\d+)\.[^.]+\.tmp$")
_TEMPORARY_FOLDER = re.compile(r"^\.tmp-.+-(?P<pid>\d+)$")


def process_alive(pid: int) -> bool:
    """Whether a process of that id runs on this machine (signal 0 tests without sending). A
    zombie, exited but not yet reaped, answers signal 0 and is not alive: a killed `vswarm
    label`'s workers stay zombies until init reaps them, and their temporaries are litter."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive unless a zombie
        pass
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    """Whether ``pid`` has exited and waits to be reaped (Linux's /proc; elsewhere False)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):  # no /proc, or gone meanwhile (then the next run cleans up)
        return False
    return state == "Z"


def stale_temporaries(folder: Path) -> list[Path]:
    """Temporary files and folders in ``folder`` whose process is gone, by name."""
    if not Path(folder).is_dir():
        return []
    found = []
    for entry in sorted(Path(folder).iterdir()):
        pattern = _TEMPORARY_FOLDER if entry.is_dir() else _TEMPORARY_FILE
        match = pattern.match(entry.name)
        if match and int(match["pid"]) != os.getpid() and not process_alive(int(match["pid"])):
            found.append(entry)
    return found


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporaries a killed process left in ``folder``; returns what was removed."""
    removed = stale_temporaries(folder)
    for entry in removed:
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink(missing_ok=True)
    return removed


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))
