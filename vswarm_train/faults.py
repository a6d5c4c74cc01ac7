"""Fault injection for the fault suite (``tests/faults/``): die at a named point, as ``kill -9``.

``VSWARM_KILL_AT=POINT[:N]`` kills the process with SIGKILL the N-th time (default the first)
it reaches ``kill_point(POINT)``: no handler, no ``finally``, no flush, exactly what a power cut
or the OOM killer leaves behind. Unset, a point costs one environment lookup. Points:

- ``label.read``: a source frame was read (during priming for the first ``prime_seconds``);
- ``label.move``: one folder or file of a finished flight was moved into the dataset;
- ``train.batch``: an optimiser batch finished;
- ``replace:<file name>``: an atomic write has its temporary file complete, before the rename
  (``replace:best.pt``, ``replace:last.pt``, ``replace:data.yaml``, ...).
"""

from __future__ import annotations

import os
import signal

_hits: dict[str, int] = {}


def kill_point(name: str) -> None:
    spec = os.environ.get("VSWARM_KILL_AT")
    if not spec:
        return
    point, sep, count = spec.rpartition(":")
    if not (sep and count.isdigit()):
        point, count = spec, "1"
    if point != name:
        return
    _hits[name] = _hits.get(name, 0) + 1
    if _hits[name] >= int(count):
        os.kill(os.getpid(), signal.SIGKILL)
