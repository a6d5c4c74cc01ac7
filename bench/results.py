"""Figures for ``bench/RESULTS.md``: a benchmark calls ``record`` beside what it prints, and
``make bench`` (``bench/run_all.py``) collects what they recorded. Where the variable
``VSWARM_BENCH_RESULTS`` names no file, ``record`` does nothing (a run by hand prints only)."""

from __future__ import annotations

import json
import os


def record(
    bench: str,
    figure: str,
    value: float,
    unit: str,
    baseline: str | None = None,
    baseline_value: float | None = None,
    target: str = "",
) -> None:
    """One figure and, where the benchmark measures one in the same run, its baseline."""
    path = os.environ.get("VSWARM_BENCH_RESULTS")
    if not path:
        return
    row = {
        "bench": bench,
        "figure": figure,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_value": baseline_value,
        "target": target,
    }
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")
